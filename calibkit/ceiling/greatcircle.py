"""Great circles of the unit sphere fitted to edge rays: the images of straight 3D lines.

A straight 3D line images onto a great circle: the rays r with n . r = 0. No
undistorted image is made; edge pixels are unprojected through the lens model
(calibkit.ceiling.edges) and great circles are fitted to the rays. A ceiling-wall
edge {a . p = c, z = H} (a a unit 2D vector pointing from the camera's vertical axis
to the wall, c > 0 the wall's distance) has the circle normal n ~ (a, -c/H): a fitted
circle *is* a line on the ceiling, in units of the height (s = c / H,
:func:`circle_to_line`).

The circles are found by sequential RANSAC (skimage.measure.ransac with
:class:`GreatCircleModel`, trial for trial: :func:`ransac_great_circle` evaluates a block
of trials in one matrix product; residual = the pixel distance, n . r / |J^T n| with
J = dr/dq), refined on all inliers; an edge that runs along two parallel structures
(a shelf's top just inside the ceiling's edge) keeps the outer one (:func:`outer_part`).

Data rows are (N, 9): (r, d r / dx, d r / dy), a unit ray in the camera frame and
its derivatives along the pixel axes (px^-1). Unit-height ceiling points P are
r_xy / r_z.
"""

import math

import numpy as np

RANSAC_THRESHOLD_PX = 1.0  # inlier distance from a great circle
RANSAC_TRIALS = 400
CHUNK, SPLIT_PX = 15, 0.6  # an edge whose runs of CHUNK points split into groups this far apart is two
MIN_INLIERS = 60           # edge points a wall needs


class GreatCircleModel:
    """A great circle n . r = 0 of the unit sphere, for skimage.measure.ransac.

    data : (N, 9) rows (r, d r / dx, d r / dy): a unit ray and its derivatives along the
    pixel axes (px^-1), so that residuals are pixel distances. A falsy
    instance means the estimate failed (degenerate sample)."""

    def __init__(self, normal=None, reason=""):
        self.normal = None if normal is None else np.asarray(normal, float)
        self.reason = reason

    def __bool__(self):
        return self.normal is not None

    @classmethod
    def from_estimate(cls, data):
        r = np.asarray(data, float)[:, :3]
        if len(r) < 2:
            return cls(reason="fewer than 2 rays")
        if len(r) == 2:
            (a0, a1, a2), (b0, b1, b2) = r
            n = np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
            nn = math.sqrt(n @ n)
            if nn < 1e-4:
                return cls(reason="the two rays are (nearly) the same")
            return cls(n / nn)
        return cls(fit_circle(np.asarray(data, float)))

    def residuals(self, data):
        return circle_residuals_px(self.normal, np.asarray(data, float))


def circle_residuals_px(n, data):
    """Signed pixel distances of the rows' rays from the great circle n . r = 0."""
    K = np.zeros((9, 3))
    K[0:3, 0] = K[3:6, 1] = K[6:9, 2] = n
    v = data[:, :9] @ K  # (n . r, n . dr/dx, n . dr/dy): one product, not N small ones
    return v[:, 0] / np.maximum(np.sqrt(v[:, 1] ** 2 + v[:, 2] ** 2), 1e-12)


def fit_circle(data, iterations=2):
    """Least-squares great circle: smallest eigenvector of the weighted scatter, weights
    1 / |J^T n|^2 (pixel distances) re-evaluated."""
    r = data[:, :3]
    wgt = np.ones(len(r))
    n = None
    for _ in range(iterations):
        S = (r * wgt[:, None]).T @ r
        _, V = np.linalg.eigh(S)
        n = V[:, 0]
        v = data[:, 3:9].reshape(-1, 2, 3) @ n
        wgt = 1.0 / np.maximum(v[:, 0] ** 2 + v[:, 1] ** 2, 1e-24)
    return n


