"""The ceiling region: the bright area round the zenith that the walls' edges bound.

A flood from the zenith pixel over unsaturated pixels above a low threshold (between
Otsu's classes), stopped by Canny's stronger edges (so a wall lit as brightly as the
ceiling stays out), with the lamps (saturated holes it encloses) filled in.
Saturated areas it does not enclose (windows up to the ceiling line, lamps cut by the
image border) stay outside. Masks are (h, w) bool over the image's pixels.
"""

import math

import cv2
import numpy as np
from skimage.filters import threshold_otsu

from .canny import lerp, ranks
from .edges import SATURATED, smoothed_gradient

REGION_LEVEL = 0.15         # the region's threshold, from the darker Otsu class's mean towards the brighter's
BARRIER_FRACTION = 0.06    # a barrier edge's gradient (grey/px) at least this times the ceiling-rest contrast
MIN_CONTRAST = 12.0        # grey levels between the ceiling and the rest, else "no ceiling region"


def _zenith_discs(geo, shape):
    """Per model: the pixels (flat indices) within 0.3 min(w, h) of the zenith pixel in order
    of distance, and for each disc radius 4, 8, ... px the number of them in that disc."""
    got = geo.derived.get("zenith_discs")
    if got is None:
        h, w = shape
        zx, zy = geo.zenith_px
        yy, xx = np.ogrid[0:h, 0:w]
        r2 = ((xx - zx) ** 2 + (yy - zy) ** 2).ravel()
        rads = np.arange(4.0, 0.3 * min(w, h), 4.0)
        near = np.flatnonzero(r2 <= rads[-1] ** 2) if len(rads) else np.zeros(0, np.intp)
        order = near[np.argsort(r2[near], kind="stable")]
        sizes = np.searchsorted(r2[order], rads * rads, side="right")
        got = geo.derived["zenith_discs"] = (order, sizes)
    return got


def level_counts(g8, mask):
    """(256,) int64: how many pixels of the uint8 image g8 under the (h, w) mask (bool or uint8
    0/1; None: all) have each level."""
    m = None if mask is None else mask.view(np.uint8)
    return cv2.calcHist([g8], [0], m, [256], [0, 256]).ravel().astype(np.int64)


def _order_stats(counts, k):
    """The k-th smallest (0-based, int array) of the values counted by level, as float32."""
    return np.searchsorted(np.cumsum(counts), np.asarray(k) + 1).astype(np.float32)


def hist_percentiles(counts, q):
    """np.percentile (method 'linear') of the float32 levels counted by `counts`, q in percent."""
    below, nxt, gamma = ranks(int(counts.sum()), q)
    return lerp(_order_stats(counts, below), _order_stats(counts, nxt), gamma)


