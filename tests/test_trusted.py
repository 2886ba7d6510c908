"""The trusted region (lens.trusted, calibration.trusted): ground truth first (a known lens
seen by corners that cover only part of its field), then the file, the masks, the exports
and the command line."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from calibkit.boards import Board, board_points
from calibkit.calibration import trusted as ct
from calibkit.calibration import uncertainty as cu
from calibkit.calibration.pipeline import solve
from calibkit.errors import CalibkitError
from calibkit.lens import ocam_np, trusted
from calibkit.lens.files import load_model, model_from_dict, model_text, save_model, to_ocamcalib_text
from calibkit.lens.files import from_ocamcalib_text
from calibkit.lens.model import make_model, scale_model
from calibkit.poses import matrix_of
from calibkit.synth import default_true_model
from calibkit.synth.session import random_poses

from .conftest import real_session

ROOT = Path(__file__).resolve().parents[1]
BOARD = Board(9, 6, 0.04)
MAX_THETA_DEG = 65.0  # the corners reach this far off axis; the truth's image reaches 134 deg
NOISE_PX = 0.3        # per coordinate, about the real sessions' fitted noise (0.19-0.28 px)


def _undercovered(truth, seed=7, views=10):
    """ocam4 calibrated from `views` views of corners within MAX_THETA_DEG, noise NOISE_PX."""
    rng = np.random.default_rng(seed)
    P = board_points(BOARD)
    kept = []
    for rv, t in random_poses(truth, BOARD, 120, rng, distance=(0.25, 0.8)):
        pc = P @ matrix_of(rv).T + t
        if np.arctan2(np.hypot(pc[:, 0], pc[:, 1]), pc[:, 2]).max() <= math.radians(MAX_THETA_DEG):
            kept.append(ocam_np.world2cam(truth.params, truth.order, pc, truth.rho_max, truth.theta_max)[0])
        if len(kept) == views:
            break
    q = np.stack(kept) + rng.normal(0.0, NOISE_PX, (len(kept), P.shape[0], 2))
    return solve(q, [f"v{i}" for i in range(len(kept))], BOARD, truth.image_size, order=4)


def _equisolid_ocam6(f=350.0):
    """A lens ocam4 cannot follow everywhere: rho = 2 f sin(theta / 2) fitted by ocam6 to the
    farthest image corner (default_true_model's centre and affine)."""
    base = default_true_model()
    rho = np.linspace(1.0, 660.0, 2000)
    g = rho / np.tan(2 * np.arcsin(rho / (2 * f)))
    scale = np.array([1.0] + [660.0 ** -k for k in range(2, 7)])
    X = np.stack([np.ones_like(rho)] + [rho ** k for k in range(2, 7)], 1) * scale
    a = np.linalg.lstsq(X, g, rcond=None)[0] * scale
    return make_model("ocam6", np.concatenate([a, base.params[4:]]), base.image_size)


@pytest.fixture(scope="module")
def known():
    truth = default_true_model()
    cal = _undercovered(truth)
    return truth, cal, ct.calibration_region(cal, BOARD.cols)


def _aligned_errors(truth, cal, step=6.0):
    """(rays (N, 3) of the model, errors (N,) px): every `step` px of the image, the truth's ray
    through the pixel after the rotation that best aligns truth and model at the corners,
    projected by the model (the error a pose estimated with the model leaves)."""
    from scipy.spatial.transform import Rotation
    m = cal.model
    w, h = m.image_size
    q = np.stack(np.meshgrid(np.arange(0, w, step), np.arange(0, h, step)), -1).reshape(-1, 2)
    vt, ok = ocam_np.cam2world(truth.params, truth.order, q, truth.rho_max)
    q, vt = q[ok], vt[ok]
    qc = cal.observed[cal.inlier]
    R, _ = Rotation.align_vectors(ocam_np.cam2world(m.params, m.order, qc, m.rho_max)[0],
                                  ocam_np.cam2world(truth.params, truth.order, qc, truth.rho_max)[0])
    v = R.apply(vt)
    p, ok = ocam_np.world2cam(m.params, m.order, v, m.rho_max, m.theta_max)
    return v[ok], p[ok], np.linalg.norm(p[ok] - q[ok], axis=1)


# ---- ground truth ----------------------------------------------------------------------

def test_region_follows_the_corners_coverage(known):
    truth, cal, r = known
    m = cal.model
    v, _ = ocam_np.cam2world(m.params, m.order, cal.observed[cal.inlier], m.rho_max)
    th, phi = trusted.ray_angles(v)
    k = trusted.sector_of(phi, r.n_sectors)
    # no sector reaches beyond its farthest corner plus the margin (float rounding only)
    reach = np.full(r.n_sectors, -np.inf)
    np.maximum.at(reach, k, th)
    ok = np.isfinite(r.theta_hi)
    assert np.all(r.theta_hi[ok] <= reach[ok] + r.margin_rad + 1e-12)
    # the corners reached 2 x 65 deg at most: the region is not the polynomial's 268 deg
    assert r.fov_deg <= 2 * MAX_THETA_DEG + 2 * math.degrees(r.margin_rad) + 1e-9
    assert r.fov_deg < m.fov_deg - 100
    # the margin is half the corners' spacing: a few degrees on this board
    assert 0.5 < math.degrees(r.margin_rad) < 5.0
    # the corners themselves are trusted where the uncertainty did not cut their sector
    cov_lo, cov_hi = ct.coverage_limits(m, cal.observed, cal.inlier, r.margin_rad, r.n_sectors)
    uncut = np.isfinite(cov_hi) & (r.theta_hi >= cov_hi - 1e-12) & (r.theta_lo <= cov_lo + 1e-12)
    assert uncut.sum() >= r.n_sectors // 2
    assert np.all(trusted.contains(r.theta_lo, r.theta_hi, v)[uncut[k]])


def test_model_is_accurate_inside_and_not_beyond(known):
    """Inside the region the model's error against the truth (after the rotation a pose absorbs)
    stays below the region's 1 px threshold; beyond it, it grows."""
    truth, cal, r = known
    v, p, err = _aligned_errors(truth, cal)
    inside = trusted.trusted_pixels(r, v, p, cal.model.image_size)
    assert inside.sum() > 1000
    # the threshold bounds the 1-sigma sampling error; measured worst inside 0.45 px
    # (benchmarks/trusted_fov.py): 3 sigma of a 0.3 px noise fit would already be 0.9
    assert err[inside].max() < r.threshold_px
    th = trusted.ray_angles(v)[0]
    far = ~inside & (th > r.theta_hi[trusted.sector_of(trusted.ray_angles(v)[1], r.n_sectors)] + math.radians(20))
    assert np.sqrt(np.mean(err[far] ** 2)) > 2 * np.sqrt(np.mean(err[inside] ** 2))  # measured 4x


def test_coverage_catches_model_error_the_uncertainty_cannot():
    """A lens ocam4 does not follow beyond the data: the sampling uncertainty stays small
    there, the error does not; the coverage rule keeps the region where the error is small."""
    truth = _equisolid_ocam6()
    cal = _undercovered(truth)
    r = ct.calibration_region(cal, BOARD.cols)
    v, p, err = _aligned_errors(truth, cal)
    inside = trusted.trusted_pixels(r, v, p, cal.model.image_size)
    th, phi = trusted.ray_angles(v)
    far = ~inside & (th > r.theta_hi[trusted.sector_of(phi, r.n_sectors)] + math.radians(20))
    sig = ct.rotation_compensated_sigma(cal.model, cal.cov_intrinsics, v[far],
                                        ocam_np.cam2world(cal.model.params, 4, cal.observed[cal.inlier],
                                                          cal.model.rho_max)[0])
    rms_in, rms_far = np.sqrt(np.mean(err[inside] ** 2)), np.sqrt(np.mean(err[far] ** 2))
    # measured: 0.57 px inside, 22.6 px beyond 20 deg, where 1 sigma is 1.5 px
    assert rms_in < 1.0
    assert rms_far > 10 * rms_in
    assert rms_far > 5 * np.sqrt(np.mean(sig ** 2))


# ---- the uncertainty in numpy ----------------------------------------------------------

def test_numpy_sigma_is_the_jax_one(known):
    from .uncertainty_jax import projection_sigma
    _, cal, _ = known
    m = cal.model
    rays = ocam_np.cam2world(m.params, m.order, np.array([[100.0, 80.0], [516.0, 390.0], [900.0, 700.0],
                                                         [50.0, 390.0]]), m.rho_max)[0]
    a = cu.projection_sigma(m, cal.cov_intrinsics, rays)
    b = projection_sigma(m, cal.cov_intrinsics, rays)
    np.testing.assert_allclose(a, b, rtol=1e-8)  # the same derivatives; float rounding only


def test_rotation_jacobian_against_finite_differences():
    from scipy.spatial.transform import Rotation
    m = default_true_model()
    q = np.random.default_rng(3).uniform([0, 0], [1031, 777], (40, 2))
    v = ocam_np.cam2world(m.params, m.order, q, m.rho_max)[0]
    _, K = cu.projection_jacobians(m, v)
    h = 1e-6
    for k in range(3):
        w = np.zeros(3)
        w[k] = h
        f = [ocam_np.world2cam(m.params, m.order, Rotation.from_rotvec(s * w).apply(v), m.rho_max, m.theta_max)[0]
             for s in (1, -1)]
        # central difference: truncation ~h^2 x third derivative (~1e3 px/rad^3), rounding ~1e-10/h
        np.testing.assert_allclose(K[:, :, k], (f[0] - f[1]) / (2 * h), atol=1e-5)


def test_compensation_removes_only_a_rotation(known):
    """Over the corners the compensated variance is the fixed one less its best rotation
    (an orthogonal projection): never larger in total."""
    _, cal, _ = known
    m = cal.model
    vc = ocam_np.cam2world(m.params, m.order, cal.observed[cal.inlier], m.rho_max)[0]
    fixed = cu.projection_sigma(m, cal.cov_intrinsics, vc)
    comp = ct.rotation_compensated_sigma(m, cal.cov_intrinsics, vc, vc)
    assert np.sum(comp ** 2) <= np.sum(fixed ** 2) * (1 + 1e-9)
    assert np.sum(comp ** 2) < 0.9 * np.sum(fixed ** 2)  # and the rotation is a real part of it


# ---- representation, masks -------------------------------------------------------------

def _region(m, lo=0.0, hi_deg=60.0, n=12):
    hi = np.full(n, math.radians(hi_deg))
    hi[3] = math.radians(hi_deg / 2)
    return trusted.make_region(m, np.full(n, lo), hi, 1.0, math.radians(2.0), "test region")


def test_figures_of_a_region():
    m = default_true_model()
    r = _region(m)
    assert r.fov_deg == pytest.approx(120.0) and r.cone_deg == pytest.approx(60.0)
    blind = _region(m, lo=math.radians(10))
    assert blind.cone_deg == 0.0 and blind.blind_theta_deg == pytest.approx(10.0)
    assert blind.inner_polygon is not None and r.inner_polygon is None
    hi = r.theta_hi.copy()
    hi[5] = np.nan
    lo = r.theta_lo.copy()
    lo[5] = np.nan
    gap = trusted.make_region(m, lo, hi, 1.0, 0.0, "gap")
    assert gap.cone_deg == 0.0 and gap.fov_deg == pytest.approx(120.0)
    # the polygon is closed and inside the image
    for p in (r.polygon, blind.polygon, blind.inner_polygon):
        assert np.array_equal(p[0], p[-1])
        assert p[:, 0].min() >= -0.5 and p[:, 0].max() <= m.image_size[0] - 0.5


def test_masks_of_world2cam_and_cam2world():
    m = default_true_model()
    m = m.with_trusted(_region(m))
    th = np.radians([10.0, 55.0, 65.0, 40.0, 20.0, 120.0, 170.0])
    phi = np.radians([5.0, 5.0, 5.0, 100.0, 100.0, 200.0, 200.0])  # sector 3 (90-120 deg) ends at 30 deg
    v = np.stack([np.sin(th) * np.cos(phi), np.sin(th) * np.sin(phi), np.cos(th)], 1)
    want = np.array([True, True, False, False, True, False, False])
    for exact in (True, False):
        q, ok, tr = m.world2cam_checked(v, exact=exact)
        np.testing.assert_array_equal(tr, want)
        assert not ok[-1] and np.all(np.isnan(q[-1]))  # beyond the lens's field of view: flagged as before
    q, _, tr = m.world2cam_checked(v[:5])
    np.testing.assert_array_equal(tr, want[:5])
    v2, ok2, tr2 = m.cam2world_checked(q)
    np.testing.assert_array_equal(tr2, want[:5])
    np.testing.assert_array_equal(m.world2cam(v[:5]), q)  # the plain call: the checked call's values
    with pytest.warns(DeprecationWarning, match="world2cam_checked"):  # the older flags still read the same
        old_q, old_ok, old_tr = m.world2cam(v, exact=True, with_mask=True, with_trusted=True)
    np.testing.assert_array_equal(old_tr, want)
    with pytest.warns(DeprecationWarning):
        np.testing.assert_array_equal(m.cam2world(q, with_trusted=True)[1], want[:5])
    # a point in the region that projects outside the image is not trusted
    wide = m.with_trusted(trusted.make_region(m, np.zeros(12), np.full(12, m.theta_max), 1.0, 0.0, "all"))
    d = np.array([[math.sin(2.3), 0.0, math.cos(2.3)]])  # 132 deg along x: beyond the image's side
    _, ok, tr = wide.world2cam_checked(d, exact=True)
    assert ok[0] and not tr[0]


def test_a_model_without_region_refuses_the_mask():
    m = default_true_model()
    assert m.trusted is None and m.trusted_fov_deg is None
    got = m.world2cam_checked(np.array([[0.0, 0.0, 1.0]]))
    assert got.trusted is None and got.valid.all() and got.values.shape == (1, 2)  # no mask it cannot know
    with pytest.warns(DeprecationWarning), pytest.raises(CalibkitError, match="no trusted region"):
        m.world2cam(np.array([[0.0, 0.0, 1.0]]), with_trusted=True)  # the older flag asked for it: refused
    assert m.world2cam(np.array([[0.0, 0.0, 1.0]])).shape == (1, 2)  # the plain call is unchanged


def test_scaled_model_keeps_the_region():
    m = default_true_model()
    m = m.with_trusted(_region(m))
    s = scale_model(m, 0.5)
    np.testing.assert_array_equal(s.trusted.theta_hi, m.trusted.theta_hi)
    q = np.array([[300.0, 200.0], [700.0, 380.0], [520.0, 100.0], [10.0, 10.0]])
    t_full = m.cam2world_checked(q).trusted
    t_half = s.cam2world_checked((q + 0.5) * 0.5 - 0.5).trusted
    np.testing.assert_array_equal(t_full, t_half)


# ---- the file --------------------------------------------------------------------------

def test_file_round_trip(known, tmp_path):
    _, cal, r = known
    m = cal.model.with_trusted(r)
    back = load_model(save_model(m, tmp_path / "m.json"))
    np.testing.assert_array_equal(back.trusted.theta_hi, r.theta_hi)
    np.testing.assert_array_equal(back.trusted.theta_lo, r.theta_lo)
    assert back.trusted.fov_deg == r.fov_deg and back.trusted.cone_deg == r.cone_deg
    np.testing.assert_allclose(back.trusted.polygon, r.polygon, atol=1e-9)
    assert model_text(back) == model_text(m)


def test_old_file_reads_with_the_region_unknown(known):
    _, cal, r = known
    doc = json.loads(model_text(cal.model.with_trusted(r)))
    del doc["trusted_region"]
    m = model_from_dict(doc)
    assert m.trusted is None
    assert "trusted_region" not in json.loads(model_text(m))  # and it is not invented on writing


@pytest.mark.parametrize("edit, words", [
    (lambda t: t["theta_max_rad"].__setitem__(0, 3.5), "sector 0"),
    (lambda t: t["theta_min_rad"].__setitem__(1, 1.4), "sector 1"),
    (lambda t: t.__setitem__("fov_deg", 10.0), "fov_deg"),
    (lambda t: t["polygon_px"][3].__setitem__(0, 1.0), "polygon_px"),
    (lambda t: t["theta_min_rad"].__setitem__(2, None), "nulls"),
    (lambda t: t.__setitem__("threshold_px", -1), "threshold_px"),
])
def test_bad_region_is_refused(edit, words):
    m = default_true_model()
    m = m.with_trusted(_region(m))
    doc = json.loads(model_text(m))
    edit(doc["trusted_region"])
    with pytest.raises(CalibkitError, match=words):
        model_from_dict(doc, "m.json")


# ---- exports ---------------------------------------------------------------------------

def test_ocamcalib_file_states_the_region_after_its_last_field():
    m = default_true_model()
    m = m.with_trusted(_region(m))
    text = to_ocamcalib_text(m)
    lines = [ln for ln in text.splitlines() if ln.strip()]
    size_at = max(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    assert lines[size_at] == "778 1032"  # OCamCalib's readers stop here: the comment comes after
    assert "trusted region" in "\n".join(lines[size_at + 1:]) and "120.0 deg" in text
    back = from_ocamcalib_text(text)
    np.testing.assert_array_equal(back.params, m.params)
    assert back.trusted is None  # the file has no field for it: unknown on import


def test_mrcal_valid_intrinsics_region_is_the_trusted_one(tmp_path):
    import mrcal
    from calibkit.export import export_model
    from matplotlib.path import Path as MPath
    m = default_true_model()
    m = m.with_trusted(_region(m))
    export_model(m, "mrcal", tmp_path / "m.cameramodel")
    cm = mrcal.cameramodel(str(tmp_path / "m.cameramodel"))
    vir = cm.valid_intrinsics_region()
    inside = MPath(vir).contains_points
    v = np.array([[math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t)]
                  for t, p in ((0.5, 0.1), (1.0, 0.1), (1.2, 0.1), (0.7, 1.75))])
    q = m.world2cam(v, exact=True)
    # mrcal rounds nothing here; its contour is the polygon: 57 and 69 deg vs the 60 deg edge
    np.testing.assert_array_equal(inside(q), [True, True, False, False])
    assert "trusted region" in (tmp_path / "m.cameramodel").read_text()


def test_opencv_file_states_the_region(tmp_path):
    from calibkit.export import export_model, read_opencv_fisheye
    m = default_true_model()
    export_model(m, "opencv-fisheye", tmp_path / "none.yaml")
    assert read_opencv_fisheye(tmp_path / "none.yaml")[3]["trusted_fov_deg"] == "unknown"
    m = m.with_trusted(_region(m))
    fit = export_model(m, "opencv-fisheye", tmp_path / "m.yaml")
    meta = read_opencv_fisheye(tmp_path / "m.yaml")[3]
    assert meta["trusted_fov_deg"] == pytest.approx(min(120.0, fit.fov_deg))


# ---- the command line ------------------------------------------------------------------

def _run(*args):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "calibkit.cli", *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=300)


