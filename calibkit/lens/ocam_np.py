"""The OCam model in numpy (no jax): the projections both ways, the exact inverse rho(theta)
and the fast Chebyshev one with its measured worst error, the valid region (rho_max,
theta_max) and the checks of a parameter vector. CameraModel projects through these;
make_model derives a model's valid region and fast inverse with them, and a model file's
stored copies are checked against them on load (lens.files). The arithmetic of lens.ocam's
jax functions, which the calibration's tests differentiate (tests/test_lens.py holds the two
to agree).

params : (N + 5,) as layout.params_info(N), then a sensor field's block where the model has one
(lens.field: pixels move by f after the affine; every function here takes it); rho px on the
sensor; theta rad off axis.
"""

import numpy as np

from . import field, layout

FAST_PATH_TARGET_PX = 1e-3  # we fit the inverse to this; the contract is < 0.01 px
MAX_INVERSE_DEGREE = 48
AFFINE_SINGULAR = 1e-6      # |c - d e| below this: the affine has no usable inverse


def horner(coef, x):
    """sum_k coef[k] x^k, ascending coefficients: np.polynomial.polynomial.polyval's
    arithmetic exactly, without its per-call overhead (the exact root calls it 40
    times per projection)."""
    acc = coef[-1] + x * 0.0
    for c in coef[-2::-1]:
        acc = c + acc * x
    return acc


def g_of_rho(params, order, rho):
    """g(rho) = a0 + a2 rho^2 + ... + aN rho^N."""
    return horner(layout.poly_coefficients(params, order), rho)


def theta_of_rho(params, order, rho):
    """Off-axis angle (rad) of the ray at sensor radius rho (px)."""
    rho = np.asarray(rho, dtype=np.float64)
    return np.arctan2(rho, g_of_rho(params, order, rho))


def _dtheta_drho(params, order, rho):
    coef = layout.poly_coefficients(params, order)
    g = horner(coef, rho)
    dg = horner(np.polynomial.polynomial.polyder(coef), rho)
    return (g - rho * dg) / (rho * rho + g * g)


def affine(params, order):
    """A (2, 2) and the centre (2,): pixel q = A s + centre for a sensor point s."""
    c, d, e = layout.cde(params, order)
    return np.array([[1.0, e], [d, c]]), np.array(layout.centre(params, order), np.float64)


def affine_inverse(params, order):
    """A^-1 (2, 2): the sensor point s = A^-1 (q - centre) of a pixel q."""
    c, d, e = layout.cde(params, order)
    return np.array([[c, -e], [-d, 1.0]]) / (c - d * e)


def field_free(params, order, q):
    """(N, 2) pixels with the model's sensor field undone (lens.field.inverse); q itself without one."""
    fb = layout.field_block(params, order)
    return field.inverse(fb, q) if len(fb) else q


def pixel_to_sensor(params, order, q):
    """(N, 2) pixels -> (N, 2) sensor points A^-1 (q0 - centre), q0 the pixel without the sensor
    field, the affine inverted in closed form (LAPACK's solve spawns threads on many rows)."""
    c, d, e = layout.cde(params, order)
    u = np.asarray(field_free(params, order, q), np.float64) - layout.centre(params, order)
    det = c - d * e
    return np.stack([(c * u[:, 0] - e * u[:, 1]) / det, (u[:, 1] - d * u[:, 0]) / det], axis=1)


def sensor_to_pixel(params, order, s):
    """(N, 2) sensor points -> (N, 2) pixels A s + centre, moved by the sensor field if any."""
    A, ctr = affine(params, order)
    q = s @ A.T + ctr
    fb = layout.field_block(params, order)
    return field.forward(fb, q) if len(fb) else q


def theta_of_pixels(params, order, q, rho_max=np.inf):
    """(N,) off-axis angle, rad, of the rays of pixels q (N, 2); NaN beyond rho_max
    (as CameraModel.cam2world's rays)."""
    A, ctr = affine(params, order)
    s = np.linalg.solve(A, (np.asarray(field_free(params, order, q), np.float64) - ctr).T).T
    rho = np.linalg.norm(s, axis=-1)
    return np.where(rho <= rho_max * (1 + 1e-12), theta_of_rho(params, order, rho), np.nan)


