"""Frames from a video or a recorder's folder, scored and chosen for calibration.

`source` reads the frames (cv2.VideoCapture, or image files sorted by name) at a
sampling step (`parse_every`: "0.25s", "250ms", "5f"); `sharpness` measures the
board's edge width in each frame (motion blur widens it); `select` chooses the
frames that add image coverage or a new board pose and says per frame why it was
chosen or rejected; `session` runs all of it and writes the chosen frames as a
session folder (images/, session.toml, frames.json) that the rest of calibkit
calibrates and reports like any other.

Works on `detect.ImageCorners` (corners (N, 2) px in board order, NaN = unseen),
not on a board kind's specifics.
"""

from .select import FrameDecision, select_frames
from .session import FRAMES_FILE, frames_session, read_frame_decisions
from .sharpness import edge_measures, edge_width_px
from .source import Every, frame_source, parse_every

__all__ = ["Every", "FRAMES_FILE", "FrameDecision", "edge_measures", "edge_width_px", "frame_source", "frames_session",
           "parse_every", "read_frame_decisions", "select_frames"]
