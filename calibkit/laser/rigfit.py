"""The laser rig's calibration from shots at known ceiling heights.

Each shot's dot is found with the nominal rig (no tilt) in a wider band
(CAL_BAND_PX) and must be unambiguous. The known height H (the ceiling above the
camera centre, camera level) puts the dot at P = ray H / ray_z in the camera frame
(metres); the fit minimises the distances of the P to the beam line (scipy
least_squares), each weighted by the lateral uncertainty H sigma_theta that the
dot's pixel uncertainty gives. Fits: 'direction' (origin fixed at (baseline_m, 0, 0),
tilt and side tilt), 'tilt' (the tilt only), 'line' (origin x, y in the camera's
z = 0 plane as well). Shots come as (image, height_m) pairs, or from a CSV file or
``IMAGE=HEIGHT`` strings (:func:`read_shots`).
"""

import csv
import math
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from ..errors import CalibkitError
from ..images import read_image
from ..lens.files import load_model
from ..provenance import now_iso
from .curve import HEIGHTS_M, px_per_rad
from .find import find_dot
from .rig import LaserRig, save_rig
from .triangulate import triangulate

CAL_BAND_PX = 12.0  # calibration shots: a wider band, since the side tilt is not known yet
FITS = ("direction", "tilt", "line")


def _rig_from(x, fit, baseline_m, base_sigma=(0.0, 0.0), calibration=None):
    if fit == "tilt":
        return LaserRig(baseline_m, math.degrees(x[0]), 0.0, None, *base_sigma, calibration=calibration)
    if fit == "direction":
        return LaserRig(baseline_m, math.degrees(x[0]), math.degrees(x[1]), None, *base_sigma,
                        calibration=calibration)
    return LaserRig(float(math.hypot(x[2], x[3])), math.degrees(x[0]), math.degrees(x[1]),
                    (float(x[2]), float(x[3]), 0.0), *base_sigma, calibration=calibration)


def _shot_points(shots, model, baseline_m, heights):
    """The shots' dots on their ceilings: (P (N, 3) m, names, dots [(dot_px, sigma_px, H)],
    lateral 1-sigma of each P, m)."""
    nominal = LaserRig(baseline_m)
    P, names, dots, sig_lat = [], [], [], []
    for i, shot in enumerate(shots):
        try:
            image, H = shot
        except (TypeError, ValueError):
            raise CalibkitError(f"shot {i}: need (image, height_m)") from None
        name = str(image) if not isinstance(image, np.ndarray) else f"shot {i}"
        if not isinstance(image, np.ndarray):
            image = read_image(image)
        try:
            H = float(H)
        except (TypeError, ValueError):
            raise CalibkitError(f"{name}: height {H!r} is not a number") from None
        if not heights[0] <= H <= heights[1]:
            raise CalibkitError(f"{name}: height {H:g} m is outside {heights[0]:g}..{heights[1]:g} m")
        try:
            r = find_dot(image, model, nominal, band_px=CAL_BAND_PX, heights=heights)
        except CalibkitError as e:
            raise CalibkitError(f"{name}: {e}") from None
        if not r.ok:
            raise CalibkitError(f"{name}: no credible laser dot for the calibration ({r.reason})")
        ray = model.cam2world(np.array([r.dot_px]))[0]
        P.append(ray * H / ray[2])
        names.append(name)
        dots.append((r.dot_px, r.sigma_px, H))
        # lateral uncertainty of P from the dot's pixel uncertainty: H sigma_theta
        sig_lat.append(H * r.sigma_px / px_per_rad(model, np.array([r.dot_px, r.dot_px])))
    return np.array(P), names, dots, np.array(sig_lat)


def _beam(x, fit, baseline_m):
    """(origin (3,), unit direction (3,)) of the beam for the fit's parameters x."""
    if fit == "tilt":
        ang, o = (x[0], 0.0), np.array([baseline_m, 0.0, 0.0])
    elif fit == "direction":
        ang, o = (x[0], x[1]), np.array([baseline_m, 0.0, 0.0])
    else:
        ang, o = (x[0], x[1]), np.array([x[2], x[3], 0.0])
    d = np.array([math.tan(ang[0]), math.tan(ang[1]), 1.0])
    return o, d / np.linalg.norm(d)


