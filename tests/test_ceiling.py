"""calibkit.ceiling (corners, greatcircle, walls, roomfit): the ceiling-wall edges as great circles, the corners on the
ceiling plane with covariances, the room and the camera in it, on rendered rooms."""

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibkit.ceiling.corners import ceiling_from_files, find_ceiling
from calibkit.ceiling.draw import draw_debug
from calibkit.ceiling.edges import geometry
from calibkit.ceiling.greatcircle import MIN_INLIERS, GreatCircleModel, circle_to_line
from calibkit.ceiling.walls import wrap_angle
from calibkit.cli import main
from calibkit.errors import CalibkitError
from calibkit.lens.files import save_model
from calibkit.synth.room import (Box, CameraPose, Frame, Lamp, Room, Window, random_scene, render_room,
                                 upward_fisheye_model)

BUNDLED = Path(__file__).resolve().parents[1] / "sessions" / "rooms"
# The bound on a reported corner: 4 of its own sigmas. sigma comes from the joint fit's
# residuals (about 0.1 px on these renders: 1-2.5 grey levels of noise on edges of 30-100
# levels), 3x for neighbouring edge points being correlated, plus a systematic shift of each
# edge of 0.03 px (or half its residual level): a few mm at 2-3 m. On 600 rendered rooms
# (1963 corners) the worst error is 1.5 sigma and 7 mm (benchmarks/bench_ceiling.py), so
# 4 sigma is a bound that a wrong corner (a cabinet's front, a lamp's edge: 0.1 m off or
# more) cannot meet.
K_SIGMA = 4.0


@pytest.fixture(scope="module")
def model():
    return upward_fisheye_model()


def _render(model, room, pose, seed=0, **kw):
    return render_room(model, room, pose, rng=np.random.default_rng(seed), **kw)


def _match(res, truth):
    """(truth index, horizontal error m) per reported corner: the nearest true corner."""
    T = np.array([c["xyz_m"] for c in truth["corners"]])
    out = []
    for c in res.corners:
        e = np.linalg.norm(T[:, :2] - np.array(c.xyz_m)[:2], axis=1)
        j = int(np.argmin(e))
        out.append((j, float(e[j])))
    return out


def _check_corners(res, truth, model):
    """Every corner within K_SIGMA of a distinct true corner, z = the height, flags right."""
    H = truth["ceiling_height_m"]
    seen = set()
    for c, (j, err) in zip(res.corners, _match(res, truth)):
        assert err < K_SIGMA * c.sigma_m, (j, err, c.sigma_m)
        assert j not in seen
        seen.add(j)
        assert c.xyz_m[2] == pytest.approx(H)
        assert 0 < c.sigma_m < 0.05
        cov = np.array(c.cov_m2)
        assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) >= -1e-15)
        assert c.sigma_m == pytest.approx(math.sqrt(cov[0, 0] + cov[1, 1]))
        t = truth["corners"][j]
        if c.pixel is None:
            assert c.extrapolated and not t["in_image"]
        else:
            q = model.world2cam(np.array([c.xyz_m]), exact=True)[0]
            np.testing.assert_allclose(c.pixel, q, atol=1e-6)
        if not t["in_image"]:
            assert c.extrapolated
        a, b = c.walls
        assert res.lines[a].wall and res.lines[b].wall
    return seen


# ---- the great-circle model -------------------------------------------------------------------

def _data(model, px):
    rays = model.cam2world(px)
    g = geometry(model)
    qi = np.rint(px).astype(int)
    return np.concatenate([rays, g.J_ray[qi[:, 1], qi[:, 0]].reshape(-1, 6)], axis=1)


