"""Laser height (calibkit.laser: find, rig, rigfit, triangulate) on rendered rooms with known truth: the dot, the
height against truth within the propagated sigma, no wrong dots (laser off, on a lamp,
glints, laser-like spots off the curve), the tilt bias and its calibration, and bad input."""

import json
import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibkit.laser.curve import laser_curve, px_per_rad
from calibkit.laser.find import agreement, find_dot, find_dots, result_doc
from calibkit.laser.rig import LaserRig, load_rig
from calibkit.laser.rigfit import calibrate_rig, read_shots
from calibkit.laser.triangulate import height_sigma, triangulate
from calibkit.cli import main
from calibkit.errors import CalibkitError
from calibkit.lens.model import make_model
from calibkit.synth.room import (UPWARD_PARAMS, CameraPose, Laser, Room, random_scene, render_room,
                                 upward_fisheye_model)

ROOMS = Path(__file__).resolve().parents[1] / "sessions" / "rooms"


@pytest.fixture(scope="module")
def model():
    return upward_fisheye_model()


def plain_room(model, H, *, seed=0, laser=None, glints=(), lamps=((1.0, 1.2),), yaw=0.0, **kw):
    """A 5 x 6 m room, the camera at (2.5, 3.0), 0.3 m up, the ceiling H above it."""
    rng = np.random.default_rng(seed)
    room = Room(5.0, 6.0, H + 0.3, lamps=lamps)
    pose = CameraPose(2.5, 3.0, 0.3, yaw)
    return render_room(model, room, pose, laser=laser or Laser(), glints=glints, rng=rng, **kw)


def red_saturated(img, dot_px):
    """Fraction of the ring 5..9 px round a pixel whose red channel is saturated."""
    yy, xx = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    rr = np.hypot(xx - dot_px[0], yy - dot_px[1])
    return float((img[:, :, 2][(rr >= 5) & (rr <= 9)] >= 250).mean())


def check_found(r, truth, k=4.0, px_tol=0.5):
    assert r.ok, r.reason
    err_px = float(np.hypot(*(np.array(r.dot_px) - truth["laser"]["dot_px"])))
    assert err_px < px_tol, (r.dot_px, truth["laser"]["dot_px"])
    err = r.height_m - truth["ceiling_height_m"]
    assert abs(err) < k * r.sigma_m, (err, r.sigma_m)
    assert 0 < r.confidence <= 1
    return err


# ---- geometry ---------------------------------------------------------------------------------

def test_triangulate_parallel_and_tilted():
    b, H = 0.22, 2.7
    th = math.atan2(b, H)
    h, miss, t, s = triangulate([[math.sin(th), 0.0, math.cos(th)]], [b, 0, 0], [0, 0, 1])
    assert h[0] == pytest.approx(b / math.tan(th), abs=1e-12) and miss[0] < 1e-12
    tau = math.radians(0.5)
    d = [math.sin(tau), 0.0, math.cos(tau)]
    p = np.array([b + H * math.tan(tau), 0.0, H])
    h, miss, _, _ = triangulate(p[None] / np.linalg.norm(p), [b, 0, 0], d)
    assert h[0] == pytest.approx(H, abs=1e-12) and miss[0] < 1e-12
    # a ray 2 cm beside the beam (an unmodelled side tilt): the height is not moved by it
    p = np.array([b + H * math.tan(tau), 0.02, H])
    h, miss, _, _ = triangulate(p[None] / np.linalg.norm(p), [b, 0, 0], d)
    assert h[0] == pytest.approx(H, abs=1e-9) and miss[0] == pytest.approx(0.02, rel=0.01)


def test_curve_is_the_image_of_the_beam(model):
    H, q = laser_curve(model, LaserRig(0.22))
    assert H.min() == pytest.approx(0.8) and H.max() == pytest.approx(8.0)
    assert np.allclose(q[:, 1], model.center[1], atol=1e-6)  # untilted, baseline along x: the centre's row
    assert np.all(np.diff(q[:, 0]) < 0)  # higher ceiling, closer to the centre


