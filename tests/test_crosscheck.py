"""The cross-check: projection differences between models of different families,
OpenCV's fisheye fit dropping the views it cannot take, and the whole run
(OpenCV fisheye and omnidir, mrcal OPENCV8 and splined) on the real session."""

import io
import json
import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calibkit import crosscheck as xc
from calibkit.boards import Board
from calibkit.calibration import solve
from calibkit.cli import main
from calibkit.commands.crosscheck import print_crosscheck
from calibkit.synth import default_true_model, noisy_corners

from .conftest import real_session

BOARD = Board(9, 6, 0.04)


@pytest.fixture(scope="module")
def truth():
    return default_true_model()


@pytest.fixture(scope="module")
def synth_cal(truth):
    q, _ = noisy_corners(truth, BOARD, 14, 0.1, 0)
    return solve(q, [f"v{i}" for i in range(len(q))], BOARD, truth.image_size)


@pytest.fixture(scope="module")
def covered(synth_cal, truth):
    cov = xc.covered_region(synth_cal, *xc.corner_to_corner_grid(truth.image_size))
    assert 0.2 < cov.mean() < 0.9  # the corners cover part of the image, not all of it
    return cov


def test_truth_against_itself_is_zero(truth, covered):
    p, u = xc.ocam_callables(truth)
    d = xc.projection_diff("truth vs truth", p, u, p, u, truth.image_size, covered)
    assert d.diff_px.shape == covered.shape == (30, 40)
    assert np.nanmax(d.diff_px[covered]) < 2e-3  # the fast inverse's error, nothing more
    assert np.linalg.norm(d.rotation_rad) < 1e-6
    assert d.agree_fraction == 1.0 and d.verdict.startswith("truth agrees with truth within 0.20 px over 100%")


def test_a_known_rotation_is_recovered(truth, covered):
    R_true = np.array([0.004, -0.006, 0.003])  # p_B = R p_A, about 0.45 deg
    R = Rotation.from_rotvec(R_true).as_matrix()
    pa, ua = xc.ocam_callables(truth, exact=True)

    def pb(p):  # camera B is camera A turned by R
        return pa(np.asarray(p) @ R)

    def ub(q):
        return ua(q) @ R.T

    d = xc.projection_diff("A vs B", pa, ua, pb, ub, truth.image_size, covered)
    assert np.allclose(d.rotation_rad, R_true, atol=1e-7)
    assert np.nanmax(d.diff_px[covered]) < 1e-4
    # without the fit the same pair differs by pixels: the rotation is what made it agree
    raw = np.linalg.norm(pb(ua(np.array([[516.0, 389.0]]))) - [516.0, 389.0])
    assert raw > 1.0


def test_calibration_against_truth_is_at_the_noise_level(truth, synth_cal, covered):
    pt, ut = xc.ocam_callables(truth)
    pc, uc = xc.ocam_callables(synth_cal.model)
    d = xc.projection_diff("calibkit vs truth", pc, uc, pt, ut, truth.image_size, covered)
    # corners carry 0.1 px per coordinate (0.14 px Euclidean)
    assert d.median_px < 0.2 and d.p95_px < 0.45
    assert np.all(np.isfinite(d.diff_px[covered]))
    # a lens 1% longer in focal length is seen at once
    wrong = synth_cal.model.params.copy()
    wrong[:4] *= 1.01 ** -np.arange(4)  # g(rho / 1.01) * 1.01: the same lens, scaled
    wrong[0] *= 1.01
    from calibkit.lens import make_model
    pw, uw = xc.ocam_callables(make_model("ocam4", wrong, truth.image_size))
    dw = xc.projection_diff("wrong vs truth", pw, uw, pt, ut, truth.image_size, covered)
    assert dw.median_px > 3 * d.median_px and dw.agree_fraction < 0.5
    assert "disagrees" in dw.verdict


