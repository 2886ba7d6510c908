"""Synthetic data with ground truth: photos of checkerboard, ChArUco and AprilGrid targets
rendered through a known lens at known poses, whole or cut by the image edge (:mod:`.session`), noisy corner observations without images
(:mod:`.corners`), rooms seen by an upward-looking fisheye (:mod:`.room`, built on
:mod:`.scene`, :mod:`.shading` and the shared sensor :mod:`.sensor`) and SLAM sequences
(:mod:`.sequence`). The built-in true lenses live in :mod:`calibkit.lens.presets`."""

from ..lens.presets import default_true_model, upward_fisheye_model
from .corners import noisy_corners
from .room import render_room, render_room_set
from .scene import Box, CameraPose, Frame, Lamp, Laser, Room, Window, random_scene
from .session import default_background, random_poses, render_session, render_view

__all__ = ["default_true_model", "random_poses", "render_view", "render_session", "default_background",
           "noisy_corners", "upward_fisheye_model", "Room", "Lamp", "Frame", "Window", "Box", "CameraPose",
           "Laser", "random_scene", "render_room", "render_room_set"]