def test_height_sigma_jacobian_and_scale(model):
    # a model with parameter stdevs: the forward-mode numpy Jacobian (height_gradient) against
    # central differences of triangulate on jax's cam2world (lens.ocam, an independent path)
    sd = np.array([0.3, 2e-6, 5e-9, 1e-11, 0.2, 0.15, 1e-4, 5e-5, 5e-5])
    m = make_model("ocam4", UPWARD_PARAMS, model.image_size, stdev=sd)
    rig = LaserRig(0.22, 0.3)
    q = m.world2cam(np.array([[0.22 + 2.7 * math.tan(math.radians(0.3)), 0.0, 2.7]]), exact=True)[0]
    total, parts = height_sigma(m, rig, q, 0.1)
    from calibkit.lens import ocam

    def H(params, qq, tilt):
        v, _ = ocam.cam2world(params, 4, qq[None], m.rho_max)
        d = [math.sin(tilt), 0.0, math.cos(tilt)]
        return triangulate(np.asarray(v), rig.origin, d)[0][0]

    p0, t0 = np.asarray(m.params), math.radians(0.3)
    assert H(p0, q, t0) == pytest.approx(2.7, abs=1e-6)
    g = [(H(p0, q + dq, t0) - H(p0, q - dq, t0)) / 2e-3 for dq in (np.array([1e-3, 0]), np.array([0, 1e-3]))]
    assert np.allclose(parts["dH_dpx"], g, rtol=1e-4, atol=1e-7)
    assert parts["pixel_m"] == pytest.approx(0.1 * np.hypot(*g), rel=1e-4)
    var = 0.0
    for k, (name, s) in enumerate(zip(m.params_info, sd)):
        if name == "d":
            continue  # d moves with e (calibkit's gauge)
        dp = np.zeros(9)
        dp[k] = s * 1e-3
        if name == "e":
            dp[k - 1] = s * 1e-3
        var += ((H(p0 + dp, q, t0) - H(p0 - dp, q, t0)) / 2e-3) ** 2
    assert parts["model_m"] == pytest.approx(math.sqrt(var), rel=1e-3)
    assert parts["rig_m"] == 0.0 and total == pytest.approx(math.hypot(parts["pixel_m"], parts["model_m"]))
    # a tilted, side-tilted beam from an offset origin with calibrated tilt sigmas: the rig term
    rig2 = LaserRig(0.22, 0.3, offset_m=(0.21, 0.03, -0.02), side_tilt_deg=-0.4, tilt_sigma_deg=0.05,
                    side_tilt_sigma_deg=0.08)
    _, parts2 = height_sigma(m, rig2, q, 0.1)

    def H2(tilt, side):
        d = np.array([math.tan(tilt), math.tan(side), 1.0])
        v, _ = ocam.cam2world(p0, 4, q[None], m.rho_max)
        return triangulate(np.asarray(v), rig2.origin, d / np.linalg.norm(d))[0][0]

    a0, a1, e = math.radians(0.3), math.radians(-0.4), 1e-6
    gt = (H2(a0 + e, a1) - H2(a0 - e, a1)) / (2 * e), (H2(a0, a1 + e) - H2(a0, a1 - e)) / (2 * e)
    want = math.hypot(gt[0] * math.radians(0.05), gt[1] * math.radians(0.08))
    assert parts2["rig_m"] == pytest.approx(want, rel=1e-4) and parts2["rig_m"] > 0
    # the rule of thumb: sigma_H ~ (H^2 / b) sigma_theta, 1 mrad at 2.7 m ~ 3.3 cm
    q0 = model.world2cam(np.array([[0.22, 0.0, 2.7]]), exact=True)[0]
    px_per_mrad = px_per_rad(model, np.array([q0, q0])) * 1e-3
    one_mrad, _ = height_sigma(model, LaserRig(0.22), q0, px_per_mrad)
    assert one_mrad == pytest.approx(2.7 ** 2 / 0.22 * 1e-3, rel=0.03)


# ---- the bundled rooms and rendered ones --------------------------------------------------------

def test_bundled_rooms():
    from calibkit.lens.files import load_model
    m = load_model(ROOMS / "model.json")
    doc = json.loads((ROOMS / "truth.json").read_text())
    found = 0
    for rec in doc["images"]:
        img = cv2.imread(str(ROOMS / "images" / rec["image"]), cv2.IMREAD_COLOR)
        r = find_dot(img, m, LaserRig(rec["laser"]["baseline_m"]))
        if rec["laser"]["visible"]:
            check_found(r, rec)
            found += 1
        else:
            assert not r.ok and r.height_m is None and r.reason
    assert found == 7


@pytest.mark.slow
def test_random_rooms_lamps_glints_window(model):
    """Seeded random rooms, heights 2.2-3.2 m, lamps, red glints, a bright window in half:
    every dot whose colour can be seen is found (0.5 px, 4 sigma), no wrong dot anywhere."""
    n_found = 0
    for k, sq in enumerate(np.random.SeedSequence(77).spawn(8)):
        rng = np.random.default_rng(sq)
        room, pose, g = random_scene(rng, heights=(2.2, 3.2), bright_window=k % 2 == 0, glints=True)
        img, tr = render_room(model, room, pose, laser=Laser(on=k != 3), glints=g,
                              exposure=float(rng.uniform(0.75, 1.3)), noise_sigma=float(rng.uniform(1.0, 2.5)),
                              vignetting=float(rng.uniform(0.2, 0.45)), rng=rng)
        r = find_dot(img, model)
        lz = tr["laser"]
        if lz["visible"] and red_saturated(img, lz["dot_px"]) < 0.5:
            check_found(r, tr)
            n_found += 1
        elif r.ok:  # found something: it must be the true, visible dot
            assert lz["visible"] and np.hypot(*(np.array(r.dot_px) - lz["dot_px"])) < 0.5
        else:
            assert r.height_m is None and r.dot_px is None
    assert n_found >= 5


