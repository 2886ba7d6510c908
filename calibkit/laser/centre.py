"""The dot's sub-pixel centre and its 1-sigma pixel uncertainty.

The centre: an intensity-weighted centroid (R + G + B above a plane fitted to the
background ring) under a Gaussian window re-centred until it stops moving
(:func:`centroid`), then refined to the centre of point symmetry of the blob's
unsaturated flanks (:func:`symmetric_centre`: a dot on a sloping bright ceiling
saturates further out on the bright side, which pulls a plain centroid 0.1-0.15 px
towards the dark side; about 1.5 cm at 2.7 m).

Its uncertainty (:func:`centre_sigma_px`, px per axis): the centre's pixel noise (the
measurement repeated on the window with NOISE_DRAWS draws of the measured noise level
added to its unsaturated samples; seeded, :func:`centroid_noise`) plus a floor and a
part growing with the measured asymmetry (CENTROID_FLOOR_PX, ASYM_GAIN; set on
rendered rooms, see :func:`centre_sigma_px`), and JPEG's quantisation error where the
image shows JPEG's 8 x 8 block grid (:func:`jpeg_blockiness`).

Windows are (h, w, 3) float BGR crops; coordinates are window pixels (x = column,
y = row, 0-based). A measuring context ``ctx`` (made by calibkit.laser.dot) holds
the window ``win``, its unsaturated background ``ring``, the centre ``c``, the
centroid's window ``sig_w``, the symmetric fit's ``radius``, ``symmetric`` (refined
yet), the masked-out pixels ``excl`` and the window's ``offset`` in the region.
"""

import math

import numpy as np
from scipy import ndimage
from scipy.ndimage import map_coordinates
from scipy.optimize import least_squares

SAT = 250  # grey level counted as saturated
SYMFIT = True  # refine the centroid to the symmetric centre of the unsaturated flanks
NOISE_DRAWS = 12  # noise draws for the centroid's noise sigma
CENTROID_FLOOR_PX = 0.02  # systematic floor of the centre's error, px (see centre_sigma_px)
ASYM_GAIN = 0.3  # px of systematic error of the centre per unit of asymmetry (see centre_sigma_px)
JPEG_BLOCKINESS = 0.3  # jpeg_blockiness above this: the image went through JPEG
JPEG_FLOOR_PX = 0.05  # the centre's error from JPEG at quality 70-95, px per axis (RMS 0.04-0.06 on rendered rooms)
# ... of a spot with no clipped core: all its luma is quantised (a clipped plateau's edge is where the clip is,
# exactly), and a small dot's light sits in a few high-frequency DCT terms, the ones quantised coarsest: RMS 0.08
# (x) and 0.07 (y) px over 38 small red dots (sigma 0.76-1.6 px) through JPEG 4:2:0 at quality 70-90
JPEG_UNCLIPPED_FLOOR_PX = 0.08


def refine_centre(ctx):
    """The candidate's centre refined by :func:`symmetric_centre` (in place in ctx);
    returns it in ROI coordinates."""
    if SYMFIT and not ctx["symmetric"]:
        cs = symmetric_centre(ctx["win"], ctx["ring"], ctx["c"], ctx["radius"], excl=ctx["excl"])
        if cs is not None:
            ctx["c"], ctx["symmetric"] = cs[0], True
            ctx["fit_sigma"] = cs[1]
    return ctx["c"][0] + ctx["offset"][0], ctx["c"][1] + ctx["offset"][1]