def test_great_circle_model_fits_a_ceiling_line_and_measures_pixels(model):
    H = 2.5
    t = np.linspace(-2.0, 2.0, 60)
    pts = np.stack([np.full_like(t, 1.5), t, np.full_like(t, H)], axis=1)  # the wall x = 1.5 m
    px = model.world2cam(pts, exact=True)
    data = _data(model, px)
    m2 = GreatCircleModel.from_estimate(data[[3, 40]])
    assert m2
    n_true = np.array([1.0, 0.0, -1.5 / H]) / math.hypot(1.0, 1.5 / H)
    assert abs(abs(m2.normal @ n_true) - 1) < 1e-9
    assert np.max(np.abs(m2.residuals(data))) < 1e-6
    # residuals are pixel distances: move the points 1 px along the image normal of the curve
    tang = np.gradient(px, axis=0)
    nrm = np.stack([-tang[:, 1], tang[:, 0]], axis=1) / np.linalg.norm(tang, axis=1)[:, None]
    shifted = _data(model, px + nrm)
    np.testing.assert_allclose(np.abs(m2.residuals(shifted))[5:-5], 1.0, atol=0.02)
    n, a, s = circle_to_line(GreatCircleModel.from_estimate(data).normal)
    np.testing.assert_allclose(a, [1.0, 0.0], atol=1e-9)
    assert s * H == pytest.approx(1.5, abs=1e-9)  # the circle is the line on the ceiling, in units of H
    bad = GreatCircleModel.from_estimate(data[[7, 7]])
    assert not bad and "same" in bad.reason


# ---- rendered rooms --------------------------------------------------------------------------

def test_a_room_seen_whole_dimensions_and_camera_pose(model):
    room = Room(4.2, 5.1, 2.75, lamps=(Lamp(2.0, 2.2, 0.6, 0.6, 5.0), Lamp(2.5, 3.8, 0.3, 1.2)),
                frames=(Frame("x0", 3.0, 0.9), Frame("y1", 1.2, 0.9, top_m=2.05)))
    pose = CameraPose(2.3, 2.4, 0.3, math.radians(33))
    img, truth = _render(model, room, pose)
    res = find_ceiling(img, model, truth["ceiling_height_m"])
    assert len(res.corners) == 4 and not res.reason
    assert _check_corners(res, truth, model) == {0, 1, 2, 3}
    for c, (j, _) in zip(res.corners, _match(res, truth)):  # two are beyond the lens, two in view
        assert c.extrapolated == (not truth["corners"][j]["visible"])
    r = res.room
    dims = sorted([room.width_m, room.length_m])
    for got, sd, true in ((r["width_m"], r["sigma_width_m"], dims[0]), (r["length_m"], r["sigma_length_m"], dims[1])):
        assert abs(got - true) < K_SIGMA * sd and abs(got - true) < 0.01
    assert r["area_m2"] == pytest.approx(r["width_m"] * r["length_m"])
    assert abs(r["area_m2"] - room.width_m * room.length_m) < K_SIGMA * r["sigma_area_m2"]
    # the camera in the frame of a corner: its distances to the two walls and its yaw
    cr = res.camera_in_room
    j, _ = _match(res, truth)[cr["corner"]]
    a = -j * math.pi / 2  # the frame of world corner j is the world frame turned by j x 90 deg
    Rj = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    exp = Rj @ (np.array([pose.x_m, pose.y_m]) - np.array(truth["corners"][j]["world_xyz_m"][:2]))
    assert abs(cr["x_m"] - exp[0]) < K_SIGMA * cr["sigma_x_m"] + 1e-4
    assert abs(cr["y_m"] - exp[1]) < K_SIGMA * cr["sigma_y_m"] + 1e-4
    dyaw = wrap_angle(cr["yaw_rad"] - (pose.yaw_rad - j * math.pi / 2))
    assert abs(dyaw) < max(K_SIGMA * cr["sigma_yaw_rad"], math.radians(0.05))
    assert cr["yaw_deg"] == pytest.approx(math.degrees(cr["yaw_rad"]))
    # the walls: right angles by construction, distances as the truth
    walls = [ln for ln in res.lines if ln.wall]
    assert len(walls) == 4
    for w in walls:
        assert w.rms_px < 0.3 and w.inliers >= MIN_INLIERS
        assert abs(math.remainder(w.direction_rad - walls[0].direction_rad, math.pi / 2)) < 1e-9
    json.dumps(res.to_dict(), allow_nan=False)