def circle_to_line(n):
    """The circle normal n (3,) as a line on the unit-height ceiling: (n with n_z <= 0,
    a (2,) the outward unit normal, s the distance; inf for a circle through the zenith)."""
    n = np.asarray(n, float)
    if n[2] > 0:
        n = -n
    nxy = math.hypot(n[0], n[1])
    if nxy < 1e-9:
        return n, np.array([1.0, 0.0]), math.inf
    return n, n[:2] / nxy, -n[2] / nxy


def psi_along(a, s, P):
    """Position along the circle of the line (a, s), rad, of unit-height points P (..., 2)."""
    ap = np.array([-a[1], a[0]])
    return np.arctan((P @ ap) / math.sqrt(1.0 + s * s))


_EPSILON = np.spacing(1)  # skimage.measure.fit's clip of the trial count's logarithms


def _dynamic_max_trials(n_inliers, n_samples, min_samples, probability):
    """skimage.measure.fit._dynamic_max_trials: trials for an outlier-free sample with probability."""
    if probability == 0:
        return 0
    if n_inliers == 0:
        return np.inf
    # np.clip's of skimage on Python floats: min(max(.)) picks the same float, without np.clip's call
    nom = min(max(1 - probability, _EPSILON), 1 - _EPSILON)
    denom = min(max(1 - (n_inliers / n_samples) ** min_samples, _EPSILON), 1 - _EPSILON)
    return np.ceil(np.log(nom) / np.log(denom))


_U32 = 0xFFFFFFFF


def choice_pairs(rng, n, count):
    """[rng.choice(n, 2, replace=False) for _ in range(count)] as a (count, 2) intp array, rng
    left in the same state, drawn in one call for numpy's default generator (PCG64): numpy's
    choice without replacement of 2 of n (n < 2^32) is Floyd's algorithm, two bounded draws
    (Lemire's method on 32-bit words: v1 in [0, n - 2], v2 in [0, n - 1], v2 = n - 1 when it
    equals v1) and a Fisher-Yates shuffle of the two (one more bounded draw, in [0, 1]: 0 swaps).
    PCG64 gives 32-bit words as the low then the high half of each 64-bit output (a pending
    high half kept in its state), so count choices are 3 count words of random_raw's outputs.
    A draw Lemire's method would reject (p < n / 2^32), another generator, or n outside
    [3, 2^32) falls back to rng.choice itself. tests/test_ceiling_speed.py checks the two
    against each other, state included."""
    count = int(count)
    bg = rng.bit_generator
    if count <= 0:
        return np.zeros((0, 2), np.intp)
    if type(bg) is not np.random.PCG64 or not 3 <= n < 1 << 32:
        return np.array([rng.choice(n, 2, replace=False) for _ in range(count)], np.intp).reshape(count, 2)
    st = bg.state
    pending = [st["uinteger"]] if st["has_uint32"] else []
    words_needed = 3 * count - len(pending)
    raw = bg.random_raw((words_needed + 1) // 2)
    words = np.empty(2 * len(raw), np.uint64)
    words[0::2] = raw & np.uint64(_U32)
    words[1::2] = raw >> np.uint64(32)
    words = np.concatenate([np.array(pending, np.uint64), words])
    a, b, c = words[0:3 * count:3], words[1:3 * count:3], words[2:3 * count:3]
    m1 = a * np.uint64(n - 1)  # < 2^64: no overflow
    m2 = b * np.uint64(n)
    t1, t2 = (_U32 - (n - 2)) % (n - 1), (_U32 - (n - 1)) % n  # Lemire's rejection thresholds
    if np.any((m1 & np.uint64(_U32)) < t1) or np.any((m2 & np.uint64(_U32)) < t2):
        bg.state = st
        return np.array([rng.choice(n, 2, replace=False) for _ in range(count)], np.intp)
    v1 = (m1 >> np.uint64(32)).astype(np.intp)
    v2 = (m2 >> np.uint64(32)).astype(np.intp)
    v2[v2 == v1] = n - 1
    swap = c < np.uint64(1 << 31)  # the shuffle's draw in [0, 1] by Lemire's method: the word's top bit; 0 swaps
    out = np.stack([np.where(swap, v2, v1), np.where(swap, v1, v2)], axis=1)
    after = bg.state
    left = len(words) - 3 * count  # 0, or 1: the last output's high half stays pending
    after["has_uint32"] = int(left)
    after["uinteger"] = int(words[-1])  # the pending half, or the last one given out (numpy keeps it)
    bg.state = after
    return out


def _pair_normals(r, pairs):
    """GreatCircleModel.from_estimate of each pair of rays (B, 2) (indices into r (N, 3)): (the
    unit normals (B, 3), ok (B,): False where the two rays are (nearly) the same)."""
    a, b = r[pairs[:, 0]], r[pairs[:, 1]]
    n = np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                  a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)
    nn = np.sqrt(np.einsum("ij,ij->i", n, n))
    ok = nn >= 1e-4
    return n / np.where(ok, nn, 1.0)[:, None], ok


