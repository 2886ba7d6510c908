"""Ceiling height from a laser dot: find the dot of a laser pointer mounted beside an
upward-looking fisheye camera and triangulate the ceiling's height above the camera.

Geometry (camera frame as everywhere in calibkit: x right, y down, z forward, and here
the optical axis points up at the ceiling; metres, radians inside): the beam of the
rig (calibkit.laser.rig) meets the ceiling, the plane z = H of a level camera, at
the dot. As H runs over ``heights`` (0.8 .. 8 m) the dot's image traces a short curve
(calibkit.laser.curve); only blobs within ``band_px`` of that curve are candidates,
and the height is the triangulation of the dot's ray against the beam line with its
1-sigma uncertainty (calibkit.laser.triangulate).

Detection (:func:`find_dot`, a region of interest around the curve only): every spot that
adds light near the curve, of any size and any appearance (a red-excess peak, a core
clipped to white), is measured and judged by evidence, never by its size
(calibkit.laser.spots): on the curve at a height in the range, the laser's colour in its
unclipped light (a white core: in its halo), compact. One spot left is the dot, its centre
refined (calibkit.laser.centre). Two left that nothing separates: "ambiguous", no height.
With a laser-off photo of the same pose (``off``) the search runs on the difference.
Photos together (:func:`find_dots`): for a level ceiling the dot stays at nearly the same
pixel while glints move with the robot, so a photo's ambiguity is settled by the pixel the
other photos agree on. The calibration of the rig from shots at known heights is in
calibkit.laser.rigfit.
"""

import math
import time
from dataclasses import replace

import numpy as np

from ..errors import CalibkitError
from ..images import read_image
from ..lens import ocam_np
from ..lens.files import load_model
from ..lens.model import decimate, decimation_factor, full_px
from .centre import JPEG_BLOCKINESS, SAT, centre_sigma_px, centroid_noise, jpeg_blockiness, refine_centre
from .curve import HEIGHTS_M, curve_distance, laser_curve, model_band_sigma, px_per_rad
from .dot import Candidate, DotResult, as_bgr8, noise_sigma
from .rig import LaserRig, load_rig
from .triangulate import height_sigma, triangulate
from .spots import spots, verdict

__all__ = ["find_dot", "find_dots", "DotResult", "Candidate", "LaserRig", "triangulate", "height_sigma", "laser_curve",
           "HEIGHTS_M", "result_doc", "height_from_files"]

BAND_PX = 4.0  # half-width of the search band about the curve, px (plus 3 sigma of the model and the rig)
OUTER_BAND_PX = 15.0  # spots up to here are measured and reported (as off the curve), never chosen
ROI_MARGIN_PX = 40  # region of interest: the curve's bounding box plus a spot's window
SAME_SPOT_PX = 3.0  # two credible spots closer than this are one (a core and its halo measured twice)
# photos together: a level ceiling keeps the dot within a pixel or two (the robot's tilt on a floor of +-0.3 deg
# moves it by ~ f 0.005 rad = 2.5 px at 500 px / rad); glints move with the robot by tens of pixels
AGREE_PX = 3.0
WHITE_FLOOR_PX = 0.15  # a clipped core's centroid: its edge quantised at the clip level (0.29 px / sqrt(edge px))
# a lopsided core's axis lies somewhere among its level sets' centres, up to the drift D either side of the
# plateau's: uniform over 2 D has sigma 2 D / sqrt(12) = 0.58 D per direction, about half of it per axis
LOPSIDED_GAIN = 0.5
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
    return ocam_np.cam2world(np.asarray(model.params), model.order, np.asarray(q, float).reshape(-1, 2),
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


def _judged(roi, qc, off, band, sigma_n, model, rig, heights, jpeg):
    """Every spot near the curve, measured and judged: [(Candidate, centre context or None)],
    credible first (strongest red evidence first)."""
    outer = max(OUTER_BAND_PX, band + 5.0)
    qroi = qc - np.array(off)
    out = []
    for f, ctx in spots(roi, qroi, outer + 3.0, sigma_n, jpeg=jpeg):
        q = np.array(f["centre"]) + np.array(off, float)
        if ctx is not None and not verdict(f, 0.0, 1.0, 1.0, (0.0, 2.0)):  # worth the finer centre
            rx, ry = refine_centre(ctx)
            q = np.array([rx + off[0], ry + off[1]])
        dist = float(curve_distance(qc, q[None])[0][0])
        if dist > outer:
            continue
        hq = _beam_height(model, rig, q)
        why = verdict(f, dist, band, hq, heights)
        feats = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in f.items() if k != "centre"}
        c = Candidate([float(q[0]), float(q[1])], round(dist, 3), hq, float(f["red_snr"]), not why, why, feats)
        out.append((c, ctx))
    out.sort(key=lambda t: (not t[0].credible, -t[0].score))
    return out