def image_rho(params, order, image_size) -> float:
    """Largest sensor radius (px) inside the image: the farthest image corner."""
    w, h = image_size
    corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
    A, ctr = affine(params, order)
    # solve, not pixel_to_sensor: the two round differently, and every stored valid
    # region and fast inverse carries these (an OCamCalib invpol fit moves by 1e-5 with them)
    s = np.linalg.solve(A, (field_free(params, order, corners) - ctr).T).T
    return float(np.max(np.linalg.norm(s, axis=1)))


def monotonic_limit(params, order, rho_hi, n=4096) -> float:
    """Largest rho <= rho_hi with theta(rho) strictly increasing on [0, rho]; 0 if none."""
    rho = np.linspace(0.0, rho_hi, n + 1)
    th = np.unwrap(theta_of_rho(params, order, rho))
    bad = np.nonzero(np.diff(th) <= 0)[0]
    return float(rho_hi if bad.size == 0 else rho[bad[0]])


EXACT_TABLE = 64   # cells of the table that brackets each root for exact_rho's Newton


def exact_rho(params, order, theta, rho_max, iters_bisect=34, iters_newton=3):
    """rho in [0, rho_max] with theta_of_rho(rho) = theta (the same root lens.ocam's jax
    world2cam finds, to machine precision); NaN for NaN, 0 at or below theta = 0,
    rho_max at or beyond theta(rho_max).

    theta(rho) is tabulated on EXACT_TABLE equal cells of [0, rho_max]; where the table
    increases, each theta's cell brackets its root (theta is continuous) and a Newton
    iteration safeguarded by that bracket (a step leaving it bisects instead) converges
    in a few steps. A table that does not increase (a lens folding back inside rho_max)
    falls back to bisection over the whole range, then Newton (iters_bisect, iters_newton)."""
    theta = np.asarray(theta, dtype=np.float64)
    coef = layout.poly_coefficients(params, order)
    dcoef = np.polynomial.polynomial.polyder(coef)
    rk = np.linspace(0.0, rho_max, EXACT_TABLE + 1)
    tk = np.arctan2(rk, horner(coef, rk))
    if not np.all(np.diff(tk) > 0):
        return _bisect_rho(params, order, theta, rho_max, iters_bisect, iters_newton)
    k = np.clip(np.searchsorted(tk, theta), 1, EXACT_TABLE)  # tk[k - 1] < theta <= tk[k] inside the range
    lo, hi = rk[k - 1], rk[k]
    t0, t1 = tk[k - 1], tk[k]
    r = np.clip(lo + (theta - t0) * ((hi - lo) / (t1 - t0)), lo, hi)  # the chord: Newton's start
    tol = 4.0 * np.finfo(np.float64).eps * rho_max
    for _ in range(60):  # 60 bisections alone would reach tol: a bound, never reached
        g = horner(coef, r)
        f = np.arctan2(r, g) - theta
        d = (g - r * horner(dcoef, r)) / (r * r + g * g)
        below = f < 0
        lo, hi = np.where(below, r, lo), np.where(below, hi, r)
        nr = r - f / d
        nr = np.where((nr >= lo) & (nr <= hi), nr, 0.5 * (lo + hi))
        step = np.abs(nr - r)
        r = nr
        if not np.any(step > tol):  # NaN steps (NaN theta) do not hold the loop
            break
    return np.where(np.isnan(theta), np.nan, r)


def _bisect_rho(params, order, theta, rho_max, iters_bisect=34, iters_newton=3):
    """exact_rho by bisection over [0, rho_max], then Newton: any continuous theta(rho)."""
    lo, hi = np.zeros_like(theta), np.full_like(theta, rho_max)
    for _ in range(iters_bisect):
        mid = 0.5 * (lo + hi)
        up = theta_of_rho(params, order, mid) < theta
        lo, hi = np.where(up, mid, lo), np.where(up, hi, mid)
    r = 0.5 * (lo + hi)
    for _ in range(iters_newton):
        r = np.clip(r - (theta_of_rho(params, order, r) - theta) / _dtheta_drho(params, order, r), lo, hi)
    return r