def centroid(win, ring, c0, sig_w, excl=None):
    """Sub-pixel centre of the blob in a window (h, w, C) float: the sum of its channels above a plane
    fitted to the background ring (a quadric was tried: it extrapolates worse beside a
    lamp's glow), weighted by a Gaussian window (sigma sig_w) re-centred until it
    settles. Returns (centre (2,), weights) or None when nothing is above the plane."""
    I = win.sum(axis=2)
    yy, xx = np.mgrid[0:I.shape[0], 0:I.shape[1]]
    A = np.column_stack([np.ones(int(ring.sum())), xx[ring], yy[ring]]).astype(float)
    coef, *_ = np.linalg.lstsq(A, I[ring].astype(float), rcond=None)
    wgt = np.maximum(I - (coef[0] + coef[1] * xx + coef[2] * yy), 0.0)
    if excl is not None:
        wgt[excl] = 0.0
    c = np.array(c0, float)
    for _ in range(30):
        ww = wgt * np.exp(-((xx - c[0]) ** 2 + (yy - c[1]) ** 2) / (2 * sig_w ** 2))
        s = ww.sum()
        if s <= 0:
            return None
        cn = np.array([(ww * xx).sum() / s, (ww * yy).sum() / s])
        done = np.hypot(*(cn - c)) < 1e-4
        c = cn
        if done:
            break
    return c, wgt


def symmetric_centre(win, ring, c0, radius, iters=2, excl=None):
    """Refine the centre as the point of symmetry of the blob's unsaturated flanks.

    A dot on a sloping background saturates further out on the bright side, which pulls
    a plain centroid towards the dark side (0.1-0.15 px on bright ceilings). Per channel,
    with a plane fitted to the background ring subtracted, the centre c minimises the sum
    over the disk of (J(x) - J(2c - x))^2 over the pixel pairs where neither sample is
    saturated (the pairs chosen at the current centre, twice). Returns (c (2,), its
    1-sigma per axis from the fit's residual, px) or None: everything that breaks the
    blob's point symmetry (noise, JPEG's block error, the colour subsampling, a red
    excess's noise) is in that residual; each pair enters twice (x and its reflection),
    hence the factor sqrt 2 on the least-squares covariance.

    Solved by scipy's least_squares (finite differences): the bilinear cost has shallow local
    minima a few hundredths of a pixel apart, and Gauss-Newton with the exact slopes (what the
    noise draws use) lands in others: on 60 rendered 1280x720 rooms it moved 20 of 45 dots,
    the height error's RMS 0.173 -> 0.178 cm, so the fit that set the gates is kept."""
    h, w = win.shape[:2]
    chans = _flanks(win, ring, excl)
    c = np.array(c0, float)
    for _ in range(iters):
        pairs = _pairs(chans, c, radius)
        if not pairs:
            return None

        Jf = np.concatenate([J.ravel() for J, *_ in pairs])  # the channels' samples, one flat array
        base = np.concatenate([np.full(len(px), i * h * w) for i, (_, px, _, _) in enumerate(pairs)])
        px, py, Jv = (np.concatenate([q[j] for q in pairs]) for j in (1, 2, 3))

        def res(p):
            return Jv - _bilinear(Jf, h, w, base, 2 * p[0] - px, 2 * p[1] - py, slopes=False)

        sol = least_squares(res, c, diff_step=1e-3)
        if not sol.success or np.hypot(*(sol.x - c0)) > 1.5:
            return None
        c = sol.x
    m = sol.fun.size
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * (2.0 * float(sol.fun @ sol.fun) / max(m - 2, 1))
        fit_sigma = float(math.sqrt(max(np.trace(cov), 0.0) / 2))
    except np.linalg.LinAlgError:
        fit_sigma = float("inf")
    return c, fit_sigma


GN_TOL_PX = 1e-5  # a step below this: settled


