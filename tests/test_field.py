"""The sensor field (lens.field) and the calibration that fits it (calibration.fieldfit): the
spline's own properties, the field model through every projection and file, and ground truth: a
decentred catadioptric camera (tests/mei_lens.py) the OCam model cannot follow."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from calibkit.boards import board_points
from calibkit.calibration import trusted as ct
from calibkit.calibration.fieldfit import refine_with_field
from calibkit.calibration.pipeline import solve
from calibkit.errors import CalibkitError
from calibkit.lens import field, layout, make_model, scale_model
from calibkit.lens.files import load_model, model_from_dict, model_to_dict, save_model, to_ocamcalib_text
from calibkit.poses import matrix_of

from .conftest import real_session
from .mei_lens import BOARD, MEI, NOISE_PX, SIZE, views

OCAM = np.array([300.0, -1e-3, 1e-6, -1e-9, 640.0, 480.0, 1.0, 0.0, 0.0])
SHAPE = (8, 6)


def _smooth_block(amplitude=3.0, seed=0, shape=SHAPE):
    rng = np.random.default_rng(seed)
    return field.block(shape, SIZE, amplitude * rng.normal(size=(2,) + shape))


def _pixels(n=2000, seed=1):
    return np.random.default_rng(seed).uniform([0, 0], np.array(SIZE) - 1, (n, 2))


def test_constant_and_linear_fields_are_reproduced():
    """Cubic B-splines are a partition of unity and reproduce linear functions from their Greville
    abscissae (the means of each basis function's 3 inner knots): both hold to rounding."""
    nx, ny = SHAPE
    const = field.block(SHAPE, SIZE, np.stack([np.full(SHAPE, 2.5), np.full(SHAPE, -1.0)]))
    q = _pixels()
    assert np.allclose(field.displacement(const, q), [2.5, -1.0], atol=1e-12)
    tx, ty = field.knots(nx, -0.5, SIZE[0] - 0.5), field.knots(ny, -0.5, SIZE[1] - 0.5)
    gx = np.array([tx[j + 1:j + 4].mean() for j in range(nx)])
    gy = np.array([ty[j + 1:j + 4].mean() for j in range(ny)])
    GX, GY = np.meshgrid(gx, gy, indexing="ij")
    lin = field.block(SHAPE, SIZE, np.stack([0.01 * GX - 0.003 * GY + 1.0, 0.002 * GX + 0.004 * GY]))
    want = np.column_stack([0.01 * q[:, 0] - 0.003 * q[:, 1] + 1.0, 0.002 * q[:, 0] + 0.004 * q[:, 1]])
    assert np.allclose(field.displacement(lin, q), want, atol=1e-9)


def test_inverse_undoes_the_field():
    """A field moving pixels by up to ~10 px: pixel -> field-free -> pixel to 1e-9 px, and NaN stays NaN."""
    fb = _smooth_block()
    q0 = _pixels()
    q = field.forward(fb, q0)
    assert np.max(np.linalg.norm(q - q0, axis=1)) > 3.0  # the test moves pixels by more than a few px
    assert np.max(np.abs(field.inverse(fb, q) - q0)) < 1e-9
    assert np.isnan(field.inverse(fb, np.array([[np.nan, 3.0]]))).all()


def test_gradient_and_design_are_the_fields_derivatives():
    """gradient against central differences (h = 1e-3 px: truncation h^2 f''' / 6 is ~1e-12 px per px
    for a field bending over ~100 px); design against the field's linearity in its coefficients."""
    fb = _smooth_block()
    q = _pixels(300)
    h = 1e-3
    fd = np.stack([(field.displacement(fb, q + [h, 0]) - field.displacement(fb, q - [h, 0])) / (2 * h),
                   (field.displacement(fb, q + [0, h]) - field.displacement(fb, q - [0, h])) / (2 * h)], -1)
    assert np.max(np.abs(field.gradient(fb, q) - fd)) < 1e-8
    D = field.design(fb, q)
    assert D.shape == (len(q), SHAPE[0] * SHAPE[1])
    (_, _, _, c) = field.parts(fb)
    assert np.allclose(np.column_stack([D @ c[..., 0].ravel(), D @ c[..., 1].ravel()]),
                       field.displacement(fb, q), atol=1e-12)


def test_a_zero_field_projects_as_its_ocam_model():
    """The field model with every coefficient 0 is the OCam model, to the bit, both ways."""
    plain = make_model("ocam4", OCAM, SIZE)
    zero = make_model(layout.lensmodel_name(4, SHAPE), np.concatenate([OCAM, field.block(SHAPE, SIZE)]), SIZE)
    q = _pixels()
    v = plain.cam2world(q)
    assert np.array_equal(zero.cam2world(q), v, equal_nan=True)
    assert np.array_equal(zero.world2cam(v, exact=True), plain.world2cam(v, exact=True), equal_nan=True)
    assert (zero.rho_max, zero.theta_max) == (plain.rho_max, plain.theta_max)


def _field_model(amplitude=3.0):
    return make_model(layout.lensmodel_name(4, SHAPE), np.concatenate([OCAM, _smooth_block(amplitude)]), SIZE)


def test_a_field_model_projects_both_ways_and_rescales():
    """cam2world then world2cam returns the pixel (exact to 1e-9 px, the fast path within its
    stated error); a model of the images resized by 1/2 sees each ray at the resized pixel."""
    m = _field_model()
    q = _pixels()
    v, ok = m.cam2world_checked(q, trusted=False)[:2]
    assert ok.sum() > 0.9 * len(q)
    assert np.nanmax(np.abs(m.world2cam(v[ok], exact=True) - q[ok])) < 1e-9
    assert np.nanmax(np.abs(m.world2cam(v[ok]) - q[ok])) <= m.fast_error_px + 1e-9
    half = scale_model(m, 0.5)
    assert half.lensmodel == m.lensmodel
    assert np.nanmax(np.abs(half.cam2world((q + 0.5) * 0.5 - 0.5) - v)) < 1e-12


def test_the_model_file_holds_the_field_and_refuses_a_damaged_one(tmp_path):
    """Saved and read back, the field model projects the same; a field block with a wrong shape
    or length is refused naming it; OCamCalib's format and the jax projections refuse a field."""
    m = _field_model()
    path = save_model(m, tmp_path / "m.json")
    back = load_model(path)
    q = _pixels(500)
    assert back.lensmodel == m.lensmodel and np.array_equal(back.params, m.params)
    assert np.array_equal(back.cam2world(q), m.cam2world(q), equal_nan=True)
    doc = model_to_dict(m)
    bad = json.loads(json.dumps(doc))
    bad["params"][layout.n_params(4)] = 3  # nx = 3: a cubic needs 4
    with pytest.raises(CalibkitError, match="sensor field of 3 x 6"):
        model_from_dict(bad)
    bad = json.loads(json.dumps(doc))
    bad["params"].pop()
    with pytest.raises(CalibkitError, match="params"):
        model_from_dict(bad)
    with pytest.raises(CalibkitError, match="cannot hold"):
        to_ocamcalib_text(m)
    from calibkit.lens import ocam
    with pytest.raises(ValueError, match="without a sensor field"):
        ocam.cam2world(np.asarray(m.params), 4, np.zeros((1, 2)))


@pytest.fixture(scope="module")
def decentred():
    """ocam4, then ocam4 with a 16x12 field, calibrated on 14 views of the decentred lens."""
    q = views(MEI)
    cal = solve(q, [f"v{i}" for i in range(len(q))], BOARD, SIZE, order=4)
    return cal, refine_with_field(cal, BOARD, (16, 12))


def _held_out_errors(cal, held):
    """Euclidean errors, px, of noiseless held-out views' corners inside the calibration's trusted
    region, each view's pose fitted to those corners with the model fixed."""
    from scipy.optimize import least_squares
    m = cal.model.with_trusted(ct.calibration_region(cal, BOARD.cols))
    P = board_points(BOARD)
    out = []
    for qh in held:
        t = m.cam2world_checked(qh).trusted
        if t.sum() < 12:
            continue
        v0 = int(np.argmin([np.linalg.norm(np.nanmean(o, 0) - qh.mean(0)) for o in cal.observed]))
        r = lambda x: (m.world2cam(P[t] @ matrix_of(x[:3]).T + x[3:], exact=True) - qh[t]).ravel()  # noqa: E731
        x = least_squares(r, np.concatenate([cal.rvecs[v0], cal.tvecs[v0]])).x
        out.append(np.linalg.norm(r(x).reshape(-1, 2), axis=1))
    return np.concatenate(out) if out else np.array([])


@pytest.mark.slow
def test_a_field_follows_a_decentred_catadioptric_lens(decentred):
    """Ground truth: ocam4 leaves ~2 px of model error on this lens; with the field the residual is
    the corner noise, no systematic part is left, no corner is an outlier beyond Gaussian odds, and
    views it never saw (noiseless, each pose refitted) land where the truth puts them inside its
    trusted region."""
    cal, fit = decentred
    euclid = math.sqrt(2) * NOISE_PX
    st = fit.stats()
    n = st["corners_used"] + st["outliers"]
    p = layout.n_intrinsics(4) + 2 * 16 * 12 + 6 * len(fit.images) + 2
    # the fit absorbs at most its parameters' share of the noise, euclid sqrt(1 - p / 2n) (fewer where
    # the ridge holds coefficients no corner reaches): the residual lies between that and the noise
    # (5 % and 3 % beyond them: the sampling error of an RMS over ~1500 coordinates is ~2 %)
    assert 0.95 * euclid * math.sqrt(1 - p / (2 * n)) < st["rms_px"] < 1.03 * euclid
    assert fit.model_error["systematic_px"] < 0.5 * euclid
    assert cal.model_error["systematic_px"] > 5 * euclid  # the OCam model alone cannot follow it
    # the gate's 4.3 sigma: 1e-4 of Gaussian corners; 3 allows for the fit's own noise in sigma
    assert st["outliers"] <= 3
    assert not any("cannot follow" in w for w in fit.warnings())
    held = views(MEI, n=8, seed=11, noise_px=0.0)
    e = _held_out_errors(fit, held)
    assert e.size > 100
    # a fit of p numbers to 2n coordinates predicts with about euclid sqrt(p / 2n) of sampling error
    bound = euclid * math.sqrt(p / (2 * n))
    assert np.sqrt(np.mean(e ** 2)) < bound
    assert e.max() < ct.DEFAULT_THRESHOLD_PX  # the trusted region's promise


@pytest.mark.slow
def test_the_field_models_uncertainty_bounds_its_trusted_region(decentred):
    """Where no corner holds the field, its coefficients keep their prior's spread and the projection
    uncertainty leaves those directions out: the field model trusts less than its coverage alone."""
    _, fit = decentred
    with_cov = ct.calibration_region(fit, BOARD.cols)
    from dataclasses import replace
    coverage_only = ct.calibration_region(replace(fit, cov_intrinsics=None), BOARD.cols)
    assert 0 < with_cov.fov_deg <= coverage_only.fov_deg
    assert np.nansum(with_cov.theta_hi - with_cov.theta_lo) < np.nansum(coverage_only.theta_hi - coverage_only.theta_lo)


def test_field_is_refused_with_ocamcalib_before_any_work(tmp_path):
    """--field with --ocamcalib: one line, exit 2, nothing written; a field shape out of range likewise."""
    out = subprocess.run([sys.executable, "-m", "calibkit.cli", "calibrate", str(tmp_path / "nowhere"), "--field",
                          "16x12", "--ocamcalib", str(tmp_path / "o.txt"), "-o", str(tmp_path / "m.json")],
                         capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "--ocamcalib with --field" in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []
    out = subprocess.run([sys.executable, "-m", "calibkit.cli", "calibrate", str(tmp_path), "--field", "3x12"],
                         capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 2 and "4..64" in out.stderr and "Traceback" not in out.stderr


@pytest.mark.real
@pytest.mark.slow
def test_opencv_omnidir_is_followed_with_a_field(tmp_path):
    """The real sample the OCam model leaves at 1.68 px: with the --field the warning suggests, the
    residual is the corner noise (no systematic part), no model-error warning is given, a field of
    view is trusted, and the RMS over the fit's inliers is at or below mrcal's splined model fitted
    to the same corners (measured 0.180 against 0.184 px)."""
    s = real_session("opencv-omnidir")
    out = subprocess.run([sys.executable, "-m", "calibkit.cli", "calibrate", str(s), "--field", "18x15", "-o",
                          str(tmp_path / "m.json"), "--json"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    js = json.loads(out.stdout)
    assert js["lensmodel"] == "ocam4-field18x15"
    me = js["model_error"]
    assert me["systematic_px"] < 0.5 * me["noise_px"]
    assert not any("cannot follow" in w for w in js["warnings"])
    assert js["trusted_fov_deg"] > 0
    m = load_model(tmp_path / "m.json")
    assert m.field_shape == (18, 15)
    from calibkit.calibration.session import calibrate
    from calibkit.crosscheck.mrcal_peers import fit_mrcal_splined
    from calibkit.session_folder import read_session
    cal = calibrate(s, field=(18, 15))
    assert cal.stats()["rms_px"] == pytest.approx(js["rms_px"], rel=1e-6)  # the CLI's figure is the API's
    peer = fit_mrcal_splined(cal, read_session(s).board)
    assert peer.ok
    assert cal.stats()["rms_px"] <= peer.rms_px


def test_the_laser_heights_pixel_gradient_sees_the_field():
    """The laser's analytic height gradient (laser.triangulate.height_gradient) of a field model
    against central differences of triangulate through the model's own cam2world: the field's
    d q0 / d q enters (without it the gradient is off by the field's bend, ~1e-2 relative here)."""
    from calibkit.laser.triangulate import LaserRig, height_gradient, triangulate
    m = _field_model(amplitude=6.0)
    rig = LaserRig(0.22, 0.3)
    ang = np.radians([rig.tilt_deg, rig.side_tilt_deg])
    d = np.array([math.tan(ang[0]), math.tan(ang[1]), 1.0])
    d /= np.linalg.norm(d)
    q = m.world2cam(np.array([[0.22 + 1.2 * math.tan(ang[0]), 0.0, 1.2]]), exact=True)[0]

    def H(qq):
        return triangulate(m.cam2world(qq[None]), rig.origin, d)[0][0]

    h, dq, _, _ = height_gradient(m.params, 4, q, ang, rig.origin)
    assert h == pytest.approx(H(q), abs=1e-9)
    g = np.array([(H(q + e) - H(q - e)) / 2e-3 for e in (np.array([1e-3, 0.0]), np.array([0.0, 1e-3]))])
    assert np.allclose(dq, g, rtol=1e-5, atol=1e-9)


def test_the_projection_jacobian_covers_the_field():
    """calibration.uncertainty.projection_jacobians of a field model against central differences of
    the exact world2cam: a centre coordinate (through I + df/dq0), two field coefficients (the
    B-spline basis) and the small rotation of the ray."""
    from calibkit.calibration.uncertainty import projection_jacobians
    m = _field_model()
    v = m.cam2world(_pixels(50, seed=4))
    v = v[np.isfinite(v[:, 0])]
    J, K = projection_jacobians(m, v)
    ix = layout.intrinsics_index(4)
    n_ocam = layout.n_intrinsics(4)
    assert J.shape == (len(v), 2, n_ocam + 2 * SHAPE[0] * SHAPE[1])

    def moved(k_param, h):
        p = np.array(m.params)
        p[k_param] += h
        return make_model(m.lensmodel, p, SIZE).world2cam(v, exact=True)

    pidx = layout.params_index(4)
    fstart = layout.n_params(4) + field.HEADER
    for col, k_param, h in ((ix.cx, pidx.cx, 1e-3), (n_ocam + 13, fstart + 13, 1e-3),
                            (n_ocam + SHAPE[0] * SHAPE[1] + 20, fstart + SHAPE[0] * SHAPE[1] + 20, 1e-3)):
        fd = (moved(k_param, h) - moved(k_param, -h)) / (2 * h)
        assert np.allclose(J[:, :, col], fd, atol=1e-6), col
    w = np.array([0.0, 0.0, 1e-6])  # a roll about the axis: v -> v + w x v
    fd = (m.world2cam(v + np.cross(w, v), exact=True) - m.world2cam(v - np.cross(w, v), exact=True)) / 2e-6
    assert np.allclose(K[:, :, 2], fd, atol=1e-4)


@pytest.mark.slow
def test_corners_beyond_the_polynomials_reach_are_named(decentred):
    """A corner whose ray lies beyond the polynomial's valid region has no projection: the field fit
    leaves it out, and the calibration says how many and that a higher order, not the field, reaches
    them. On the decentred lens every corner is inside (the count is 0, and no such warning)."""
    from dataclasses import replace
    _, fit = decentred
    assert fit.beyond_valid == 0
    assert not any("beyond the order" in w for w in fit.warnings())
    w = replace(fit, beyond_valid=5).warnings()
    assert any(w_.startswith("5 corner(s) lie beyond the order-4 polynomial's valid region") and "higher --order" in w_
               for w_ in w)