def _white_sigma(f):
    """The 1-sigma (px per axis) of a clipped core's centre: its noise (the plateau's edge
    measured again under noise draws, calibkit.laser.centre.core_centre), WHITE_FLOOR_PX and
    LOPSIDED_GAIN x its lopsidedness (the drift of its level sets' centres), in quadrature."""
    return float(math.sqrt(WHITE_FLOOR_PX ** 2 + (f.get("core_noise_px") or 0.0) ** 2
                           + (LOPSIDED_GAIN * (f.get("core_lopsided_px") or 0.0)) ** 2))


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


def _decimated(img, model, rig, k, band_px, heights, t0, near_px=None) -> DotResult:
    """find_dot on the image decimated by k (INTER_AREA) with the model scaled to match (the
    dot's size in pixels scales with the resolution; the windows and gates are in pixels):
    the centre, its sigma and the candidates mapped back to the full image, and the height
    and its sigma from the full model."""
    small, sm = decimate(img, model, k)
    near = None if near_px is None else [(float(v) + 0.5) / k - 0.5 for v in near_px]
    r = find_dot(small, sm, rig, band_px=None if band_px is None else band_px / k, heights=heights, near_px=near)
    cands = [replace(c, px=[float(v) for v in full_px(c.px, k)], dist_px=round(c.dist_px * k, 3))
             for c in r.candidates]
    note = f"searched decimated {k}x ({small.shape[1]}x{small.shape[0]} px)"
    if not r.ok:
        return replace(r, reason=f"{r.reason}; {note}", candidates=cands, seconds=time.perf_counter() - t0)
    q = full_px(r.dot_px, k)
    sigma_px = r.sigma_px * k
    sigma_m, parts = height_sigma(model, rig, q, sigma_px)
    px_keys = ("noise_px", "fit_px", "lopsided_px")
    parts = {**r.sigma_parts, **parts, **{key: (None if r.sigma_parts.get(key) is None
                                               else round(r.sigma_parts[key] * k, 4)) for key in px_keys},
             "decimated_by": k}
    hh, miss, _, _ = triangulate(_rays(model, q[None]), rig.origin, rig.direction)
    return replace(r, dot_px=[round(float(v), 4) for v in q], height_m=float(hh[0]), sigma_m=float(sigma_m),
                   sigma_px=sigma_px, sigma_parts=parts, miss_m=float(miss[0]), candidates=cands,
                   seconds=time.perf_counter() - t0)


