"""calibkit.synth.room: the 170-degree upward fisheye, the room renderer's truth and
geometry, and the room-set folder."""

import json
import math
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibkit.cli import main
from calibkit.errors import CalibkitError
from calibkit.lens import load_model, presets
from calibkit.synth import room as R
from calibkit.synth.room import (Box, CameraPose, Frame, Lamp, Laser, Room, Window, render_room, render_room_set,
                                 upward_fisheye_model)

BUNDLED = Path(__file__).resolve().parents[1] / "sessions" / "rooms"


@pytest.fixture(scope="module")
def model():
    return upward_fisheye_model()


def _room(**kw):
    base = dict(width_m=4.0, length_m=6.0, height_m=2.9,
                lamps=(Lamp(2.0, 2.0, 0.6, 0.6, 4.0, True), Lamp(2.0, 4.5, 0.3, 1.2)),
                frames=(Frame("x0", 2.0, 0.9), Frame("y1", 1.0, 0.9, top_m=2.05)),
                windows=(Window("x1", 3.0, 1.6),),
                furniture=(Box(0.0, 3.5, 0.4, 5.0, 0.0, 2.2), Box(1.0, 5.5, 2.0, 6.0, 0.0, 0.8)))
    base.update(kw)
    return Room(**base)


def _grey(img):
    return img.astype(float).mean(axis=2)


def _bilinear(a, q):
    return cv2.remap(a.astype(np.float32), np.float32(q[:, :1]), np.float32(q[:, 1:]), cv2.INTER_LINEAR)[:, 0]


def test_upward_model_is_a_170_degree_equidistant_ocam4(model):
    assert model.lensmodel == "ocam4" and tuple(model.image_size) == (640, 480)
    np.testing.assert_array_equal(model.params, presets.UPWARD_PARAMS)
    assert abs(model.fov_deg - 170.0) < 0.01  # across the diagonal: the farthest image corner is at 85 deg
    assert model.fast_error_px < 0.01
    # the hard-coded numbers are what the documented fit gives
    centre = presets._upward_centre((640, 480))
    assert centre == (322.4, 237.8)
    assert presets._fit_upward_polynomial((640, 480), 170.0, centre) == presets.UPWARD_PARAMS[:4]
    # f-theta: theta = rho / f, f = rho_corner / 85 deg
    f = model.rho_max / math.radians(85.0)
    cx, cy = model.center
    v = model.cam2world(np.array([[cx + 100.0, cy], [cx, cy - 200.0]]))
    np.testing.assert_allclose(np.arccos(v[:, 2]), [100.0 / f, 200.0 / f], atol=math.radians(0.03))
    assert 130 < math.degrees(np.arccos(model.cam2world(np.array([[-0.5, cy]]))[0, 2])) * 2 < 140
    other = upward_fisheye_model((320, 240), 150.0)
    assert abs(other.fov_deg - 150.0) < 0.01


