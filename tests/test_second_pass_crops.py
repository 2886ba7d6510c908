"""The rectified second pass on marker boards renders only crops of its virtual views, around the
markers that could add a corner (`rectified.marker_crop`), and skips the found views it cannot add to."""

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest

from calibkit import detect
from calibkit.boards import make_board
from calibkit.detect import markers, rectified, second_pass
from calibkit.detect.markers import find_markers, marker_layout
from calibkit.poses import matrix_of
from calibkit.session_folder import read_session
from calibkit.synth import default_true_model, render_session

BOARD = make_board("charuco", (7, 5), 0.05, 0.037, "4x4_50")


@pytest.fixture(scope="module")
def charuco(tmp_path_factory):
    """The ChArUco session of benchmarks/bench_from_images.py, its first pass and the true model."""
    out = render_session(tmp_path_factory.mktemp("crops") / "s", board=BOARD, views=5, seed=2, progress=False)
    s = read_session(out)
    first = detect.detect_session(s, progress=False, use_cache=False)
    poses = {v["image"]: (np.array(v["rvec"]), np.array(v["tvec"])) for v in
             json.loads((out / "truth.json").read_text())["views"]}
    return s, first, poses, default_true_model()


def _missing_rays(model, r, pose):
    """As calibration.session._missing_rays, through the true pose: the camera-frame corners of the
    markers next to a missing corner that lie wholly inside the image."""
    ms, adjacent = marker_layout(BOARD)
    ids = sorted({int(m) for m in adjacent[~np.isfinite(r.corners[:, 0])].ravel() if m >= 0})
    if not ids:
        return np.zeros((0, 3))
    xy = np.concatenate([ms[m] for m in ids])
    p = np.column_stack([xy, np.zeros(len(xy))]) @ matrix_of(pose[0]).T + pose[1]
    q = model.world2cam(p)
    w, h = model.image_size
    inside = np.isfinite(q).all(axis=1) & (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)
    return p.reshape(-1, 4, 3)[inside.reshape(-1, 4).all(axis=1)].reshape(-1, 3)


def test_a_crops_tables_are_the_whole_views_tables_there():
    model = default_true_model()
    rng = np.random.default_rng(1)
    cams = rectified.rectified_cameras(model)
    for k in rng.choice(len(cams), 6, replace=False):
        cam = cams[k]
        whole = rectified.remap_tables(model, cam)
        w, h = cam.size
        for _ in range(4):
            x0, y0 = rng.integers(0, w - 3), rng.integers(0, h - 3)
            roi = (int(x0), int(y0), int(rng.integers(x0 + 2, w + 1)), int(rng.integers(y0 + 2, h + 1)))
            got = rectified.remap_tables(model, replace(cam, roi=roi))
            for a, b in zip(got, whole):
                assert np.array_equal(a, b[roi[1]:roi[3], roi[0]:roi[2]])  # value for value, NaN (-1) too
        # a crop's pixels map back through the same rays as the whole view's
        assert np.allclose(replace(cam, roi=(5, 7, 20, 30)).view_rays([[1.0, 2.0]]), cam.rays([[6.0, 9.0]]))


def test_a_marker_crop_holds_the_markers_a_view_can_decode():
    cam = rectified.VirtualCamera(np.eye(3), 300.0, (601, 601))
    square = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    marker = square * 0.02 + [0.1, 0.05, 1.0]  # 12 px across, around virtual px (330, 315)
    crop = rectified.marker_crop(cam, marker)
    x0, y0, x1, y1 = crop.roi
    q = marker[:, :2] / marker[:, 2:] * cam.f + 300
    reach = rectified.CROP_SLACK * 12 + rectified.DETECTOR_REACH_PX
    assert x0 <= q[:, 0].min() - reach + 1 and x1 >= q[:, 0].max() + reach and y0 <= q[:, 1].min() - reach + 1
    assert y1 >= q[:, 1].max() + reach and (x1 - x0) * (y1 - y0) < 0.05 * 601 * 601  # a small part of the view
    assert rectified.marker_crop(cam, marker * [1, 1, -1]) is None  # behind the view
    assert rectified.marker_crop(cam, marker + [1.5, 0, 0]) is None  # beyond its edge: 750 px off-axis
    cut = marker + [1.0 - 0.02, 0, 0]  # straddling the right edge by half its side and more: cut, no decoding
    assert rectified.marker_crop(cam, cut) is None
    both = rectified.marker_crop(cam, np.concatenate([marker, marker * [-1, -1, 1]]))
    assert both.roi[0] < x0 and both.roi[2] >= x1  # the bounding box of every marker that counts