def find_dot(image_bgr, model, rig: LaserRig | None = None, *, band_px=None, heights=HEIGHTS_M, off=None,
             near_px=None) -> DotResult:
    """Find the laser dot near its curve in a BGR image and triangulate the height.

    image_bgr : (H, W, 3) uint8 (or uint16) BGR at the model's image size (else
    CalibkitError, as for a grey image). band_px : half-width of the search band, px
    (None: BAND_PX plus 3 sigma of the model's projection at the curve and of the rig's
    calibrated direction, in pixels). heights : the range searched, m above the camera
    (a level camera: the ceiling is the plane z = H of the camera frame).
    off : the laser-off photo of the same pose (BGR, same size): the search runs on their
    difference. near_px : (x, y) keep only a dot within AGREE_PX of it (see :func:`find_dots`).
    Returns a :class:`DotResult`; ok False with the reason when no credible dot is found, or
    two that nothing separates ("ambiguous").
    An image larger than MAX_SIDE_PX a side is searched decimated by an integer factor (the
    model scaled to match, :func:`calibkit.lens.model.decimate`); pixels are given in the
    full image and the height is triangulated with the full model.
    """
    t0 = time.perf_counter()
    rig = LaserRig() if rig is None else rig
    img = as_bgr8(image_bgr, model)
    if off is not None:
        img = _difference(img, as_bgr8(off, model))
    k = decimation_factor(model.image_size, MAX_SIDE_PX)
    if k > 1:
        return _decimated(img, model, rig, k, band_px, heights, t0, near_px)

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
    blocky = jpeg_blockiness(roi, off)
    cands = _judged(roi, qc, off, band, sigma_n, model, rig, heights, blocky > JPEG_BLOCKINESS)
    shown = [c for c, _ in cands[:8]]
    good = [(c, cen) for c, cen in cands if c.credible]
    if near_px is not None:
        good = [(c, cen) for c, cen in good if math.hypot(c.px[0] - near_px[0], c.px[1] - near_px[1]) <= AGREE_PX]
    if not good:
        qroi = qc - np.array(off)
        why = _red_saturated_note(roi, qroi)
        if near_px is not None:
            why += f"; none within {AGREE_PX:g} px of ({near_px[0]:.1f}, {near_px[1]:.1f}), where the other photos see it"
        if not cands:
            return fail("no spot near the laser's curve (laser off, blocked, or outside the image)" + why)
        best = cands[0][0]
        return fail(f"no credible laser dot near its curve; best spot at ({best.px[0]:.1f}, {best.px[1]:.1f}): "
                    f"{best.reject}" + why, shown)
    (c1, cen1) = good[0]
    others = [c for c, _ in good[1:] if math.hypot(c.px[0] - c1.px[0], c.px[1] - c1.px[1]) > SAME_SPOT_PX]
    if others:
        c2 = others[0]
        return fail(f"ambiguous: two red spots on the curve at ({c1.px[0]:.1f}, {c1.px[1]:.1f}) and "
                    f"({c2.px[0]:.1f}, {c2.px[1]:.1f}) (heights {c1.height_m:.2f} and {c2.height_m:.2f} m), "
                    "nothing separates them: give a laser-off photo (--off) or several photos", shown)
    if cen1 is None:  # a clipped core
        noise_px, fit_px = _white_sigma(c1.features), None
        sigma_px = centre_sigma_px(noise_px, 0.0, jpeg=blocky > JPEG_BLOCKINESS)
    else:
        noise_px = centroid_noise(cen1, sigma_n)
        fit_px = cen1.get("fit_sigma")
        sigma_px = centre_sigma_px(noise_px, 0.0, jpeg=blocky > JPEG_BLOCKINESS, clipped=c1.features["clipped_px"] > 0)
    if not math.isfinite(sigma_px):  # the centre is lost under the image's own noise in half the draws
        return fail(f"the spot at ({c1.px[0]:.1f}, {c1.px[1]:.1f}) has the laser's colour on its curve, but its "
                    "centre is not stable under the image's noise: no height to trust", shown)
    sigma_m, parts = height_sigma(model, rig, c1.px, sigma_px)
    parts = {**parts, "noise_px": round(noise_px, 4), "fit_px": None if fit_px is None else round(fit_px, 4),
             "jpeg_blockiness": round(blocky, 3), "lopsided_px": c1.features.get("core_lopsided_px")}
    hh, miss, _, _ = triangulate(_rays(model, np.array([c1.px])), rig.origin, rig.direction)
    conf = float(round(min(1.0, c1.score / 50.0) * (1.0 - 0.5 * (c1.dist_px / band) ** 2), 3))
    return DotResult(True, "", [round(v, 4) for v in c1.px], float(hh[0]), float(sigma_m),
                     max(conf, 0.01), sigma_px, parts, float(miss[0]), shown, time.perf_counter() - t0)


def _difference(on, off):
    """The laser-on photo minus the laser-off photo of the same pose, on a flat grey of 128
    (the light only the laser adds; whatever both photos hold cancels); where the on photo
    clips in every channel and the off photo does not, the difference clips too (the laser's
    clipped core); where both clip, nothing the laser adds can be seen: grey."""
    d = np.clip(on.astype(np.int16) - off.astype(np.int16) + 128, 0, 255).astype(np.uint8)
    d[np.all(on >= SAT, axis=2) & ~np.all(off >= SAT, axis=2)] = 255
    return d


def find_dots(images, model, rig: LaserRig | None = None, *, band_px=None, heights=HEIGHTS_M, offs=None) -> list:
    """find_dot on every image (BGR arrays) of one ceiling seen from a level camera, the photos'
    agreement used (:func:`agreement`). offs : the laser-off photo of each pose, or None.
    Returns the DotResults in order."""
    offs = [None] * len(images) if offs is None else list(offs)
    rs = [find_dot(im, model, rig, band_px=band_px, heights=heights, off=o) for im, o in zip(images, offs)]
    return settle(rs, lambda k, near: find_dot(images[k], model, rig, band_px=band_px, heights=heights,
                                               off=offs[k], near_px=near))


