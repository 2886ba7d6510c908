"""Import jax through here: 64-bit floats (calibration needs them) and a persistent
compilation cache, so a second run of a command does not pay jax's compile time again."""

import os

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_platforms", "cpu")
from .xdg import cache_dir  # noqa: E402

_cache = os.environ.get("CALIBKIT_JAX_CACHE", str(cache_dir("jax")))
if _cache != "off":
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)

import jax.numpy as jnp  # noqa: E402

__all__ = ["jax", "jnp"]