def calibrate_rig(shots, model, baseline_m=0.22, fit="direction", heights=HEIGHTS_M):
    """Calibrate the laser's direction from shots at known ceiling heights.

    shots : [(image, height_m)], image a BGR array or an image path, height_m the ceiling
    above the camera centre (level camera). fit : 'direction' (default: origin fixed at
    (baseline_m, 0, 0), tilt and side tilt fitted; >= 1 shot, 3 recommended), 'tilt'
    (the tilt only), 'line' (origin x, y in the camera's z = 0 plane as well; >= 2
    shots at heights at least 0.3 m apart). Each shot's dot is found with the nominal rig
    (no tilt) in a wider band (CAL_BAND_PX) and must be unambiguous. The known height
    puts the dot at P = ray H / ray_z; the fit minimises the distances of the P to the
    beam line (scipy least_squares). Returns (LaserRig with tilt_sigma_deg /
    side_tilt_sigma_deg from the fit's covariance (the larger of the a-priori one from
    the dots' pixel uncertainties and the a-posteriori one from the residuals when there
    are more residuals than parameters), residuals: one dict per shot (image, height_m,
    height_fit_m, residual_m, miss_m, dot_px, sigma_px)). CalibkitError on bad input.
    """
    if fit not in FITS:
        raise CalibkitError(f"fit {fit!r} unknown: use one of {', '.join(FITS)}")
    shots = list(shots)
    need = {"tilt": 1, "direction": 1, "line": 2}[fit]
    if len(shots) < need:
        raise CalibkitError(f"fit {fit!r} needs at least {need} shot(s) at known heights, got {len(shots)}")
    P, names, dots, sig_lat = _shot_points(shots, model, baseline_m, heights)
    Hs = P[:, 2]
    if fit == "line" and np.ptp(Hs) < 0.3:
        raise CalibkitError(f"fit 'line' needs heights at least 0.3 m apart (got {Hs.min():g}..{Hs.max():g} m)")
    wts = 1.0 / np.maximum(sig_lat, 1e-6)

    def resid(x):
        o, d = _beam(x, fit, baseline_m)
        v = P - o
        perp = v - (v @ d)[:, None] * d
        return (perp * wts[:, None]).ravel()

    x0 = {"tilt": [0.0], "direction": [0.0, 0.0], "line": [0.0, 0.0, baseline_m, 0.0]}[fit]
    sol = least_squares(resid, x0, method="lm" if 3 * len(P) >= len(x0) else "trf", x_scale="jac")
    J = sol.jac
    k = len(x0)
    dof = 2 * len(P) - k  # each point-line distance has 2 degrees of freedom
    try:
        cov = np.linalg.inv(J.T @ J)  # a priori: residuals weighted by their predicted sigma
    except np.linalg.LinAlgError:
        raise CalibkitError("the shots do not determine the laser's direction (degenerate geometry)") from None
    chi2 = float(np.sum(sol.fun ** 2))
    if dof > 0:
        cov = cov * max(1.0, chi2 / dof)
    sd = np.sqrt(np.diag(cov))
    sig = (math.degrees(sd[0]), math.degrees(sd[1]) if fit != "tilt" else 0.0)
    o, d = _beam(sol.x, fit, baseline_m)
    hfit, miss, _, _ = triangulate(P, o, d)
    res = [{"image": n, "height_m": float(Hk), "height_fit_m": float(hf), "residual_m": float(hf - Hk),
            "miss_m": float(ms), "dot_px": dp[0], "sigma_px": dp[1]}
           for n, Hk, hf, ms, dp in zip(names, Hs, hfit, miss, dots)]
    rms = float(np.sqrt(np.mean([r["residual_m"] ** 2 for r in res])))
    cal = {"date": now_iso(), "fit": fit, "shots": len(res), "height_rms_m": rms,
           "chi2_per_dof": None if dof <= 0 else chi2 / dof, "residuals": res,
           "note": "heights are the ceiling above the camera centre, camera level; the fit minimises the "
                   "distances of the dots' ceiling points to the beam line"}
    rig = _rig_from(sol.x, fit, baseline_m, sig, cal)
    return rig, res


def _read_shots_csv(path):
    from ..atomic import read_user_text
    path = Path(path)
    if not path.exists():
        raise CalibkitError(f"{path}: no such shots file (CSV: image,height_m per line)")
    text = read_user_text(path, "shots file")  # a regular file of sane size; a BOM is dropped
    out, first = [], True
    for n, row in enumerate(csv.reader(text.splitlines()), 1):
        if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
            continue
        if len(row) < 2:
            raise CalibkitError(f"{path}:{n}: need image,height_m")
        img, h = row[0].strip(), row[1].strip()
        try:
            hv = float(h)
        except ValueError:
            if first:
                first = False
                continue  # a header line
            raise CalibkitError(f"{path}:{n}: height {h!r} is not a number") from None
        first = False
        p = Path(img)
        out.append((p if p.is_absolute() else path.parent / p, hv))
    if not out:
        raise CalibkitError(f"{path}: no shots (lines image,height_m)")
    return out


def read_shots(shots):
    """Calibration shots: a CSV file path (lines ``image,height_m``; a header line, blank
    lines and ``#`` comments allowed; image paths relative to the CSV's folder) or a list
    of ``IMAGE=HEIGHT`` strings (or (image, height) pairs). Returns [(path, height_m)]."""
    if isinstance(shots, (str, Path)) and not str(shots).count("="):
        return _read_shots_csv(shots)
    out = []
    for s in ([shots] if isinstance(shots, (str, Path)) else shots):
        if isinstance(s, (tuple, list)) and len(s) == 2:
            out.append((s[0], float(s[1])))
            continue
        img, sep, h = str(s).rpartition("=")
        if not sep or not img:
            raise CalibkitError(f"shot {s!r}: write IMAGE=HEIGHT_M")
        try:
            out.append((Path(img), float(h)))
        except ValueError:
            raise CalibkitError(f"shot {s!r}: height {h!r} is not a number") from None
    return out


def calibrate_from_files(shots, model_path, baseline_m, out_path, fit="direction") -> dict:
    """Fit the laser's direction from shots at known ceiling heights (see :func:`read_shots`
    for the input, :func:`calibrate_rig` for the fit) and write the rig as JSON to
    out_path, atomically. Returns {rig (its to_dict), residuals, height_rms_m,
    rig_path}. Bad input or a shot without a credible dot raises CalibkitError, and
    nothing is written."""
    model = load_model(model_path)
    rig, res = calibrate_rig(read_shots(shots), model, baseline_m, fit)
    path = save_rig(rig, out_path)
    return {"rig": rig.to_dict(), "residuals": res, "height_rms_m": rig.calibration["height_rms_m"],
            "rig_path": str(path)}
