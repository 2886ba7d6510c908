"""Ceiling height from a laser dot: find the dot of a laser pointer mounted beside an
upward-looking fisheye camera and triangulate the ceiling's height above the camera.

Geometry (camera frame as everywhere in calibkit: x right, y down, z forward, and here
the optical axis points up at the ceiling; metres, radians inside): the beam of the
rig (calibkit.laser.rig) meets the ceiling, the plane z = H of a level camera, at
the dot. As H runs over ``heights`` (0.8 .. 8 m) the dot's image traces a short curve
(calibkit.laser.curve); only blobs within ``band_px`` of that curve are candidates,
and the height is the triangulation of the dot's ray against the beam line with its
1-sigma uncertainty (calibkit.laser.triangulate).

Detection (:func:`find_dot`, a region of interest around the curve only): the white
top-hat of the mean of B, G, R (scikit-image, a disk larger than the dot) finds small
bright blobs, and the white top-hat of the red excess R - max(G, B) red ones (a camera
whose colour correction subtracts red from G and B shows the dot red, its mean below the
ceiling's; its centre is then that of the red excess); each local maximum near the curve is measured and gated
(calibkit.laser.dot) and its centre refined (calibkit.laser.centre). The best
credible blob is the dot, and if a second credible blob scores above AMBIGUOUS_RATIO
of it the result is refused as ambiguous (a wrong dot is worse than none). Where a
lamp's glow saturates the red channel, a colourless core on the curve is reported
and refused (calibkit.laser.whitecore: it cannot be told from a red glint there). The calibration of the rig from shots at known heights
is in calibkit.laser.rigfit.
"""

import math
import time
from dataclasses import replace

import cv2
import numpy as np
from skimage.feature import peak_local_max

from ..errors import CalibkitError
from ..images import read_image
from ..lens import derived
from ..lens.files import load_model
from ..lens.model import decimate, decimation_factor, full_px
from .centre import JPEG_BLOCKINESS, SAT, centre_sigma_px, centroid_noise, jpeg_blockiness, refine_centre
from .curve import HEIGHTS_M, curve_distance, laser_curve, model_band_sigma, px_per_rad
from .dot import (MIN_PEAK, Candidate, DotResult, as_bgr8, confidence, gates, measure,
                  noise_sigma, score, tophat)
from .rig import LaserRig, load_rig
from .triangulate import height_sigma, triangulate
from .whitecore import WHITE_REFUSAL, white_core

__all__ = ["find_dot", "DotResult", "Candidate", "LaserRig", "triangulate", "height_sigma", "laser_curve",
           "HEIGHTS_M", "result_doc", "height_from_files"]

BAND_PX = 4.0  # half-width of the search band about the curve, px (plus 3 sigma of the model and the rig)
OUTER_BAND_PX = 15.0  # blobs up to here are measured and reported (as off the curve), never chosen
ROI_MARGIN_PX = 26  # region of interest: the curve's bounding box plus this
AMBIGUOUS_RATIO = 0.5  # a second credible blob scoring above this fraction of the best: refuse
RED_ONLY_PX = 3.0  # a red-excess peak this close to a white top-hat peak is that blob, measured as white
MAX_SIDE_PX = 1600  # a larger image is searched decimated by an integer factor to at most this a side


def _band(model, rig, heights, qc):
    """The default half-width of the search band, px: BAND_PX plus 3 sigma of the model's
    projection at the curve and of the rig's calibrated direction, in pixels."""
    band = BAND_PX + 3.0 * model_band_sigma(model, rig, heights)
    if rig.tilt_sigma_deg or rig.side_tilt_sigma_deg:
        # a beam direction off by delta (rad) moves the dot by about H delta across a
        # ceiling H away: delta as seen from the camera, f_px delta on the image
        f_px = px_per_rad(model, qc)
        band += 3.0 * f_px * math.radians(math.hypot(rig.tilt_sigma_deg, rig.side_tilt_sigma_deg))
    return band


