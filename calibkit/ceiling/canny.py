"""Canny's edges with quantile thresholds inside a mask, by OpenCV: cv2.Canny on the
gradients of the image smoothed within the mask, thresholds at quantiles of their magnitude.

What it takes from ``skimage.feature.canny(image, sigma, low, high, mask=mask,
use_quantiles=True)`` (the stage's reference before; tests/test_ceiling.py compares the two):
the Gaussian smoothing normalised by the mask's own bleed-over (pixels outside the mask do
not pull the smoothed values down), the 3x3 Sobel gradients, the thresholds at quantiles of
the gradient magnitude over the image, and edges kept only inside the mask eroded by one
pixel (3x3). OpenCV's non-maximum suppression quantises the gradient's direction to four
sectors where skimage interpolates between neighbours, so a few percent of the edge pixels
move by one pixel; the sub-pixel positions come later (calibkit.ceiling.edges), not from here.
Masks are (h, w) bool over the image's pixels.
"""

import sys

import cv2
import numpy as np

TRUNCATE = 4.0     # the Gaussian's radius in sigmas (scipy.ndimage.gaussian_filter's default, as skimage)
GRAD_SCALE = 32.0  # the gradients go to cv2.Canny as int16 in 1/32 grey level per px (|Sobel| <= 4 * 255 * 32 < 2^15)


def gaussian_ksize(sigma):
    """The Gaussian's kernel size: 2 round(TRUNCATE sigma) + 1 taps."""
    return 2 * int(TRUNCATE * float(sigma) + 0.5) + 1


def mask_parts(mask, sigma):
    """What canny needs of the mask alone: (GRAD_SCALE over the smoothed mask (its bleed-over)
    (h, w) float32, the mask eroded by 3x3 as uint8 0/1, whether the mask is all True: the
    image need not be masked); compute once per mask and pass to :func:`canny`."""
    k = gaussian_ksize(sigma)
    bleed = cv2.GaussianBlur(mask.astype(np.float32), (k, k), sigma, borderType=cv2.BORDER_CONSTANT)
    scale = (GRAD_SCALE / (bleed + np.finfo(np.float32).eps)).astype(np.float32)
    eroded = cv2.erode(mask.view(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return scale, eroded, bool(mask.all())


def nonneg_percentiles(x, q):
    """np.percentile(x, q) (method 'linear') of a float32 array of values >= +0 (a gradient magnitude): the order
    statistics found by counting, not sorting. Such floats order as their bit patterns read as
    integers, so a histogram of their upper 16 bits (cv2.calcHist, its float32 counts exact
    below 2^24 values) gives the bin of each order statistic and its rank there, and only that
    bin's values are partitioned. Any other array (another dtype or byte order, a negative
    sign bit, 2^24 values or more) goes to np.percentile."""
    flat = np.ascontiguousarray(x).ravel()
    n = flat.size
    if flat.dtype != np.float32 or not 0 < n < 1 << 24 or sys.byteorder != "little":
        return np.percentile(x, q)
    top = np.ascontiguousarray(flat.view(np.uint16)[1::2])  # sign, exponent, 7 bits of mantissa
    counts = cv2.calcHist([top.reshape(1, -1)], [0], None, [1 << 16], [0, 1 << 16]).ravel()
    if counts[1 << 15:].any():  # a negative value
        return np.percentile(x, q)
    below, nxt, gamma = ranks(n, q)
    cum = np.cumsum(counts.astype(np.int64))
    ks = np.unique(np.concatenate([below, nxt]))
    bins = np.searchsorted(cum, ks, side="right")  # the bin holding the k-th smallest (0-based)
    stat = {}
    for bn in np.unique(bins):
        first = int(cum[bn - 1]) if bn > 0 else 0
        sel = ks[bins == bn] - first
        stat.update(zip(ks[bins == bn].tolist(), np.partition(flat[top == bn], sel)[sel]))
    return lerp(np.array([stat[k] for k in below.tolist()], np.float32),
                np.array([stat[k] for k in nxt.tolist()], np.float32), gamma)


def ranks(n, q):
    """np.percentile's ranks (method 'linear') of n values for q in percent: (below, next)
    (0-based order statistics) and the fraction gamma between them."""
    virtual = (n - 1) * np.true_divide(np.asarray(q, np.float64), 100)
    below = np.floor(virtual).astype(np.intp)
    return below, np.minimum(below + 1, n - 1), virtual - below


def lerp(a, b, gamma):
    """numpy's _lerp of the order statistics a, b (arrays of the data's dtype) by gamma
    (float64), as np.percentile computes it."""
    diff = b - a
    out = np.add(a, diff * gamma)
    np.subtract(b, diff * (1 - gamma), out=out, where=gamma >= 0.5, casting="unsafe", dtype=type(out.dtype))
    return out


def canny(image, sigma, low_quantile, high_quantile, mask, parts=None, with_index=False, with_blur=False):
    """Canny's edges of an (h, w) float32 image: (h, w) bool, True inside the mask eroded by
    one pixel only. The image is smoothed by a Gaussian of sigma px within the mask (divided by
    the smoothed mask), differentiated by 3x3 Sobel, and cv2.Canny (L2 magnitude) thins and
    links the edges with its hysteresis thresholds at the low and high quantiles (0..1) of the
    gradient magnitude over the image. parts: mask_parts(mask, sigma). with_index: (edges,
    their flat indices ascending, as np.flatnonzero(edges)). with_blur: also (last) the image's
    Gaussian blur (zero beyond its border) when the mask is all True, else None."""
    image = np.asarray(image, np.float32)
    mask = np.asarray(mask, bool)
    scale, eroded, full = mask_parts(mask, sigma) if parts is None else parts
    k = gaussian_ksize(sigma)
    masked = image if full else np.where(mask, image, np.float32(0))  # a lens whose field fills the image: as is
    blurred = cv2.GaussianBlur(masked, (k, k), sigma, borderType=cv2.BORDER_CONSTANT)
    smoothed = blurred * scale  # in 1/GRAD_SCALE grey levels
    dx = cv2.Sobel(smoothed, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REFLECT)
    dy = cv2.Sobel(smoothed, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REFLECT)
    low, high = nonneg_percentiles(cv2.magnitude(dx, dy), [100.0 * low_quantile, 100.0 * high_quantile])
    # outside the mask the gradients are zero: no edge there, nor hysteresis through it
    m8 = mask.view(np.uint8)
    dx16 = cv2.multiply(dx, m8, dtype=cv2.CV_16S)
    dy16 = cv2.multiply(dy, m8, dtype=cv2.CV_16S)
    e = cv2.Canny(dx16, dy16, float(low), float(high), L2gradient=True)
    cv2.bitwise_and(e, eroded, dst=e)  # 255 & 1: 0/1, a bool view
    edges = e.view(bool)
    out = (edges,)
    if with_index:
        xy = cv2.findNonZero(e)  # x, y in row-major order (np.flatnonzero's, several times faster), None if none
        xy = np.zeros((0, 2), np.intp) if xy is None else xy.reshape(-1, 2).astype(np.intp)
        out += (xy[:, 1] * e.shape[1] + xy[:, 0],)
    if with_blur:
        out += (blurred if full else None,)
    return out[0] if len(out) == 1 else out