def test_projection_diff_across_families_kb(synth_cal, truth, covered):
    """An OpenCV fisheye model of the truth (KB fitted to the truth's rays) against the truth:
    NaN beyond 90 deg, small inside, and the cv2 wrappers invert each other."""
    import cv2
    fit = xc.fit_opencv_fisheye(synth_cal, BOARD)
    assert fit.ok
    K, D = np.array(fit.params["K"]), np.array(fit.params["D"])
    rays = np.array([[0.0, 0.0, 1.0], [0.3, -0.2, 1.0], [1.0, 0.0, 0.0], [0.5, 0.5, -1.0]])
    q = fit.project(rays)
    assert np.all(np.isfinite(q[:2])) and np.all(np.isnan(q[2:]))  # 90 deg and beyond: NaN
    ref, _ = cv2.fisheye.projectPoints(rays[:2].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    assert np.allclose(q[:2], ref.reshape(-1, 2))
    back = fit.unproject(q[:2])
    assert np.allclose(back, rays[:2] / np.linalg.norm(rays[:2], axis=1, keepdims=True), atol=1e-7)
    pt, ut = xc.ocam_callables(truth)
    d = xc.projection_diff("truth vs kb", pt, ut, fit.project, fit.unproject, truth.image_size, covered)
    inside = covered & np.isfinite(d.diff_px)
    assert inside.sum() > 0.5 * covered.sum()
    assert np.isnan(d.diff_px).any()  # the 190-degree truth sees where KB cannot


def test_opencv_fisheye_drops_views_by_itself(synth_cal):
    """The 190-degree synthetic lens puts corners past 90 deg: the fit withholds them and
    drops the views they dominate, without raising, and says which and why."""
    q, _ = noisy_corners(default_true_model(), BOARD, 14, 0.1, 1)
    cal = solve(q, [f"v{i}" for i in range(len(q))], BOARD, synth_cal.model.image_size)
    fit = xc.fit_opencv_fisheye(cal, BOARD)
    assert fit.ok, fit.reason
    assert [d["image"] for d in fit.images_dropped] == ["v1"]
    assert "off-axis" in fit.images_dropped[0]["reason"]
    assert sorted(fit.images_used + ["v1"], key=lambda s: int(s[1:])) == cal.images
    assert fit.rms_px < 0.5
    # with nothing withheld OpenCV itself refuses views: each is found and dropped
    fit = xc.fit_opencv_fisheye(synth_cal, BOARD, theta_limit_deg=180)
    assert fit.ok, fit.reason
    assert len(fit.images_dropped) >= 2
    assert all(d["reason"].startswith("OpenCV") for d in fit.images_dropped)
    assert len(fit.images_used) + len(fit.images_dropped) == len(synth_cal.images)


def test_opencv_fisheye_traces_named_and_unnamed_errors(synth_cal, monkeypatch):
    """OpenCV names the view in CALIB_CHECK_COND errors but not in InitExtrinsics asserts:
    both kinds are traced to their view (here made to fail on purpose)."""
    import cv2
    real = cv2.fisheye.calibrate
    q = synth_cal.observed
    named, unnamed = 4, 9  # view indices in synth_cal

    def which(img):  # the views of a call, by their first corner (OpenCV gets copies of q's rows)
        return [next(i for i in range(len(q)) if np.any(np.all(q[i] == a.reshape(-1, 2)[0], axis=1)))
                for a in img]

    def cv_error(code, kind, func, err):
        """A cv2.error as OpenCV raises it: its text, and the attributes it sets (instance
        attributes here: a bare cv2.error(...) would show the last real error's)."""
        e = cv2.error(f"OpenCV(5.1.0) fisheye.cpp:950: error: ({code}:{kind}) in function '{func}'\n{err}")
        e.code, e.func, e.err, e.msg = code, func, err, str(e)
        return e

    def fake(obj, img, *a, **kw):
        views = which(img)
        if unnamed in views:
            raise cv_error(-2, "Unspecified error", "bool cv::internal::InitExtrinsics(const cv::Mat&)",
                           "> Too few image points can be undistorted to estimate the initial pose "
                           "(expected: 'a >= b'), where\n>     'a' is 0\n> must be greater than or equal to\n"
                           ">     'b' is 4\n")
        if named in views:
            raise cv_error(-3, "Internal error", "CalibrateExtrinsics",
                           f"CALIB_CHECK_COND - Ill-conditioned matrix for input array {views.index(named)}")
        return real(obj, img, *a, **kw)

    monkeypatch.setattr(cv2.fisheye, "calibrate", fake)
    fit = xc.fit_opencv_fisheye(synth_cal, BOARD)
    assert fit.ok, fit.reason
    reasons = {d["image"]: d["reason"] for d in fit.images_dropped}
    assert set(reasons) == {f"v{named}", f"v{unnamed}"}
    assert "CALIB_CHECK_COND" in reasons[f"v{named}"]
    # in a user's words first, OpenCV's own text after it
    assert reasons[f"v{unnamed}"].startswith("OpenCV's initial pose needs this view's corners undistorted")
    assert "(OpenCV: InitExtrinsics: Too few image points" in reasons[f"v{unnamed}"]
    assert len(fit.images_used) == len(synth_cal.images) - 2


def test_json_drops_callables_and_nans():
    f = xc.PeerFit("opencv-omnidir", "MEI", False, "did not converge", project=lambda p: p)
    d = xc.crosscheck_to_json({"fits": [f], "x": float("nan"), "a": np.arange(3.0)})
    assert d["fits"][0]["rms_px"] is None and "project" not in d["fits"][0] and "internals" not in d["fits"][0]
    assert d["x"] is None and d["a"] == [0.0, 1.0, 2.0]
    json.dumps(d, allow_nan=False)


# ---- the real session ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def real_cal():
    import calibkit
    path = real_session("ocam-fisheye1")
    return calibkit.calibrate(path), calibkit.read_session(path).board


@pytest.mark.real
@pytest.mark.slow
def test_real_crosscheck_end_to_end(real_cal):
    cal, board = real_cal
    res = xc.run_crosscheck(cal, board)
    ck = res["calibkit"]
    fits = {f.name: f for f in res["fits"]}
    assert list(fits) == list(xc.PEERS)
    for f in fits.values():
        assert f.ok, f"{f.name}: {f.reason}"
        assert f.rms_px < 0.6 and f.median_px < f.rms_px <= f.rms_all_px + 1e-12 and f.max_px < 2.0
        assert len(f.images_used) + len(f.images_dropped) == len(cal.images)
    # Each peer is fitted to every corner calibkit was given (its outliers included), so it
    # sees the same noise: if it follows the lens as well as calibkit's model, its RMS lies
    # between calibkit's over its inliers and over all corners. 5% either side allows the
    # difference in parameter count (8-10 intrinsics over ~1400 coordinates: under 1% of RMS)
    # and a model error of up to sqrt(1.05^2 - 1) = 0.32 of the noise in either model.
    for name in ("opencv-fisheye", "opencv-omnidir", "mrcal-opencv8"):
        assert 0.95 * ck["rms_px"] < fits[name].rms_px < 1.05 * ck["rms_all_px"], name
    # the spline has hundreds of parameters: it follows the noise as well as the lens
    assert fits["mrcal-splined"].rms_px < ck["rms_px"]
    assert len(res["diffs"]) == 5
    for d in res["diffs"]:
        assert d.name.startswith("calibkit-ocam4 vs ")
        assert np.isfinite(d.median_px) and d.median_px < 0.5 and d.covered.any()
        assert re.match(r"calibkit-ocam4 (agrees|mostly agrees|disagrees) with \S+ within 0\.\d\d px over \d+%",
                        d.verdict)
    # the parametric peers agree with calibkit over most of the observed region
    by = {d.name.split(" vs ")[1]: d for d in res["diffs"]}
    assert by["mrcal-opencv8"].agree_fraction > 0.7 and by["opencv-fisheye"].agree_fraction > 0.7
    out = io.StringIO()
    print_crosscheck(res, file=out)
    text = out.getvalue()
    for name in xc.PEERS:
        assert name in text
    assert text.count(" within ") == 5
    json.dumps(xc.crosscheck_to_json(res), allow_nan=False)


@pytest.mark.real
@pytest.mark.slow
def test_mrcal_opencv8_is_stable_run_to_run(real_cal):
    cal, board = real_cal
    a, b = xc.fit_mrcal_opencv8(cal, board), xc.fit_mrcal_opencv8(cal, board)
    assert a.ok and np.allclose(a.params["intrinsics"], b.params["intrinsics"], rtol=0, atol=1e-9)


@pytest.mark.real
@pytest.mark.slow
def test_real_cross_validation_of_two_halves():
    res = xc.cross_validate(real_session("ocam-fisheye1"), seed=0)
    a, b, d = res["a"], res["b"], res["diff"]
    assert res["mode"] == "halves"
    assert sorted(a["images_used"] + b["images_used"]) == sorted(f"Fisheye1_{i}.jpg" for i in range(1, 16))
    assert not set(a["images_used"]) & set(b["images_used"])
    assert d.covered.any() and np.isfinite(d.median_px) and np.isfinite(d.p95_px)
    # Each half is fitted to ~350 corners of per-coordinate noise sigma (~0.28 px here), so
    # each model is far more precise than one corner (roughly sigma sqrt(p / n) with p ~ 9
    # intrinsics): over the region both cover, two independent calibrations must differ by
    # less than one corner's Euclidean noise, sqrt(2) sigma: a fraction of a pixel.
    sigma = max(a["sigma_px"], b["sigma_px"])
    assert 0.0 < d.median_px < np.sqrt(2) * sigma < 1.0, (d.median_px, sigma)
    assert np.all(np.isfinite(d.diff_px[d.covered]))
    out = io.StringIO()
    print_crosscheck(res, file=out)
    assert "half A" in out.getvalue() and " within " in out.getvalue()


@pytest.mark.real
@pytest.mark.slow
def test_crosscheck_command_json_against_a_model_file(real_cal, tmp_path, capsys):
    import calibkit
    cal, _ = real_cal
    path = tmp_path / "m.json"
    calibkit.save_model(cal.model, path)
    assert main(["crosscheck", str(real_session("ocam-fisheye1")), "--model", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["reference"] == "model-file"
    names = [d["name"] for d in doc["diffs"]]
    assert names[0] == "model-file vs calibkit-ocam4" and len(names) == 6
    assert doc["diffs"][0]["median_px"] < 0.01  # the same corners calibrate to the same model
    assert all(f["ok"] for f in doc["fits"])


def test_a_peer_that_did_not_converge_is_reported_failed(synth_cal):
    """A fit hundreds of pixels off on corners calibkit fits to a fraction of one is no result:
    failed, with its RMS in the reason, and no callables left to difference."""
    from dataclasses import replace
    from calibkit.crosscheck.run import FAILED_RMS_FLOOR_PX, converged
    fit = xc.fit_opencv_fisheye(synth_cal, BOARD)
    assert fit.ok and converged(fit, synth_cal) is fit  # a converged peer is kept as it is
    bad = converged(replace(fit, rms_px=174.8, reason="board bow from calibkit"), synth_cal)
    assert not bad.ok and bad.project is None and bad.unproject is None
    assert bad.reason.startswith("did not converge: RMS 174.8 px") and bad.reason.endswith("board bow from calibkit")
    assert converged(replace(fit, rms_px=0.9 * FAILED_RMS_FLOOR_PX), synth_cal).ok