def _region(img, qc):
    """The region of interest about the curve qc (M, 2): (roi, (xa, ya) its top-left pixel)."""
    h, w = img.shape[:2]
    xa = max(int(math.floor(qc[:, 0].min() - ROI_MARGIN_PX)), 0)
    xb = min(int(math.ceil(qc[:, 0].max() + ROI_MARGIN_PX)) + 1, w)
    ya = max(int(math.floor(qc[:, 1].min() - ROI_MARGIN_PX)), 0)
    yb = min(int(math.ceil(qc[:, 1].max() + ROI_MARGIN_PX)) + 1, h)
    return img[ya:yb, xa:xb], (xa, ya)


def _rays(model, q):
    """Unit rays (N, 3) of pixels q (N, 2) (NaN beyond the valid region): numpy, no jax call on a few points."""
    return derived.cam2world(np.asarray(model.params), model.order, np.asarray(q, float).reshape(-1, 2),
                             model.rho_max)[0]


def _beam_height(model, rig, q):
    """The height (m) the ray of pixel q (2,) gives against the beam, or None when it does
    not meet the beam in front of the camera and the laser."""
    ray = _rays(model, q[None])
    if np.all(np.isfinite(ray)):
        hh, _, tt, ss = triangulate(ray, rig.origin, rig.direction)
        if np.isfinite(hh[0]) and tt[0] > 0 and ss[0] > 0:
            return float(hh[0])
    return None


def _candidate(roi, tI, e, peak_xy, dk, others, qc, off, band, outer, model, rig, heights, kind="white"):
    """One peak of the region measured as a Candidate (with its centre context, or None),
    or None when its centre lies beyond the outer band. kind : 'white' (a peak of the
    white top-hat tI) or 'red' (a peak of the red-excess top-hat, passed as tI)."""
    px_, py = peak_xy
    xa, ya = off
    feats, cen, why = measure(roi, tI, e, int(px_), int(py), others, kind=kind)
    if cen is None:
        q = np.array([px_ + xa, py + ya], float)
        dist = float(dk)
        sc = 0.0
    else:
        q = np.array([cen[0] + xa, cen[1] + ya])
        dist = float(curve_distance(qc, q[None])[0][0])
        if dist > outer:
            return None
        why = gates(feats, dist, band)
        if not why:  # worth the finer centre (symmetric flanks)
            rx, ry = refine_centre(cen[2])
            q = np.array([rx + xa, ry + ya])
            dist = float(curve_distance(qc, q[None])[0][0])
            why = gates(feats, dist, band)
        sc = score(feats, dist, band)
    hq = _beam_height(model, rig, q)
    if not why and (hq is None or not heights[0] <= hq <= heights[1]):
        why = "its ray does not meet the beam within the height range"
    feats = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in feats.items()}
    return Candidate([float(q[0]), float(q[1])], round(dist, 3), hq, round(sc, 2), not why, why, feats), cen


def _peaks(t, thr):
    """Local maxima (row, col) of the top-hat t (lightly smoothed) above thr."""
    return peak_local_max(cv2.GaussianBlur(t, (0, 0), 1.0), min_distance=3, threshold_abs=thr,
                          exclude_border=False)


