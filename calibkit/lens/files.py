"""Model files: calibkit's versioned JSON and OCamCalib's ``calib_results.txt``.

This is the only place that knows OCamCalib's conventions: (row, column) pixel
order, a z-backward frame (its polynomial ss = -g), and an inverse polynomial
in theta' = theta - pi/2. The file's centre is 0-based (C convention): OCamCalib's
``export_data.m`` writes ``xc - 1, yc - 1`` of its 1-based MATLAB model, and its C
code (``ocam_functions.c``) uses the value as it stands on 0-based pixels. So
calibkit reads and writes it with no shift; only the order (row, column) changes.

calibkit before 0.2 wrote the centre 1-based under a header of its own
(``OLD_CALIBKIT_CENTRE_HEADER``); such files are still read, and their centre
is converted (minus one) with a note in the provenance.
"""

import json
import math
from pathlib import Path

import numpy as np

from .. import atomic
from ..errors import CalibkitError
from . import layout, ocam_np, trusted
from .model import CameraModel, image_size_problem, make_model

FORMAT = "calibkit-camera-model"
VERSION = 1
CONVENTIONS = ("pixels (x = column, y = row), 0-based, integer = pixel centre; "
               "camera frame x right, y down, z forward; metres, radians")
# The header lines of OCamCalib v3.0's export_data.m, written exactly so its users recognise the file.
OCAM_HEADERS = (
    "#polynomial coefficients for the DIRECT mapping function (ocam_model.ss in MATLAB). These are used by cam2world",
    "#polynomial coefficients for the inverse mapping function (ocam_model.invpol in MATLAB). These are used by world2cam",
    '#center: "row" and "column", starting from 0 (C convention)',
    '#affine parameters "c", "d", "e"',
    '#image size: "height" and "width"',
)
# calibkit < 0.2 wrote this centre header over a 1-based centre (MATLAB's xc, yc)
OLD_CALIBKIT_CENTRE_HEADER = '#center: "row" and "column" coordinates (x and y) of the center of the distortion'
OCAM_INVPOL_TARGET_PX = 1e-3  # the inverse polynomial's worst pixel error we fit to; OCamCalib's C world2cam uses it


def model_to_dict(m: CameraModel) -> dict:
    """The JSON document of a model, keys in the README's documented order."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "lensmodel": m.lensmodel,
        "order": m.order,
        "params_info": m.params_info,
        "params": [float(v) for v in m.params],
        "params_stdev": None if m.stdev is None else [float(v) for v in m.stdev],
        "image_size": [int(m.image_size[0]), int(m.image_size[1])],
        "conventions": CONVENTIONS,
        "field_of_view": {"fov_deg": m.fov_deg, "theta_max_rad": m.theta_max, "rho_max_px": m.rho_max},
        "inverse": {"kind": "chebyshev", "variable": "2 theta / theta_max - 1",
                    "coefficients": [float(v) for v in m.inverse],
                    "max_error_px": m.fast_error_px},
        "provenance": m.provenance,
        **({} if m.trusted is None else {"trusted_region": trusted_to_dict(m.trusted)}),
    }


TRUSTED_AZIMUTH = ("phi = atan2(y, x) of the ray in the camera frame, in [0, 360) deg; sector k of n holds "
                   "phi in [k, k + 1) * 360 / n deg; a ray of sector k is trusted when theta_min_rad[k] <= theta "
                   "<= theta_max_rad[k] (null: none) and its pixel is inside the image")
POLYGON_SLACK_PX = 1e-6  # a stored polygon must be the one its angles draw, to float rounding


def _nullable(a):
    return [None if not np.isfinite(v) else float(v) for v in a]


def trusted_to_dict(r) -> dict:
    """The file's ``trusted_region`` object of a lens.trusted.TrustedRegion."""
    return {"method": r.method, "threshold_px": r.threshold_px, "margin_rad": r.margin_rad,
            "fov_deg": r.fov_deg, "cone_deg": r.cone_deg, "azimuth": TRUSTED_AZIMUTH,
            "theta_min_rad": _nullable(r.theta_lo), "theta_max_rad": _nullable(r.theta_hi),
            "polygon_points_per_sector": r.per_sector,
            "polygon_px": [[float(x), float(y)] for x, y in r.polygon],
            "inner_polygon_px": None if r.inner_polygon is None else [[float(x), float(y)] for x, y in r.inner_polygon]}


