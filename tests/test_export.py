"""Exports: every target round-trips through its own reader (calibkit's load_model,
an independent OCamCalib world2cam, mrcal.project, cv2.fisheye.projectPoints) to the fit
error the export states, over the region it states; refused exports write nothing."""

import json
import math

import numpy as np
import pytest

from calibkit import export as ex
from calibkit.errors import CalibkitError
from calibkit.lens.files import load_model
from calibkit.lens.model import make_model
from calibkit.synth import default_true_model

from .conftest import real_session

# the stated max is measured on a grid denser than the checks' grids; allow for what a
# different grid might find between its samples
SLACK = 1.02
SLACK_PX = 2e-4


def _narrow():
    """A 144 deg ocam4 (800x600), affine without d, e: Kannala-Brandt holds over all of it."""
    return make_model("ocam4", [400.0, -1.05e-3, 2e-7, 0.0, 400.3, 299.6, 1.002, 0.0, 0.0], (800, 600))


MODELS = {"wide": default_true_model, "narrow": _narrow}


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """{(lens, target): (model, path, fit)}, each export done once."""
    out = {}
    d = tmp_path_factory.mktemp("exports")
    suffix = {"calibkit": "json", "ocamcalib": "txt", "mrcal": "cameramodel", "opencv-fisheye": "yaml"}
    for name, make in MODELS.items():
        m = make()
        for target in ex.TARGETS:
            path = d / f"{name}.{suffix[target]}"
            out[name, target] = (m, path, ex.export_model(m, target, path))
    return out


def _check_grid(model, step=7.0, offset=2.1):
    """A pixel grid unlike the export's own: (pixels, calibkit's rays, theta) over the valid region."""
    w, h = model.image_size
    xs = np.append(np.arange(-0.5 + offset, w - 0.5, step), w - 0.5)
    ys = np.append(np.arange(-0.5 + offset, h - 0.5, step), h - 0.5)
    q = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    v, ok, _ = model.cam2world_checked(q, trusted=False)
    q, v = q[ok], v[ok]
    return q, v, np.arctan2(np.linalg.norm(v[:, :2], axis=1), v[:, 2])


def _in_region(theta, fit):
    return theta <= math.radians(fit.fov_deg) / 2 + 1e-12


LENSES = list(MODELS)


@pytest.mark.parametrize("lens", LENSES)
def test_calibkit_json_round_trip(exported, lens):
    m, path, fit = exported[lens, "calibkit"]
    back = load_model(path)
    q, v, _ = _check_grid(m)
    for exact in (False, True):
        assert np.abs(back.world2cam(v, exact=exact) - m.world2cam(v, exact=exact)).max() <= 1e-6
    assert np.abs(back.cam2world(q) - v).max() <= 1e-12
    assert fit.ok and fit.max_px <= 1e-6 and fit.fov_deg == pytest.approx(m.fov_deg)


