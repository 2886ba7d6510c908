"""The residual's split into corner noise and model error (calibration.modelerror), and what a
calibration does with a lens the OCam model cannot express: a decentred catadioptric camera,
rendered as corners through Mei's unified model with tangential terms and a blind centre."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from calibkit.boards import Board, board_points
from calibkit.calibration import modelerror
from calibkit.calibration import trusted as ct
from calibkit.calibration.pipeline import solve
from calibkit.lens import make_model
from calibkit.poses import matrix_of

from .conftest import real_session

BOARD = Board(6, 9, 0.08)   # the omnidir sample's board
SIZE = (1280, 960)
NOISE_PX = 0.2              # per coordinate; Euclidean per corner sqrt(2) x this
# Mei (unified) parameters as OpenCV's omnidir fits the real omnidir sample (fx, fy, cx, cy, xi,
# k1, k2, p1, p2); its decentring p1, p2 move corners by up to ~10 px at the ring's edge
MEI = (387.3, 389.1, 630.8, 431.4, 0.95, -0.055, 0.0118, 0.0196, -0.0034)
BLIND_DEG = 30.0            # the mirror's blind centre: no corner nearer the axis (the sample's 30 deg)


def _mei_project(p, fx, fy, cx, cy, xi, k1, k2, p1, p2):
    s = p / np.linalg.norm(p, axis=-1, keepdims=True)
    x, y = s[..., 0] / (s[..., 2] + xi), s[..., 1] / (s[..., 2] + xi)
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2 * r2
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([fx * xd + cx, fy * yd + cy], -1)


def _views(mei, n=14, seed=3):
    """(n, N, 2) noisy corners of boards 0.45-0.7 m away (the sample's 0.47-0.71 m), centred 60-75 deg off axis, tilted up to 40 deg
    from facing the camera, every corner outside the blind centre and inside the image."""
    rng = np.random.default_rng(seed)
    P = board_points(BOARD)
    mid = P.mean(0)
    out = []
    while len(out) < n:
        th, ph = np.radians(rng.uniform(60, 75)), rng.uniform(0, 2 * np.pi)
        d = np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
        z = -d  # the board's normal toward the camera, then tilted
        x = np.cross([0.0, 0.0, 1.0], z)
        x /= np.linalg.norm(x)
        R0 = np.column_stack([x, np.cross(z, x), z])
        R = R0 @ matrix_of(rng.normal(0, np.radians(20), 3))
        if np.degrees(np.arccos(np.clip(-(R[:, 2] @ d), -1, 1))) > 40:
            continue
        pc = (P - mid) @ R.T + rng.uniform(0.45, 0.7) * d
        theta = np.degrees(np.arctan2(np.hypot(pc[:, 0], pc[:, 1]), pc[:, 2]))
        q = _mei_project(pc, *mei)
        if theta.min() < BLIND_DEG or not np.all((q >= 0) & (q <= np.array(SIZE) - 1)):
            continue
        out.append(q + rng.normal(0, NOISE_PX, q.shape))
    return np.stack(out)


@pytest.fixture(scope="module")
def fits():
    """ocam4 calibrations of the decentred lens and of the same lens without p1, p2."""
    sym = MEI[:7] + (0.0, 0.0)
    out = {}
    for name, mei in (("decentred", MEI), ("symmetric", sym)):
        q = _views(mei)
        out[name] = solve(q, [f"v{i}" for i in range(len(q))], BOARD, SIZE, order=4)
    return out


def test_split_recovers_noise_and_a_smooth_field():
    """Residuals = a smooth field + independent noise: the split gives both, noise from
    neighbour differences without being told its level."""
    rng = np.random.default_rng(0)
    m = make_model("ocam4", np.array([300.0, -1e-3, 0.0, 0.0, 640.0, 480.0, 1.0, 0.0, 0.0]), SIZE)
    P = board_points(BOARD)
    V = 40
    obs = 640.0 + 300.0 * rng.uniform(-1, 1, (V, 1, 2)) + P[None, :, :2] * 400.0
    field = 0.8 * np.stack([np.cos(obs[..., 0] / 400.0), np.sin(obs[..., 1] / 400.0)], -1)  # smooth: ~1 rad per 400 px
    noise = rng.normal(0, 0.3, obs.shape)
    pred = obs + field + noise
    s = modelerror.residual_split(m, obs, pred, np.ones(obs.shape[:2], bool), BOARD.cols)
    true_noise = math.sqrt(2) * 0.3
    true_sys = float(np.sqrt(np.mean(np.sum(field ** 2, -1))))
    # 2000 pairs: the noise estimate's relative sampling error is ~1/sqrt(2000) = 2 %; the field
    # changes by (32 px / 400 px) rad between neighbours, which the split counts as noise: 0.8 x 0.08
    assert s["noise_px"] == pytest.approx(true_noise, rel=0.08)
    assert s["systematic_px"] == pytest.approx(true_sys, rel=0.08)
    # pure noise: no systematic part beyond the estimate's sampling scatter
    s0 = modelerror.residual_split(m, obs, obs + noise, np.ones(obs.shape[:2], bool), BOARD.cols)
    assert s0["systematic_px"] < 0.25 * true_noise


def test_a_lens_the_model_expresses_is_not_flagged(fits):
    """Mei without decentring is radially symmetric: ocam4 follows it to the noise, the split
    says so, and the region stands."""
    cal = fits["symmetric"]
    me = cal.model_error
    euclid = math.sqrt(2) * NOISE_PX
    # the fit absorbs its parameters' share of the noise (p / m ~ 7 %): the residual is a little below it
    assert cal.stats()["rms_px"] == pytest.approx(euclid, rel=0.1)
    assert me["noise_px"] == pytest.approx(euclid, rel=0.1)
    assert me["systematic_px"] < 0.5 * euclid
    assert not any("cannot follow" in w for w in cal.warnings())
    assert ct.calibration_region(cal, BOARD.cols).fov_deg > 150


def test_a_decentred_catadioptric_lens_is_flagged_and_not_trusted(fits):
    """Mei with decentring: ocam4's residual is far above the noise, mostly shared by
    neighbouring corners; the calibration says the model cannot follow the lens and trusts no direction."""
    cal = fits["decentred"]
    me = cal.model_error
    euclid = math.sqrt(2) * NOISE_PX
    # measured 2.10 px RMS, 1.65 px of it shared by neighbours, where the noise is 0.28 px
    assert cal.stats()["rms_px"] > 3 * euclid
    assert me["systematic_px"] > ct.DEFAULT_THRESHOLD_PX
    assert any("cannot follow" in w for w in cal.warnings())
    r = ct.calibration_region(cal, BOARD.cols)
    assert r.fov_deg == 0.0 and not np.any(np.isfinite(r.theta_hi))


@pytest.mark.slow
def test_a_higher_order_does_not_remove_the_decentring():
    """The decentring is outside the model's form: order 6 leaves the systematic part where order 4 does."""
    q = _views(MEI)
    names = [f"v{i}" for i in range(len(q))]
    s4, s6 = (solve(q, names, BOARD, SIZE, order=k).model_error["systematic_px"] for k in (4, 6))
    assert s6 > 0.8 * s4 and s6 > ct.DEFAULT_THRESHOLD_PX


@pytest.mark.real
@pytest.mark.slow
def test_opencv_omnidir_is_flagged_and_not_trusted(tmp_path):
    """The real sample: Mei fits its corners to 0.38 px, ocam4 to 1.69; calibrate says why and
    states no trusted field of view."""
    s = real_session("opencv-omnidir")
    out = subprocess.run([sys.executable, "-m", "calibkit.cli", "calibrate", str(s), "-o", str(tmp_path / "m.json"),
                          "--json"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    js = json.loads(out.stdout)
    me = js["model_error"]
    # measured 1.41 px systematic beside 0.72 px of corner noise
    assert me["systematic_px"] > ct.DEFAULT_THRESHOLD_PX
    assert me["highest_order_systematic_px"] > ct.DEFAULT_THRESHOLD_PX
    assert any("cannot follow this lens" in w and "no polynomial order removes it" in w
               and "`calibkit crosscheck` fits models that can" in w for w in js["warnings"])  # where to turn
    assert js["trusted_fov_deg"] == 0.0
