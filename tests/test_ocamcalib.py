"""calibkit against OCamCalib's own formulas, with no shift anywhere in the tests.

`_c_cam2world` and `_c_world2cam` port OCamCalib's C functions (ocam_functions.c)
line for line: they read the calib_results.txt values as they stand and work on
0-based (row, column) pixels in OCamCalib's frame (x along rows, y along
columns, z backward). calibkit must agree with them through the file alone.
The MATLAB test pins the other half of the relation the file encodes:
OCamCalib's MATLAB model is 1-based, and its export writes xc - 1, yc - 1.

Tolerances: cam2world is closed form on both sides, so the two agree to float64
rounding (1 arcsec is 5e-6 rad, far above 1e-12); world2cam through the file's
inverse polynomial is held to the error the writer measured for it
(OCAM_INVPOL_TARGET_PX = 0.001 px), well under the 0.01 px the format must keep.
"""

import math

import numpy as np
import pytest

from calibkit.errors import CalibkitError
from calibkit.lens import make_model
from calibkit.lens.files import (OCAM_HEADERS, OCAM_INVPOL_TARGET_PX, from_ocamcalib_text, load_model,
                                 to_ocamcalib_text)

ARCSEC = math.radians(1 / 3600)

# A calib_results.txt as OCamCalib v3.0 writes it (values of its Ladybug sample's kind)
V3_FILE = """#polynomial coefficients for the DIRECT mapping function (ocam_model.ss in MATLAB). These are used by cam2world

5 -2.110692e+02 0.000000e+00 2.075037e-03 -3.757045e-06 1.212355e-08 

#polynomial coefficients for the inverse mapping function (ocam_model.invpol in MATLAB). These are used by world2cam

12 311.618 190.434 -12.316 26.127 19.456 -1.337 6.341 5.012 -1.131 -1.471 0.224 0.217 

#center: "row" and "column", starting from 0 (C convention)

385.291 513.617

#affine parameters "c", "d", "e"

1.000284 0.000106 -0.000190

#image size: "height" and "width"

768 1024

"""


def _parse(text):
    """The five data lines of calib_results.txt as OCamCalib's get_ocam_model reads them."""
    rows = [[float(t) for t in ln.split()] for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    (n, *pol), (ni, *invpol), (xc, yc), (c, d, e), (h, w) = rows
    assert len(pol) == n and len(invpol) == ni
    return dict(pol=np.array(pol), invpol=np.array(invpol), xc=xc, yc=yc, c=c, d=d, e=e, height=h, width=w)


def _c_cam2world(o, row, col):
    """ocam_functions.c cam2world: 0-based (row, col) -> unit ray in OCamCalib's frame."""
    invdet = 1.0 / (o["c"] - o["d"] * o["e"])
    xp = invdet * ((row - o["xc"]) - o["d"] * (col - o["yc"]))
    yp = invdet * (-o["e"] * (row - o["xc"]) + o["c"] * (col - o["yc"]))
    r = np.hypot(xp, yp)
    zp = np.polynomial.polynomial.polyval(r, o["pol"])
    v = np.stack([xp, yp, zp], -1)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _c_world2cam(o, p):
    """ocam_functions.c world2cam: (N, 3) points in OCamCalib's frame -> 0-based (row, col)."""
    norm = np.hypot(p[:, 0], p[:, 1])
    theta = np.arctan(p[:, 2] / norm)
    rho = np.polynomial.polynomial.polyval(theta, o["invpol"])
    x, y = p[:, 0] / norm * rho, p[:, 1] / norm * rho
    return np.stack([x * o["c"] + y * o["d"] + o["xc"], x * o["e"] + y + o["yc"]], 1)


def _to_ocam_frame(v):
    """calibkit (x right, y down, z forward) -> OCamCalib (x along rows = down, y along columns = right, z backward)."""
    return np.stack([v[:, 1], v[:, 0], -v[:, 2]], 1)


def _every_pixel(w, h):
    """(w*h, 2) calibkit pixels (x = column, y = row), 0-based, integers = pixel centres."""
    x, y = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    return np.stack([x.ravel(), y.ravel()], 1)


def _angle(a, b):
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1))


def test_cam2world_agrees_with_ocamcalibs_c_code_on_every_pixel():
    m = from_ocamcalib_text(V3_FILE)
    o = _parse(V3_FILE)
    assert m.image_size == (int(o["width"]), int(o["height"]))
    q = _every_pixel(*m.image_size)
    ours, ok, _ = m.cam2world_checked(q, trusted=False)
    ref = _to_ocam_frame(_c_cam2world(o, q[:, 1], q[:, 0]))  # C's (row, col) is calibkit's (y, x)
    assert ok.mean() > 0.9  # the valid region covers the image but for its far corners
    assert np.max(_angle(ours[ok], ref[ok])) < 1e-3 * ARCSEC


def test_the_centre_pixel_is_the_optical_axis_in_both():
    m = from_ocamcalib_text(V3_FILE)
    o = _parse(V3_FILE)
    assert np.allclose(m.center, [o["yc"], o["xc"]], atol=0, rtol=0)  # (x, y) = (column, row), no shift
    ray = m.cam2world(m.center[None])[0]
    assert np.allclose(ray, [0, 0, 1], atol=1e-12)
    assert np.allclose(_c_cam2world(o, np.array([o["xc"]]), np.array([o["yc"]]))[0], [0, 0, -1], atol=1e-12)