def test_a_crop_keeps_the_whole_images_marker_size_limits():
    # OpenCV's perimeter limits are rates of the image's side: a crop of a 3000 px image passed frame_px
    # decodes the markers the whole image decodes there, not the smaller ones a 300 px image would
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    canvas = np.full((3000, 3000), 255, np.uint8)
    canvas[100:160, 100:160] = cv2.aruco.generateImageMarker(d, 0, 60)  # perimeter 240 px: above 0.03 x 3000
    canvas[100:120, 200:220] = cv2.aruco.generateImageMarker(d, 1, 20)  # 80 px: below 90 px, found in a small image
    whole = find_markers(canvas, BOARD)
    crop = canvas[20:320, 20:320]
    small = find_markers(crop, BOARD)
    kept = find_markers(crop, BOARD, frame_px=3000)
    assert list(whole[1]) == [0] and list(small[1]) == [0, 1] and list(kept[1]) == [0]
    assert np.abs(kept[0] + 20 - whole[0]).max() < 1e-3


def test_found_views_with_nothing_to_add_are_skipped(charuco, monkeypatch):
    s, first, poses, model = charuco

    def searched(*a, **k):
        raise AssertionError("a view was searched")
    monkeypatch.setattr(second_pass, "detect_rectified", searched)
    found = [r.image for r in first if r.status == "found"]
    assert len(found) == 5
    record = {}
    # every corner identified (no marker can add one), and missing markers outside the image (120 degrees
    # off-axis: beyond its right edge) or behind the camera: no virtual view can show them
    def marker_at(deg):
        d = np.array([np.sin(np.radians(deg)), 0.0, np.cos(np.radians(deg))]) * 0.5
        return d + np.array([[0, 0, 0], [0.03, 0, 0], [0.03, 0.03, 0], [0, 0.03, 0]])
    assert (model.world2cam(marker_at(120))[:, 0] > model.image_size[0] - 1).all()
    rays = {found[0]: np.zeros((0, 3)), found[1]: marker_at(120), found[2]: marker_at(178)}
    got = second_pass.search_missed(model, first, s, missing_rays=rays, use_cache=False, record=record)
    assert got == {} and record["searched"] == [] and record["skipped"] == 5 and record["views"] == 0


def test_the_crops_find_what_the_whole_views_find(charuco, monkeypatch):
    s, first, poses, model = charuco
    rays = {r.image: _missing_rays(model, r, poses[r.image]) for r in first if r.status == "found"}
    assert [k for k, v in rays.items() if len(v)] == ["view_01.png", "view_02.png", "view_04.png"]
    runs = []
    for whole in (False, True):
        if whole:  # the same virtual cameras, rendered whole
            crop = rectified.marker_crop
            monkeypatch.setattr(second_pass, "marker_crop", lambda c, p: c if crop(c, p) is not None else None)
        markers._FOUND.clear()
        record = {}
        runs.append((second_pass.search_missed(model, first, s, missing_rays=rays, use_cache=False,
                                               record=record), record))
    (crops, rc), (views, rv) = runs
    assert rc["found"] == rv["found"] and "view_01.png" in rc["found"] and rc["views"] == rv["views"] > 0
    assert rc["megapixels"] < 0.2 * rv["megapixels"]
    assert set(crops) == set(views)
    for k in crops:
        a, b = crops[k].corners, views[k].corners
        assert np.array_equal(np.isfinite(a), np.isfinite(b))
        assert np.nanmax(np.abs(a - b)) < 2e-3  # twice cornerSubPix's eps (refine.SUBPIX_CRITERIA)