def affine_gain(params, order) -> float:
    """Largest factor by which the affine stretch lengthens a sensor radius: a radial
    error of 1 px becomes at most this many pixels (sampled over 16 azimuths)."""
    az = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    A, _ = affine(params, order)
    return float(np.max(np.linalg.norm(A @ np.stack([np.cos(az), np.sin(az)]), axis=0)))


ERROR_GRID = 20001  # thetas on [0, theta_max] over which a fast inverse's worst error is measured


def inverse_error_px(params, order, rho_max, theta_max, coefficients) -> float:
    """Worst pixel error of a Chebyshev inverse (coefficients of rho on [0, theta_max],
    variable 2 theta / theta_max - 1) against the exact root, over a dense theta grid."""
    th = np.linspace(0.0, theta_max, ERROR_GRID)
    return _inverse_error(coefficients, th, exact_rho(params, order, th, rho_max), theta_max,
                          affine_gain(params, order))


def _inverse_error(coefficients, th, exact, theta_max, gain) -> float:
    fast = np.polynomial.chebyshev.chebval(2.0 * th / theta_max - 1.0, coefficients)
    return float(np.max(np.abs(fast - exact)) * gain)


def fit_inverse(params, order, rho_max, theta_max, target_px=FAST_PATH_TARGET_PX):
    """Chebyshev interpolant of rho(theta) on [0, theta_max] and its measured worst error, px.

    The degree grows until the worst pixel error over a dense grid of theta
    (times the affine's gain) is below ``target_px``; the grid's exact roots are
    found once for every degree tried."""
    cheb = np.polynomial.chebyshev.Chebyshev
    th = np.linspace(0.0, theta_max, ERROR_GRID)
    exact, gain = exact_rho(params, order, th, rho_max), affine_gain(params, order)
    best = None
    for deg in range(6, MAX_INVERSE_DEGREE + 1, 2):
        fit = cheb.interpolate(lambda t: exact_rho(params, order, t, rho_max), deg, domain=[0.0, theta_max])
        err = _inverse_error(fit.coef, th, exact, theta_max, gain)
        if best is None or err < best[1]:
            best = (fit.coef.copy(), err)
        if err < target_px:
            break
    return best


def check_params(params, order):
    """ValueError naming what makes ``params`` no lens: non-finite, a0 <= 0, a singular affine."""
    if not np.all(np.isfinite(params)):
        raise ValueError("parameters contain NaN or infinity")
    if layout.a0(params) <= 0:
        raise ValueError(f"a0 = {layout.a0(params):g}: must be > 0 (z forward; OCamCalib's ss[0] is -a0)")
    c, d, e = layout.cde(params, order)
    if abs(c - d * e) < AFFINE_SINGULAR:
        raise ValueError(f"affine c={c:g} d={d:g} e={e:g} is singular (|c - d e| < {AFFINE_SINGULAR:g})")
    fb = layout.field_block(params, order)
    if len(fb):
        field.check(fb)


# A field model's valid region also ends where d theta / d rho falls below this fraction of its
# value at the centre (1 / a0): a pixel there spans ten times the angle a central one does, the
# polynomial is folding back, and rho(theta)'s near-vertical tangent is beyond what the fast
# path's Chebyshev series holds to 0.01 px (measured on opencv-omnidir's 16x12 field model:
# 3.0 px to the monotonic limit, 7e-4 px to 10 %). The field models are newer than every plain
# model file, whose stored region keeps the monotonic rule alone.
FIELD_SLOPE_FLOOR = 0.1


def slope_limit(params, order, rho_hi, floor, n=4096) -> float:
    """Largest rho <= rho_hi with d theta / d rho >= floor / a0 on [0, rho]."""
    rho = np.linspace(0.0, rho_hi, n + 1)
    low = np.nonzero(_dtheta_drho(params, order, rho) * layout.a0(params) < floor)[0]
    return float(rho_hi if low.size == 0 else rho[max(low[0] - 1, 0)])


