"""The CameraModel value: a lens model name, its parameters, the image size,
and what is derived from them once (the valid field of view and the fast inverse).

Projection is numpy (lens.ocam_np, the same arithmetic as the jax functions of lens.ocam
that the calibration differentiates): no command that only reads, checks, prints or applies
a model loads jax. On a few thousand points numpy is the faster, and at every size it needs
no start-up or compilation (measured, 1280x720 model: 10,000 points 1.0-2.6 ms against jax's
1.4-10 ms warm; on an image-sized grid the fast path is 0.22 s against jax's 0.05 s warm,
less than jax's start-up).

Numpy in, numpy out, in the README's conventions: pixels (N, 2) as (x = column,
y = row), 0-based, integer = pixel centre; rays and points (N, 3) in the camera
frame x right, y down, z forward.
"""

import math
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from . import field as sensor_field, layout, ocam_np
from .ocam_np import FAST_PATH_TARGET_PX, affine_gain, image_rho, monotonic_limit  # noqa: F401 (API)


# The largest image side calibkit takes, px: OpenCV's remap (and warpAffine, warpPerspective)
# assert that every side of the source and destination is below SHRT_MAX (32767).
MAX_IMAGE_SIDE = 32766


def image_size_problem(size):
    """None when `size` is (w, h), two integers 1..MAX_IMAGE_SIDE (a bool is not one), else
    what is wrong, in words. The one check of every image size calibkit hands to OpenCV
    (a model file's, undistort's --size, a decoded image's)."""
    try:
        w, h = size
    except (TypeError, ValueError):
        return "not two numbers (width, height)"
    for v in (w, h):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            return f"{v!r} is not a number of pixels"
        if not math.isfinite(v) or v != int(v) or v < 1:
            return f"{v!r} is not a positive integer"
        if v > MAX_IMAGE_SIDE:
            return f"a side of {int(v)} px, beyond the {MAX_IMAGE_SIDE} px that OpenCV's remap takes"
    return None


