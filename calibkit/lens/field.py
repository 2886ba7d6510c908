"""The sensor field: a smooth displacement of the OCam model's pixels, for lenses the OCam model
alone cannot follow (a catadioptric camera whose mirror is off the camera's axis, a tilted sensor).

A field model projects as OCam does, then moves the pixel:

    q = q0 + f(q0),   q0 = A s + (cx, cy)   (lens.ocam_np.sensor_to_pixel without a field)

f (2,) px is a tensor-product cubic B-spline (scipy.interpolate.NdBSpline) with nx by ny
coefficients per component on uniform knots spanning the image's rectangle [-0.5, w - 0.5] x
[-0.5, h - 0.5]; beyond it f keeps its value at the nearest edge. Its inverse, pixel to q0, is
the chord form of Newton's iteration on q0 + f(q0) = q (f moves a pixel by a few px where it
bends by much less than one px per px, so the iteration contracts).

The field's numbers ride at the end of the params vector (lens.layout.field_block), so that every
projection that takes (params, order) takes the field with them::

    nx, ny, x_lo, y_lo, x_hi, y_hi, fx (nx * ny), fy (nx * ny)

fx and fy in NdBSpline's (nx, ny) order, raveled; px. Pure numpy and scipy, no jax.
"""

import math
from functools import lru_cache

import numpy as np

HEADER = 6
DEGREE = 3
# chord steps at most (module docstring). Measured on opencv-omnidir's 16x12 field, 200,000 pixels:
# the median residual is 7e-11 px after 2 steps, the worst falls 20-fold a step, 6e-12 px after 8
NEWTON_STEPS = 10
INVERSE_TOL_PX = 1e-10
MIN_KNOTS = DEGREE + 1  # a cubic B-spline needs 4 coefficients per axis
MAX_KNOTS = 64


def knots_across(n_corners: int) -> int:
    """How many spline coefficients (knots) across the image a calibration of n_corners inlier
    corners supports: sqrt(n / 3), 8..24 (15 for the ~720 corners of a 15-view 8x6 session: denser
    knots lower the RMS further but the spline then follows the noise and its projection wanders
    between the corners). The --field advice and the cross-check's mrcal splined model use it."""
    return int(np.clip(round(math.sqrt(n_corners / 3.0)), 8, 24))


def size(nx: int, ny: int) -> int:
    """Numbers of a field block of nx by ny coefficients: the header and both components."""
    return HEADER + 2 * nx * ny


def block(shape, image_size, coef=None) -> np.ndarray:
    """The params tail (size(nx, ny),) of a field of shape (nx, ny) over an image (w, h) px, with
    coefficients coef (2, nx, ny) px (zero: no displacement)."""
    nx, ny = (int(v) for v in shape)
    w, h = image_size
    c = np.zeros((2, nx, ny)) if coef is None else np.asarray(coef, np.float64).reshape(2, nx, ny)
    return np.concatenate([[nx, ny, -0.5, -0.5, w - 0.5, h - 0.5], c.ravel()])


def parts(fb):
    """(nx, ny), lo (2,), hi (2,), coefficients (nx, ny, 2) of a field block."""
    nx, ny = int(fb[0]), int(fb[1])
    return (nx, ny), np.asarray(fb[2:4], np.float64), np.asarray(fb[4:6], np.float64), \
        np.moveaxis(np.asarray(fb[HEADER:], np.float64).reshape(2, nx, ny), 0, -1)


def scaled(fb, s: float) -> np.ndarray:
    """The block of the same field on images resized by s (lens.model.scale_model): the span's
    ends map as pixel centres, x' = (x + 0.5) s - 0.5, and the displacements scale by s (uniform
    knots map with their ends, so the field is the same one, exactly)."""
    out = np.array(fb, np.float64)
    out[2:6] = (out[2:6] + 0.5) * s - 0.5
    out[HEADER:] *= s
    return out


def check(fb) -> None:
    """ValueError naming what makes a field block no field."""
    fb = np.asarray(fb, np.float64)
    if fb.size < HEADER:
        raise ValueError(f"a sensor field needs {HEADER} header numbers, got {fb.size}")
    nx, ny = fb[0], fb[1]
    if not (nx == int(nx) and ny == int(ny) and MIN_KNOTS <= nx <= MAX_KNOTS and MIN_KNOTS <= ny <= MAX_KNOTS):
        raise ValueError(f"sensor field of {nx:g} x {ny:g} coefficients: each must be an integer "
                         f"{MIN_KNOTS}..{MAX_KNOTS}")
    if fb.size != size(int(nx), int(ny)):
        raise ValueError(f"a {int(nx)}x{int(ny)} sensor field has {size(int(nx), int(ny))} numbers, got {fb.size}")
    if not (fb[4] > fb[2] and fb[5] > fb[3]):
        raise ValueError("sensor field's span is empty")