@pytest.mark.parametrize("H", [2.2, 3.2])
def test_extreme_heights_with_glints(model, H):
    glints = ((3.0, 2.0, H + 0.3, 3.0), (1.8, 4.0, H + 0.3, 2.0))  # red spots elsewhere on the ceiling
    img, tr = plain_room(model, H, seed=int(H * 10), glints=glints, lamps=((2.0, 2.2), (3.5, 4.4, 0.3, 1.2, 5, True)))
    check_found(find_dot(img, model), tr)


# ---- never a wrong dot ------------------------------------------------------------------------

def test_laser_off_with_glint_where_the_dot_would_be(model):
    """Laser off, a strong red glint exactly at the beam's ceiling point, drawn (by calibkit's
    renderer) in the laser's own colour: one photo's geometry and colour cannot refuse it,
    and size is no evidence. The evidence that can: the laser-off photo of the same pose
    (the glint is in both, the difference holds nothing), and other photos of the sequence
    (the glint moves with the robot, a level ceiling's dot does not)."""
    img, tr = plain_room(model, 2.7, laser=Laser(on=False), glints=((2.72, 3.0, 3.0, 3.0),))
    assert tr["glints"][0]["visible"]
    off, _ = plain_room(model, 2.7, laser=Laser(on=False), glints=((2.72, 3.0, 3.0, 3.0),), seed=1)
    r = find_dot(img, model, off=off)  # another noise draw of the same pose, laser off: nothing added
    assert not r.ok and r.height_m is None and r.dot_px is None, r.reason
    # the sequence: the robot moves 0.3 and 0.6 m along y; the glint's pixel moves with it
    poses = [plain_room(model, 2.7, laser=Laser(on=False), glints=((2.72, 3.0 + dy, 3.0, 3.0),), seed=2 + k)[0]
             for k, dy in enumerate((0.0, 0.3, 0.6))]
    rs = find_dots(poses, model)
    assert not any(r.ok for r in rs), [r.reason for r in rs]
    assert rs[0].reason.startswith("unconfirmed") or not rs[0].dot_px, rs[0].reason


def test_agreement_rules():
    """agreement: a dot another photo's dot confirms is kept, a lone one is unconfirmed, an
    ambiguous photo takes the one spot the others back; one photo alone is not judged."""
    d = [([400.0, 240.0], [], False), ([400.8, 240.3], [], False), ([330.0, 240.0], [], False),
         (None, [[400.5, 239.8], [380.0, 240.0]], True), (None, [], False)]
    act = agreement(d)
    assert act[0] is None and act[1] is None
    assert act[2][0] == "unconfirmed" and "330.0" in act[2][1]
    assert act[3][0] == "settle" and act[3][1] == [400.5, 239.8] and act[3][2] == 2
    assert act[4] is None  # no dot, not ambiguous: nothing to settle
    assert agreement([([330.0, 240.0], [], False)]) == [None]
    # two spots both backed: nothing separates them, the photo stays ambiguous
    assert agreement([([400.0, 240.0], [], False), ([380.0, 240.0], [], False),
                      (None, [[400.0, 240.0], [380.0, 240.0]], True)])[2] is None


def test_laser_on_a_lamp(model):
    img, tr = plain_room(model, 2.7, lamps=((2.72, 3.0, 0.6, 0.6, 4.0, True),))
    assert tr["laser"]["on_lamp"] and not tr["laser"]["visible"]
    r = find_dot(img, model)
    assert not r.ok and r.dot_px is None


def test_red_glint_off_the_curve_is_not_chosen(model):
    # laser on, a red glint 10 cm sideways (about 10 px off the curve): the laser's dot is chosen
    img, tr = plain_room(model, 2.7, glints=((2.72, 3.1, 3.0, 3.0),))
    r = find_dot(img, model)
    check_found(r, tr)