def _ocamcalib_world2cam(text, v):
    """OCamCalib's own world2cam (ocam_functions.cpp) on calibkit rays, from the file's numbers:
    OCamCalib's frame is (row, column, backward), its C pixels (row, column) 0-based, as the
    file's centre is (OCamCalib v3.0's convention, calibkit >= 0.2)."""
    rows = [[float(t) for t in ln.split()] for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    inv = rows[1][1:]
    yc, xc = rows[2]          # OCamCalib's xc is the row, yc the column
    c, d, e = rows[3]
    P = np.stack([v[:, 1], v[:, 0], -v[:, 2]], 1)
    norm = np.linalg.norm(P[:, :2], axis=1)
    on_axis = norm == 0                       # world2cam's `norm != 0` branch: the centre itself
    norm = np.where(on_axis, 1.0, norm)
    theta = np.arctan(P[:, 2] / norm)
    rho = sum(a * theta ** i for i, a in enumerate(inv))
    x, y = P[:, 0] / norm * rho, P[:, 1] / norm * rho
    row, col = x * c + y * d + yc, x * e + y + xc
    row, col = np.where(on_axis, yc, row), np.where(on_axis, xc, col)
    return np.stack([col, row], 1)


@pytest.mark.parametrize("lens", LENSES)
def test_ocamcalib_round_trip(exported, lens):
    m, path, fit = exported[lens, "ocamcalib"]
    back = load_model(path)
    assert np.allclose(back.params, m.params, rtol=1e-13, atol=0)
    q, v, th = _check_grid(m)
    assert np.abs(back.world2cam(v, exact=True) - m.world2cam(v, exact=True)).max() <= 1e-6
    # OCamCalib's world2cam with the file's inverse polynomial: within the stated error
    err = np.linalg.norm(_ocamcalib_world2cam(path.read_text(), v) - q, axis=1)
    assert fit.ok and fit.fov_deg == pytest.approx(m.fov_deg)
    assert err.max() <= fit.max_px * SLACK + SLACK_PX, (err.max(), fit.max_px)


@pytest.mark.parametrize("lens", LENSES)
def test_mrcal_round_trip(exported, lens):
    import mrcal
    m, path, fit = exported[lens, "mrcal"]
    cm = mrcal.cameramodel(str(path))
    lm, x = cm.intrinsics()
    assert lm == fit.lensmodel and tuple(cm.imagersize()) == m.image_size
    q, v, th = _check_grid(m)
    sel = _in_region(th, fit)
    err = np.linalg.norm(mrcal.project(np.ascontiguousarray(v[sel]), lm, x) - q[sel], axis=1)
    assert fit.ok and fit.max_px <= ex.TOL_PX
    assert err.max() <= fit.max_px * SLACK + SLACK_PX, (err.max(), fit.max_px)
    # the whole valid field of view: mrcal's splined model reaches past 180 deg
    assert fit.fov_deg == pytest.approx(m.fov_deg)
    assert fit.lensmodel.startswith("LENSMODEL_SPLINED_STEREOGRAPHIC")
    # the file says so: region and error in its comment, the region as valid_intrinsics_region
    text = path.read_text()
    assert f"max {fit.max_px:.4f} px" in text and f"theta <= {fit.fov_deg / 2:.3f} deg" in text
    assert cm.valid_intrinsics_region() is not None and len(cm.valid_intrinsics_region()) >= 4


@pytest.mark.parametrize("lens", LENSES)
def test_opencv_fisheye_round_trip(exported, lens):
    import cv2
    m, path, fit = exported[lens, "opencv-fisheye"]
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    K, D = fs.getNode("K").mat(), fs.getNode("D").mat()
    size = (int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real()))
    fov, stated_max = fs.getNode("fov_deg").real(), fs.getNode("fit_max_px").real()
    fs.release()
    assert K.shape == (3, 3) and D.shape == (4, 1) and size == m.image_size
    assert K[0, 1] == 0 and K[2, 2] == 1
    assert fov == pytest.approx(fit.fov_deg) and stated_max == pytest.approx(fit.max_px)
    assert fit.ok and stated_max <= ex.TOL_PX and fov < 180
    q, v, th = _check_grid(m)
    sel = th <= math.radians(fov) / 2
    proj, _ = cv2.fisheye.projectPoints(v[sel].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    err = np.linalg.norm(proj.reshape(-1, 2) - q[sel], axis=1)
    assert err.max() <= stated_max * SLACK + SLACK_PX, (err.max(), stated_max)
    K2, D2, size2, meta = ex.read_opencv_fisheye(path)
    assert np.array_equal(K2, K) and np.array_equal(D2, D.ravel()) and size2 == size
    assert meta["fov_deg"] == fov and meta["source_lensmodel"] == m.lensmodel and "calibkit_version" in meta


def test_opencv_fisheye_regions(exported):
    # the narrow lens (no d, e): Kannala-Brandt holds over its whole field of view
    m, _, fit = exported["narrow", "opencv-fisheye"]
    assert fit.fov_deg == pytest.approx(m.fov_deg) and "model's field of view" in fit.note
    # the wide one: limited by d, e, and the limit is (within the search's 2 % guard band on
    # the error) the largest that passes
    m, _, fit = exported["wide", "opencv-fisheye"]
    assert 30 < fit.fov_deg < 179 and "d=0.0004" in fit.note and fit.max_px <= 0.98 * ex.TOL_PX
    _, _, wider = ex.fit_opencv_fisheye(m, fov_deg=fit.fov_deg + 3.0)
    assert not wider.ok and wider.max_px > ex.TOL_PX


def test_stated_region_within_the_model(exported):
    for (lens, target), (m, _, fit) in exported.items():
        assert 0 < fit.fov_deg <= m.fov_deg + 1e-9, (lens, target)
        assert fit.target == target and fit.ok and fit.samples > 1000


def _file_pixels(target, path, v):
    """Pixels of rays v (N, 3) through the exported file, read and projected by the target's
    own code; for "calibkit", the reloaded model's (fast) world2cam."""
    if target == "calibkit":
        return load_model(path).world2cam(v)
    if target == "ocamcalib":
        return _ocamcalib_world2cam(path.read_text(), v)
    if target == "mrcal":
        import mrcal
        return mrcal.project(np.ascontiguousarray(v), *mrcal.cameramodel(str(path)).intrinsics())
    import cv2
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    K, D = fs.getNode("K").mat(), fs.getNode("D").mat()
    fs.release()
    return cv2.fisheye.projectPoints(np.ascontiguousarray(v).reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)[0]


# The stated rms and max are measured on the export's own evaluation samples (a dense grid
# of the region plus its boundary), with the target's code on the numbers as the file holds
# them. Projecting the same samples through the file as written, read back by the target's
# own reader, must give the same figures: the inputs are the same doubles, so only the order
# of floating-point operations differs (OCamCalib's world2cam below takes atan(z/|xy|) where
# the export takes atan2 - pi/2), a few 1e-13 px on pixel coordinates of ~1e3 px. 1e-9 px
# leaves room for that and nothing else: a stated figure from other intrinsics than the
# file's (e.g. before rounding to the digits written) is off by far more.
REPRODUCE_PX = 1e-9


@pytest.mark.parametrize("target", ["calibkit", "ocamcalib", "mrcal", "opencv-fisheye"])
@pytest.mark.parametrize("lens", LENSES)
def test_stated_fit_error_is_what_the_file_gives(exported, lens, target):
    from calibkit.export.sampling import Region
    m, path, fit = exported[lens, target]
    region = Region(m)
    lim = region.theta_max if target != "opencv-fisheye" else math.radians(fit.fov_deg) / 2
    q, v = region.samples(lim, "eval")
    ref = m.world2cam(v) if target == "calibkit" else q
    err = np.linalg.norm(np.asarray(_file_pixels(target, path, v), float).reshape(-1, 2) - ref, axis=1)
    if target == "opencv-fisheye":  # stated both ways: the rays undistortPoints gives, per sample the larger
        import cv2
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        K, D = fs.getNode("K").mat(), fs.getNode("D").mat()
        crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-15)
        u = cv2.fisheye.undistortPoints(np.ascontiguousarray(q, float).reshape(-1, 1, 2), K, D, criteria=crit)
        r = np.column_stack([u.reshape(-1, 2), np.ones(len(q))])
        back = m.world2cam(r / np.linalg.norm(r, axis=1, keepdims=True), exact=True)
        err = np.maximum(err, np.linalg.norm(back - q, axis=1))
    assert err.size == fit.samples and np.isfinite(err).all()
    assert np.sqrt(np.mean(err ** 2)) == pytest.approx(fit.rms_px, rel=0, abs=REPRODUCE_PX)
    assert err.max() == pytest.approx(fit.max_px, rel=0, abs=REPRODUCE_PX)