# scenes: (seed, random_scene options, render options); several sizes, heights, yaws, lamps,
# door frames, furniture, a bright window, red glints, exposures
SCENES = [
    (1, {}, {}),
    (2, {"bright_window": True}, {"exposure": 1.25}),
    (3, {"glints": True}, {"exposure": 0.8, "noise_sigma": 2.5}),
    (4, {"size_w": (3.0, 3.5), "size_l": (4.0, 4.5), "heights": (2.2, 2.4)}, {}),
    (5, {"size_w": (5.5, 6.0), "size_l": (8.0, 10.0), "heights": (2.8, 3.2)}, {"vignetting": 0.45}),
    (6, {"bright_window": True, "glints": True}, {}),
    (7, {}, {"exposure": 1.3}),
    (8, {"heights": (3.0, 3.2)}, {}),
    (9, {}, {}),
    (10, {"bright_window": True}, {"noise_sigma": 1.0}),
    (11, {"glints": True}, {}),
    (12, {"size_w": (3.0, 3.2)}, {"exposure": 0.75}),
]


@pytest.fixture(scope="module")
def batch(model):
    out = []
    for seed, sk, rk in SCENES:
        rng = np.random.default_rng([2026, seed])
        room, pose, glints = random_scene(rng, **sk)
        img, truth = render_room(model, room, pose, glints=glints, rng=rng, **rk)
        out.append((seed, img, truth, find_ceiling(img, model, truth["ceiling_height_m"])))
    return out


@pytest.mark.slow  # the batch: 12 rendered rooms, ~5 s
def test_no_wrong_corner_over_a_batch_of_rooms(batch, model):
    found = visible = observed = 0
    for seed, img, truth, res in batch:
        seen = _check_corners(res, truth, model)  # every reported corner is a true one, within 4 sigma
        found += len(seen)
        vis = {i for i, c in enumerate(truth["corners"]) if c["visible"]}
        visible += len(vis)
        observed += sum(1 for c, (j, _) in zip(res.corners, _match(res, truth)) if j in vis and not c.extrapolated)
    assert visible > 20
    assert observed >= 0.75 * visible  # most corners in view are found (and not flagged)
    assert found >= observed


@pytest.mark.slow
def test_corner_errors_are_millimetres(batch):
    errs = [e for _, _, truth, res in batch for _, e in _match(res, truth)]
    assert len(errs) > 20
    assert np.mean(errs) < 0.005 and np.max(errs) < 0.02


def test_extrapolated_corner_outside_the_image(model):
    # the camera near a corner, turned 45 deg: the far corner is beyond the lens, its walls in view
    room = Room(4.0, 6.0, 2.7, lamps=(Lamp(1.5, 2.0), Lamp(1.5, 5.0)))
    pose = CameraPose(1.0, 1.0, 0.3, math.radians(45))
    img, truth = _render(model, room, pose, seed=3)
    res = find_ceiling(img, model, truth["ceiling_height_m"])
    _check_corners(res, truth, model)
    off = [c for c in res.corners if c.pixel is None]
    assert off and all(c.extrapolated for c in off)
    assert any(not truth["corners"][j]["in_image"] for j, _ in _match(res, truth))
    # extrapolation costs accuracy, and says so
    assert max(c.sigma_m for c in off) > min(c.sigma_m for c in res.corners if not c.extrapolated)


