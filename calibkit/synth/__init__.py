"""Synthetic data with ground truth: checkerboard photos rendered through a known
lens at known poses, noisy corner observations without images, and rooms seen by
an upward-looking fisheye (:mod:`calibkit.synth.room`)."""

from .corners import noisy_corners
from .room import (Box, CameraPose, Frame, Lamp, Laser, Room, Window, random_scene, render_room, render_room_set,
                   upward_fisheye_model)
from .session import default_background, default_true_model, random_poses, render_session, render_view

__all__ = ["default_true_model", "random_poses", "render_view", "render_session", "default_background",
           "noisy_corners", "upward_fisheye_model", "Room", "Lamp", "Frame", "Window", "Box", "CameraPose",
           "Laser", "random_scene", "render_room", "render_room_set"]