def valid_region(params, order, image_size):
    """(rho_max px, theta_max rad): out to the farthest image corner, or to where
    theta(rho) stops increasing (a field model: FIELD_SLOPE_FLOOR). ValueError when that
    leaves no lens."""
    rho_img = image_rho(params, order, image_size)
    rho_max = monotonic_limit(params, order, rho_img)
    if len(layout.field_block(params, order)):
        rho_max = slope_limit(params, order, rho_max, FIELD_SLOPE_FLOOR)
    if rho_max <= 0.05 * rho_img:
        raise ValueError("theta(rho) is not increasing away from the centre: not a valid lens")
    return rho_max, float(theta_of_rho(params, order, rho_max))


# ---- projections in numpy: for code that projects a few thousand points once (exports'
# region grids, checks) and must not pay jax's start-up; the same arithmetic as lens.ocam

def cam2world(params, order, q, rho_max=np.inf):
    """(N, 2) pixels -> ((N, 3) unit rays, (N,) valid), NaN rays beyond rho_max: lens.ocam.cam2world
    in closed form."""
    s = pixel_to_sensor(params, order, q)
    rho = np.linalg.norm(s, axis=-1)
    v = np.concatenate([s, g_of_rho(params, order, rho)[:, None]], axis=-1)
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    valid = rho <= rho_max * (1 + 1e-12)
    v[~valid] = np.nan
    return v, valid


def world2cam(params, order, p, rho_max, theta_max, inverse=None):
    """(N, 3) points -> ((N, 2) pixels, (N,) valid): the exact root (inverse None) or the
    Chebyshev fast path (inverse given), NaN beyond theta_max or at the origin (lens.ocam's
    exact world2cam, and the fast path CameraModel.world2cam takes by default).

    The norms are written out and the series evaluated in place (chebval's operations, in its
    order): the same bits as np.linalg.norm and np.polynomial.chebyshev.chebval, a third less
    time on an image-sized grid (the undistort and rectified-view remap tables)."""
    p = np.asarray(p, np.float64)
    theta, az, r2 = off_axis(p)
    z = p[:, 2]
    valid = (theta <= theta_max * (1 + 1e-12)) & (np.sqrt(r2 + z * z) > 0)
    if inverse is None:
        rho = exact_rho(params, order, np.where(valid, theta, 0.0), rho_max)
    else:
        rho = chebval_inplace(2.0 * theta / theta_max - 1.0, inverse)
    q = sensor_to_pixel(params, order, az * rho[:, None])
    return np.where(valid[:, None], q, np.nan), valid


def off_axis(p):
    """Off-axis angle theta (N,) rad, unit azimuth (N, 2) (0 on the axis) and squared distance
    from the axis (N,) of points p (N, 3) in the camera frame. The norm written out gives
    np.linalg.norm's bits in less time."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    r2 = x * x + y * y
    norm = np.sqrt(r2)
    theta = np.arctan2(norm, z)
    pos = norm > 0
    az = np.where(pos[:, None], p[:, :2] / np.where(pos, norm, 1.0)[:, None], 0.0)
    return theta, az, r2


def chebval_inplace(x, c):
    """np.polynomial.chebyshev.chebval(x, c) for a float64 array x and 3 or more coefficients:
    its Clenshaw recurrence, operation for operation, without a new array per step."""
    if len(c) < 3:
        return np.polynomial.chebyshev.chebval(x, c)
    x2 = 2 * x
    c0, c1, tmp = np.full_like(x, c[-2]), np.full_like(x, c[-1]), np.empty_like(x)
    for i in range(3, len(c) + 1):
        tmp[...] = c0
        np.subtract(c[-i], c1, out=c0)
        np.multiply(c1, x2, out=c1)
        c1 += tmp
    np.multiply(c1, x, out=c1)
    return np.add(c0, c1, out=c1)