def test_lamps_door_frames_windows_and_a_cabinet_hiding_part_of_an_edge(model):
    H = 2.9
    room = Room(4.0, 5.5, H,
                lamps=(Lamp(0.75, 2.5, 0.6, 1.2, 6.0), Lamp(2.0, 4.6, 1.2, 0.3, 5.0, True), Lamp(3.2, 1.0)),
                frames=(Frame("y0", 1.0, 0.9), Frame("x1", 4.0, 0.9)),  # door frames up to the ceiling line
                windows=(Window("x0", 4.2, 1.2, 0.9, None, 4.0),),     # a bright window up to the ceiling
                furniture=(Box(3.5, 1.8, 4.0, 3.3, 1.5, H - 0.02),     # a wall-hung cabinet under the ceiling
                           Box(0.0, 0.0, 0.5, 1.2, 0.0, 2.1)))         # a tall shelf in a corner
    pose = CameraPose(1.9, 2.6, 0.35, math.radians(-17))
    img, truth = _render(model, room, pose, seed=4, glints=((1.0, 3.5, H), (3.0, 0.0, 2.2)))
    res = find_ceiling(img, model, truth["ceiling_height_m"])
    seen = _check_corners(res, truth, model)
    assert len(seen) >= 3
    # the lamps' edges (lines on the ceiling too) are candidates at most, never walls
    for ln in res.lines:
        if ln.wall:
            d = np.array(ln.normal)
            assert min(abs(abs(d @ np.array(e["great_circle_normal"])) - 1) for e in truth["edges"]) < 1e-4


def test_a_flush_cabinet_in_front_of_a_wall_does_not_make_corners(model):
    # a cabinet touching the ceiling along most of a wall: its front edge is a line on the ceiling
    # 0.45 m inside the room; where the wall's edge shows beyond its ends, the combination is refused
    H = 2.8
    room = Room(4.0, 5.0, H, lamps=(Lamp(2.0, 2.5),), furniture=(Box(0.0, 0.9, 0.45, 4.3, H - 0.6, H),))
    pose = CameraPose(1.6, 2.4, 0.3, math.radians(200))
    img, truth = _render(model, room, pose, seed=5)
    res = find_ceiling(img, model, truth["ceiling_height_m"])
    _check_corners(res, truth, model)
    assert res.corners


def test_height_scales_positions_and_enters_the_covariance(model):
    img = cv2.imread(str(BUNDLED / "images" / "room_003.png"))
    H = json.loads((BUNDLED / "truth.json").read_text())["images"][3]["ceiling_height_m"]
    a = find_ceiling(img, model, H)
    b = find_ceiling(img, model, 2 * H, sigma_height_m=0.02)
    assert len(a.corners) == len(b.corners) == 4
    for ca, cb in zip(a.corners, b.corners):
        np.testing.assert_allclose(cb.xyz_m, 2 * np.array(ca.xyz_m), rtol=1e-9)  # a circle is a line at unit height
        r = math.hypot(*cb.xyz_m[:2])
        assert cb.sigma_m >= r / (2 * H) * 0.02  # sigma_xy >= |xy| / H sigma_H
        assert math.sqrt(cb.cov_m2[2][2]) == pytest.approx(0.02)
    assert b.room["width_m"] == pytest.approx(2 * a.room["width_m"], rel=1e-9)
    again = find_ceiling(img, model, H)  # deterministic
    assert [c.xyz_m for c in again.corners] == [c.xyz_m for c in a.corners]


def test_bundled_rooms_and_the_grey_image(model):
    doc = json.loads((BUNDLED / "truth.json").read_text())
    for k in (0, 2, 6):
        rec = doc["images"][k]
        img = cv2.imread(str(BUNDLED / "images" / rec["image"]))
        res = find_ceiling(img, model, rec["ceiling_height_m"])
        _check_corners(res, rec, model)
        assert res.corners
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    g = find_ceiling(grey, model, rec["ceiling_height_m"])
    assert [c.xyz_m for c in g.corners] == [c.xyz_m for c in res.corners]


# ---- robustness -----------------------------------------------------------------------------------

def test_black_white_flat_and_noise_images_give_an_honest_empty_result(model):
    rng = np.random.default_rng(0)
    cases = {"black": np.zeros((480, 640, 3), np.uint8), "white": np.full((480, 640, 3), 255, np.uint8),
             "flat": np.clip(rng.normal(128, 3, (480, 640, 3)), 0, 255).astype(np.uint8),
             "noise": rng.integers(0, 256, (480, 640, 3)).astype(np.uint8)}
    for name, img in cases.items():
        res = find_ceiling(img, model, 2.7)
        assert not res.corners and not res.ok and res.room is None and res.camera_in_room is None, name
        assert "no ceiling" in res.reason or "flat" in res.reason or "saturated" in res.reason, (name, res.reason)
        json.dumps(res.to_dict(), allow_nan=False)