def _angles(v, key, where):
    if not isinstance(v, list) or len(v) < 4 or not all(x is None or _number(x) for x in v):
        raise CalibkitError(f"{where}: field 'trusted_region.{key}' must be a list of at least 4 numbers or nulls")
    a = np.array([np.nan if x is None else x for x in v], dtype=np.float64)
    if np.any(np.isinf(a)):
        raise CalibkitError(f"{where}: field 'trusted_region.{key}' contains infinity")
    return a


def trusted_from_dict(doc, m: CameraModel, where):
    """Validate a file's ``trusted_region`` against its model m and build the region.

    The limits must lie in 0 <= theta_min <= theta_max <= the model's theta_max, null
    together; fov_deg, cone_deg and the polygons must be what the angles give."""
    if not isinstance(doc, dict):
        raise CalibkitError(f"{where}: field 'trusted_region' must be an object")
    lo = _angles(_require(doc, "theta_min_rad", where, "trusted_region."), "theta_min_rad", where)
    hi = _angles(_require(doc, "theta_max_rad", where, "trusted_region."), "theta_max_rad", where)
    if lo.shape != hi.shape or np.any(np.isnan(lo) != np.isnan(hi)):
        raise CalibkitError(f"{where}: fields 'trusted_region.theta_min_rad' and 'theta_max_rad' must have the same "
                            "length and their nulls in the same sectors")
    ok = np.isfinite(hi)
    if np.any(lo[ok] < 0) or np.any(lo[ok] > hi[ok]) or np.any(hi[ok] > m.theta_max * (1 + 1e-9)):
        k = int(np.nonzero(ok & ((np.nan_to_num(lo) < 0) | (lo > hi) | (hi > m.theta_max * (1 + 1e-9))))[0][0])
        raise CalibkitError(f"{where}: field 'trusted_region' sector {k} spans {lo[k]:.6g}..{hi[k]:.6g} rad: a trusted "
                            f"range needs 0 <= theta_min <= theta_max <= the model's theta_max ({m.theta_max:.6g} rad)")
    thr = _finite(_require(doc, "threshold_px", where, "trusted_region."), "trusted_region.threshold_px", where)
    margin = _finite(_require(doc, "margin_rad", where, "trusted_region."), "trusted_region.margin_rad", where)
    if thr <= 0 or margin < 0:
        raise CalibkitError(f"{where}: field 'trusted_region' needs threshold_px > 0 and margin_rad >= 0 "
                            f"(got {thr:g}, {margin:g})")
    method = doc.get("method", "")
    per = doc.get("polygon_points_per_sector", trusted.POLYGON_POINTS_PER_SECTOR)
    if not (_number(per) and per == int(per) and 1 <= per <= 1000):
        raise CalibkitError(f"{where}: field 'trusted_region.polygon_points_per_sector' must be an integer 1..1000")
    r = trusted.make_region(m, lo, hi, thr, margin, method if isinstance(method, str) else str(method), int(per))
    for key in ("fov_deg", "cone_deg"):
        if key in doc:
            got = _finite(doc[key], f"trusted_region.{key}", where)
            if not math.isclose(got, getattr(r, key), rel_tol=DERIVED_RTOL, abs_tol=1e-9):
                raise CalibkitError(f"{where}: field 'trusted_region.{key}' is {got:.9g} but its sectors give "
                                    f"{getattr(r, key):.9g}")
    for key, want in (("polygon_px", r.polygon), ("inner_polygon_px", r.inner_polygon)):
        got = doc.get(key)
        if got is None and want is None:
            continue
        try:
            arr = np.array(got, dtype=np.float64)
        except (TypeError, ValueError):
            arr = None
        if arr is None or want is None or arr.shape != want.shape or not np.all(np.abs(arr - want) <= POLYGON_SLACK_PX):
            raise CalibkitError(f"{where}: field 'trusted_region.{key}' is not the polygon its sectors draw through "
                                "this model (edited, or from another model?)")
    return r