def _candidates(roi, qc, off, band, sigma_n, model, rig, heights):
    """Every bright or red blob near the curve, measured: [(Candidate, centre context or
    None)], credible first, by score; one per blob (peaks of one blob converge to one
    centroid). Peaks of the white top-hat of the mean of B, G, R, and peaks of the
    red-excess top-hat (R - max(G, B)) that no white peak lies within RED_ONLY_PX of: a
    red dot whose G and B fall below the ceiling lowers the mean."""
    B, G, R = (roi[:, :, k].astype(np.float32) for k in range(3))
    outer = max(OUTER_BAND_PX, band + 5.0)
    tI = tophat((B + G + R) / 3.0)
    e = R - np.maximum(G, B)
    thr = max(MIN_PEAK * 0.75, 5.0 * sigma_n)
    peaks = _peaks(tI, thr)
    tE = tophat(e)
    rpk = _peaks(tE, max(MIN_PEAK * 0.75, 5.0 * math.sqrt(2) * sigma_n))
    if len(rpk) and len(peaks):
        dmin = np.min(np.hypot(*(rpk[:, None, :] - peaks[None, :, :]).transpose(2, 0, 1)), axis=1)
        rpk = rpk[dmin > RED_ONLY_PX]
    qroi = qc - np.array(off)
    white_others = [(int(x), int(y)) for y, x in peaks]
    all_others = white_others + [(int(x), int(y)) for y, x in rpk]
    cands = []
    for kind, pk, tmap, others in (("white", peaks, tI, white_others), ("red", rpk, tE, all_others)):
        if not len(pk):
            continue
        dpk, _ = curve_distance(qroi, pk[:, ::-1].astype(float))
        for (py, px_), dk in zip(pk, dpk):
            if dk > outer + 3:
                continue
            got = _candidate(roi, tmap, e, (px_, py), dk, others, qc, off, band, outer, model, rig, heights, kind)
            if got is not None:
                cands.append(got)
    cands.sort(key=lambda c: (not c[0].credible, -c[0].score))
    uniq = []
    for c in cands:  # peaks of one blob converge to one centroid: keep its best measurement
        if all(math.hypot(c[0].px[0] - u[0].px[0], c[0].px[1] - u[0].px[1]) > 2.0 for u in uniq):
            uniq.append(c)
    return uniq