def test_laser_like_spot_off_the_curve_is_refused(model):
    # a real laser dot, but from a beam 7 cm beside the one the rig describes: off the curve
    img, tr = plain_room(model, 2.7, laser=Laser(offset_m=(0.22, 0.07, 0.0)))
    r = find_dot(img, model, LaserRig(0.22))
    assert not r.ok and "off the laser's curve" in r.reason, r.reason
    wide = find_dot(img, model, LaserRig(0.22), band_px=12.0)  # credible in a wider band: only geometry rejected it
    assert wide.ok and np.hypot(*(np.array(wide.dot_px) - tr["laser"]["dot_px"])) < 0.5


# ---- tilt ---------------------------------------------------------------------------------------

def test_tilt_bias_and_calibration(model):
    tilted = Laser(tilt_deg=0.5)
    img, tr = plain_room(model, 2.7, laser=tilted, seed=5)
    r0 = find_dot(img, model, LaserRig(0.22))
    bias = r0.height_m - 2.7
    # exact: H' = b H / (b + H tan 0.5 deg) = 2.438 m; linearised (H^2 / b) tau = 29 cm
    assert -0.30 < bias < -0.23, bias
    shots = [(plain_room(model, H, laser=tilted, seed=10 + i, yaw=0.7 * i)[0], H) for i, H in enumerate((2.2, 2.7, 3.2))]
    rig, res = calibrate_rig(shots, model, 0.22)
    assert rig.tilt_deg == pytest.approx(0.5, abs=0.02) and abs(rig.side_tilt_deg) < 0.02
    assert all(abs(x["residual_m"]) < 0.01 for x in res) and rig.tilt_sigma_deg > 0
    r1 = find_dot(img, model, rig)
    assert r1.ok and abs(r1.height_m - 2.7) < 0.01 and abs(r1.height_m - 2.7) < 4 * r1.sigma_m
    assert r1.sigma_parts["rig_m"] > 0
    back = LaserRig.from_dict(json.loads(json.dumps(rig.to_dict())))
    assert back == rig and back.calibration["shots"] == 3


# ---- bad input and commands --------------------------------------------------------------------

def test_black_white_and_bad_images(model):
    w, h = model.image_size
    r = find_dot(np.zeros((h, w, 3), np.uint8), model)
    assert not r.ok and "black" in r.reason and r.height_m is None
    r = find_dot(np.full((h, w, 3), 255, np.uint8), model)
    assert not r.ok and "saturated" in r.reason and r.height_m is None
    r = find_dot(np.full((h, w, 3), 128, np.uint8), model)  # flat grey: nothing there
    assert not r.ok and r.height_m is None
    with pytest.raises(CalibkitError, match="800x600 px but the model is for 640x480"):
        find_dot(np.zeros((600, 800, 3), np.uint8), model)
    with pytest.raises(CalibkitError, match="grey-level image"):
        find_dot(np.zeros((h, w), np.uint8), model)
    with pytest.raises(CalibkitError, match="tilt"):
        LaserRig(0.22, 45.0)
    with pytest.raises(CalibkitError, match="beside"):
        LaserRig(0.0)


def test_no_ceiling_edge_in_view(model):
    # a 100 x 100 m hall: no wall or ceiling edge in the image; the laser does not need one
    room = Room(100.0, 100.0, 3.0, lamps=((51.0, 49.0),))
    img, tr = render_room(model, room, CameraPose(50.0, 50.0, 0.3, 1.0), rng=np.random.default_rng(3))
    assert all(not c["in_image"] for c in tr["corners"]) and max(e["visible_fraction"] for e in tr["edges"]) == 0
    check_found(find_dot(img, model), tr)


def laser_cli(capsys, *args):
    """`calibkit laser ARGS`: (exit code, stdout, stderr)."""
    code = main(["laser", *map(str, args)])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cmd_laser_exit_codes_and_json(model, tmp_path, capsys):
    from calibkit.lens.files import save_model
    mp = save_model(model, tmp_path / "model.json")
    img, tr = plain_room(model, 2.6, seed=9)
    cv2.imwrite(str(tmp_path / "dot.png"), img)
    cv2.imwrite(str(tmp_path / "black.png"), np.zeros_like(img))
    cv2.imwrite(str(tmp_path / "small.png"), cv2.resize(img, (320, 240)))
    code, out, _ = laser_cli(capsys, tmp_path / "dot.png", "--model", mp, "--baseline", 0.22, "--json")
    assert code == 0
    doc = json.loads(out)
    assert doc["ok"] is True and abs(doc["height_m"] - 2.6) < 4 * doc["sigma_m"]
    assert {"height_m", "sigma_m", "dot_px", "confidence", "reason"} <= set(doc)
    assert any("no parameter stdev" in n for n in doc["notes"])
    code, out, _ = laser_cli(capsys, tmp_path / "dot.png", "--model", mp, "--baseline", 0.22)
    assert code == 0 and "ceiling 2.6" in out
    code, out, _ = laser_cli(capsys, tmp_path / "black.png", "--model", mp, "--json")
    assert code == 1
    doc = json.loads(out)
    assert doc["ok"] is False and doc["reason"] and doc["height_m"] is None and doc["sigma_m"] is None
    # bad input: one line on stderr, exit 2
    for bad, msg in (("small.png", "320x240 px but the model is for 640x480"), ("missing.png", "no such image")):
        code, out, err = laser_cli(capsys, tmp_path / bad, "--model", mp)
        assert code == 2 and msg in err and not out
    (tmp_path / "junk.png").write_bytes(b"not a png")
    code, _, err = laser_cli(capsys, tmp_path / "junk.png", "--model", mp)
    assert code == 2 and "not an image" in err