def test_mrcal_narrow_region_and_opencv8():
    m = _narrow()
    cm, fit = ex.fit_mrcal_model(m, candidates=("LENSMODEL_OPENCV8",), fov_deg=100)
    assert fit.lensmodel == "LENSMODEL_OPENCV8" and fit.fov_deg == pytest.approx(100) and fit.ok
    import mrcal
    q, v, th = _check_grid(m)
    sel = th <= math.radians(50)
    err = np.linalg.norm(mrcal.project(np.ascontiguousarray(v[sel]), *cm.intrinsics()) - q[sel], axis=1)
    assert err.max() <= fit.max_px * SLACK + SLACK_PX
    with pytest.raises(CalibkitError, match="outside"):
        ex.fit_mrcal_model(m, fov_deg=m.fov_deg + 1)


def _one_line_refusal(excinfo):
    msg = str(excinfo.value)
    assert "\n" not in msg and "refused" in msg and "nothing written" in msg
    return msg


@pytest.mark.parametrize("target", ["mrcal", "opencv-fisheye", "ocamcalib"])
def test_refused_export_writes_nothing(tmp_path, target):
    m = default_true_model()
    path = tmp_path / "out.file"
    with pytest.raises(CalibkitError) as ei:
        ex.export_model(m, target, path, tol_px=1e-6)
    msg = _one_line_refusal(ei)
    assert "worst error" in msg and "1e-06 px" in msg
    assert not path.exists() and list(tmp_path.iterdir()) == []


