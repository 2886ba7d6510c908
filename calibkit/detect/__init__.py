"""Corner detection for fisheye images (checkerboards; ChArUco and AprilGrid in `markers`),
cached per session.

Pixel coordinates are (x = column, y = row), 0-based, integer = pixel centre
(OpenCV's convention). Corners are float64 arrays of shape (N, 2) in board
order: corner k sits at board position (k % cols, k // cols), the order of
`boards.board_points`.

Pipeline for one image (`corners`): OpenCV's classic detector, then
`refine.refine_corners` (cornerSubPix with a window sized per corner), the per-corner
checks (`finish.corner_checks`: a doubtful corner becomes NaN with its reason, the view
keeps the others), then `order.canonical_order`; the sector-based detector (findChessboardCornersSB) runs
only when that fails, and when neither finds the whole board, the part of it the sector detector
can follow (`partial`: detector "partial", its place on the board kept as the places it can have).
`session.detect_session` runs it over a session through the
corner cache (`cache`); `board_size.matching_board_sizes` says which sizes an image
shows. Images are decoded by calibkit.images (the one decoder). Marker boards (`Board.self_identifying`) go to
`markers.detect_marker_corners` instead: markers decoded by cv2.aruco, every corner they
identify refined and checked, partial views kept (NaN for corners not seen). Through a model
of the lens, `second_pass.search_missed` searches again, in rectified views, the images where
the first pass found no board or only part of it (calibrate's second pass, `detect --model`).
"""

from .board_size import DEFAULT_SIZE_CANDIDATES, matching_board_sizes
from .cache import cache_path
from .corners import (CLASSIC_FLAGS, DETECTOR_VERSION, MIN_GOOD_FRACTION, SB_FLAGS, ImageCorners, corner_checks,
                      detect_image, finish_corners)
from .order import canonical_order, canonical_permutation, grid_orientation
from .refine import (SUBPIX_CRITERIA, MAX_MOVE_FRACTION, MIN_HALF_WINDOW, PASS_MAX_HALF_WINDOW, WINDOW_FRACTION,
                     local_square_px, refine_corners)
from .markers import MARKER_DETECTOR_VERSION, detect_marker_corners, find_markers
from .session import detect_session

__all__ = ["MARKER_DETECTOR_VERSION", "detect_marker_corners", "find_markers", "CLASSIC_FLAGS", "DEFAULT_SIZE_CANDIDATES", "DETECTOR_VERSION", "MAX_MOVE_FRACTION", "MIN_GOOD_FRACTION",
           "MIN_HALF_WINDOW", "canonical_permutation", "corner_checks", "finish_corners",
           "PASS_MAX_HALF_WINDOW", "SB_FLAGS", "WINDOW_FRACTION", "ImageCorners", "cache_path", "canonical_order",
           "detect_image", "detect_session", "grid_orientation", "local_square_px", "matching_board_sizes",
           "refine_corners"]