def ransac_great_circle(data, rng, residual_threshold, max_trials, stop_probability, block=16):
    """skimage.measure.ransac(data, GreatCircleModel, min_samples=2, residual_threshold,
    max_trials, stop_probability, rng=rng), trial for trial: the same samples drawn from rng
    (rng left as skimage leaves it), the same best-model rule (more inliers, or as many with a
    smaller sum of squared residuals), the same dynamic trial count, the same final fit on the
    inliers; but the pixel residuals of `block` trials (doubling up to 128) come from one matrix
    product instead of a Python call each (sums in another order: equal to rounding). Returns
    (GreatCircleModel, inliers (N,) bool) or (None, None) when no trial found an inlier."""
    data = np.asarray(data, float)
    N = len(data)
    if N < 2:
        raise ValueError(f"`min_samples` must be in range (0, {N}]")
    r, D = data[:, :3], data[:, 3:9]
    best_num, best_sum, best_inl = 0, np.inf, None
    spl = rng.choice(N, 2, replace=False)
    trials, limit, stop = 0, max_trials, False
    while trials < limit and not stop:
        B = int(min(block, np.ceil(limit) - trials))
        state = rng.bit_generator.state
        pairs = np.empty((B + 1, 2), np.intp)
        pairs[0] = spl
        pairs[1:] = choice_pairs(rng, N, B)  # trial i uses pairs[i], then draws the next sample, as skimage does
        n, ok = _pair_normals(r, pairs[:B])
        K = n[ok].T  # (3, B_ok)
        v0 = r @ K
        v1 = D[:, 0:3] @ K
        v2 = D[:, 3:6] @ K
        res = np.abs(v0 / np.maximum(np.sqrt(v1 ** 2 + v2 ** 2), 1e-12))  # (N, B_ok)
        inl = res < residual_threshold
        counts = np.count_nonzero(inl, axis=0)
        sums = np.einsum("ij,ij->j", res, res)
        col = np.cumsum(ok) - 1
        used = B
        for i in range(B):
            trials += 1
            if ok[i]:
                j = col[i]
                if counts[j] > best_num or (counts[j] == best_num and sums[j] < best_sum):
                    best_num, best_sum, best_inl = int(counts[j]), float(sums[j]), inl[:, j].copy()
                    limit = min(limit, _dynamic_max_trials(best_num, N, 2, stop_probability))
                    if best_sum <= 0:  # skimage's stop_residuals_sum = 0
                        stop = True
            if stop or trials >= limit:
                used = i + 1
                break
        if used < B:  # the rng as skimage leaves it: only the samples of the trials made drawn
            rng.bit_generator.state = state
            spl = choice_pairs(rng, N, used)[-1]
        else:
            spl = pairs[B]
        block = min(2 * block, 128)
    if best_inl is None or not best_inl.any():
        return None, None
    return GreatCircleModel.from_estimate(data[best_inl]), best_inl


