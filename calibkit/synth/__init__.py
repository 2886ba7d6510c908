"""Synthetic data with ground truth: checkerboard photos rendered through a known
lens at known poses, and noisy corner observations without images."""

from .corners import noisy_corners
from .session import default_background, default_true_model, random_poses, render_session, render_view

__all__ = ["default_true_model", "random_poses", "render_view", "render_session", "default_background",
           "noisy_corners"]
