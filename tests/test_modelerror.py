"""The residual's split into corner noise and model error (calibration.modelerror), and what a
calibration does with a lens the OCam model cannot express: a decentred catadioptric camera,
rendered as corners through Mei's unified model with tangential terms and a blind centre."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from calibkit.boards import board_points
from calibkit.calibration import modelerror
from calibkit.calibration import trusted as ct
from calibkit.calibration.pipeline import solve
from calibkit.lens import make_model

from .conftest import real_session
from .mei_lens import BOARD, MEI, NOISE_PX, SIZE, views as _views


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
    # and what follows it: a sensor field of the cross-check's splined density (946 corners: 18
    # across, 15 intervals; 960 / 1280 of them down, 11.25, so 12 intervals and 15 coefficients)
    assert any("calibrate with --field 18x15" in w for w in js["warnings"])
    assert js["trusted_fov_deg"] == 0.0