def ransac_circles(data, rng):
    """Sequential RANSAC: up to 12 great circles with MIN_INLIERS or more, each refined on
    all points; [(normal (3,), inlier indices into data)]."""
    remaining = np.arange(len(data))
    found = []
    for _ in range(12):
        if len(remaining) < MIN_INLIERS:
            break
        model, inl = ransac_great_circle(data[remaining], rng, RANSAC_THRESHOLD_PX, RANSAC_TRIALS, 0.999)
        if model is None or inl is None or not model or inl.sum() < MIN_INLIERS:
            break
        n = model.normal
        # refine on all points (not only the remaining ones), twice
        for _ in range(2):
            res = np.abs(circle_residuals_px(n, data))
            sel = res < RANSAC_THRESHOLD_PX
            if sel.sum() < 3:
                break
            n = fit_circle(data[sel])
        res = np.abs(circle_residuals_px(n, data))
        sel = np.flatnonzero(res < RANSAC_THRESHOLD_PX)
        found.append((n, sel))
        remaining = remaining[~inl]
    return found


def _chunk_medians(x, k):
    """The medians of np.array_split(x, k)'s parts (the first len(x) % k one longer), by part length."""
    size, extra = divmod(len(x), k)
    cut = extra * (size + 1)
    parts = [x[:cut].reshape(extra, size + 1), x[cut:].reshape(k - extra, size)]
    if np.isnan(x).any():
        return np.concatenate([np.median(q, axis=1) for q in parts if len(q)])
    return np.concatenate([_row_medians(q) for q in parts if len(q)])


def _row_medians(q):
    """np.median(q, axis=1) of a (k, m) array without NaN: the middle of each sorted row, or
    the mean of the middle two (their sum halved, as np.mean of two)."""
    srt = np.sort(q, axis=1)
    m = q.shape[1]
    if m % 2:
        return srt[:, m // 2]
    return (srt[:, m // 2 - 1] + srt[:, m // 2]) / 2


def outer_part(n, idx, data, Pq):
    """Drop the inner part of an edge that runs along two parallel structures a pixel or two
    apart: a shelf or cabinet whose top edge, seen from below, lies just inside the
    ceiling's edge takes over along its length. Along the circle, the median offsets of
    runs of CHUNK inliers jump by more than SPLIT_PX where the structures meet; each side is
    fitted alone, and the outer one (away from the zenith: occluders are inside the room)
    is the wall's. Returns (n, idx), refitted; unchanged when the edge is one structure."""
    for _ in range(3):
        if len(idx) < 4 * CHUNK:
            break
        n, a, s = circle_to_line(n)
        res = circle_residuals_px(n, data[idx])
        order = np.argsort(psi_along(a, s, Pq[idx]))
        k = len(idx) // CHUNK  # np.array_split(order, k)'s runs: the first len % k one longer
        med = _chunk_medians(res[order], k)
        jumps = np.abs(np.diff(med))
        jumps[:1] = jumps[-1:] = 0.0  # a side needs two runs at least
        g = int(np.argmax(jumps))
        if jumps[g] < SPLIT_PX:
            break
        size, extra = divmod(len(idx), k)
        cut = (g + 1) * size + min(g + 1, extra)  # where run g + 1 starts
        A = idx[order[:cut]]
        B = idx[order[cut:]]
        nA, _, _ = circle_to_line(fit_circle(data[A]))
        # B inside A's line (on the zenith side): keep A; else keep B
        keep = A if np.median(circle_residuals_px(nA, data[B])) < 0 else B
        n, _, _ = circle_to_line(fit_circle(data[keep]))
        idx = idx[np.abs(circle_residuals_px(n, data[idx])) < RANSAC_THRESHOLD_PX]
    return n, idx


def long_runs(psi, gap):
    """Split sorted positions into runs separated by more than gap; returns a mask of the
    points in runs long enough to count (the others are stray points of the circle)."""
    order = np.argsort(psi)
    ps = psi[order]
    cuts = np.flatnonzero(np.diff(ps) > gap) + 1  # where a run starts (NaN gaps do not split)
    bounds = np.concatenate([[0], cuts, [len(ps)]])
    sizes = np.diff(bounds)
    keep = np.zeros(len(psi), bool)
    keep[order] = np.repeat(sizes >= 12, sizes)
    return keep