def test_info_leads_with_the_trusted_field_of_view(known, tmp_path):
    _, cal, r = known
    m = cal.model.with_trusted(r).with_provenance(observed_fov_deg=123.4)
    new = save_model(m, tmp_path / "new.json")
    old = tmp_path / "old.json"
    doc = json.loads(model_text(m))
    del doc["trusted_region"]
    old.write_text(json.dumps(doc))
    out = _run("info", new)
    assert out.returncode == 0, out.stderr
    line = next(ln for ln in out.stdout.splitlines() if "field of view" in ln)
    assert f"trusted {r.fov_deg:.1f} deg" in line and f"extrapolated to {m.fov_deg:.1f} deg" in line
    assert line.index("trusted") < line.index("extrapolated")
    js = json.loads(_run("info", new, "--json").stdout)
    assert js["trusted_fov_deg"] == pytest.approx(r.fov_deg) and js["extrapolated_fov_deg"] == pytest.approx(m.fov_deg)
    assert js["trusted_cone_deg"] == pytest.approx(r.cone_deg) and js["observed_fov_deg"] == 123.4
    out = _run("info", old)
    assert out.returncode == 0 and "trusted unknown" in out.stdout
    js = json.loads(_run("info", old, "--json").stdout)
    assert js["trusted_fov_deg"] is None and js["trusted_cone_deg"] is None