@dataclass(frozen=True, eq=False)
class CameraModel:
    """An immutable calibrated camera.

    lensmodel : 'ocamN', or 'ocamN-fieldNXxNY' with a sensor field (lens.field).
    params : (n,) as ``layout.model_params_info(lensmodel)``.
    image_size : (width, height) px.  rho_max : sensor radius (px) bounding the
    valid region.  theta_max : half field of view, rad.  inverse : Chebyshev
    coefficients of rho(theta) on [0, theta_max].  fast_error_px : measured worst
    pixel error of the fast path against the exact one over the field of view.
    stdev : (n,) parameter standard deviations or None.  provenance : dict.
    trusted : the lens.trusted.TrustedRegion where observations support the model, or
    None when unknown (a model file that predates it, an imported OCamCalib file).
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
    trusted: object = None

    @property
    def order(self) -> int:
        return layout.order_of(self.lensmodel)

    @property
    def params_info(self) -> list:
        return layout.model_params_info(self.lensmodel)

    @property
    def field_shape(self):
        """(nx, ny) of the sensor field (lens.field), None without one."""
        return layout.field_shape(self.lensmodel)

    @property
    def fov_deg(self) -> float:
        return float(np.degrees(2 * self.theta_max))

    @property
    def center(self) -> np.ndarray:
        """Distortion centre (cx, cy), px."""
        return np.asarray(layout.centre(self.params, self.order))

    @property
    def center_sigma(self) -> np.ndarray | None:
        """The centre's standard deviations (cx, cy), px; None without parameter stdevs."""
        return None if self.stdev is None else np.asarray(layout.centre(self.stdev, self.order))

    @property
    def trusted_fov_deg(self) -> float | None:
        """Twice the largest trusted off-axis angle, deg (lens.trusted); None when unknown."""
        return None if self.trusted is None else self.trusted.fov_deg

    def cam2world(self, px, with_mask=None, with_trusted=None):
        """(N, 2) pixels -> (N, 3) unit rays; NaN rows beyond the valid region.
        The masks: `cam2world_checked`. with_mask / with_trusted: the older spelling of it,
        a tuple whose length follows the flags (DeprecationWarning)."""
        got = self.cam2world_checked(px, trusted=bool(with_trusted))
        return got.values if with_mask is None and with_trusted is None else _old_tuple(got, with_mask, with_trusted)

    def world2cam(self, points, exact=False, with_mask=None, with_trusted=None):
        """(N, 3) points in the camera frame -> (N, 2) pixels; NaN rows outside the field of view.

        exact=False uses the fitted inverse (error <= fast_error_px); exact=True root-finds.
        The masks: `world2cam_checked`. with_mask / with_trusted: the older spelling of it,
        a tuple whose length follows the flags (DeprecationWarning).
        """
        got = self.world2cam_checked(points, exact, trusted=bool(with_trusted))
        return got.values if with_mask is None and with_trusted is None else _old_tuple(got, with_mask, with_trusted)

    def cam2world_checked(self, px, trusted=True) -> "Checked":
        """`cam2world` with its masks: Checked(rays (N, 3), valid (N,), trusted (N,) or None).
        trusted=False leaves the trusted mask out (None)."""
        q = _as_points(px, 2)
        v, ok = ocam_np.cam2world(np.asarray(self.params, np.float64), self.order, q, self.rho_max)
        return Checked(v, ok, self._trusted(ok, v, q) if trusted else None)

    def world2cam_checked(self, points, exact=False, trusted=True) -> "Checked":
        """`world2cam` with its masks: Checked(pixels (N, 2), valid (N,), trusted (N,) or None).
        trusted=False leaves the trusted mask out (None)."""
        p = _as_points(points, 3)
        q, ok = ocam_np.world2cam(np.asarray(self.params, np.float64), self.order, p, self.rho_max, self.theta_max,
                                  None if exact else np.asarray(self.inverse, np.float64))
        return Checked(q, ok, self._trusted(ok, p, q) if trusted else None)

    def _trusted(self, ok, v, q):
        """The trusted mask of rays (or points) v and their pixels q, or None without a region."""
        if self.trusted is None:
            return None
        from . import trusted
        return ok & trusted.trusted_pixels(self.trusted, v, q, self.image_size)

    def with_provenance(self, **kw):
        return replace(self, provenance={**self.provenance, **kw})

    def with_trusted(self, region):
        """The same model carrying the trusted region `region` (lens.trusted.TrustedRegion or None)."""
        return replace(self, trusted=region)


class Checked(NamedTuple):
    """A projection and its masks. values : (N, 2) pixels or (N, 3) unit rays, NaN rows where
    not valid. valid : (N,) inside the field of view (the valid region). trusted : (N,) valid
    and inside the trusted region and the image (lens.trusted), or None when the model has no
    trusted region (a model file that predates it, an imported one: recalibrate to know it)."""
    values: np.ndarray
    valid: np.ndarray
    trusted: "np.ndarray | None"


def _old_tuple(got: Checked, with_mask, with_trusted):
    """The older flags' tuple: (values, valid if with_mask, trusted if with_trusted)."""
    import warnings
    from ..errors import CalibkitError
    warnings.warn("world2cam/cam2world(with_mask=, with_trusted=) are world2cam_checked/cam2world_checked, "
                  "which always return (values, valid, trusted)", DeprecationWarning, stacklevel=3)
    if with_trusted and got.trusted is None:
        raise CalibkitError("this model has no trusted region (a model file made before calibkit stored one, "
                            "or an imported file): recalibrate to know where it is supported by observations")
    if not (with_mask or with_trusted):
        return got.values
    return (got.values,) + ((got.valid,) if with_mask else ()) + ((got.trusted,) if with_trusted else ())


def _as_points(x, dim):
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1 and a.shape[0] == dim:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != dim:
        raise ValueError(f"expected an (N, {dim}) array, got shape {a.shape}")
    return a


def fit_inverse(params, order, rho_max, theta_max, target_px=FAST_PATH_TARGET_PX):
    return ocam_np.fit_inverse(np.asarray(params, np.float64), order, rho_max, theta_max, target_px)


