"""scikit-image's Canny (``skimage.feature.canny`` with a mask and quantile thresholds),
the same edges faster: what depends on the mask only (its smoothed bleed-over and its
erosion) is computed once per mask, the filters run in OpenCV with scipy.ndimage's
kernels, borders and double-precision accumulation (float32 between passes, as
scipy stores them), the quantiles are counted (a histogram of the magnitudes' bits)
rather than sorted, and the hysteresis labels with cv2.connectedComponents. Masks are (h, w) bool over the image's pixels.

Not bit-identical in every case: OpenCV and scipy sum a filter's taps in another order
(double precision), so a smoothed value can differ in its last float32 bit where the
double result lies on a float32 rounding boundary; tests/test_ceiling.py compares the
edges with scikit-image's on rendered rooms.
"""

import sys

import cv2
import numpy as np
from scipy import ndimage as ndi


TRUNCATE = 4.0  # skimage's gaussian: scipy.ndimage.gaussian_filter's default truncation


def _gauss_kernel(sigma):
    """scipy.ndimage.gaussian_filter's 1D kernel (its radius and normalisation)."""
    radius = int(TRUNCATE * float(sigma) + 0.5)
    x = np.arange(-radius, radius + 1)
    phi = np.exp(-0.5 / (sigma * sigma) * x ** 2)
    return phi / phi.sum()


def _pass(img32, kernel, axis, border, depth=cv2.CV_64F):
    """One scipy.ndimage.correlate1d pass of a float32 image: double accumulation (OpenCV reads
    the float32 pixels into doubles), float32 output. depth CV_32F: in float32, exact for a
    kernel (-1, 0, 1) (one subtraction, rounded once as the double result is)."""
    one = np.ones(1)
    kx, ky = (kernel, one) if axis == 1 else (one, kernel)
    out = cv2.sepFilter2D(img32, depth, kx, ky, borderType=border)
    return out if depth == cv2.CV_32F else out.astype(np.float32)


def _gaussian(img32, sigma):
    """skimage.filters.gaussian(mode='constant', cval=0) of a float32 image: axis 0, then 1."""
    k = _gauss_kernel(sigma)
    return _pass(_pass(img32, k, 0, cv2.BORDER_CONSTANT), k, 1, cv2.BORDER_CONSTANT)


_DIFF, _SMOOTH = np.array([-1.0, 0.0, 1.0]), np.array([1.0, 2.0, 1.0])


def _sobel(img32, axis):
    """scipy.ndimage.sobel(img, axis) (mode 'reflect': OpenCV's BORDER_REFLECT)."""
    d = _pass(img32, _DIFF, axis, cv2.BORDER_REFLECT, cv2.CV_32F)
    return _pass(d, _SMOOTH, 1 - axis, cv2.BORDER_REFLECT)


def mask_parts(mask, sigma):
    """What canny needs of the mask alone: (its smoothed bleed-over (h, w) float32, the
    eroded mask (h, w) bool); compute once per mask and pass to :func:`canny`."""
    bleed = _gaussian(mask.astype(np.float32), sigma) + np.finfo(np.float32).eps
    eroded = ndi.binary_erosion(mask, ndi.generate_binary_structure(2, 2), border_value=0)
    return bleed, eroded


