"""Where calibkit's caches live: $XDG_CACHE_HOME/calibkit/NAME, ~/.cache/calibkit/NAME when
XDG_CACHE_HOME is unset, empty or relative (the XDG base-directory spec ignores a relative
path). Standard library only: the jax set-up and the command layer import it."""

import os
from pathlib import Path


def cache_dir(name: str) -> Path:
    """The folder of one of calibkit's caches ('corners', 'remap', 'jax'); not created."""
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"
    return base / "calibkit" / name