def test_blind_centre_mask():
    m = default_true_model()
    m = m.with_trusted(_region(m, lo=math.radians(10)))
    th = np.radians([5.0, 15.0])
    v = np.stack([np.sin(th), np.zeros(2), np.cos(th)], 1)
    np.testing.assert_array_equal(m.world2cam_checked(v).trusted, [False, True])


@pytest.mark.real
@pytest.mark.parametrize("name, blind", [("ocam-fisheye1", False),
                                         pytest.param("ocam-miniomni", True, marks=pytest.mark.slow)])
def test_calibrate_json_and_the_file_carry_the_region(name, blind, tmp_path):

    s = real_session(name)
    out = _run("calibrate", s, "-o", tmp_path / "m.json", "--json")
    assert out.returncode == 0, out.stderr
    js = json.loads(out.stdout)
    m = load_model(tmp_path / "m.json")
    assert js["trusted_fov_deg"] == pytest.approx(m.trusted.fov_deg)
    assert js["extrapolated_fov_deg"] == pytest.approx(m.fov_deg) == pytest.approx(js["fov_deg"])
    # the corners' reach plus at most two margins (one each side of the axis), far below the extrapolation
    margin = math.degrees(m.trusted.margin_rad)
    assert js["observed_fov_deg"] - 1e-6 <= js["trusted_fov_deg"] <= js["observed_fov_deg"] + 2 * margin + 1e-6
    assert js["trusted_fov_deg"] < js["extrapolated_fov_deg"] - 50
    # a catadioptric lens's blind centre is not trusted; a fisheye's axis is
    assert (js["trusted_blind_theta_deg"] > 10) == blind and (js["trusted_cone_deg"] > 0) == (not blind)


def test_sigma_outside_the_field_of_view_is_flagged():
    """A ray beyond the model's theta_max gets NaN, not an extrapolated uncertainty."""
    m = default_true_model()
    t = np.array([m.theta_max - 0.01, m.theta_max + 0.01])
    rays = np.stack([np.sin(t), np.zeros(2), np.cos(t)], axis=1)
    s = cu.projection_sigma(m, np.eye(m.order + 4) * 1e-8, rays)
    assert np.isfinite(s[0]) and np.isnan(s[1])
