"""Import jax through here: 64-bit floats (the models' Jacobians need them) and a persistent
compilation cache, so a second run of a command does not pay jax's compile time again.

Importing this module sets both for the whole process (jax has no per-call switch for its
jit-compiled code), and puts jax on the CPU unless JAX_PLATFORMS says otherwise. Only the
modules made of jax import it at their top (lens.ocam, slam, synth: tests/test_architecture.py
JAX_AT_TOP), so calibrate, export, undistort, laser, ceiling, report and crosscheck never load jax."""

import os

import jax

jax.config.update("jax_enable_x64", True)
if not os.environ.get("JAX_PLATFORMS"):  # the user's choice of device stands
    jax.config.update("jax_platforms", "cpu")
from .xdg import cache_dir  # noqa: E402

_cache = os.environ.get("CALIBKIT_JAX_CACHE", str(cache_dir("jax")))
if _cache != "off":
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)

import jax.numpy as jnp  # noqa: E402

__all__ = ["jax", "jnp"]