def agreement(dots):
    """What several photos of one level ceiling say together. For a level ceiling the dot
    stays within AGREE_PX of one pixel from photo to photo (it moves only with the height),
    while a glint, or the beam on a table top, moves with the robot. dots : per photo
    (dot_px or None, [(x, y) of its credible spots], ambiguous bool). Returns per photo None
    (keep it as it is), ("settle", px, n): an ambiguous photo's one spot that n other
    photos' dots confirm (find it again near px), or ("unconfirmed", reason): a dot no other
    photo's dot or credible spot lies near. One photo alone: nothing to compare, all None."""
    pts = [None if d is None else np.asarray(d, float) for d, _, _ in dots]
    out = [None] * len(dots)
    if len(dots) < 2:
        return out

    def support(k, q):
        n = 0
        for j, (d, cands, _) in enumerate(dots):
            if j == k:
                continue
            seen = [d] if d is not None else list(cands)
            n += any(math.hypot(*(np.asarray(c, float) - q)) <= AGREE_PX for c in seen)
        return n

    for k, (d, cands, amb) in enumerate(dots):
        if pts[k] is not None and support(k, pts[k]) == 0:
            out[k] = ("unconfirmed", f"unconfirmed: no other photo sees a dot within {AGREE_PX:g} px of "
                                     f"({pts[k][0]:.1f}, {pts[k][1]:.1f}), where a level ceiling keeps it; "
                                     "a glint or the beam on something below the ceiling")
        elif amb:
            backed = [(support(k, np.asarray(c, float)), c) for c in cands]
            backed = sorted(((n, c) for n, c in backed if n >= 1), key=lambda t: -t[0])
            # the dot is at its pixel in every photo whose beam meets the ceiling; a glint moves with the robot and
            # meets another photo's spot only where its path happens to bring it back: the spot more than twice as
            # many other photos see as any other is the dot (one photo against one: nothing separates them)
            if len(backed) == 1 or (len(backed) > 1 and backed[0][0] > 2 * backed[1][0]):
                out[k] = ("settle", [float(v) for v in backed[0][1]], backed[0][0])
    return out


def settle(results, again, confirm=True):
    """DotResults of photos of one ceiling after :func:`agreement`: an unconfirmed dot becomes
    ok False with the reason (no height; confirm False: kept, for a caller that gates the
    heights itself); an ambiguous photo takes its spot that other photos confirm,
    again(k, near_px) finding it. Returns the new list."""
    dots = [(r.dot_px if r.ok else None, [c.px for c in r.candidates if c.credible],
             r.reason.startswith("ambiguous")) for r in results]
    out = list(results)
    for k, act in enumerate(agreement(dots)):
        if act is None:
            continue
        r = results[k]
        if act[0] == "unconfirmed":
            if not confirm:
                continue
            out[k] = replace(r, ok=False, reason=act[1], dot_px=None, height_m=None, sigma_m=None, confidence=0.0,
                             sigma_px=None, sigma_parts=None, miss_m=None)
        else:
            got = again(k, act[1])
            if got.ok:
                out[k] = replace(got, reason=f"of the spots on the curve, the one {act[2]} other photo(s) see")
    return out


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
                      band_px=None, *, model=None, rig=None, off_path=None, near_px=None) -> tuple:
    """The laser height of the image file with the model file: (DotResult, its
    :func:`result_doc`). rig_path (a file from `calibkit laser calibrate`) replaces
    baseline_m and tilt_deg. No credible dot is a result (ok False, the reason); bad
    input (unreadable image or model, grey image, an image size other than the
    model's) raises CalibkitError. model, rig: already read (a batch reads them once).
    off_path : the laser-off photo of the same pose (find_dot's off); near_px : find_dot's."""
    model = load_model(model_path) if model is None else model
    if rig is None:
        rig = load_rig(rig_path) if rig_path else LaserRig(baseline_m, tilt_deg)
    image = read_image(image_path)
    off = None if off_path is None else read_image(off_path)
    try:
        r = find_dot(image, model, rig, band_px=band_px, off=off, near_px=near_px)
    except CalibkitError as e:
        raise CalibkitError(f"{image_path}: {e}") from None
    return r, result_doc(r, image_path, model_path, rig, model)