def test_no_ceiling_edge_in_view(model):
    # a hall: no wall within the field of view
    room = Room(30.0, 30.0, 3.0, lamps=(Lamp(15.0, 15.8), Lamp(14.0, 14.0, 1.2, 0.3)))
    img, _ = _render(model, room, CameraPose(15.0, 15.0, 0.3, 0.4))
    res = find_ceiling(img, model, 2.7)
    assert not res.corners and "no ceiling-wall edge" in res.reason
    # one wall only: a line, no corner
    room = Room(30.0, 30.0, 3.0, lamps=(Lamp(2.0, 15.8),))
    img, truth = _render(model, room, CameraPose(1.2, 15.0, 0.3, 0.0))
    res = find_ceiling(img, model, truth["ceiling_height_m"])
    assert not res.corners and "one wall" in res.reason
    walls = [ln for ln in res.lines if ln.wall]
    assert len(walls) == 1 and walls[0].distance_m == pytest.approx(1.2, abs=0.01)


def test_bad_input_is_refused(model):
    img = np.zeros((480, 640, 3), np.uint8)
    with pytest.raises(CalibkitError, match="320x240 px but the model is for 640x480"):
        find_ceiling(np.zeros((240, 320, 3), np.uint8), model, 2.7)
    with pytest.raises(CalibkitError, match="height"):
        find_ceiling(img, model, 0.0)
    with pytest.raises(CalibkitError, match="height"):
        find_ceiling(img, model, float("nan"))
    with pytest.raises(CalibkitError, match="sigma"):
        find_ceiling(img, model, 2.7, sigma_height_m=-1)
    with pytest.raises(CalibkitError, match="type float32"):
        find_ceiling(img.astype(np.float32), model, 2.7)
    with pytest.raises(CalibkitError, match="shape"):
        find_ceiling(np.zeros((480, 640, 2), np.uint8), model, 2.7)


# ---- the command ------------------------------------------------------------------------------------

def ceiling_cli(capsys, *args):
    """`calibkit ceiling ARGS`: (exit code, stdout, stderr)."""
    code = main(["ceiling", *map(str, args)])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cmd_ceiling_exit_codes_json_and_debug_image(model, tmp_path, capsys):
    mp = save_model(model, tmp_path / "model.json")
    doc = json.loads((BUNDLED / "truth.json").read_text())
    rec = doc["images"][3]
    image = BUNDLED / "images" / rec["image"]
    H = rec["ceiling_height_m"]
    code, text, _ = ceiling_cli(capsys, image, "--model", mp, "--height", H, "--json", "--debug-image",
                                tmp_path / "dbg.png")
    assert code == 0
    out = json.loads(text)
    assert len(out["corners"]) == 4 and out["room"] and "seconds" in out and out["reason"] == ""
    for c in out["corners"]:
        assert set(c) >= {"pixel", "xyz_m", "extrapolated", "sigma_m"}
    assert {"width_m", "length_m", "area_m2"} <= set(out["room"]) and out["lines"]
    dbg = cv2.imread(str(tmp_path / "dbg.png"))
    assert dbg.shape == (480, 640, 3)
    img = cv2.imread(str(image))
    assert draw_debug(img, model, find_ceiling(img, model, 2.8)).shape == dbg.shape  # without debug data too
    code, text, _ = ceiling_cli(capsys, image, "--model", mp, "--height", H)
    assert code == 0 and "4 corner(s)" in text and "room" in text and "camera" in text
    # nothing found: exit 1, the JSON says why
    cv2.imwrite(str(tmp_path / "black.png"), np.zeros((480, 640, 3), np.uint8))
    code, text, _ = ceiling_cli(capsys, tmp_path / "black.png", "--model", mp, "--height", 2.7, "--json")
    assert code == 1
    out = json.loads(text)
    assert out["corners"] == [] and out["room"] is None and out["reason"]
    code, text, _ = ceiling_cli(capsys, tmp_path / "black.png", "--model", mp, "--height", 2.7)
    assert code == 1 and "nothing found" in text
    # bad input: one line on stderr, exit 2
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((240, 320, 3), np.uint8))
    (tmp_path / "junk.png").write_bytes(b"not an image")
    for args, msg in [((tmp_path / "small.png", "--model", mp, "--height", 2.7), "320x240"),
                      ((tmp_path / "nope.png", "--model", mp, "--height", 2.7), "no such image"),
                      ((tmp_path / "junk.png", "--model", mp, "--height", 2.7), "not an image"),
                      ((image, "--model", tmp_path / "nope.json", "--height", 2.7), "no such model"),
                      ((image, "--model", mp, "--height", -1.0), "height"),
                      ((image, "--model", mp, "--baseline", 0.0), "baseline"),
                      ((image, "--model", mp, "--height", 2.7, "--debug-image", tmp_path / "x.nope"), "cannot write")]:
        code, text, err = ceiling_cli(capsys, *args)
        assert code == 2 and msg in err and not text, (args, err)
    # neither or both heights: argparse refuses them on the command line; the library says why
    for kw in ({}, {"height_m": 2.7, "baseline_m": 0.22}):
        with pytest.raises(CalibkitError, match="one of them"):
            ceiling_from_files(image, mp, **kw)


