"""The laser dot inside a lamp's glow that saturates the red channel round it.

There no blob can look red: then (and only where the red is saturated round it)
:func:`white_core` measures the one compact, round bump of mean(G, B) on the curve,
placed on the curve at its centroid's position along it. calibkit.laser.find
reports it and refuses it (WHITE_REFUSAL): with R clipped, a red glint's G / R (0.23)
is the laser core's (0.25), their sizes differ by a quarter under the optics' blur,
and on rendered rooms (benchmarks/bench_laser.py, seed 2027, every appearance class)
7 of the 11 bumps it would have accepted were glints where the dot would be (white
balance tinting the glow) or the dot 1.05 px off (the clipped core on the glow's
slope): a dot in a red-saturated glow is not located by a single photo.

Pixels (x = column, y = row), 0-based; ``roi`` is the region about the laser's
curve, ``off`` its top-left pixel in the image.
"""

import math

import cv2
import numpy as np
from skimage.feature import peak_local_max
from skimage.measure import label

from .centre import SAT, centroid
from .curve import curve_distance
from .dot import MIN_AXIS_RATIO, WIN_PX, Candidate, tophat
from .triangulate import triangulate

WHITE_MIN_PEAK = 6.0   # white core in a red-saturated glow: top-hat of mean(G, B) above its surroundings
WHITE_AREA_PX = (6, 100)  # its half-maximum region (a laser core clipped at white; a glint's is smaller)
WHITE_REFUSAL = ("in a red-saturated glow a laser's clipped core and a red glint look alike (R clipped, the same "
                 "G / R) and the core's centre is off by about a pixel on the glow's slope: not a dot to trust")


def _white_bump(roi, qroi, band, sigma_n):
    """The top-hat of mean(G, B) over the region and the one bump of it within band + 3 px
    of the curve (qroi, region pixels), as (t, (y0, x0)); or (None, reason)."""
    J = roi[:, :, :2].astype(np.float32).mean(axis=2)
    t = cv2.GaussianBlur(tophat(J), (0, 0), 1.0)
    thr = max(WHITE_MIN_PEAK, 5.0 * sigma_n / math.sqrt(2))
    peaks = peak_local_max(t, min_distance=3, threshold_abs=thr, exclude_border=False)
    if not len(peaks):
        return None, "no white bump on the curve"
    d, _ = curve_distance(qroi, peaks[:, ::-1].astype(float))
    near = peaks[d <= band + 3.0]
    if len(near) == 0:
        return None, "no white bump on the curve"
    if len(near) > 1:
        return None, f"{len(near)} white bumps on the curve: ambiguous"
    return t, tuple(int(v) for v in near[0])


def _core_centre(roi, t, y0, x0):
    """The bump's half-maximum core checked (compact, round, in a red-saturated glow, an
    unsaturated green and blue ring) and its centroid: (ctx, area, peak) in window
    coordinates, or (None, reason, None)."""
    Hh, Ww = t.shape
    xa, xb, ya, yb = max(x0 - WIN_PX, 0), min(x0 + WIN_PX + 1, Ww), max(y0 - WIN_PX, 0), min(y0 + WIN_PX + 1, Hh)
    tw = t[ya:yb, xa:xb]
    win = roi[ya:yb, xa:xb].astype(np.float32)
    lab = label(tw > 0.5 * tw[y0 - ya, x0 - xa], connectivity=2)
    m = lab == lab[y0 - ya, x0 - xa]
    area = int(m.sum())
    yy, xx = np.mgrid[0:tw.shape[0], 0:tw.shape[1]]
    if m[0, :].any() or m[-1, :].any() or m[:, 0].any() or m[:, -1].any():
        return None, "the white bump is an extended structure", None
    if not WHITE_AREA_PX[0] <= area <= WHITE_AREA_PX[1]:
        return None, f"the white bump's core is {area} px (a laser's: {WHITE_AREA_PX[0]}..{WHITE_AREA_PX[1]})", None
    ev = np.linalg.eigvalsh(np.cov(np.stack([xx[m], yy[m]]).astype(float)) + 1e-9 * np.eye(2))
    if math.sqrt(max(ev[0], 0) / ev[1]) < MIN_AXIS_RATIO:
        return None, "the white bump is elongated", None
    c0 = (float(xx[m].mean()), float(yy[m].mean()))
    rr = np.hypot(xx - c0[0], yy - c0[1])
    ring_all = (rr >= WIN_PX - 4) & (rr <= WIN_PX)
    red_sat = float((win[:, :, 2][(rr >= 5) & (rr <= 9)] >= SAT).mean())
    if red_sat < 0.5:  # where the red can be seen, a dot must look red (the gates of calibkit.laser.dot)
        return None, "not in a red-saturated glow, and not red", None
    ring = ring_all & (np.max(win[:, :, :2], axis=2) < SAT)
    if ring.sum() < 10:
        return None, "no unsaturated green and blue round the white bump", None
    r_eq = math.sqrt(area / math.pi)
    got = centroid(win, ring, c0, r_eq + 2.0)
    if got is None:
        return None, "no signal above the background", None
    ctx = {"win": win, "ring": ring, "c": got[0], "sig_w": r_eq + 2.0, "radius": r_eq + 2, "symmetric": False,
           "excl": None, "offset": (xa, ya)}
    return ctx, area, float(tw[y0 - ya, x0 - xa])


def white_core(roi, qroi, qc, band, sigma_n, off, model, rig, heights):
    """The dot where a lamp's glow saturates the red channel round the laser's curve:
    there the dot cannot look red, only as a small white core on the glow's green and
    blue. Credible only if it is the one compact, round bump of mean(G, B) within the
    band, its ring's G and B unsaturated, and its ray meets the beam within ``heights``.
    qroi, qc : the curve in region and image pixels. Returns the bump as a Candidate
    (which find_dot refuses: WHITE_REFUSAL) or the reason (str) there is none."""
    t, bump = _white_bump(roi, qroi, band, sigma_n)
    if t is None:
        return bump
    y0, x0 = bump
    ctx, area, peak = _core_centre(roi, t, y0, x0)
    if ctx is None:
        return area
    c, (xa, ya) = ctx["c"], ctx["offset"]
    q = np.array([c[0] + xa + off[0], c[1] + ya + off[1]])
    dist, fi = (float(v[0]) for v in curve_distance(qc, q[None]))
    if dist > band:
        return f"the white bump is {dist:.1f} px off the curve (band {band:.1f} px)"
    # a core clipped at white on the glow's slope is biased towards the slope's foot,
    # across the curve as much as along it; the beam fixes the across part: the dot is
    # taken on the curve, at the centre's position along it
    j = min(int(fi), len(qc) - 2)
    q = qc[j] + (fi - j) * (qc[j + 1] - qc[j])
    hh, miss, tt, ss = triangulate(model.cam2world(q[None]), rig.origin, rig.direction)
    if not (np.isfinite(hh[0]) and tt[0] > 0 and ss[0] > 0 and heights[0] <= hh[0] <= heights[1]):
        return "the white bump's ray does not meet the beam within the height range"
    feats = {"peak": round(peak, 2), "area_px": area, "white_core": True}
    return Candidate([float(q[0]), float(q[1])], round(dist, 3), float(hh[0]), 0.0, True, "", feats)