def _gauss_newton(Jf, h, w, pb, d, px, py, Jv, c0, steps, tol=GN_TOL_PX):
    """Gauss-Newton on the residuals Jv - J(2c - (px, py)) of n windows at once (pair i of
    window d[i], its window's samples at flat offset pb[i] of Jf), from the centres c0
    (n, 2), with the bilinear samples' exact slopes. Returns (c (n, 2), settled (n,) bool):
    a window is settled when its step falls below tol within steps, its normal matrix
    never singular. Settled windows leave the arrays (their pairs no longer sampled): each
    window's sums run over its own pairs in the same order and its 2 x 2 system is solved
    alone, so dropping the others changes nothing."""
    n = len(c0)
    c = np.array(c0, float)
    active = np.bincount(d, minlength=n) > 0
    done = np.zeros(n, bool)
    for _ in range(steps):
        v, gx, gy = _bilinear(Jf, h, w, pb, 2 * c[d, 0] - px, 2 * c[d, 1] - py)
        r, ax, ay = Jv - v, -2.0 * gx, -2.0 * gy
        sxx, sxy, syy = (np.bincount(d, q, minlength=n) for q in (ax * ax, ax * ay, ay * ay))
        gxr, gyr = np.bincount(d, ax * r, minlength=n), np.bincount(d, ay * r, minlength=n)
        det = sxx * syy - sxy ** 2
        active &= (det > 0) | done
        go = active & ~done
        if not go.any():
            break
        N = np.stack([np.stack([sxx, sxy], -1), np.stack([sxy, syy], -1)], -2)[go]
        step = -np.linalg.solve(N, np.stack([gxr, gyr], -1)[go][:, :, None])[:, :, 0]
        c[go] += step
        done[np.flatnonzero(go)[np.hypot(step[:, 0], step[:, 1]) < tol]] = True
        keep = (active & ~done)[d]
        if not keep.all():  # only the windows still moving are sampled again
            d, px, py, Jv, pb = d[keep], px[keep], py[keep], Jv[keep], pb[keep]
    return c, active & done


def _flanks(win, ring, excl):
    """Per channel of the window: (its background-subtracted samples J (plane fitted to the
    ring), the unsaturated and not excluded samples)."""
    h, w = win.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    A = np.column_stack([np.ones(int(ring.sum())), xx[ring], yy[ring]]).astype(float)
    chans = []
    for k in range(win.shape[2]):
        ch = win[:, :, k].astype(np.float64)
        coef, *_ = np.linalg.lstsq(A, ch[ring], rcond=None)
        chans.append((ch - (coef[0] + coef[1] * xx + coef[2] * yy), (ch < SAT) if excl is None else (ch < SAT) & ~excl))
    return chans


def _pairs(chans, c, radius):
    """The symmetric fit's pixel pairs at the centre c, per channel with 8 or more:
    [(J, x (n,), y (n,), J there)]: the samples within radius of c, unsaturated, whose
    point reflection about c lies inside the window on four unsaturated neighbours."""
    h, w = chans[0][0].shape
    yy, xx = np.mgrid[0:h, 0:w]
    sel = np.hypot(xx - c[0], yy - c[1]) <= radius
    rx, ry = 2 * c[0] - xx, 2 * c[1] - yy
    inside = (rx >= 0) & (rx <= w - 1) & (ry >= 0) & (ry <= h - 1)
    crd = [np.clip(ry, 0, h - 1), np.clip(rx, 0, w - 1)]
    pairs = []
    for J, live in chans:
        lv = map_coordinates(live.astype(float), crd, order=1)
        ok = sel & live & inside & (lv > 0.999)  # all four neighbours of the reflected sample unsaturated
        if ok.sum() >= 8:
            pairs.append((J, xx[ok].astype(float), yy[ok].astype(float), J[ok]))
    return pairs


def _bilinear(Jf, h, w, base, x, y, slopes=True):
    """Bilinear samples of stacked (h, w) windows, flattened into Jf: at the points (x, y)
    of the windows starting at the flat offsets base (clamped to the window, as
    map_coordinates' mode 'nearest' inside it), and (slopes) the slopes d/dx, d/dy there."""
    x, y = np.clip(x, 0, w - 1), np.clip(y, 0, h - 1)
    x0 = np.minimum(np.floor(x), w - 2).astype(int)
    y0 = np.minimum(np.floor(y), h - 2).astype(int)
    fx, fy = x - x0, y - y0
    i = base + y0 * w + x0
    j00, j01, j10, j11 = Jf[i], Jf[i + 1], Jf[i + w], Jf[i + w + 1]
    top, bot = j00 + fx * (j01 - j00), j10 + fx * (j11 - j10)
    if not slopes:
        return top + fy * (bot - top)
    return top + fy * (bot - top), (1 - fy) * (j01 - j00) + fy * (j11 - j10), bot - top