def _lens(order=4):
    """A 190-degree calibkit lens with an asymmetric affine and a centre off the image's middle."""
    if order == 4:
        p = [330.0, -1.25e-3, 1.0e-6, -2.0e-9, 521.3, 377.8, 1.0012, 3.0e-4, -2.0e-4]
    else:
        p = [600.0, -2.0e-4, 400.25, 300.75, 1.003, 0.002, -0.001]
    return make_model(f"ocam{order}", np.array(p), (1032, 778) if order == 4 else (800, 600))


@pytest.mark.parametrize("order", [4, 2])
def test_exported_file_through_the_c_world2cam_reproduces_calibkit(order):
    m = _lens(order)
    text = to_ocamcalib_text(m)
    o = _parse(text)
    rng = np.random.default_rng(9)
    q = rng.uniform([0, 0], np.array(m.image_size) - 1, (20000, 2))
    rays, ok, _ = m.cam2world_checked(q, trusted=False)
    q_ours = m.world2cam(rays[ok] * 2.5, exact=True)
    rc = _c_world2cam(o, _to_ocam_frame(rays[ok] * 2.5))
    q_c = rc[:, ::-1]  # (row, col) -> (x, y)
    err = np.linalg.norm(q_c - q_ours, axis=1)
    assert err.max() < OCAM_INVPOL_TARGET_PX * 1.05, err.max()  # the writer's measured bound, sampled densely
    # and the C cam2world of the exported file is calibkit's own cam2world
    back = _to_ocam_frame(_c_cam2world(o, q[ok, 1], q[ok, 0]))
    assert np.max(_angle(back, rays[ok])) < 1e-3 * ARCSEC


def test_export_then_import_round_trips_exactly(tmp_path):
    m = _lens()
    m2 = from_ocamcalib_text(to_ocamcalib_text(m))
    assert np.array_equal(m2.params, m.params)  # 17 significant digits: float64 round-trips
    assert m2.image_size == m.image_size
    assert to_ocamcalib_text(m2) == to_ocamcalib_text(m)


def test_written_headers_are_ocamcalib_v3s():
    lines = [ln for ln in to_ocamcalib_text(_lens()).splitlines() if ln.startswith("#")]
    assert tuple(lines) == OCAM_HEADERS
    assert '#center: "row" and "column", starting from 0 (C convention)' in lines


def test_matlab_convention_is_one_based_and_the_file_is_not():
    """OCamCalib's MATLAB cam2world works on 1-based (row, column) pixels with the
    model's xc, yc; export_data.m writes xc - 1, yc - 1. The same physical pixel is
    calibkit's q (0-based (x, y)), MATLAB's (q_y + 1, q_x + 1) with xc = file_row + 1."""
    m = from_ocamcalib_text(V3_FILE)
    o = _parse(V3_FILE)
    matlab = dict(o, xc=o["xc"] + 1, yc=o["yc"] + 1)  # ocam_model.xc, .yc in MATLAB
    q = _every_pixel(*m.image_size)[::97]
    ref = _to_ocam_frame(_c_cam2world(matlab, q[:, 1] + 1, q[:, 0] + 1))  # the formula is the same in MATLAB
    ours, ok, _ = m.cam2world_checked(q, trusted=False)
    assert np.max(_angle(ours[ok], ref[ok])) < 1e-3 * ARCSEC
    # the relation pins a one-pixel shift: reading the file 1-based would be wrong by ~0.2 deg here
    wrong = _to_ocam_frame(_c_cam2world(o, q[:, 1] + 1, q[:, 0] + 1))
    assert np.median(_angle(ours[ok], wrong[ok])) > 100 * ARCSEC


def test_files_of_calibkit_before_0_2_are_read_with_their_one_based_centre():
    m = _lens()
    new = to_ocamcalib_text(m)
    cy, cx = (float(v) for v in new.split(OCAM_HEADERS[2])[1].split()[:2])
    old = new.replace(OCAM_HEADERS[2], '#center: "row" and "column" coordinates (x and y) of the center of the distortion')
    old = old.replace(f"{cy:.17g} {cx:.17g}", f"{cy + 1:.17g} {cx + 1:.17g}")  # what the old writer wrote
    m_old = from_ocamcalib_text(old)
    assert np.allclose(m_old.center, m.center, atol=1e-9)
    assert "calibkit < 0.2" in m_old.provenance["centre_convention"]


@pytest.mark.parametrize("bad, message", [
    ("768 1024", "768 nan"), ("768 1024", "768 inf"), ("5 -2.11", "inf -2.11"), ("768 1024", "768.5 1024"),
])
def test_non_finite_or_fractional_counts_are_refused(bad, message, tmp_path):
    p = tmp_path / "calib_results.txt"
    p.write_text(V3_FILE.replace(bad, message, 1))
    with pytest.raises(CalibkitError) as e:
        load_model(p)
    assert "\n" not in str(e.value)