def test_refusal_keeps_an_existing_file_and_names_the_region(tmp_path):
    m = default_true_model()
    path = tmp_path / "kb.yaml"
    path.write_text("old\n")
    with pytest.raises(CalibkitError) as ei:
        ex.export_model(m, "opencv-fisheye", path, fov_deg=120)
    msg = _one_line_refusal(ei)
    assert "over 120.0 deg" in msg and "--fov" in msg
    assert path.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["kb.yaml"]


def test_a_lens_kannala_brandt_cannot_represent(tmp_path):
    # a strong skewed affine (as OCamCalib files may have): K has no such term, the spline does
    m = make_model("ocam4", [400.0, -1.0e-3, 2e-7, 0.0, 400.3, 299.6, 1.0, 0.01, -0.01], (800, 600))
    with pytest.raises(CalibkitError) as ei:
        ex.export_model(m, "opencv-fisheye", tmp_path / "kb.yaml")
    assert "no region" in _one_line_refusal(ei)
    assert not (tmp_path / "kb.yaml").exists()
    fit = ex.export_model(m, "mrcal", tmp_path / "m.cameramodel")
    assert fit.ok and fit.fov_deg == pytest.approx(m.fov_deg)


def test_unknown_target_and_bad_yaml(tmp_path):
    with pytest.raises(CalibkitError, match="unknown export target"):
        ex.export_model(_narrow(), "matlab", tmp_path / "x")
    bad = tmp_path / "bad.yaml"
    bad.write_text("%YAML:1.0\n---\nfoo: 1\n")
    with pytest.raises(CalibkitError):
        ex.read_opencv_fisheye(bad)
    with pytest.raises(CalibkitError):
        ex.read_opencv_fisheye(tmp_path / "missing.yaml")


def test_cmd_export(tmp_path, capsys):
    from calibkit.cli import main
    from calibkit.lens.files import save_model
    src = save_model(_narrow(), tmp_path / "m.json")
    assert main(["export", str(src), "--to", "opencv-fisheye", "-o", str(tmp_path / "kb.yaml")]) == 0
    line = capsys.readouterr().out
    assert line.count("\n") == 1 and "KANNALA_BRANDT4" in line and "max" in line and "deg" in line
    assert line.startswith("opencv-fisheye: ") and f"-> {tmp_path / 'kb.yaml'}  (" in line
    assert main(["export", str(src), "--to", "ocamcalib", "-o", str(tmp_path / "c.txt"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["target"] == "ocamcalib" and doc["ok"] and doc["path"].endswith("c.txt")
    assert {"lensmodel", "fov_deg", "rms_px", "max_px", "note", "source", "source_fov_deg", "seconds"} <= set(doc)
    # a refused export: exit 2, one line on stderr, nothing written
    assert main(["export", str(src), "--to", "ocamcalib", "--fov", "90", "-o", str(tmp_path / "d.txt")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("calibkit: error: ") and not (tmp_path / "d.txt").exists()


@pytest.mark.real
def test_real_fisheye1_exports(tmp_path):
    import cv2
    import mrcal
    import calibkit
    m = calibkit.calibrate(real_session("ocam-fisheye1")).model
    q, v, th = _check_grid(m)
    fit = ex.export_model(m, "mrcal", tmp_path / "fe1.cameramodel")
    assert fit.ok and fit.fov_deg == pytest.approx(m.fov_deg)
    cm = mrcal.cameramodel(str(tmp_path / "fe1.cameramodel"))
    err = np.linalg.norm(mrcal.project(np.ascontiguousarray(v), *cm.intrinsics()) - q, axis=1)
    assert err.max() <= fit.max_px * SLACK + SLACK_PX
    kb = ex.export_model(m, "opencv-fisheye", tmp_path / "fe1.yaml")
    K, D, _, meta = ex.read_opencv_fisheye(tmp_path / "fe1.yaml")
    sel = th <= math.radians(meta["fov_deg"]) / 2
    proj, _ = cv2.fisheye.projectPoints(v[sel].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D.reshape(4, 1))
    err = np.linalg.norm(proj.reshape(-1, 2) - q[sel], axis=1)
    assert kb.ok and err.max() <= kb.max_px * SLACK + SLACK_PX and 30 < kb.fov_deg < m.fov_deg