def test_cmd_ceiling_with_the_laser_height(model, tmp_path, capsys):
    mp = save_model(model, tmp_path / "model.json")
    doc = json.loads((BUNDLED / "truth.json").read_text())
    rec = doc["images"][3]  # laser on, 0.22 m beside the camera
    code, text, _ = ceiling_cli(capsys, BUNDLED / "images" / rec["image"], "--model", mp, "--baseline", 0.22, "--json")
    assert code == 0
    out = json.loads(text)
    assert out["height_source"] == "laser" and out["sigma_height_m"] > 0
    assert abs(out["height_m"] - rec["ceiling_height_m"]) < 4 * out["sigma_height_m"]
    assert out["corners"] and all(c["xyz_m"][2] == pytest.approx(out["height_m"]) for c in out["corners"])
    # the laser off: no height, honestly nothing (exit 1)
    rec5 = doc["images"][5]
    assert not rec5["laser"]["visible"]
    code, text, _ = ceiling_cli(capsys, BUNDLED / "images" / rec5["image"], "--model", mp, "--baseline", 0.22,
                                "--json")
    assert code == 1
    out = json.loads(text)
    assert out["corners"] == [] and "laser" in out["reason"] and out["height_m"] is None


def test_the_lens_centre_sigma_enters_the_covariance(model):
    from dataclasses import replace
    img = cv2.imread(str(BUNDLED / "images" / "room_003.png"))
    H = json.loads((BUNDLED / "truth.json").read_text())["images"][3]["ceiling_height_m"]
    exact = find_ceiling(img, model, H)
    sd = np.zeros(len(model.params))
    sd[model.order:model.order + 2] = 1.0  # cx, cy known to 1 px
    calibrated = find_ceiling(img, replace(model, stdev=sd), H)
    a0 = model.params[0]
    for ce, cc in zip(exact.corners, calibrated.corners):
        assert cc.xyz_m == ce.xyz_m
        # a 1 px centre is a 1/a0 rad tilt: a wall at s = c / H moves by H (1 + s^2) / a0 along its normal
        s1, s2 = (exact.lines[i].distance_m / H for i in ce.walls)
        added = (H / a0) ** 2 * ((1 + s1 ** 2) ** 2 + (1 + s2 ** 2) ** 2)
        assert cc.sigma_m ** 2 - ce.sigma_m ** 2 == pytest.approx(added, rel=1e-6)
    assert calibrated.room["sigma_width_m"] > exact.room["sigma_width_m"]