def test_cmd_laser_calibrate(model, tmp_path, capsys):
    from calibkit.lens.files import save_model
    mp = save_model(model, tmp_path / "model.json")
    tilted = Laser(tilt_deg=-0.4)
    lines = ["image,height_m", "# three shots"]
    for i, H in enumerate((2.3, 2.8, 3.1)):
        cv2.imwrite(str(tmp_path / f"s{i}.png"), plain_room(model, H, laser=tilted, seed=20 + i)[0])
        lines.append(f"s{i}.png,{H}")
    (tmp_path / "shots.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path / "rig.json"
    code, text, _ = laser_cli(capsys, "calibrate", tmp_path / "shots.csv", "--model", mp, "--baseline", 0.22, "-o", out)
    printed = re.search(r"tilt (-?\d+\.\d+) \+-", text)
    assert code == 0 and printed and abs(float(printed.group(1)) + 0.4) < 0.02, text
    rig = load_rig(out)
    assert rig.tilt_deg == pytest.approx(-0.4, abs=0.02)
    img, _ = plain_room(model, 2.6, laser=tilted, seed=30)
    cv2.imwrite(str(tmp_path / "q.png"), img)
    code, text, _ = laser_cli(capsys, tmp_path / "q.png", "--model", mp, "--json", "--rig", out)
    assert code == 0 and abs(json.loads(text)["height_m"] - 2.6) < 0.015
    # IMAGE=HEIGHT pairs; a shot with no dot is a clear error and nothing is written
    cv2.imwrite(str(tmp_path / "off.png"), plain_room(model, 2.5, laser=Laser(on=False), seed=40)[0])
    out2 = tmp_path / "rig2.json"
    code, _, err = laser_cli(capsys, "calibrate", f"{tmp_path / 's0.png'}=2.3", f"{tmp_path / 'off.png'}=2.5",
                             "--model", mp, "--baseline", 0.22, "-o", out2)
    assert code == 2 and "off.png: no credible laser dot" in err
    assert not out2.exists()
    with pytest.raises(CalibkitError, match="IMAGE=HEIGHT"):
        read_shots(["s0.png"])


def test_model_stdev_enters_sigma():
    """A model with parameter stdevs: the height's sigma gains the model term (with these
    stdevs, larger than the pixel term of a clipped core's centre, 0.15 px: the distortion
    centre dominates near the axis) and the JSON notes say what it ignores."""
    from calibkit.lens.files import load_model
    m0 = load_model(ROOMS / "model.json")
    sd = np.array([0.3, 2e-6, 5e-9, 1e-11, 0.2, 0.15, 1e-4, 5e-5, 5e-5])
    m = make_model(m0.lensmodel, m0.params, m0.image_size, stdev=sd)
    rec = json.loads((ROOMS / "truth.json").read_text())["images"][0]
    img = cv2.imread(str(ROOMS / "images" / rec["image"]), cv2.IMREAD_COLOR)
    r0, r = find_dot(img, m0), find_dot(img, m)
    assert r0.ok and r.ok and r.dot_px == r0.dot_px
    assert r0.sigma_parts["model_m"] is None and r.sigma_parts["model_m"] > r.sigma_parts["pixel_m"]
    assert r.sigma_m == pytest.approx(math.hypot(r.sigma_parts["pixel_m"], r.sigma_parts["model_m"]))
    doc = result_doc(r, "x.png", "m.json", LaserRig(), m)
    assert any("correlations ignored" in n for n in doc["notes"])


def _glow_scene(model, brightness, on, glint=False, seed=3):
    """A bright lamp 0.45 m from the dot: its glow saturates the red channel round it."""
    from calibkit.synth.room import Lamp
    pose, H = CameraPose(2.0, 2.5, 0.3, 0.3), 2.6
    dot_w = pose.cam_to_world(np.array([0.22, 0.0, H]))
    room = Room(5.0, 6.0, H + 0.3, lamps=(Lamp(dot_w[0] + 0.45, dot_w[1], 0.6, 0.6, brightness),))
    g = ((*dot_w, 2.0),) if glint else ()
    img, tr = render_room(model, room, pose, laser=Laser(on=on), glints=g, rng=np.random.default_rng(seed),
                          noise_sigma=1.5)
    return img, tr, H


def test_dot_in_a_red_saturated_glow_is_refused(model):
    """In a glow that saturates the red a laser's clipped core and a red glint look alike
    (R clipped round both, their colour not seen): refused with that reason, never a height.
    The same glow with the laser off and a red glint (drawn in the laser's colour) where the
    dot would be: one photo cannot refuse it by colour or geometry (size is no evidence); the
    laser-off photo of the pose does (the glint is in both)."""
    img, tr, H = _glow_scene(model, 6.0, on=True)
    lz = tr["laser"]
    assert lz["visible"] and lz["discernible"] and min(lz["contrast_bgr"]) > 20
    r = find_dot(img, model, LaserRig(0.22))
    assert not r.ok and r.height_m is None and "red channel is saturated" in r.reason, r.reason
    assert r.candidates and not r.candidates[0].credible
    img, tr, _ = _glow_scene(model, 6.0, on=False, glint=True)
    off, _, _ = _glow_scene(model, 6.0, on=False, glint=True, seed=4)
    r = find_dot(img, model, LaserRig(0.22), off=off)
    assert not r.ok and r.height_m is None, r.reason


def test_a_dot_drowned_in_glow_is_not_discernible(model):
    img, tr, _ = _glow_scene(model, 12.0, on=True)
    lz = tr["laser"]
    assert lz["visible"] and not lz["discernible"] and max(lz["contrast_bgr"]) < 5
    r = find_dot(img, model, LaserRig(0.22))
    assert not r.ok and "saturated" in r.reason


@pytest.mark.slow
def test_large_image_is_searched_decimated():
    """A 4x upscaled 1280 x 960 render (5120 x 3840) with the model scaled to match gives the
    original's dot and height (within its sigma): the search runs decimated, the pixels and
    the height come back in the full image with the full model; numpy's peak allocation
    during find_dot stays far under 2 GB."""
    import tracemalloc

    from calibkit.lens.model import scale_model
    m1 = scale_model(upward_fisheye_model(), 2.0)
    img, tr = plain_room(m1, 2.5)
    rig = LaserRig(0.22)
    r1 = find_dot(img, m1, rig)
    check_found(r1, tr)
    big = cv2.resize(img, None, fx=4, fy=4, interpolation=cv2.INTER_LINEAR)
    mb = scale_model(m1, 4.0, (big.shape[1], big.shape[0]))
    tracemalloc.start()
    rb = find_dot(big, mb, rig)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert rb.ok, rb.reason
    assert rb.sigma_parts["decimated_by"] == 4
    assert np.allclose((np.array(rb.dot_px) + 0.5) / 4 - 0.5, r1.dot_px, atol=0.1)
    assert abs(rb.height_m - r1.height_m) < r1.sigma_m
    assert abs(rb.height_m - tr["ceiling_height_m"]) < 4 * rb.sigma_m
    assert rb.sigma_px == pytest.approx(4 * r1.sigma_px, rel=0.5)
    assert peak < 2e9 - 2 * big.nbytes


@pytest.mark.slow
def test_cmd_laser_off_and_photos_together(model, tmp_path, capsys):
    """`laser IMAGE --off OFF`: the laser-off photo differenced (a laser-coloured glint where the
    dot would be cancels; the dot stays); several photos: a lone dot no other photo confirms is
    reported unconfirmed, no height; --off with a batch is bad input."""
    from calibkit.lens.files import save_model
    mp = save_model(model, tmp_path / "model.json")
    glint, beside = ((2.72, 3.0, 3.0, 3.0),), ((2.72, 3.1, 3.0, 3.0),)  # at the dot; 10 cm (~10 px) beside it
    for name, on, g, seed in (("glint_on.png", False, glint, 0), ("glint_off.png", False, glint, 1),
                              ("dot.png", True, beside, 2), ("dot_off.png", False, beside, 3)):
        cv2.imwrite(str(tmp_path / name), plain_room(model, 2.7, laser=Laser(on=on), glints=g, seed=seed)[0])
    code, out, _ = laser_cli(capsys, tmp_path / "glint_on.png", "--model", mp, "--off", tmp_path / "glint_off.png",
                             "--json")
    assert code == 1 and json.loads(out)["ok"] is False
    code, out, _ = laser_cli(capsys, tmp_path / "dot.png", "--model", mp, "--off", tmp_path / "dot_off.png", "--json")
    doc = json.loads(out)
    assert code == 0 and doc["ok"] and abs(doc["height_m"] - 2.7) < 4 * doc["sigma_m"]
    # a sequence: the robot moves along y, the dot stays, the glint moves; one photo with the laser off
    for k, (dy, on) in enumerate(((0.0, True), (0.3, True), (0.6, True), (0.0, False))):
        g = ((2.72, 3.0 + dy, 3.0, 3.0),) if on else glint
        img, _ = plain_room(model, 2.7, laser=Laser(on=on), glints=g if on else glint, seed=10 + k)
        cv2.imwrite(str(tmp_path / f"seq{k}.png"), img)
    code, out, _ = laser_cli(capsys, *[tmp_path / f"seq{k}.png" for k in range(3)], "--model", mp, "--json",
                             "--workers", 1)
    docs = [json.loads(line) for line in out.splitlines()]
    assert code == 0 and all(d["ok"] and abs(d["height_m"] - 2.7) < 4 * d["sigma_m"] for d in docs)
    # the laser-off photo whose glint sits where the dot would be, with a photo elsewhere in the room
    cv2.imwrite(str(tmp_path / "far.png"), plain_room(model, 2.7, laser=Laser(on=False), seed=20, yaw=1.0)[0])
    code, out, _ = laser_cli(capsys, tmp_path / "seq3.png", tmp_path / "far.png", "--model", mp, "--json",
                             "--workers", 1)
    docs = [json.loads(line) for line in out.splitlines()]
    assert code == 1 and not any(d["ok"] for d in docs)
    code, _, err = laser_cli(capsys, tmp_path / "seq0.png", tmp_path / "seq1.png", "--model", mp, "--off",
                             tmp_path / "dot_off.png")
    assert code == 2 and "--off takes one IMAGE" in err


def _clipped_core_window(offset_px, seed=0):
    """A 45 x 45 window: a beam of sigma 1.5 px at (22.3, 21.8) whose light, with a second, weaker lobe
    (a sixth of the peak, sigma 2.5 px, too faint to clip alone) offset_px along x (a lopsided real beam; 0:
    point-symmetric), clips at 250 in every channel over a grey 120 with noise 1.5; returns (win, clip, core,
    ring, axis): the axis is where the beam's light is strongest (found on a 0.001 px grid)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:45, 0:45].astype(float)
    axis = np.array([22.3, 21.8])
    light = 600 * np.exp(-((xx - axis[0]) ** 2 + (yy - axis[1]) ** 2) / (2 * 1.5 ** 2))
    light += 100 * np.exp(-((xx - axis[0] - offset_px) ** 2 + (yy - axis[1]) ** 2) / (2 * 2.5 ** 2))
    win = np.clip(np.rint(120 + light[..., None] * np.array([0.8, 0.9, 1.0]) + rng.normal(0, 1.5, (45, 45, 3))),
                  0, 250).astype(np.float32)
    u = np.linspace(-3, 8, 11001)
    axis[0] += u[np.argmax(600 * np.exp(-u ** 2 / 4.5) + 100 * np.exp(-(u - offset_px) ** 2 / 12.5))]
    clip = np.array([250.0, 250.0, 250.0])
    core = (win >= 250).all(axis=2)
    rr = np.hypot(xx - 22, yy - 22)
    ring = (rr >= 12) & (rr <= 16)
    return win, clip, core, ring, axis


def test_core_centre_lopsidedness_makes_its_sigma_honest():
    from calibkit.laser.centre import core_centre
    from calibkit.laser.find import _white_sigma
    # point-symmetric: centred on the axis (its noise and the edge's quantisation: within 0.1 px), level sets agree
    win, clip, core, ring, axis = _clipped_core_window(0.0)
    c, noise, lop = core_centre(win, clip, core, ring, 1.5, (22, 22))
    assert np.hypot(*(c - axis)) < 0.1 and lop < 0.1
    assert _white_sigma({"core_noise_px": noise, "core_lopsided_px": lop}) < 0.16  # the floor's 0.15 and no more
    # a lopsided beam: the plateau's centre leaves the axis, the level sets' centres drift, and the sigma grows
    # so that the error stays within 3 sigma per axis
    for off in (1.0, 2.0, 3.0, 4.0, 5.0):
        win, clip, core, ring, axis = _clipped_core_window(off)
        c, noise, lop = core_centre(win, clip, core, ring, 1.5, (22, 22))
        s = _white_sigma({"core_noise_px": noise, "core_lopsided_px": lop})
        assert lop > 0.1 and abs(c[0] - axis[0]) > 0.15  # lopsided: the plateau's centre is off by more than the floor
        assert abs(c[0] - axis[0]) <= 3 * s, (off, c, lop, s)


def test_agreement_the_spot_most_photos_see():
    """Two ambiguous photos whose glint lands on the same pixel (a glint's path may come back) and four that see
    the dot: each ambiguous photo takes the spot the most photos see; two photos alone with the same two spots
    are left ambiguous (one against one)."""
    dot, glint = [342.3, 237.8], [350.4, 237.8]
    d = [(None, [dot, glint], True), (None, [dot, [350.5, 237.8]], True)] + [(dot, [dot], False)] * 4
    act = agreement(d)
    assert act[0][0] == "settle" and act[0][1] == dot and act[0][2] == 5
    assert act[1][0] == "settle" and act[1][1] == dot
    assert agreement(d[:2]) == [None, None]


@pytest.mark.slow
def test_moving_white_glint_along_the_dots_row(tmp_path, capsys):
    """A sequence with a white glint on the dot's image row, 6-30 px from it on alternating sides, moving from
    photo to photo (render_sequence's glint_row_px): every photo whose beam meets the ceiling gives the dot at the
    truth (a glint 8 px away sits in the dot's red halo and is credible alone: the photos together settle it),
    no glint is taken, and `slam run` uses every ceiling photo."""
    from calibkit.synth.sequence import render_sequence
    from calibkit.lens.files import load_model
    rng = np.random.default_rng(3)
    offs = [float(s * rng.uniform(6.0, 30.0)) for s in np.resize([1.0, -1.0], 10)]
    seq = render_sequence(tmp_path / "glint", seed=3, photo_every=15, progress=False, glint_row_px=offs)
    truth = json.loads((seq / "truth.json").read_text())
    model = load_model(seq / "model.json")
    recs = truth["photos"]
    assert all(abs(g["px"][0] - r["laser"]["dot_px"][0] - o) < 0.05 and abs(g["px"][1] - r["laser"]["dot_px"][1])
               < 0.05 for r, o in zip(recs, offs) for g in r["glints"])
    rs = find_dots([cv2.imread(str(seq / r["image"])) for r in recs], model)
    for r, res in zip(recs, rs):
        if r["laser_hit"]["surface"] == "ceiling":
            assert res.ok, (r["photo"], res.reason)
            assert np.hypot(*(np.array(res.dot_px) - r["laser"]["dot_px"])) < 1.0, (r["photo"], res.dot_px)
        if res.ok:  # no glint taken, on the ceiling or under the table
            assert all(np.hypot(*(np.array(res.dot_px) - g["px"])) > 3.0 for g in r["glints"]), (r["photo"], res.dot_px)
    # slam run settles its ambiguous photos the same way (it failed there with an internal error) and uses every
    # ceiling photo; the ceiling from the laser within 3 sigma of a ceiling's flatness floor (1 cm)
    assert main(["slam", "run", str(seq), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["photos_used"] == sum(r["laser_hit"]["surface"] == "ceiling" for r in recs)
    assert abs(doc["ceiling_height_m"] - truth["ceiling_height_above_camera_m"]) < 0.03


@pytest.mark.parametrize("bgr, laser", [
    ((0.57, 0.42, 1.0), True),    # pink: the added light of real_08 (a real unsaturated dot), redness 0.21
    ((0.30, 0.04, 1.0), True),    # red with a blue leak: real_07's halo
    ((0.45, 0.65, 1.0), False),   # a warm-white lamp under a daylight white balance: G between R and B
    ((1.0, 1.0, 1.0), False),     # a white glint
    ((0.96, 0.94, 1.0), False),   # nearly white with a hint of pink (real_02's surround): colour cannot tell
    ((1.0, 0.6, 0.8), False),     # magenta-blue: G below both, but R not dominant
])
def test_colour_evidence_red_or_magenta_cast_not_a_lamps(bgr, laser):
    """A spot's colour is the laser's when its added light is red (R - max(G, B) >= 0.3 of it) or red
    with a magenta cast (G below both R and B: white balance's B gain on a clipped red), never a lamp's
    (G between R and B) or white; decided on an unclipped spot of peak R 80 over grey 120, noise 1.5."""
    from calibkit.laser.spots import measure, verdict
    rng = np.random.default_rng(5)
    yy, xx = np.mgrid[0:61, 0:61].astype(float)
    light = 80.0 * np.exp(-((xx - 30.2) ** 2 + (yy - 29.7) ** 2) / (2 * 2.0 ** 2))
    img = np.clip(np.rint(120 + light[..., None] * np.array(bgr) + rng.normal(0, 1.5, (61, 61, 3))), 0, 255)
    f, _ = measure(img.astype(np.uint8), 30, 30, 1.5)
    why = verdict(f, 0.0, 4.0, 2.5, (0.8, 8.0))
    assert (why == "") == laser, (f["redness"], f["magenta"], why)
    if not laser:
        assert "colour" in why or "glint" in why, why