def _red_saturated_note(roi, qroi):
    """'' or why a dot's colour cannot be seen: the red channel saturated round the curve."""
    # the pixels within 6 px of every 4th point of the curve, looked for in the points' box only
    pts = qroi[::4]
    h, w = roi.shape[:2]
    x0, x1 = max(int(math.floor(pts[:, 0].min() - 6)), 0), min(int(math.ceil(pts[:, 0].max() + 6)) + 1, w)
    y0, y1 = max(int(math.floor(pts[:, 1].min() - 6)), 0), min(int(math.ceil(pts[:, 1].max() + 6)) + 1, h)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    near = np.zeros(yy.shape, bool)
    for part in np.array_split(pts, max(1, len(pts) // 16)):  # a few points at a time: bounded memory
        near |= np.any((xx[None] - part[:, 0, None, None]) ** 2 + (yy[None] - part[:, 1, None, None]) ** 2 <= 36.0,
                       axis=0)
    red_sat = float((roi[y0:y1, x0:x1, 2][near] >= SAT).mean())
    if red_sat > 0.5:
        return (f"; the red channel is saturated over {100 * red_sat:.0f}% of the curve's surroundings "
                "(over-exposed or a lamp's glow): a dot's colour cannot be seen there")
    return ""


def _decimated(img, model, rig, k, band_px, heights, t0) -> DotResult:
    """find_dot on the image decimated by k (INTER_AREA) with the model scaled to match (the
    dot's size in pixels scales with the resolution; the windows and gates are in pixels):
    the centre, its sigma and the candidates mapped back to the full image, and the height
    and its sigma from the full model."""
    small, sm = decimate(img, model, k)
    r = find_dot(small, sm, rig, band_px=None if band_px is None else band_px / k, heights=heights)
    cands = [replace(c, px=[float(v) for v in full_px(c.px, k)], dist_px=round(c.dist_px * k, 3))
             for c in r.candidates]
    note = f"searched decimated {k}x ({small.shape[1]}x{small.shape[0]} px)"
    if not r.ok:
        return replace(r, reason=f"{r.reason}; {note}", candidates=cands, seconds=time.perf_counter() - t0)
    q = full_px(r.dot_px, k)
    sigma_px = r.sigma_px * k
    sigma_m, parts = height_sigma(model, rig, q, sigma_px)
    px_keys = ("noise_px", "fit_px")
    parts = {**r.sigma_parts, **parts, **{key: (None if r.sigma_parts.get(key) is None
                                               else round(r.sigma_parts[key] * k, 4)) for key in px_keys},
             "decimated_by": k}
    hh, miss, _, _ = triangulate(_rays(model, q[None]), rig.origin, rig.direction)
    return replace(r, dot_px=[round(float(v), 4) for v in q], height_m=float(hh[0]), sigma_m=float(sigma_m),
                   sigma_px=sigma_px, sigma_parts=parts, miss_m=float(miss[0]), candidates=cands,
                   seconds=time.perf_counter() - t0)


def find_dot(image_bgr, model, rig: LaserRig | None = None, *, band_px=None, heights=HEIGHTS_M) -> DotResult:
    """Find the laser dot near its curve in a BGR image and triangulate the height.

    image_bgr : (H, W, 3) uint8 (or uint16) BGR at the model's image size (else
    CalibkitError, as for a grey image). band_px : half-width of the search band, px
    (None: BAND_PX plus 3 sigma of the model's projection at the curve and of the rig's
    calibrated direction, in pixels). heights : the range searched, m above the camera
    (a level camera: the ceiling is the plane z = H of the camera frame).
    Returns a :class:`DotResult`; ok False with the reason when no credible dot is found.
    An image larger than MAX_SIDE_PX a side is searched decimated by an integer factor (the
    model scaled to match, :func:`calibkit.lens.model.decimate`); pixels are given in the
    full image and the height is triangulated with the full model.
    """
    t0 = time.perf_counter()
    rig = LaserRig() if rig is None else rig
    img = as_bgr8(image_bgr, model)
    k = decimation_factor(model.image_size, MAX_SIDE_PX)
    if k > 1:
        return _decimated(img, model, rig, k, band_px, heights, t0)

    def fail(reason, cands=()):
        return DotResult(False, reason, candidates=list(cands), seconds=time.perf_counter() - t0)

    _, qc = laser_curve(model, rig, heights)
    if len(qc) < 2:
        return fail("the laser's curve (heights %g..%g m) falls outside the image" % tuple(heights))
    band = _band(model, rig, heights, qc) if band_px is None else float(band_px)
    roi, off = _region(img, qc)
    gray_max = int(roi.max())
    if gray_max < 25:
        return fail(f"the image is black around the laser's curve (brightest grey level {gray_max}): "
                    "under-exposed, or the lens is covered")
    if (np.min(roi, axis=2) >= SAT).mean() > 0.9:
        return fail("the image is saturated around the laser's curve: over-exposed")
    sigma_n = max(noise_sigma(ch, ch >= SAT) for ch in (roi[:, :, k].astype(np.float32) for k in range(3)))
    cands = _candidates(roi, qc, off, band, sigma_n, model, rig, heights)
    shown = [c for c, _ in cands[:8]]
    good = [(c, cen) for c, cen in cands if c.credible]
    if not good:
        qroi = qc - np.array(off)
        why = _red_saturated_note(roi, qroi)
        got = white_core(roi, qroi, qc, band, sigma_n, off, model, rig, heights)
        if isinstance(got, Candidate):  # seen, and refused: see calibkit.laser.whitecore
            c = got
            why += (f"; a colourless core at ({c.px[0]:.1f}, {c.px[1]:.1f}) on the curve is refused: {WHITE_REFUSAL}")
            shown = [replace(c, credible=False, reject=WHITE_REFUSAL), *shown][:8]
        else:
            why += f"; no colourless dot either: {got}"
        if not cands:
            return fail("no bright blob near the laser's curve (laser off, blocked, or outside the image)" + why)
        best = cands[0][0]
        return fail(f"no credible laser dot near its curve; best blob at ({best.px[0]:.1f}, {best.px[1]:.1f}): "
                    f"{best.reject}" + why, shown)
    (c1, cen1) = good[0]
    ratio = good[1][0].score / c1.score if len(good) > 1 and c1.score > 0 else 0.0
    if ratio > AMBIGUOUS_RATIO:
        c2 = good[1][0]
        return fail(f"ambiguous: two dot-like blobs on the laser's curve, at ({c1.px[0]:.1f}, {c1.px[1]:.1f}) "
                    f"and ({c2.px[0]:.1f}, {c2.px[1]:.1f})", shown)
    noise_px = centroid_noise(cen1[2], sigma_n)
    fit_px = cen1[2].get("fit_sigma")
    blocky = jpeg_blockiness(roi, off)
    sigma_px = centre_sigma_px(noise_px, c1.features["asymmetry"], jpeg=blocky > JPEG_BLOCKINESS)
    sigma_m, parts = height_sigma(model, rig, c1.px, sigma_px)
    parts = {**parts, "noise_px": round(noise_px, 4), "fit_px": None if fit_px is None else round(fit_px, 4),
             "jpeg_blockiness": round(blocky, 3)}
    hh, miss, _, _ = triangulate(_rays(model, np.array([c1.px])), rig.origin, rig.direction)
    return DotResult(True, "", [round(v, 4) for v in c1.px], float(hh[0]), float(sigma_m),
                     confidence(c1, ratio, band), sigma_px, parts, float(miss[0]), shown, time.perf_counter() - t0)


# ---- what `calibkit laser IMAGE` reports ----------------------------------------------------------

def result_doc(r: DotResult, image_path, model_path, rig, model) -> dict:
    """The report of one image: ok, reason, height_m, sigma_m, dot_px, confidence, sigma_px,
    sigma_parts, miss_m, image, model, rig, candidates, seconds, conventions, notes."""
    doc = {"ok": r.ok, "reason": r.reason or None, "height_m": r.height_m, "sigma_m": r.sigma_m,
           "dot_px": r.dot_px, "confidence": r.confidence, "sigma_px": r.sigma_px, "sigma_parts": r.sigma_parts,
           "miss_m": r.miss_m, "image": str(image_path), "model": str(model_path),
           "rig": {k: v for k, v in rig.to_dict().items() if k not in ("calibration", "format", "version")},
           "candidates": [{"px": c.px, "dist_px": c.dist_px, "height_m": c.height_m, "score": c.score,
                           "credible": c.credible, "reject": c.reject or None} for c in r.candidates],
           "seconds": r.seconds,
           "conventions": "pixels (x = column, y = row), 0-based; camera frame x right, y down, z up the optical "
                          "axis; height_m = ceiling above the camera centre (level camera); sigma 1-sigma"}
    notes = []
    if r.ok and model.stdev is None:
        notes.append("the model file has no parameter stdev: sigma_m holds no model term")
    elif r.ok:
        notes.append("the model term uses the parameters' standard deviations as a diagonal covariance "
                     "(correlations ignored)")
    doc["notes"] = notes
    return doc


def height_from_files(image_path, model_path, baseline_m=0.22, tilt_deg=0.0, rig_path=None,
                      band_px=None, *, model=None, rig=None) -> tuple:
    """The laser height of the image file with the model file: (DotResult, its
    :func:`result_doc`). rig_path (a file from `calibkit laser calibrate`) replaces
    baseline_m and tilt_deg. No credible dot is a result (ok False, the reason); bad
    input (unreadable image or model, grey image, an image size other than the
    model's) raises CalibkitError. model, rig: already read (a batch reads them once)."""
    model = load_model(model_path) if model is None else model
    if rig is None:
        rig = load_rig(rig_path) if rig_path else LaserRig(baseline_m, tilt_deg)
    image = read_image(image_path)
    try:
        r = find_dot(image, model, rig, band_px=band_px)
    except CalibkitError as e:
        raise CalibkitError(f"{image_path}: {e}") from None
    return r, result_doc(r, image_path, model_path, rig, model)
