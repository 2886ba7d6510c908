"""The CameraModel value: a lens model name, its parameters, the image size,
and what is derived from them once (the valid field of view and the fast inverse).

Numpy in, numpy out, in the README's conventions: pixels (N, 2) as (x = column,
y = row), 0-based, integer = pixel centre; rays and points (N, 3) in the camera
frame x right, y down, z forward.
"""

from dataclasses import dataclass, field, replace

import numpy as np

from .._jax import jnp
from . import ocam

FAST_PATH_TARGET_PX = 1e-3  # we fit the inverse to this; the contract is < 0.01 px
_MAX_INVERSE_DEGREE = 48


@dataclass(frozen=True, eq=False)
class CameraModel:
    """An immutable calibrated camera.

    lensmodel : 'ocamN'.  params : (n,) as ``ocam.params_info(N)``.
    image_size : (width, height) px.  rho_max : sensor radius (px) bounding the
    valid region.  theta_max : half field of view, rad.  inverse : Chebyshev
    coefficients of rho(theta) on [0, theta_max].  fast_error_px : measured worst
    pixel error of the fast path against the exact one over the field of view.
    stdev : (n,) parameter standard deviations or None.  provenance : dict.
    """

    lensmodel: str
    params: np.ndarray
    image_size: tuple
    rho_max: float
    theta_max: float
    inverse: np.ndarray
    fast_error_px: float
    stdev: np.ndarray | None = None
    provenance: dict = field(default_factory=dict)

    @property
    def order(self) -> int:
        return ocam.order_of(self.lensmodel)

    @property
    def params_info(self) -> list:
        return ocam.params_info(self.order)

    @property
    def fov_deg(self) -> float:
        return float(np.degrees(2 * self.theta_max))

    @property
    def center(self) -> np.ndarray:
        """Distortion centre (cx, cy), px."""
        return np.asarray(self.params[self.order:self.order + 2])

    def cam2world(self, px, with_mask=False):
        """(N, 2) pixels -> (N, 3) unit rays; NaN rows beyond the valid region."""
        q = _as_points(px, 2)
        n = q.shape[0]
        v, ok = ocam.cam2world_jit(jnp.asarray(self.params), self.order, jnp.asarray(padded(q, self.center)),
                                   self.rho_max)
        v, ok = np.asarray(v)[:n], np.asarray(ok)[:n]
        return (v, ok) if with_mask else v

    def world2cam(self, points, exact=False, with_mask=False):
        """(N, 3) points in the camera frame -> (N, 2) pixels; NaN rows outside the field of view.

        exact=False uses the fitted inverse (error <= fast_error_px); exact=True root-finds.
        """
        p = _as_points(points, 3)
        n = p.shape[0]
        p = jnp.asarray(padded(p, (0.0, 0.0, 1.0)))
        prm = jnp.asarray(self.params)
        if exact:
            q, ok = ocam.world2cam_jit(prm, self.order, p, self.rho_max, self.theta_max)
        else:
            q, ok = ocam.world2cam_fast_jit(prm, self.order, p, jnp.asarray(self.inverse), self.theta_max)
        q, ok = np.asarray(q)[:n], np.asarray(ok)[:n]
        return (q, ok) if with_mask else q

    def with_provenance(self, **kw):
        return replace(self, provenance={**self.provenance, **kw})


MIN_BUCKET = 64


def bucket(n: int) -> int:
    """The padded length for n rows: a power of two, at least MIN_BUCKET.

    jax compiles once per shape; padding every call to one of a few lengths keeps
    that to a handful of compilations per lens model instead of one per call."""
    return max(MIN_BUCKET, 1 << max(int(n) - 1, 0).bit_length())


def padded(a, fill) -> np.ndarray:
    """(N, D) rows followed by copies of ``fill`` (D,) up to ``bucket(N)`` rows.

    The fill must be a harmless input (the centre pixel, the forward ray)."""
    a = np.asarray(a, dtype=np.float64)
    out = np.empty((bucket(a.shape[0]), a.shape[1]))
    out[:a.shape[0]] = a
    out[a.shape[0]:] = fill
    return out


def _as_points(x, dim):
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1 and a.shape[0] == dim:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != dim:
        raise ValueError(f"expected an (N, {dim}) array, got shape {a.shape}")
    return a


