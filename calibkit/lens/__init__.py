"""Lens models: pure jax projection functions, the CameraModel value and its files."""

from . import ocam
from .files import load_model, save_model, save_ocamcalib
from .model import CameraModel, make_model

__all__ = ["ocam", "CameraModel", "make_model", "load_model", "save_model", "save_ocamcalib"]
