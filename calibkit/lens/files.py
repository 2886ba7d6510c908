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

import datetime
import json
import math
from pathlib import Path

import numpy as np

from .. import atomic
from ..errors import CalibkitError
from . import ocam
from .model import CameraModel, make_model, monotonic_limit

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


def calibkit_version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("calibkit")
    except PackageNotFoundError:
        return "0+unknown"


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
    }


def _require(doc, key, where):
    if key not in doc:
        raise CalibkitError(f"{where}: missing field {key!r}")
    return doc[key]


def _finite_list(v, n, key, where):
    if not isinstance(v, list) or len(v) != n or not all(isinstance(x, (int, float)) for x in v):
        raise CalibkitError(f"{where}: field {key!r} must be a list of {n} numbers")
    a = np.array(v, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise CalibkitError(f"{where}: field {key!r} contains NaN or infinity")
    return a


def model_from_dict(doc: dict, where="model") -> CameraModel:
    """Validate a JSON document and build the model; CalibkitError says what is wrong."""
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CalibkitError(f"{where}: not a calibkit model file (format is not {FORMAT!r})")
    ver = _require(doc, "version", where)
    if ver != VERSION:
        raise CalibkitError(f"{where}: model file version {ver!r} unknown (this calibkit reads version {VERSION})")
    lensmodel = _require(doc, "lensmodel", where)
    try:
        order = ocam.order_of(str(lensmodel))
    except ValueError as e:
        raise CalibkitError(f"{where}: {e}") from None
    params = _finite_list(_require(doc, "params", where), ocam.n_params(order), "params", where)
    size = _finite_list(_require(doc, "image_size", where), 2, "image_size", where)
    fov = _require(doc, "field_of_view", where)
    if not isinstance(fov, dict):
        raise CalibkitError(f"{where}: field 'field_of_view' must be an object")
    theta_max = float(_finite_list([_require(fov, "theta_max_rad", where)], 1, "theta_max_rad", where)[0])
    rho_max = float(_finite_list([_require(fov, "rho_max_px", where)], 1, "rho_max_px", where)[0])
    inv = _require(doc, "inverse", where)
    coef = _require(inv, "coefficients", where) if isinstance(inv, dict) else None
    if not isinstance(coef, list) or len(coef) < 2:
        raise CalibkitError(f"{where}: field 'inverse.coefficients' must be a list of numbers")
    coef = _finite_list(coef, len(coef), "inverse.coefficients", where)
    err = float(_finite_list([_require(inv, "max_error_px", where)], 1, "max_error_px", where)[0])
    stdev = doc.get("params_stdev")
    if stdev is not None:
        stdev = _finite_list(stdev, ocam.n_params(order), "params_stdev", where)
    if params[0] <= 0:
        raise CalibkitError(f"{where}: a0 = {params[0]:g} must be > 0 (calibkit's z points forward)")
    if not (0 < theta_max < math.pi) or rho_max <= 0:
        raise CalibkitError(f"{where}: field of view theta_max={theta_max:g} rad, rho_max={rho_max:g} px is not valid")
    if monotonic_limit(params, order, rho_max) < rho_max:
        raise CalibkitError(f"{where}: the mapping is not monotonic inside the stated field of view "
                            f"({math.degrees(2 * theta_max):.1f} deg)")
    return CameraModel(lensmodel, params, (int(size[0]), int(size[1])), rho_max, theta_max, coef, err,
                       stdev, dict(doc.get("provenance") or {}))


def save_model(m: CameraModel, path) -> Path:
    """Write calibkit JSON atomically."""
    return atomic.write_json(path, model_to_dict(m))


# ---- OCamCalib calib_results.txt -------------------------------------------------

def _ocam_invpol(m: CameraModel, target_px=OCAM_INVPOL_TARGET_PX):
    """OCamCalib's inverse polynomial rho(theta'), theta' = theta - pi/2, ascending (as its
    file lists it and its C world2cam evaluates it), and its worst error, px.

    The degree grows until the worst pixel error (the radial error times the affine's
    largest gain) over [0, theta_max] is below ``target_px``."""
    from .model import _exact_rho, affine_gain
    th = np.linspace(0.0, m.theta_max, 4001)
    rho = _exact_rho(m.params, m.order, th, m.rho_max)
    gain = affine_gain(m.params, m.order)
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
    """calib_results.txt as OCamCalib v3.0 writes it: 0-based (row, column) centre."""
    o = m.order
    g = np.concatenate([[m.params[0], 0.0], m.params[1:o]])
    ss = 0.0 - g  # not -g: no "-0" for the fixed a1
    cx, cy, c, d, e = m.params[o:o + 5]
    invpol, _ = _ocam_invpol(m)
    w, h = m.image_size
    f = lambda a: " ".join(f"{v:.15e}" for v in a)  # noqa: E731
    ss_h, inv_h, ctr_h, aff_h, size_h = OCAM_HEADERS
    return (f"{ss_h}\n\n{len(ss)} {f(ss)} \n\n"
            f"{inv_h}\n\n{len(invpol)} {f(invpol)} \n\n"
            f"{ctr_h}\n\n{cy:.17g} {cx:.17g}\n\n"
            f"{aff_h}\n\n{c:.17g} {d:.17g} {e:.17g}\n\n"
            f"{size_h}\n\n{h} {w}\n\n")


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
    if order not in ocam.ORDERS:
        raise CalibkitError(f"{where}: polynomial order {order} unsupported (2..6)")
    if abs(ss[1]) > 1e-9 * max(1.0, abs(ss[0])):
        raise CalibkitError(f"{where}: ss[1] = {ss[1]:g}; the OCam model needs a1 = 0")
    g = -ss
    row, col = ctr
    c, d, e = aff
    h, w = size
    if h != int(h) or w != int(w) or h < 1 or w < 1:
        raise CalibkitError(f"{where}: image size {h:g} x {w:g} (height, width) is not two positive integers")
    prov = {"imported_from": "OCamCalib calib_results.txt", "source": where,
            "centre_convention": "0-based (row, column), as OCamCalib v3.0 writes it"}
    if old_writer:  # calibkit < 0.2 added one to the centre: undo it
        row, col = row - 1, col - 1
        prov["centre_convention"] = "1-based (written by calibkit < 0.2), converted to 0-based"
    params = np.concatenate([[g[0]], g[2:], [col, row, c, d, e]])
    try:
        return make_model(ocam.lensmodel_name(order), params, (int(w), int(h)), provenance=prov)
    except ValueError as e:
        raise CalibkitError(f"{where}: {e}") from None


def save_ocamcalib(m: CameraModel, path) -> Path:
    return atomic.write_text(path, to_ocamcalib_text(m))


def load_model(path) -> CameraModel:
    """Read a calibkit JSON or an OCamCalib calib_results.txt, told apart by content."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise CalibkitError(f"{path}: no such model file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise CalibkitError(f"{path}: cannot read model file ({e.__class__.__name__})") from None
    if text.lstrip().startswith("{"):
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as e:
            raise CalibkitError(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from None
        return model_from_dict(doc, str(path))
    if "ocam_model" in text or text.lstrip().startswith("#polynomial"):
        return from_ocamcalib_text(text, str(path))
    raise CalibkitError(f"{path}: neither a calibkit model (JSON) nor an OCamCalib calib_results.txt")


def now_iso() -> str:
    return datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat()