def image_rho(params, order, image_size) -> float:
    """Largest sensor radius (px) inside the image: the farthest image corner."""
    w, h = image_size
    corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
    s = np.asarray(ocam.pixel_to_sensor(jnp.asarray(params), order, jnp.asarray(corners)))
    return float(np.max(np.linalg.norm(s, axis=1)))


def monotonic_limit(params, order, rho_hi, n=4096) -> float:
    """Largest rho <= rho_hi with theta(rho) strictly increasing on [0, rho]; 0 if none."""
    rho = np.linspace(0.0, rho_hi, n + 1)
    th = np.unwrap(np.asarray(ocam.theta_of_rho(jnp.asarray(params), order, jnp.asarray(rho))))
    bad = np.nonzero(np.diff(th) <= 0)[0]
    return float(rho_hi if bad.size == 0 else rho[bad[0]])


def _exact_rho(params, order, theta, rho_max):
    theta = np.asarray(theta, dtype=np.float64)
    th = padded(theta[:, None], 0.0)[:, 0]
    return np.asarray(ocam.solve_rho_jit(jnp.asarray(params), order, jnp.asarray(th), rho_max))[:theta.shape[0]]


def affine_gain(params, order) -> float:
    """Largest factor by which the affine stretch lengthens a sensor radius: a radial
    error of 1 px becomes at most this many pixels. The largest singular value,
    sampled over 16 azimuths as the fast-path fit always has."""
    az = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    A = np.array([[1.0, params[order + 4]], [params[order + 3], params[order + 2]]])
    return float(np.max(np.linalg.norm(A @ np.stack([np.cos(az), np.sin(az)]), axis=0)))


def fit_inverse(params, order, rho_max, theta_max, target_px=FAST_PATH_TARGET_PX):
    """Chebyshev interpolant of rho(theta) on [0, theta_max] and its measured worst error, px.

    The degree grows until the worst pixel error over a dense grid of theta
    (and 16 azimuths, so the affine stretch counts) is below ``target_px``.
    """
    cheb = np.polynomial.chebyshev.Chebyshev
    th_test = np.linspace(0.0, theta_max, 20001)
    rho_test = _exact_rho(params, order, th_test, rho_max)
    gain = affine_gain(params, order)
    best = None
    for deg in range(6, _MAX_INVERSE_DEGREE + 1, 2):
        fit = cheb.interpolate(lambda t: _exact_rho(params, order, t, rho_max), deg, domain=[0.0, theta_max])
        err = float(np.max(np.abs(fit(th_test) - rho_test)) * gain)
        if best is None or err < best[1]:
            best = (fit.coef.copy(), err)
        if err < target_px:
            break
    return best


def make_model(lensmodel, params, image_size, stdev=None, provenance=None) -> CameraModel:
    """Build a CameraModel, deriving its valid region and fast inverse.

    Raises ValueError when the parameters give no valid lens (a0 <= 0, a
    singular affine, or theta(rho) not increasing from the centre).
    """
    order = ocam.order_of(lensmodel)
    params = np.asarray(params, dtype=np.float64).copy()
    if params.shape != (ocam.n_params(order),):
        raise ValueError(f"{lensmodel} takes {ocam.n_params(order)} parameters, got {params.shape}")
    if not np.all(np.isfinite(params)):
        raise ValueError("parameters contain NaN or infinity")
    if params[0] <= 0:
        raise ValueError(f"a0 = {params[0]:g}: must be > 0 (z forward; OCamCalib's ss[0] is -a0)")
    c, d, e = params[order + 2:order + 5]
    if abs(c - d * e) < 1e-6:
        raise ValueError(f"affine c={c:g} d={d:g} e={e:g} is singular")
    w, h = (int(v) for v in image_size)
    if w <= 0 or h <= 0:
        raise ValueError(f"image size {image_size} is not positive")
    rho_img = image_rho(params, order, (w, h))
    rho_max = monotonic_limit(params, order, rho_img)
    if rho_max <= 0.05 * rho_img:
        raise ValueError("theta(rho) is not increasing away from the centre: not a valid lens")
    theta_max = float(ocam.theta_of_rho(jnp.asarray(params), order, jnp.asarray(rho_max)))
    inverse, err = fit_inverse(params, order, rho_max, theta_max)
    return CameraModel(lensmodel, params, (w, h), rho_max, theta_max, inverse, err,
                       None if stdev is None else np.asarray(stdev, dtype=np.float64),
                       dict(provenance or {}))