def test_render_is_deterministic(model):
    room, pose = _room(), CameraPose(1.6, 3.0, 0.3, math.radians(30))
    a, ta = render_room(model, room, pose, rng=np.random.default_rng(1))
    b, tb = render_room(model, room, pose, rng=np.random.default_rng(1))
    c, _ = render_room(model, room, pose, rng=np.random.default_rng(2))
    assert a.shape == (480, 640, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    assert ta == tb
    assert np.any(a != c)
    json.dumps(ta, allow_nan=False)  # plain JSON: no NaN, no numpy types


def test_truth_is_consistent_with_the_model_and_the_image(model):
    room, pose = _room(), CameraPose(1.6, 3.0, 0.3, math.radians(30))
    img, t = render_room(model, room, pose, rng=np.random.default_rng(0))
    h = room.height_m - pose.z_m
    assert t["ceiling_height_m"] == pytest.approx(h, abs=1e-12)
    lz = t["laser"]
    np.testing.assert_allclose(lz["dot_xyz_m"], [0.22, 0.0, h], atol=1e-12)  # level camera, no tilt
    np.testing.assert_allclose(lz["dot_px"], model.world2cam(np.array([lz["dot_xyz_m"]]), exact=True)[0], atol=1e-9)
    assert lz["visible"] and lz["baseline_m"] == 0.22
    # the dot: a saturated core with a red rim
    x, y = np.rint(lz["dot_px"]).astype(int)
    b_, g_, r_ = img[y, x].astype(int)
    assert r_ >= 250 and g_ >= 200
    yy, xx = np.mgrid[-6:7, -6:7]
    ring = (np.hypot(xx, yy) > 2.5) & (np.hypot(xx, yy) < 4.0)
    patch = img[y - 6:y + 7, x - 6:x + 7].astype(float)[ring]
    assert np.mean(patch[:, 2] - np.maximum(patch[:, 0], patch[:, 1])) > 30
    # corners: camera-frame points, their exact projections, visibility
    Rwc, twc = pose.R_world_cam, pose.t_world_cam
    seen = 0
    for c in t["corners"]:
        xyz = np.array(c["xyz_m"])
        np.testing.assert_allclose(xyz, Rwc.T @ (np.array(c["world_xyz_m"]) - twc), atol=1e-12)
        assert xyz[2] == pytest.approx(h)
        q = model.world2cam(xyz[None], exact=True)[0]
        if c["px"] is None:
            assert not np.all(np.isfinite(q)) and not c["visible"]
            continue
        np.testing.assert_allclose(c["px"], q, atol=1e-9)
        inside = -0.5 <= q[0] <= 639.5 and -0.5 <= q[1] <= 479.5
        assert c["in_image"] == inside and c["visible"] == (inside and not c["occluded"])
        seen += c["visible"]
    assert seen >= 1
    # a tilted laser: the dot moves along camera x by h tan(tilt)
    _, t2 = render_room(model, room, pose, laser=Laser(0.22, tilt_deg=3.0), noise_sigma=0, rng=np.random.default_rng(0))
    np.testing.assert_allclose(t2["laser"]["dot_xyz_m"], [0.22 + h * math.tan(math.radians(3.0)), 0.0, h], atol=1e-12)
    # laser off: no dot drawn, the truth says where it would be and that it is not visible
    off, t3 = render_room(model, room, pose, laser=Laser(on=False), rng=np.random.default_rng(0))
    assert not t3["laser"]["visible"] and t3["laser"]["dot_px"] == lz["dot_px"]
    assert int(off[y, x, 2]) < 220


def test_furniture_occludes_a_corner(model):
    # a wardrobe up to the ceiling in corner 0 hides it
    room = Room(4.0, 5.0, 2.8, lamps=((2.0, 2.5, 0.6, 0.6),), furniture=((0.0, 0.0, 0.6, 0.6, 0.0, 2.8),))
    pose = CameraPose(2.0, 2.0, 0.3, math.radians(225))  # facing corner 0
    img, t = render_room(model, room, pose, noise_sigma=0, rng=np.random.default_rng(0))
    c0 = t["corners"][0]
    assert c0["in_image"] and c0["occluded"] and not c0["visible"]
    x, y = np.rint(c0["px"]).astype(int)
    assert _grey(img)[y, x] < 60  # the dark wardrobe, not the white ceiling
    with pytest.raises(CalibkitError, match="inside furniture"):
        render_room(model, room, CameraPose(0.3, 0.3, 0.3), rng=np.random.default_rng(0))
    with pytest.raises(CalibkitError, match="outside"):
        render_room(model, room, CameraPose(5.0, 2.0, 0.3), rng=np.random.default_rng(0))


def test_ceiling_edge_is_a_great_circle_and_the_step_lies_on_it(model):
    room = Room(4.0, 6.0, 2.9, lamps=((2.0, 3.0, 0.6, 0.6),), wall_bgr=(0.6, 0.65, 0.7))
    pose = CameraPose(1.3, 2.2, 0.3, math.radians(-20))
    img, t = render_room(model, room, pose, noise_sigma=0, vignetting=0.0, rng=np.random.default_rng(0))
    grey = _grey(img)
    edge = next(e for e in t["edges"] if e["wall"] == "x0")  # the nearest wall, 1.3 m away
    assert edge["visible_fraction"] > 0.9
    a, b = (np.array(p) for p in edge["world_xyz_m"])
    u = np.linspace(0.15, 0.85, 9)[:, None]
    pts = a + u * (b - a)
    q = model.world2cam(pose.world_to_cam(pts), exact=True)
    assert np.all(np.isfinite(q))
    rays = model.cam2world(q)  # back through the lens: on the great circle of the edge's plane
    np.testing.assert_allclose(rays @ np.array(edge["great_circle_normal"]), 0.0, atol=1e-9)
    assert abs(np.linalg.det(rays[[0, 4, 8]])) < 1e-9
    # across the edge: the ceiling side (inward) bright, the wall side (below) darker, the step at q
    inward = np.array([1.0, 0.0, 0.0])
    qc = model.world2cam(pose.world_to_cam(pts + 0.06 * inward), exact=True)
    qw = model.world2cam(pose.world_to_cam(pts - np.array([0.0, 0.0, 0.06])), exact=True)
    for k in range(len(pts)):
        s = np.linspace(0.0, 1.0, 201)
        line = qc[k] + s[:, None] * (qw[k] - qc[k])
        prof = _bilinear(grey, line)
        assert prof[0] - prof[-1] > 25  # ceiling brighter than the wall
        mid = 0.5 * (prof[0] + prof[-1])
        i = int(np.argmax(prof < mid))
        cross = line[i]
        # distance from the 3D edge's projection, measured along the profile line
        dirn = (qw[k] - qc[k]) / np.linalg.norm(qw[k] - qc[k])
        assert abs(np.dot(cross - q[k], dirn)) < 0.5


def test_yaw_by_90_degrees_rotates_the_corners_about_the_centre(model):
    room = _room(frames=(), windows=())
    p1 = CameraPose(2.0, 2.6, 0.3, 0.4)
    p2 = CameraPose(2.0, 2.6, 0.3, 0.4 + math.pi / 2)
    kw = dict(noise_sigma=0, rng=np.random.default_rng(0))
    i1, t1 = render_room(model, room, p1, **kw)
    i2, t2 = render_room(model, room, p2, **kw)
    c = model.center
    rot = np.array([[0.0, 1.0], [-1.0, 0.0]])  # camera Rz(-90 deg) on (x, y): (x, y) -> (y, -x)
    n_checked = 0
    for a, b in zip(t1["corners"], t2["corners"]):
        np.testing.assert_allclose(b["xyz_m"][:2], rot @ np.array(a["xyz_m"][:2]), atol=1e-12)  # exact for rays
        if a["px"] is not None:
            np.testing.assert_allclose(np.array(b["px"]) - c, rot @ (np.array(a["px"]) - c), atol=1e-6)
            n_checked += 1
    assert n_checked >= 2
    # the image turns with it, near the centre (the laser rides along with the camera)
    yy, xx = np.mgrid[140:340:4, 220:420:4]
    q1 = np.stack([xx.ravel(), yy.ravel()], 1).astype(float)
    q2 = (q1 - c) @ rot.T + c
    g1 = _grey(i1)[yy.ravel(), xx.ravel()]
    g2 = _bilinear(_grey(i2), q2)
    assert np.median(np.abs(g1 - g2)) < 2.0


@pytest.mark.slow
def test_room_set_folder(tmp_path, model, monkeypatch, capsys):
    out = render_room_set(tmp_path / "a", model, n=2, seed=5, progress=False)
    names = sorted(p.name for p in (out / "images").iterdir())
    assert names == ["room_000.png", "room_001.png"]
    doc = json.loads((out / "truth.json").read_text())
    assert doc["format"] == "calibkit-synthetic-room-truth" and len(doc["images"]) == 2
    assert doc["model"]["params"] == list(R.UPWARD_PARAMS)
    np.testing.assert_array_equal(load_model(out / "model.json").params, model.params)
    for rec in doc["images"]:
        img = cv2.imread(str(out / "images" / rec["image"]))
        assert img.shape == (480, 640, 3)
        assert rec["ceiling_height_m"] == pytest.approx(rec["room"]["height_m"] - rec["camera"]["z_m"])
        assert 2.2 <= rec["ceiling_height_m"] <= 3.2
        # the record rebuilds its scene: the same truth again
        room, pose = Room.from_dict(rec["scene"]), CameraPose.from_dict(rec["camera"])
        assert Room.from_dict(room.to_dict()) == room
        again = R.room_truth(model, room, pose, Laser(on=rec["effects"]["laser_on"]),
                             [(*g["world_xyz_m"], g["gain"]) for g in rec["glints"]])
        # (the dot's contrast and discernibility need the pixels: only render_room has them)
        laser = {k: v for k, v in rec["laser"].items() if k not in ("contrast_bgr", "discernible")}
        assert json.loads(json.dumps(again)) == {k: rec[k] for k in again} | {"laser": laser}
        cam = rec["camera"]
        assert 0.3 <= cam["x_m"] <= rec["room"]["width_m"] - 0.3 and 0.3 <= cam["y_m"] <= rec["room"]["length_m"] - 0.3
    # deterministic per seed, byte for byte
    # (image k's seed does not depend on n: a 1-image set repeats the first image)
    again = render_room_set(tmp_path / "b", model, n=1, seed=5, progress=False)
    for name in ("images/room_000.png", "model.json"):
        assert (out / name).read_bytes() == (again / name).read_bytes()
    assert json.loads((again / "truth.json").read_text())["images"][0] == doc["images"][0]
    # a non-empty folder is refused, overwrite replaces it
    with pytest.raises(CalibkitError, match="not empty"):
        render_room_set(out, model, n=1, progress=False)
    render_room_set(out, model, n=1, seed=1, progress=False, overwrite=True)
    assert len(json.loads((out / "truth.json").read_text())["images"]) == 1
    # an interrupted render leaves nothing behind
    calls = []
    real = R.render_room

    def flaky(*a, **kw):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **kw)

    monkeypatch.setattr(R, "render_room", flaky)
    before = sorted(os.listdir(tmp_path))
    with pytest.raises(KeyboardInterrupt):
        render_room_set(tmp_path / "c", model, n=3, progress=False)
    assert sorted(os.listdir(tmp_path)) == before
    monkeypatch.setattr(R, "render_room", real)
    # the command: its command line is the truth's provenance; a missing model is a one-line error
    capsys.readouterr()
    assert main(["synth", "room", str(tmp_path / "d"), "--model", str(out / "model.json"), "--n", "1",
                 "--seed", "3"]) == 0
    assert f"wrote {tmp_path / 'd'} (1 images)" in capsys.readouterr().out
    doc = json.loads((tmp_path / "d" / "truth.json").read_text())
    assert doc["command"].startswith("calibkit ") and doc["seed"] == 3 and len(doc["images"]) == 1
    assert main(["synth", "room", str(tmp_path / "e"), "--model", str(tmp_path / "missing.json"), "--n", "1"]) == 2
    assert "calibkit: error:" in capsys.readouterr().err
    assert not (tmp_path / "e").exists()


def test_bundled_room_set():
    if not (BUNDLED / "truth.json").is_file():
        pytest.skip(f"{BUNDLED} not rendered")
    doc = json.loads((BUNDLED / "truth.json").read_text())
    assert len(doc["images"]) >= 6 and doc["seed"] == 2026
    assert doc["model"]["params"] == list(R.UPWARD_PARAMS)
    total = sum(p.stat().st_size for p in BUNDLED.rglob("*") if p.is_file())
    assert total < 4e6
    effects = [rec["effects"] for rec in doc["images"]]
    assert any(e["glints"] for e in effects) and any(e["bright_window"] for e in effects)
    assert any(not e["laser_on"] for e in effects)
    rec = next(r for r in doc["images"] if r["laser"]["visible"])
    img = cv2.imread(str(BUNDLED / "images" / rec["image"]))
    x, y = np.rint(rec["laser"]["dot_px"]).astype(int)
    assert img.shape == (480, 640, 3) and img[y, x, 2] >= 240