def hist_median(counts):
    """np.median of the float32 levels counted by `counts` (n >= 1)."""
    n = int(counts.sum())
    a, b = _order_stats(counts, [(n - 1) // 2, n // 2])
    return float((a + b) / np.float32(2))


def hist_otsu(counts):
    """skimage.filters.threshold_otsu of the float32 levels counted by `counts` (its 256 bins
    over their range, from the levels weighted by their counts)."""
    lv = np.flatnonzero(counts)
    if len(lv) == 1:
        return float(lv[0])
    h, e = np.histogram(lv.astype(np.float32), bins=256, weights=counts[lv])
    return float(threshold_otsu(hist=(h.astype(np.int64), (e[:-1] + e[1:]) / 2.0)))


MAX_FLOODS = 250  # components met near the zenith flooded one by one; more: labelled all at once


def zenith_component(allowed, order, sizes):
    """The 4-connected component of `allowed` ((h, w) bool) with the most pixels among the
    first `size` of `order` (flat indices by distance from the zenith), for the first size of
    `sizes` at which one has at least min(60, 0.2 size) of them; ties to the component first
    in raster order; None when the best has fewer than 20 (or `sizes` is empty). As
    cv2.connectedComponents(allowed, connectivity=4) then counting its labels there, but
    only the components met near the zenith are flooded (cv2.floodFill), not all of the image
    labelled: the cost is the ceiling's area, not the image's (its clutter's many small
    components). tests/test_ceiling_speed.py compares the two."""
    h, w = allowed.shape
    img = allowed.astype(np.uint8)  # 1: allowed, not yet flooded; 2 + j: component j
    flat = img.ravel()
    first = []  # each component's first pixel in raster order (connectedComponents' label order)
    counts = np.zeros(0, np.int64)
    for size in sizes:
        near = flat[order[:size]]
        while True:
            todo = np.flatnonzero(near == 1)
            if not len(todo):
                break
            if len(first) >= MAX_FLOODS:
                return _zenith_component_labelled(allowed, order, sizes)
            p, j = int(order[todo[0]]), len(first)
            _, _, _, (x, y, _, _) = cv2.floodFill(img, None, (p % w, p // w), 2 + j, 0, 0, 4)
            first.append(y * w + x + int(np.argmax(img[y, x:] == 2 + j)))  # its top row's leftmost pixel
            near = flat[order[:size]]
        counts = np.bincount(near, minlength=2 + len(first))[2:]
        if len(counts) and counts.max() >= min(60, 0.2 * size):
            break
    if not len(counts) or counts.max() < 20:
        return None
    best = np.flatnonzero(counts == counts.max())
    j = int(best[np.argmin(np.asarray(first)[best])])
    return img == 2 + j


def _zenith_component_labelled(allowed, order, sizes):
    """zenith_component by cv2.connectedComponents over the whole image."""
    n, lab = cv2.connectedComponents(allowed.astype(np.uint8), connectivity=4)
    lab_near = lab.ravel()[order]
    counts = None
    for size in sizes:
        counts = np.bincount(lab_near[:size], minlength=n)
        counts[0] = 0
        if counts.max() >= min(60, 0.2 * size):
            break
    if counts is None or n < 2 or counts.max() < 20:
        return None
    return lab == int(np.argmax(counts))


def _above(levels, t):
    """levels > t for uint8 levels and a float t, as the float comparison gives it: a level
    is above t when it is above floor(t) (NaN or t >= 255: none; t < 0: all)."""
    if math.isnan(t) or t >= 255:
        return np.zeros(levels.shape, bool)
    return levels > math.floor(t) if t >= 0 else np.ones(levels.shape, bool)


def ceiling_region(grey, geo, edges, grad=None):
    """(region, saturated, reason): the ceiling region around the zenith with the lamps it
    encloses. The flood from the zenith runs over unsaturated pixels brighter than a low
    threshold (between Otsu's two classes, nearer the darker: the ceiling's shading and
    vignetting make its far parts dim) and stops at Canny's edges (so a wall lit as brightly
    as the ceiling stays out). grey: as_grey's (whole grey levels 0..255: each test on it is
    made on the uint8 levels, a histogram where it can, and agrees to the bit); edges:
    detect_edges's (edges, flat indices); grad: edges.smoothed_gradient(grey), if made already."""
    v = geo.valid
    full = geo.derived.get("valid_all")
    if full is None:
        full = geo.derived["valid_all"] = bool(v.all())
    g8 = grey.astype(np.uint8)  # grey levels are whole numbers: statistics by level counts
    sat = g8 >= SATURATED
    counts = level_counts(g8, None if full else v)
    counts[SATURATED:] = 0  # the unsaturated valid pixels' levels
    n_valid = geo.derived.get("n_valid")
    if n_valid is None:
        n_valid = geo.derived["n_valid"] = int(v.sum())
    if counts.sum() < 0.02 * max(n_valid, 1):
        return None, sat, "the image is saturated: no ceiling region"
    p2, p98 = hist_percentiles(counts, [2, 98])
    if p98 - p2 < MIN_CONTRAST:
        return None, sat, f"the image is flat (grey levels {p2:.0f}..{p98:.0f}): no ceiling region"
    T = hist_otsu(counts)
    # the classes' means: np.mean of their float32 levels in raster order, as before (the same
    # sums); T, Otsu's threshold of two levels at least, is finite
    vals = g8[~sat if full else v & ~sat]
    lo_mean = float(vals[~_above(vals, T)].astype(np.float32).mean())
    hi_mean = float(vals[_above(vals, T)].astype(np.float32).mean())
    t_low = lo_mean + REGION_LEVEL * (hi_mean - lo_mean)
    # barriers: Canny's edges that are steps of some size (its quantile thresholds also keep the
    # faint iso-contours of a lamp's glow, which would cut the dim ceiling off)
    gx, gy = smoothed_gradient(grey) if grad is None else grad
    _, e = edges
    mag = np.hypot(gx.ravel()[e], gy.ravel()[e]) / 8.0
    strong = np.zeros(grey.size, np.uint8)
    strong[e[mag >= BARRIER_FRACTION * (hi_mean - lo_mean)]] = 1
    barrier = cv2.dilate(strong.reshape(grey.shape), np.ones((3, 3), np.uint8))
    # grey > t_low, unsaturated, valid, no barrier
    allowed = _above(g8, t_low) & ~sat & (barrier == 0)
    if not full:
        allowed &= v
    h, w = grey.shape
    # the component nearest the zenith (the zenith ray meets the ceiling, maybe on a lamp):
    # the one with the most pixels in the smallest disc around it that holds enough of any
    order, sizes = _zenith_discs(geo, (h, w))
    ceil = zenith_component(allowed, order, sizes)
    if ceil is None:
        return None, sat, "no bright region around the zenith: the ceiling is not seen"
    # back over the barrier's width, then fill the holes (lamps): what a flood from the border misses
    ceil8 = cv2.dilate(ceil.view(np.uint8), np.ones((3, 3), np.uint8))  # 0/1
    inv = cv2.copyMakeBorder(1 - ceil8, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=1)
    cv2.floodFill(inv, None, (0, 0), 2)
    region = (inv[1:-1, 1:-1] != 2)
    n_rest = counts - level_counts(g8, region if full else region & v)  # the unsaturated valid rest
    n_rest[SATURATED:] = 0
    if n_rest.sum() < 0.01 * n_valid:
        return region, sat, ""  # the ceiling fills the view: no walls to find (said later)
    n_ceil = level_counts(g8, ceil8)
    n_ceil[SATURATED:] = 0
    if hist_median(n_ceil) - hist_median(n_rest) < MIN_CONTRAST:
        return None, sat, "the bright region around the zenith does not stand out: no ceiling region"
    return region, sat, ""