def knots(n: int, lo: float, hi: float) -> np.ndarray:
    """(n + DEGREE + 1,) uniform knots whose n cubic B-splines span [lo, hi] (its ends are the
    knots DEGREE and n)."""
    h = (hi - lo) / (n - DEGREE)
    return lo + h * np.arange(-DEGREE, n + 1)


@lru_cache(maxsize=8)
def _spline(key):
    from scipy.interpolate import NdBSpline
    fb = np.frombuffer(key)
    (nx, ny), lo, hi, c = parts(fb)
    t = (knots(nx, lo[0], hi[0]), knots(ny, lo[1], hi[1]))
    return NdBSpline(t, c, DEGREE), t, lo, hi


def spline(fb):
    """(NdBSpline of f, its knots (tx, ty), lo, hi), built once per block."""
    return _spline(np.ascontiguousarray(fb, np.float64).tobytes())


def _inside(fb, q):
    _, _, lo, hi = spline(fb)
    return np.clip(np.asarray(q, np.float64), lo, hi)


def displacement(fb, q0):
    """f(q0) (N, 2) px at pixels q0 (N, 2)."""
    return spline(fb)[0](_inside(fb, q0))


def gradient(fb, q0):
    """d f / d q0 (N, 2, 2): [.., i, j] = d f_i / d q0_j; 0 beyond the span (f is held there)."""
    b, _, lo, hi = spline(fb)
    q = np.asarray(q0, np.float64)
    c = _inside(fb, q)
    out = np.stack([b(c, nu=(1, 0)), b(c, nu=(0, 1))], axis=-1)
    held = (q != c)  # (N, 2): the coordinate clipped, f constant along it
    return np.where(held[:, None, :], 0.0, out)


def design(fb, q0):
    """(N, nx * ny) sparse CSR: d f_i / d coefficient of component i, at pixels q0 (N, 2)."""
    from scipy import sparse
    from scipy.interpolate import NdBSpline
    _, t, _, _ = spline(fb)
    D = NdBSpline.design_matrix(_inside(fb, q0), t, DEGREE)
    # scipy 1.18 sizes the matrix by the last column used: every coefficient gets its column
    return sparse.csr_matrix((D.data, D.indices, D.indptr), shape=(D.shape[0], int(fb[0]) * int(fb[1])))


def forward(fb, q0):
    """Pixels q = q0 + f(q0) (N, 2) of the field-free pixels q0 (N, 2)."""
    q0 = np.asarray(q0, np.float64)
    return q0 + displacement(fb, q0)


def inverse(fb, q):
    """Field-free pixels q0 (N, 2) with q0 + f(q0) = q (N, 2). NaN rows stay NaN.

    The chord method from q - f(q): Newton's step with the Jacobian I + df/dq0 taken once, at
    the start. f bends by a few hundredths of a px per px, and its slope changes by less over
    the few px q0 moves, so each step gains one to five digits. A point leaves once its residual is
    below INVERSE_TOL_PX, and later steps evaluate the spline at the points left only."""
    q = np.asarray(q, np.float64)
    ok = np.all(np.isfinite(q), axis=1)
    qz = np.where(ok[:, None], q, 0.0)
    q0 = qz - displacement(fb, qz)
    J = gradient(fb, q0) + np.eye(2)
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    todo = np.arange(len(q0))  # the points not yet within INVERSE_TOL_PX: most leave after 2 steps
    for _ in range(NEWTON_STEPS):
        r = q0[todo] + displacement(fb, q0[todo]) - qz[todo]
        far = np.abs(r).max(axis=1) > INVERSE_TOL_PX
        todo, r = todo[far], r[far]
        if not len(todo):
            break
        Jt, dt = J[todo], det[todo, None]
        q0[todo] -= np.stack([Jt[:, 1, 1] * r[:, 0] - Jt[:, 0, 1] * r[:, 1],
                              Jt[:, 0, 0] * r[:, 1] - Jt[:, 1, 0] * r[:, 0]], axis=1) / dt
    return np.where(ok[:, None], q0, np.nan)


def largest(fb) -> float:
    """The largest coefficient's size, px (a bound on |f|: B-splines are a partition of unity)."""
    c = parts(fb)[3]
    return float(np.max(np.linalg.norm(c, axis=-1)))


def describe(fb, image_size) -> str:
    """One line on a field block: its shape and how far it moves the image's pixels."""
    (nx, ny), _, _, _ = parts(fb)
    w, h = image_size
    X, Y = np.meshgrid(np.linspace(-0.5, w - 0.5, 65), np.linspace(-0.5, h - 0.5, 49))
    d = np.linalg.norm(displacement(fb, np.column_stack([X.ravel(), Y.ravel()])), axis=1)
    return (f"sensor field {nx}x{ny} (cubic B-spline over the image): moves pixels by up to {np.max(d):.2f} px, "
            f"{np.sqrt(np.mean(d * d)):.2f} px RMS over the image; its {2 * nx * ny} coefficients are in the model file")