def _symmetric_draws(ctx, noisy, steps=20):
    """The symmetric centre (one pass from ctx's, as :func:`symmetric_centre` with iters=1)
    of each noisy window (n, h, w, 3) at once: background planes, the pairs at the centre
    (:func:`_pairs`' rules, per window and channel), then Gauss-Newton on the residuals
    J(x) - J(2c - x) with their analytic bilinear slopes (what symmetric_centre's
    least_squares solves, without its overhead). Returns (n, 2), NaN rows for windows with
    no pairs, no settling within steps, or more than 1.5 px from the centre."""
    n, h, w, nc = noisy.shape
    ring, excl, c0 = ctx["ring"], ctx["excl"], np.asarray(ctx["c"], float)
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    A = np.column_stack([np.ones(int(ring.sum())), xx[ring], yy[ring]])
    chs = noisy.transpose(0, 3, 1, 2)  # (n, 3, h, w)
    coef, *_ = np.linalg.lstsq(A, chs[:, :, ring].reshape(n * nc, -1).T, rcond=None)
    coef = coef.T.reshape(n, nc, 3, 1, 1)
    Jf = (chs - (coef[:, :, 0] + coef[:, :, 1] * xx + coef[:, :, 2] * yy)).ravel()
    live = (chs < SAT) if excl is None else (chs < SAT) & ~excl
    rx, ry = 2 * c0[0] - xx, 2 * c0[1] - yy
    inside = (rx >= 0) & (rx <= w - 1) & (ry >= 0) & (ry <= h - 1)
    # the pixels of the disk whose reflection lies in the window: only there can a pair be
    sy, sx = np.nonzero((np.hypot(xx - c0[0], yy - c0[1]) <= ctx["radius"]) & inside)
    base = (np.arange(n * nc) * (h * w)).reshape(n, nc, 1)
    lv = _bilinear(live.ravel().astype(float), h, w, base, rx[sy, sx], ry[sy, sx])[0]  # (n, nc, S)
    ok = live[:, :, sy, sx] & (lv > 0.999)
    ok &= ok.sum(axis=2, keepdims=True) >= 8  # a channel with fewer than 8 pairs is left out
    d, k, j = np.nonzero(ok)
    px, py, pb = sx[j].astype(float), sy[j].astype(float), (d * nc + k) * (h * w)
    Jv = Jf[pb + (py * w + px).astype(int)]
    c, settled = _gauss_newton(Jf, h, w, pb, d, px, py, Jv, np.repeat(c0[None], n, axis=0), steps)
    good = settled & (np.hypot(*(c - c0).T) <= 1.5)
    return np.where(good[:, None], c, np.nan)


def centroid_noise(ctx, sigma_n, n=NOISE_DRAWS, seed=0):
    """1-sigma (per axis, px) of the centre from the image noise: the measurement
    (background planes, the symmetric centre from the found one, one pass) repeated on the
    window with n draws of Gaussian noise of the measured level added to its unsaturated
    samples (saturated ones carry no noise), rounded and clipped as the camera would.
    Seeded: the same image gives the same sigma."""
    rng = np.random.default_rng(seed)
    win = ctx["win"]
    live = win < SAT
    if ctx["symmetric"]:  # the n draws in one call: the same stream as n calls one after another
        noisy = np.where(live, np.clip(np.rint(win + rng.normal(0.0, sigma_n, (n, *win.shape))), 0, 255), win)
        cs = [c for c in _symmetric_draws(ctx, noisy) if np.all(np.isfinite(c))]
    else:
        cs = []
        for _ in range(n):
            noisy = np.where(live, np.clip(np.rint(win + rng.normal(0.0, sigma_n, win.shape)), 0, 255), win)
            got = centroid(noisy, ctx["ring"], ctx["c"], ctx["sig_w"], ctx["excl"])
            if got is not None:
                cs.append(got[0])
    if len(cs) < n // 2:
        return float("inf")
    cs = np.array(cs)
    return float(np.sqrt(np.mean(np.sum((cs - ctx["c"]) ** 2, axis=1)) / 2))