def percentiles(x, q):
    """np.percentile(x, q) (method 'linear') of a float array without NaNs, for
    q (2,) in percent, ascending: the order statistics are selected from the values
    above a bound taken from a subsample (np.percentile on x when that bound is not
    below them)."""
    flat = x.ravel()
    n = flat.size
    qs = np.true_divide(np.asarray(q, np.float64), 100)
    virtual = (n - 1) * qs
    below = np.floor(virtual).astype(np.intp)
    gamma = virtual - below
    nxt = np.minimum(below + 1, n - 1)
    sample = flat[::max(1, n // 20000)]
    lo = np.percentile(sample, max(0.0, 100 * qs[0] - 3.0)) if len(sample) > 100 else -np.inf
    top = flat[flat >= lo]
    c = n - top.size
    if c > below[0] or not np.isfinite(lo):
        return np.percentile(x, q)
    kth = np.unique(np.concatenate([below, nxt]) - c)
    top = np.partition(top, kth)
    return lerp(top[below - c], top[nxt - c], gamma)


def nonneg_percentiles(x, q):
    """percentiles(x, q) of a float32 array of values >= +0 (a gradient magnitude): the order
    statistics found by counting, not sorting. Such floats order as their bit patterns read as
    integers, so a histogram of their upper 16 bits (cv2.calcHist, its float32 counts exact
    below 2^24 values) gives the bin of each order statistic and its rank there, and only that
    bin's values are partitioned. Any other array (another dtype or byte order, a negative
    sign bit, 2^24 values or more) goes to :func:`percentiles`."""
    flat = np.ascontiguousarray(x).ravel()
    n = flat.size
    if flat.dtype != np.float32 or not 0 < n < 1 << 24 or sys.byteorder != "little":
        return percentiles(x, q)
    top = np.ascontiguousarray(flat.view(np.uint16)[1::2])  # sign, exponent, 7 bits of mantissa
    counts = cv2.calcHist([top.reshape(1, -1)], [0], None, [1 << 16], [0, 1 << 16]).ravel()
    if counts[1 << 15:].any():  # a negative value
        return percentiles(x, q)
    virtual = (n - 1) * np.true_divide(np.asarray(q, np.float64), 100)
    below = np.floor(virtual).astype(np.intp)
    gamma = virtual - below
    nxt = np.minimum(below + 1, n - 1)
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


def lerp(a, b, gamma):
    """numpy's _lerp of the order statistics a, b (arrays of the data's dtype) by gamma
    (float64), as np.percentile computes it."""
    diff = b - a
    out = np.add(a, diff * gamma)
    np.subtract(b, diff * (1 - gamma), out=out, where=gamma >= 0.5, casting="unsafe", dtype=type(out.dtype))
    return out


NONMAX_CHUNK = 1 << 14  # candidates per pass of _nonmax: its temporaries stay in the cache


def _nonmax(isobel, jsobel, magnitude, eroded, low):
    """scikit-image's _nonmaximum_suppression_bilinear (float32, its C arithmetic: the
    weight and one product in float32, the sum in double), evaluated only where the
    magnitude reaches the low threshold inside the eroded mask: the local maxima (flat
    indices, ascending) and their magnitudes (float32, > 0). The candidates are taken
    NONMAX_CHUNK at a time (elementwise: the same result, several times less memory traffic)."""
    low = np.float32(low) if low != 0 else np.float32(1e-14)
    idx = np.flatnonzero(eroded & (magnitude >= low))
    args = (isobel.ravel(), jsobel.ravel(), magnitude.ravel(), magnitude.shape[1])
    parts = [_nonmax_at(idx[i:i + NONMAX_CHUNK], *args) for i in range(0, len(idx), NONMAX_CHUNK)]
    k = np.concatenate(parts) if parts else idx
    return k, magnitude.ravel()[k]


def _nonmax_at(idx, isobel, jsobel, flat, width):
    """_nonmax's test at the candidate pixels idx (flat, ascending): the ones kept."""
    gi, gj = isobel[idx], jsobel[idx]
    ai, aj = np.abs(gi), np.abs(gj)
    cond1 = (gi <= 0) == (gj <= 0)
    # the cases: cond1 & |gi| > |gj|: neigh1_1 one row down; cond1 otherwise and not cond1 &
    # |gi| < |gj|: one column right; else one row up. neigh1_2: down-right (cond1), up-right;
    # neigh2_* are the opposite pixels
    row = ai > aj
    row |= ~cond1 & (ai == aj)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.minimum(ai, aj) / np.maximum(ai, aj)  # aj / ai where row (ai >= aj there), else ai / aj
    case = (cond1.view(np.uint8) << 1) | row.view(np.uint8)
    o11 = np.array([1, -width, 1, width])[case]
    o12 = np.where(cond1, width + 1, 1 - width)
    m = flat[idx].astype(np.float64)
    w64 = 1.0 - w.astype(np.float64)
    with np.errstate(invalid="ignore"):
        keep = ((flat[idx + o12] * w).astype(np.float64) + flat[idx + o11] * w64 <= m)
        s = np.flatnonzero(keep)  # the other side only where the first passed
        idx, o11, o12, w, w64, m = idx[s], o11[s], o12[s], w[s], w64[s], m[s]
        keep = ((flat[idx - o12] * w).astype(np.float64) + flat[idx - o11] * w64 <= m)
    return idx[keep]


def canny(image, sigma, low_quantile, high_quantile, mask, parts=None, with_index=False):
    """skimage.feature.canny(image, sigma, low_quantile, high_quantile, mask=mask,
    use_quantiles=True) of a float32 image: (h, w) bool. parts: mask_parts(mask, sigma).
    with_index: (edges, their flat indices ascending, as np.flatnonzero(edges))."""
    image = np.asarray(image, np.float32)
    bleed, eroded = mask_parts(mask, sigma) if parts is None else parts
    smoothed = _gaussian(np.where(mask, image, np.float32(0)), sigma)
    smoothed /= bleed
    jsobel, isobel = _sobel(smoothed, 1), _sobel(smoothed, 0)
    magnitude = isobel * isobel
    magnitude += jsobel * jsobel
    np.sqrt(magnitude, out=magnitude)
    low, high = nonneg_percentiles(magnitude, [100.0 * low_quantile, 100.0 * high_quantile])
    k, mk = _nonmax(isobel, jsobel, magnitude, eroded, low)
    low_mask = np.zeros(magnitude.shape, np.uint8)
    low_mask.ravel()[k] = 1
    count, labels = cv2.connectedComponents(low_mask, connectivity=8)
    lab = labels.ravel()[k]
    good = np.zeros(count, bool)
    good[lab[mk >= high]] = True
    good[0] = False
    sel = k[good[lab]]
    edges = np.zeros(magnitude.shape, bool)
    edges.ravel()[sel] = True
    return (edges, sel) if with_index else edges