def test_the_numpy_cam2world_agrees_with_the_models_jax_projection(model):
    from calibkit.lens.ocam_np import cam2world as cam2world_np
    rng = np.random.default_rng(3)
    w, h = model.image_size
    q = np.concatenate([rng.uniform([-0.5, -0.5], [w - 0.5, h - 0.5], (500, 2)), [[-0.5, -0.5], model.center]])
    want = model.cam2world(q)
    got, _ = cam2world_np(np.asarray(model.params), model.order, q, model.rho_max)
    assert np.array_equal(np.isnan(want), np.isnan(got))
    ok = ~np.isnan(want[:, 0])
    ang = np.arctan2(np.linalg.norm(np.cross(want[ok], got[ok]), axis=1), np.sum(want[ok] * got[ok], axis=1))  # rad
    assert ang.max() < 1e-12 and np.abs(np.linalg.norm(got[ok], axis=1) - 1).max() < 1e-12


def test_level_count_statistics_match_numpy_and_skimage():
    """The region's grey statistics from level counts equal np.percentile, np.median and
    skimage's threshold_otsu on the float32 grey values themselves."""
    from skimage.filters import threshold_otsu
    from calibkit.ceiling.region import hist_median, hist_otsu, hist_percentiles
    rng = np.random.default_rng(3)
    for t in range(300):
        lo = int(rng.integers(0, 200))
        x = rng.integers(lo, int(rng.integers(lo, 256)) + 1, int(rng.integers(1, 4000))).astype(np.float32)
        if t % 3 == 0:
            x = np.concatenate([x, np.full(int(rng.integers(0, 2000)), float(rng.integers(0, 256)), np.float32)])
        c = np.bincount(x.astype(np.uint8), minlength=256).astype(np.int64)
        p, q = np.percentile(x, [2, 98]), hist_percentiles(c, [2, 98])
        assert np.array_equal(p, q) and p.dtype == q.dtype
        assert float(np.median(x)) == hist_median(c)
        assert float(threshold_otsu(x)) == hist_otsu(c)


def _near(a, b):
    """The fraction of a's True pixels within one pixel (8-neighbourhood) of one of b's."""
    near_b = cv2.dilate(b.view(np.uint8), np.ones((3, 3), np.uint8)) > 0
    return (a & near_b).sum() / max(int(a.sum()), 1)


@pytest.mark.slow
def test_canny_agrees_with_skimages(batch, model):
    """calibkit.ceiling.canny (cv2.Canny) finds skimage.feature.canny's edges (same sigma,
    quantiles and mask) within one pixel, both ways, on the batch's rendered rooms; its flat
    indices are its edges'. OpenCV's non-maximum suppression uses four direction sectors where
    skimage interpolates, which moves a few percent of the pixels or ends a weak chain
    differently: on 89 rendered rooms (these 12, the benchmark's 65 at 640x480 and 12 at
    1280x720) the worst image has 93.3% of either set near the other, the mean 96.7-98.2%.
    Bounds 92% per image and 96% on average; a wrong detail fails them by far (dx and dy
    swapped: 67-76% worst, L1 magnitude or thresholds 0.8x: ~35%, 1.25x: ~36% the other way,
    sigma 1.0: 63%)."""
    from skimage.feature import canny as sk_canny
    from calibkit.ceiling.edges import CANNY_QUANTILES, CANNY_SIGMA, as_grey, detect_edges
    geo = geometry(model)
    fractions = []
    for _, img, _, _ in batch:
        grey = as_grey(img, model)
        edges, flat = detect_edges(grey, geo)
        assert np.array_equal(flat, np.flatnonzero(edges))
        mask = geo.derived["canny"][0]
        ref = sk_canny(grey, sigma=CANNY_SIGMA, low_threshold=CANNY_QUANTILES[0], high_threshold=CANNY_QUANTILES[1],
                       use_quantiles=True, mask=mask)
        assert not (edges & ~mask).any()
        fractions.append((_near(edges, ref), _near(ref, edges)))
    fractions = np.array(fractions)
    assert fractions.min() >= 0.92, fractions.min(axis=0)
    assert np.all(fractions.mean(axis=0) >= 0.96), fractions.mean(axis=0)