def jpeg_blockiness(roi, off):
    """How much stronger the grey steps across JPEG's 8 x 8 block borders are than inside
    the blocks, over the region roi (h, w, 3) whose top-left is image pixel off: about 0
    (+-0.12) for a raw or PNG image, 0.6-2.7 for JPEG at quality 70-95 (rendered rooms)."""
    g = roi.astype(np.float32).mean(axis=2)
    dx, dy = np.abs(np.diff(g, axis=1)), np.abs(np.diff(g, axis=0))
    bx = (np.arange(dx.shape[1]) + off[0]) % 8 == 7
    by = (np.arange(dy.shape[0]) + off[1]) % 8 == 7
    if not bx.any() or not by.any() or bx.all() or by.all():
        return 0.0
    inner = dx[:, ~bx].mean() + dy[~by].mean()
    return float((dx[:, bx].mean() + dy[by].mean()) / max(inner, 1e-6) - 1.0)


def centre_sigma_px(noise_px, asymmetry, jpeg=False, clipped=True):
    """The centre's 1-sigma pixel uncertainty (per axis): its noise (:func:`centroid_noise`),
    a floor CENTROID_FLOOR_PX and a systematic part ASYM_GAIN x the blob's measured
    asymmetry, in quadrature. The two constants were set on rendered rooms (other seeds
    than benchmarks/bench_laser.py's, with glints beside the dot and lamps near it) so
    that error / sigma has an RMS of about 0.7 there and stays below 2. jpeg : the image
    went through JPEG (:func:`jpeg_blockiness` above JPEG_BLOCKINESS): its quantisation
    error, smooth within a block and so missed by the noise draws and the symmetric fit's
    residual, adds JPEG_FLOOR_PX (JPEG_UNCLIPPED_FLOOR_PX for a spot with no clipped core, clipped False)."""
    jp = (JPEG_FLOOR_PX if clipped else JPEG_UNCLIPPED_FLOOR_PX) if jpeg else 0.0
    return float(math.sqrt(noise_px ** 2 + CENTROID_FLOOR_PX ** 2 + (ASYM_GAIN * (asymmetry or 0.0)) ** 2 + jp ** 2))


# the level of a clipped core's contour, as a fraction of the way from the background to the clip in the channel
# that clips last (min of B, G, R: the red halo does not raise it). Halfway: JPEG's error on a plateau (a few to
# 8 levels at quality 75, the cores' pixels 246-253 of a 250 clip) and the background's noise are both far from
# it; for a beam whose light falls off monotonically from its axis every level set is centred on the axis
CORE_LEVEL = 0.5
# the levels whose contours' centres measure how lopsided the beam's profile is (see core_centre): a quarter of the
# way to the clip (the core's flank, where a lopsided halo or a real beam's asymmetric profile shows) and three
# quarters (the plateau's shoulder); both far from the noise (a few levels of a 150-250 span) as CORE_LEVEL is
LOPSIDED_LEVELS = (0.25, 0.75)


