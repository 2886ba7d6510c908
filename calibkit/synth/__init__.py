"""Synthetic sessions: checkerboard photos rendered through a known lens at known poses."""

from .session import default_background, default_true_model, random_poses, render_session, render_view

__all__ = ["default_true_model", "random_poses", "render_view", "render_session", "default_background"]