def _require(doc, key, where, prefix=""):
    if key not in doc:
        raise CalibkitError(f"{where}: missing field {prefix + key!r}")
    return doc[key]


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _finite_list(v, n, key, where):
    if not isinstance(v, list) or len(v) != n or not all(_number(x) for x in v):
        raise CalibkitError(f"{where}: field {key!r} must be a list of {n} numbers")
    a = np.array(v, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise CalibkitError(f"{where}: field {key!r} contains NaN or infinity")
    return a


def _finite(v, key, where) -> float:
    return float(_finite_list([v], 1, key, where)[0]) if _number(v) else _finite_list(v, 1, key, where)[0]


# How far a file's stored derived fields may be from what its params give: float64
# rounding of a JSON round trip is ~1e-15 relative; these leave room for another
# platform's libm and nothing more.
DERIVED_RTOL = 1e-9
INVERSE_ERROR_SLACK_PX = 1e-6


def _object(doc, key, where):
    v = doc.get(key)
    if v is not None and not isinstance(v, dict):
        raise CalibkitError(f"{where}: field {key!r} must be an object, not {type(v).__name__}")
    return v or {}


def model_from_dict(doc: dict, where="model") -> CameraModel:
    """Validate a JSON document and build the model; CalibkitError says what is wrong.

    The derived fields (field_of_view, inverse.max_error_px) are recomputed from
    params and image_size and must agree with the stored ones, and the stored
    inverse must hold to its stated error: a file that describes two lenses is
    refused, naming the field (README, "The model file")."""
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CalibkitError(f"{where}: not a calibkit model file (format is not {FORMAT!r})")
    ver = _require(doc, "version", where)
    if isinstance(ver, bool) or ver != VERSION:
        raise CalibkitError(f"{where}: model file version {ver!r} unknown (this calibkit reads version {VERSION})")
    lensmodel = _require(doc, "lensmodel", where)
    try:
        order = layout.order_of(lensmodel)
    except ValueError as e:
        raise CalibkitError(f"{where}: {e}") from None
    if "order" in doc and doc["order"] != order:
        raise CalibkitError(f"{where}: field 'order' is {doc['order']!r} but lensmodel {lensmodel!r} has order {order}")
    n = layout.n_model_params(lensmodel)
    params = _finite_list(_require(doc, "params", where), n, "params", where)
    size = _require(doc, "image_size", where)
    why = image_size_problem(size) if isinstance(size, list) else "not a list"
    if why:
        raise CalibkitError(f"{where}: field 'image_size' must be [width, height], two positive integers: "
                            f"{why}")
    size = (int(size[0]), int(size[1]))
    stdev = doc.get("params_stdev")
    if stdev is not None:
        stdev = _finite_list(stdev, n, "params_stdev", where)
        if np.any(stdev < 0):
            k = int(np.argmax(stdev < 0))
            raise CalibkitError(f"{where}: field 'params_stdev' has {stdev[k]:g} for {layout.model_params_info(lensmodel)[k]}: "
                                "a standard deviation is >= 0")
    provenance = _object(doc, "provenance", where)
    try:
        ocam_np.check_params(params, order)
        rho_max, theta_max = ocam_np.valid_region(params, order, size)
    except ValueError as e:
        raise CalibkitError(f"{where}: {e}") from None
    fov = _require(doc, "field_of_view", where)
    if not isinstance(fov, dict):
        raise CalibkitError(f"{where}: field 'field_of_view' must be an object")
    for key, want in (("theta_max_rad", theta_max), ("rho_max_px", rho_max)):
        got = _finite(_require(fov, key, where, "field_of_view."), f"field_of_view.{key}", where)
        if not math.isclose(got, want, rel_tol=DERIVED_RTOL, abs_tol=1e-12):
            raise CalibkitError(f"{where}: field 'field_of_view.{key}' is {got:.12g} but the params and image "
                                f"size give {want:.12g}: the file does not describe one lens")
    if "fov_deg" in fov:
        got = _finite(fov["fov_deg"], "field_of_view.fov_deg", where)
        if not math.isclose(got, math.degrees(2 * theta_max), rel_tol=DERIVED_RTOL):
            raise CalibkitError(f"{where}: field 'field_of_view.fov_deg' is {got:.9g} but the params give "
                                f"{math.degrees(2 * theta_max):.9g}")
    inv = _require(doc, "inverse", where)
    coef = inv.get("coefficients") if isinstance(inv, dict) else None
    if not isinstance(coef, list) or len(coef) < 2:
        raise CalibkitError(f"{where}: field 'inverse.coefficients' must be a list of numbers")
    coef = _finite_list(coef, len(coef), "inverse.coefficients", where)
    err = _finite(_require(inv, "max_error_px", where, "inverse."), "inverse.max_error_px", where)
    actual = ocam_np.inverse_error_px(params, order, rho_max, theta_max, coef)
    if abs(actual - err) > INVERSE_ERROR_SLACK_PX + 1e-3 * err:
        raise CalibkitError(f"{where}: field 'inverse.max_error_px' says {err:.3g} px but the stored inverse is "
                            f"{actual:.3g} px off the params' exact projection: the inverse does not belong to "
                            "these params (the file was edited or damaged: calibrate again, or export it again "
                            "from the model it came from)")
    if err > FAST_PATH_CONTRACT_PX:  # honest about itself but outside the contract: fitted again, or refused
        coef, err = ocam_np.fit_inverse(params, order, rho_max, theta_max)
        provenance = {**provenance, "inverse_refitted": f"on reading: the file's inverse was {actual:.3g} px off "
                                                        "the exact projection"}
    m = CameraModel(lensmodel, params, size, rho_max, theta_max, coef, err, stdev, dict(provenance))
    check_fast_path(m, where)
    if doc.get("trusted_region") is not None:  # files before it have none: the region is unknown, not invented
        m = m.with_trusted(trusted_from_dict(doc["trusted_region"], m, where))
    return m


FAST_PATH_CONTRACT_PX = 0.01  # README, "The OCam model": the fast path's worst error, px


def check_fast_path(m: CameraModel, where):
    """Refuse a model whose fast path (the inverse polynomial world2cam uses) is beyond the
    contract even fitted again: undistort, laser and ceiling would be that far off."""
    if not m.fast_error_px <= FAST_PATH_CONTRACT_PX:
        cx, cy = (float(v) for v in m.center)
        w, h = m.image_size
        raise CalibkitError(f"{where}: its fast path (inverse polynomial) is {m.fast_error_px:.3g} px off the exact "
                            f"projection over the valid region, beyond the {FAST_PATH_CONTRACT_PX:g} px contract "
                            f"(centre ({cx:.1f}, {cy:.1f}) px in a {w}x{h} image)")


def model_text(m: CameraModel) -> str:
    """The calibkit JSON file of a model, as save_model writes it."""
    return json.dumps(model_to_dict(m), indent=2) + "\n"


def save_model(m: CameraModel, path) -> Path:
    """Write calibkit JSON atomically."""
    return atomic.write_text(path, model_text(m))


# ---- OCamCalib calib_results.txt -------------------------------------------------

def _ocam_invpol(m: CameraModel, target_px=OCAM_INVPOL_TARGET_PX):
    """OCamCalib's inverse polynomial rho(theta'), theta' = theta - pi/2, ascending (as its
    file lists it and its C world2cam evaluates it), and its worst error, px.

    The degree grows until the worst pixel error (the radial error times the affine's
    largest gain) over [0, theta_max] is below ``target_px``."""
    th = np.linspace(0.0, m.theta_max, 4001)
    rho = ocam_np.exact_rho(m.params, m.order, th, m.rho_max)
    gain = ocam_np.affine_gain(m.params, m.order)
    best = None
    for deg in range(4, 31):
        c = np.polynomial.polynomial.polyfit(th - math.pi / 2, rho, deg)
        err = gain * float(np.max(np.abs(np.polynomial.polynomial.polyval(th - math.pi / 2, c) - rho)))
        if best is None or err < best[1]:
            best = (c, err)
        if err < target_px:
            break
    return best


def to_ocamcalib_text(m: CameraModel) -> str:
    """calib_results.txt as OCamCalib v3.0 writes it: 0-based (row, column) centre. CalibkitError
    for a model with a sensor field (lens.field), which the format cannot hold."""
    if m.field_shape is not None:
        raise CalibkitError(f"a {m.lensmodel} model has a sensor field, which OCamCalib's calib_results.txt cannot "
                            "hold: export it to mrcal's or OpenCV's format instead")
    ss = 0.0 - layout.poly_coefficients(m.params, m.order)  # not -g: no "-0" for the fixed a1
    cx, cy = layout.centre(m.params, m.order)
    c, d, e = layout.cde(m.params, m.order)
    invpol, _ = _ocam_invpol(m)
    w, h = m.image_size
    f = lambda a: " ".join(f"{v:.15e}" for v in a)  # noqa: E731
    ss_h, inv_h, ctr_h, aff_h, size_h = OCAM_HEADERS
    return (f"{ss_h}\n\n{len(ss)} {f(ss)} \n\n"
            f"{inv_h}\n\n{len(invpol)} {f(invpol)} \n\n"
            f"{ctr_h}\n\n{cy:.17g} {cx:.17g}\n\n"
            f"{aff_h}\n\n{c:.17g} {d:.17g} {e:.17g}\n\n"
            f"{size_h}\n\n{h} {w}\n\n" + _ocam_trusted_comment(m))


def _ocam_trusted_comment(m: CameraModel) -> str:
    """Comment lines after the last field (OCamCalib's readers stop at the image size; calibkit's
    skips '#' lines) stating the region the model is trusted over; the file has no field for it,
    so calibkit does not read it back (an imported file's trusted region is unknown)."""
    if m.trusted is None:
        return ""
    r = m.trusted
    return (f"#calibkit trusted region (not read back by any tool): field of view {r.fov_deg:.1f} deg "
            f"(cone trusted in every direction {r.cone_deg:.1f} deg); beyond it the polynomial is extrapolated "
            f"out to {m.fov_deg:.1f} deg\n"
            f"#theta_max_deg per azimuth sector of {360 / r.n_sectors:g} deg from the camera x axis (toward y): "
            + " ".join("-" if not np.isfinite(t) else f"{math.degrees(t):.1f}" for t in r.theta_hi) + "\n")


def from_ocamcalib_text(text: str, where="calib_results.txt") -> CameraModel:
    rows = []
    old_writer = OLD_CALIBKIT_CENTRE_HEADER in text
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            rows.append([float(t) for t in line.split()])
        except ValueError:
            raise CalibkitError(f"{where}: line {line[:40]!r} is not numbers (OCamCalib calib_results.txt)") from None
    if len(rows) != 5:
        raise CalibkitError(f"{where}: expected 5 data lines (ss, invpol, centre, affine, size), found {len(rows)}")
    ss_line, _inv, ctr, aff, size = rows
    if not all(math.isfinite(v) for r in rows for v in r):
        raise CalibkitError(f"{where}: contains NaN or infinity")
    n = int(ss_line[0]) if ss_line and ss_line[0] == int(ss_line[0]) else 0
    if n < 3 or len(ss_line) != n + 1 or len(ctr) != 2 or len(aff) != 3 or len(size) != 2:
        raise CalibkitError(f"{where}: malformed OCamCalib file (line lengths do not match the format)")
    ss = np.array(ss_line[1:])
    order = n - 1
    if order not in layout.ORDERS:
        raise CalibkitError(f"{where}: polynomial order {order} unsupported (2..6)")
    if abs(ss[1]) > 1e-9 * max(1.0, abs(ss[0])):
        raise CalibkitError(f"{where}: ss[1] = {ss[1]:g}; the OCam model needs a1 = 0")
    g = -ss
    row, col = ctr
    c, d, e = aff
    h, w = size
    why = image_size_problem((w, h))
    if why:
        raise CalibkitError(f"{where}: image size {h:g} x {w:g} (height, width) is not two positive integers: {why}")
    prov = {"imported_from": "OCamCalib calib_results.txt", "source": where,
            "centre_convention": "0-based (row, column), as OCamCalib v3.0 writes it"}
    if old_writer:  # calibkit < 0.2 added one to the centre: undo it
        row, col = row - 1, col - 1
        prov["centre_convention"] = "1-based (written by calibkit < 0.2), converted to 0-based"
    params = layout.pack(layout.poly_of_coefficients(g), (col, row), (c, d, e))
    try:
        m = make_model(layout.lensmodel_name(order), params, (int(w), int(h)), provenance=prov)
    except ValueError as e:
        raise CalibkitError(f"{where}: {e}") from None
    check_fast_path(m, where)
    return m


def save_ocamcalib(m: CameraModel, path) -> Path:
    return atomic.write_text(path, to_ocamcalib_text(m))


def load_model(path) -> CameraModel:
    """Read a calibkit JSON or an OCamCalib calib_results.txt, told apart by content."""
    path = Path(path)
    text = atomic.read_user_text(path, "model file")  # a regular file of sane size; a BOM is dropped
    if text.lstrip().startswith("{"):
        return model_from_dict(atomic.loads_user_json(text, str(path), "calibkit model file"), str(path))
    if "ocam_model" in text or text.lstrip().startswith("#polynomial"):
        return from_ocamcalib_text(text, str(path))
    raise CalibkitError(f"{path}: neither a calibkit model (JSON) nor an OCamCalib calib_results.txt")
