"""The targets' printed layout (calibkit.targets) against OpenCV's own boards and detectors."""

import cv2
import numpy as np
import pytest

from calibkit.boards import Board, board_points, make_board
from calibkit.targets import opencv_charuco_board, rasterize, target_layout

PX_PER_M = 2500.0  # 0.004 m cells are 10 px exactly: no rounding between the two rasters


def _truth_px(layout, board, margin_m):
    return (layout.to_page(board_points(board)[:, :2]) + margin_m) * PX_PER_M - 0.5


def test_charuco_layout_is_opencvs_board():
    b = make_board("charuco", (5, 4), 0.04, 0.028, "5x5_100")
    img = rasterize(target_layout(b), PX_PER_M)
    ref = opencv_charuco_board(b).generateImage(img.shape[::-1], marginSize=0)
    assert np.array_equal(img, ref)


def test_charuco_corner_ids_and_positions_are_board_points():
    b = make_board("charuco", (6, 5), 0.04, 0.028, "4x4_50")
    lay, m = target_layout(b), 0.02
    cc, ci, _, _ = cv2.aruco.CharucoDetector(opencv_charuco_board(b)).detectBoard(rasterize(lay, PX_PER_M, m))
    assert ci is not None and len(ci) == b.n_corners
    # a noiseless raster: the interpolated corners fall within a tenth of a pixel of the truth
    assert np.abs(cc.reshape(-1, 2) - _truth_px(lay, b, m)[ci.ravel()]).max() < 0.1


def test_aprilgrid_tags_are_kalibrs_layout():
    b = make_board("aprilgrid", (4, 3), 0.04, spacing_ratio=0.3)
    lay, m = target_layout(b), 0.02
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11))
    corners, ids, _ = det.detectMarkers(rasterize(lay, PX_PER_M, m))
    assert sorted(ids.ravel()) == list(range(12))
    truth = _truth_px(lay, b, m)
    cols = b.cols
    for c, i in zip(corners, ids.ravel()):
        r0, c0 = 2 * (i // 4), 2 * (i % 4)  # tag 0 bottom-left, ids along a row, then up (Kalibr)
        ll, lr, ul, ur = (truth[(r0 + dr) * cols + c0 + dc] for dr, dc in ((0, 0), (0, 1), (1, 0), (1, 1)))
        # OpenCV's marker corners: top-left, top-right, bottom-right, bottom-left of the printed tag;
        # unrefined: whole-pixel contour vertices, within 1.5 px of the true corner (a wrong
        # order or id would be a tag side, 100 px, away)
        assert np.abs(c.reshape(4, 2) - np.array([ul, ur, lr, ll])).max() <= 1.5 + 1e-6


def test_checkerboard_layout_matches_detector_order():
    b = Board(7, 5, 0.04)
    lay, m = target_layout(b), 0.04
    ok, c = cv2.findChessboardCorners(rasterize(lay, PX_PER_M, m), b.pattern_size)
    assert ok
    truth = _truth_px(lay, b, m)
    got = c.reshape(-1, 2)
    if np.linalg.norm(got[0] - truth[0]) > np.linalg.norm(got[0] - truth[-1]):
        got = got[::-1]  # 7 + 5 even: the board is symmetric, either order is right
    assert np.abs(got - truth).max() < 1.0


@pytest.mark.parametrize("kind", ["checkerboard", "charuco", "aprilgrid"])
def test_board_points_lie_on_the_page(kind):
    b = {"checkerboard": Board(4, 3, 0.03), "charuco": make_board("charuco", (5, 4), 0.03, 0.02),
         "aprilgrid": make_board("aprilgrid", (3, 2), 0.03, spacing_ratio=0.25)}[kind]
    lay = target_layout(b)
    p = lay.to_page(board_points(b)[:, :2])
    assert (p > 0).all() and (p < np.array(lay.size_m)).all()
