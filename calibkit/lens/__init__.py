"""Lens models: pure jax projection functions (ocam), the CameraModel value and its files.

Importing this package does not import jax: ``calibkit.lens.ocam`` (the jax
functions) loads when something projects, or when imported by name.
"""

from .files import load_model, save_model, save_ocamcalib
from .model import CameraModel, make_model, scale_model

__all__ = ["CameraModel", "make_model", "scale_model", "load_model", "save_model", "save_ocamcalib"]