def _plateau_centre(z, core, c0, level=CORE_LEVEL):
    """Centre of the clipped plateau: the area centroid of the contour (marching squares,
    skimage.measure.find_contours) of z at CORE_LEVEL that closes about the core (the
    component of core nearest c0). None when no closed contour holds it."""
    from skimage.measure import find_contours, points_in_poly
    lab, n = ndimage.label(core)
    if n == 0:
        return None
    ys, xs = np.nonzero(lab)
    k = lab[ys, xs][np.argmin((xs - c0[0]) ** 2 + (ys - c0[1]) ** 2)]
    inner = np.array([[ys[lab[ys, xs] == k].mean(), xs[lab[ys, xs] == k].mean()]])  # (row, col) of the core
    for cnt in find_contours(z, level):
        if len(cnt) < 4 or np.hypot(*(cnt[0] - cnt[-1])) > 1e-6 or not points_in_poly(inner, cnt)[0]:
            continue  # open, or not about this core
        y, x = cnt[:, 0], cnt[:, 1]
        cross = x[:-1] * y[1:] - x[1:] * y[:-1]
        a = 0.5 * cross.sum()
        if abs(a) > 1e-9:
            return np.array([((x[:-1] + x[1:]) * cross).sum() / (6 * a), ((y[:-1] + y[1:]) * cross).sum() / (6 * a)])
    return None


def core_centre(win, clip, core, ring, sigma_n, c0, n=NOISE_DRAWS, seed=0):
    """The centre of a core clipped to white, from the clipped plateau itself: (c (2,),
    its noise 1-sigma per axis, px, its lopsidedness, px) or None.

    The beam's axis is where its light is strongest; the camera clips the top of that
    light to a plateau whose edge is the level set of the beam's profile at the clip
    level: for any profile that falls off monotonically from the axis, that level set
    is centred on it. The red halo round a real core is the beam's scatter and the
    other camera's optics (blooming, flare), often lopsided (a real core 1-3 px off its
    halo's centre): it confirms the colour but does not place the centre. Per pixel
    z = min over channels of (v - bg) / (clip - bg) (1 where all three clip); the
    plateau's edge is found to sub-pixel by :func:`_plateau_centre`, and its noise by
    n draws of Gaussian noise of the measured level on the unclipped pixels (seeded).
    win (h, w, 3) float; clip (3,) the channels' clip levels; core (h, w) bool, the
    pixels clipped in every channel; ring (h, w) bool, the background's pixels, to which a
    plane per channel is fitted (a core beside a lamp sits on a slope, which would move a
    level set towards the bright side)."""
    h, w = core.shape
    yy, xx = np.mgrid[0:h, 0:w]
    A = np.column_stack([np.ones(int(ring.sum())), xx[ring], yy[ring]]).astype(float)
    coef, *_ = np.linalg.lstsq(A, win[ring].astype(float), rcond=None)  # (3, 3): a plane per channel
    bg = coef[0] + xx[..., None] * coef[1] + yy[..., None] * coef[2]
    span = np.maximum(np.asarray(clip, float) - bg, 1.0)

    def zmap(w):
        return np.clip(np.min((w - bg) / span, axis=2), -1.0, 1.0)

    z0 = zmap(win)
    c = _plateau_centre(z0, core, c0)
    if c is None:
        return None
    lop = 0.0
    for level in LOPSIDED_LEVELS:
        cl = _plateau_centre(z0, core, c, level)
        if cl is not None:
            lop = max(lop, float(np.hypot(*(cl - c))))
    rng = np.random.default_rng(seed)
    live = ~core[:, :, None] & (win < np.asarray(clip, float))
    cs = []
    for _ in range(n):
        noisy = np.where(live, np.clip(np.rint(win + rng.normal(0.0, sigma_n, win.shape)), 0, 255), win)
        got = _plateau_centre(zmap(noisy), core, c)
        if got is not None:
            cs.append(got)
    if len(cs) < n // 2:
        return c, float("inf"), lop
    cs = np.array(cs)
    return c, float(np.sqrt(np.mean(np.sum((cs - c) ** 2, axis=1)) / 2)), lop