def make_model(lensmodel, params, image_size, stdev=None, provenance=None) -> CameraModel:
    """Build a CameraModel, deriving its valid region and fast inverse.

    Raises ValueError when the parameters give no valid lens (a0 <= 0, a
    singular affine, or theta(rho) not increasing from the centre).
    """
    order = layout.order_of(lensmodel)
    params = np.asarray(params, dtype=np.float64).copy()
    n = layout.n_model_params(lensmodel)
    if params.shape != (n,):
        raise ValueError(f"{lensmodel} takes {n} parameters, got {params.shape}")
    ocam_np.check_params(params, order)
    why = image_size_problem(image_size)
    if why:
        raise ValueError(f"image size {tuple(image_size)!r}: {why}")
    w, h = (int(v) for v in image_size)
    rho_max, theta_max = ocam_np.valid_region(params, order, (w, h))
    inverse, err = ocam_np.fit_inverse(params, order, rho_max, theta_max)
    return CameraModel(lensmodel, params, (w, h), rho_max, theta_max, inverse, err,
                       None if stdev is None else np.asarray(stdev, dtype=np.float64),
                       dict(provenance or {}))


def scale_model(model: CameraModel, s: float, image_size=None) -> CameraModel:
    """The model of the same camera whose images are resized by `s` (s < 1: decimated),
    as ``cv2.resize(image, None, fx=s, fy=s)`` makes them: pixel centres map by
    x' = (x + 0.5) s - 0.5, so cx' = (cx + 0.5) s - 0.5 (and cy); the sensor radius scales
    by s, so g'(rho') = s g(rho' / s): a_k' = a_k s^(1 - k); the affine (c, d, e) is unitless
    and stays. Every ray sees pixel q' of the new model exactly where it sees q of the old.
    image_size : the new (w, h), default round(w s), round(h s). Stdevs scale like their
    parameters."""
    s = float(s)
    if not (np.isfinite(s) and s > 0):
        raise ValueError(f"scale {s!r} is not > 0")
    order = model.order
    powers = np.array(layout.poly_exponents(order), dtype=np.float64)
    factor = layout.pack(s ** (1.0 - powers), (s, s), (1.0, 1.0, 1.0))
    n = layout.n_params(order)
    p = np.asarray(model.params, dtype=np.float64).copy()
    p[:n] *= factor
    p[layout.params_index(order).centre] += 0.5 * s - 0.5
    if len(p) > n:  # the sensor field lives in pixels: its span maps as the centre, its values scale by s
        p[n:] = sensor_field.scaled(p[n:], s)
    w, h = model.image_size
    size = (max(1, round(w * s)), max(1, round(h * s))) if image_size is None else tuple(image_size)
    stdev = None
    if model.stdev is not None:  # a stdev scales as its parameter; the field header's are 0 and stay
        stdev = np.asarray(model.stdev, dtype=np.float64).copy()
        stdev[:n] *= factor
        stdev[n + sensor_field.HEADER:] *= s
    out = make_model(model.lensmodel, p, size, stdev, {**model.provenance, "scaled_by": s})
    if model.trusted is not None:
        from .trusted import rescaled
        out = out.with_trusted(rescaled(model.trusted, s))
    return out


def decimation_factor(image_size, max_side) -> int:
    """The integer factor k that brings an image of image_size (w, h) to at most max_side
    px a side (1: none)."""
    return max(1, math.ceil(max(image_size) / float(max_side)))


def decimate(image, model: CameraModel, k: int):
    """(image decimated by the integer k with cv2.INTER_AREA, the model scaled to match):
    pixel x of the image is x' = (x + 0.5) / k - 0.5 of the decimated one
    (:func:`full_px` maps back)."""
    import cv2
    small = cv2.resize(image, None, fx=1.0 / k, fy=1.0 / k, interpolation=cv2.INTER_AREA)
    return small, scale_model(model, 1.0 / k, (small.shape[1], small.shape[0]))


def full_px(q, k):
    """Pixels q (..., 2) of an image decimated by k, in the full image: x = (x' + 0.5) k - 0.5."""
    return (np.asarray(q, dtype=np.float64) + 0.5) * k - 0.5