@pytest.mark.slow
def test_ransac_great_circle_is_skimages(batch, model):
    """calibkit.ceiling.greatcircle.ransac_great_circle is skimage.measure.ransac with
    GreatCircleModel trial for trial: the same inliers and normal, and the generator left in
    the same state (the next circle's samples depend on it), over the sequential search of
    rendered rooms' edges (several circles each, seeds 0-2) and on edges with 90% outliers
    (its trial count then reaches max_trials)."""
    from skimage.measure import ransac
    from calibkit.ceiling.edges import as_grey, detect_edges, edge_data, edge_points, smoothed_gradient
    from calibkit.ceiling.greatcircle import RANSAC_THRESHOLD_PX, RANSAC_TRIALS, ransac_great_circle
    from calibkit.ceiling.region import ceiling_region
    geo = geometry(model)
    sets = []
    for _, img, _, _ in batch[:3]:
        grey = as_grey(img, model)
        edges = detect_edges(grey, geo)
        grad = smoothed_gradient(grey)
        region, sat, _ = ceiling_region(grey, geo, edges, grad)
        q, qi = edge_points(grey, edges, region, sat, grad)
        sets.append(edge_data(model, geo, q, qi)[0])
    rng = np.random.default_rng(5)
    noise = sets[0][rng.choice(len(sets[0]), 300, replace=False)].copy()
    noise[:, :3] = rng.normal(size=(300, 3))
    noise[:, :3] /= np.linalg.norm(noise[:, :3], axis=1, keepdims=True)
    sets.append(np.concatenate([noise, sets[0][:30]]))
    calls = 0
    for data in sets:
        for seed in range(3):
            r_sk, r_ck = np.random.default_rng(seed), np.random.default_rng(seed)
            remaining = np.arange(len(data))
            for _ in range(4):
                if len(remaining) < MIN_INLIERS:
                    break
                m_sk, in_sk = ransac(data[remaining], GreatCircleModel, min_samples=2,
                                     residual_threshold=RANSAC_THRESHOLD_PX, max_trials=RANSAC_TRIALS,
                                     stop_probability=0.999, rng=r_sk)
                m_ck, in_ck = ransac_great_circle(data[remaining], r_ck, RANSAC_THRESHOLD_PX, RANSAC_TRIALS, 0.999)
                calls += 1
                assert np.array_equal(in_sk, in_ck)
                assert np.array_equal(m_sk.normal, m_ck.normal)
                assert r_sk.bit_generator.state == r_ck.bit_generator.state
                remaining = remaining[~in_sk]
    assert calls >= 12


def test_nonneg_percentiles_are_numpys():
    """calibkit.ceiling.canny.nonneg_percentiles (order statistics by counting the float bits) is
    np.percentile, bit for bit and dtype, on non-negative float32 arrays: zeros, ties, sizes from
    1, values over 6 decades; other arrays take the general path."""
    from calibkit.ceiling.canny import nonneg_percentiles
    rng = np.random.default_rng(11)
    for t in range(200):
        n = int(rng.integers(1, 30000))
        x = np.abs(rng.normal(size=n) * 10 ** rng.uniform(-3, 3)).astype(np.float32)
        if t % 3 == 0:
            x[rng.random(n) < 0.3] = 0
        if t % 5 == 0:
            x = np.round(x, 1).astype(np.float32)
        q = np.sort(rng.uniform(0, 100, 2))
        a, b = np.percentile(x, q), nonneg_percentiles(x, q)
        assert np.array_equal(a, b) and a.dtype == b.dtype
    y = rng.normal(size=1000).astype(np.float32)  # negative values: the general path
    assert np.array_equal(nonneg_percentiles(y, [10, 90]), np.percentile(y, [10, 90]))
