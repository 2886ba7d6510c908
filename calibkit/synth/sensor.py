"""The synthetic camera's sensor, shared by every renderer (checkerboard views, rooms,
SLAM sequences): the sub-pixel sample rays of each pixel and the one image development
path from linear light to an 8-bit image.

Pixels as everywhere in calibkit: x = column, y = row, 0-based, integer = pixel
centre. A pixel is the mean of s x s samples on a regular grid over its square (a box
filter); their rays are the model's cam2world (unit vectors, camera frame), cached per
model and s. theta (H, W) is each pixel centre's angle off the optical axis, radians
(NaN beyond the model's valid region).

Development (:func:`develop`): exposure, vignetting (gain 1 - vignetting
(theta / theta_max)^2), bloom (the blurred excess over saturation: lamps, windows and
the laser dot glow), a Gaussian optical blur, the scale to grey levels, additive
Gaussian noise, rounding and clipping to uint8. The checkerboard renderer works in grey
levels already (full_scale 1) and blurs before vignetting (``blur_first``); the room
renderer works in radiance (full_scale 255: radiance 1.0 is grey level 255 at exposure 1)
and blurs last.
"""

import cv2
import numpy as np

from .._jax import jnp

OUTSIDE_LENS = 4.0  # grey level of pixels whose ray is beyond the model's valid region: they get no light

_ray_cache = {}  # one entry, ~90 MB for 1032x778 at s = 3
_column_cache = {}


def subsample_rays(model, s: int):
    """Unit rays (H*s*W*s, 3) float32 (a jax array) of the s x s sub-pixel samples of every
    pixel, in row-major order of the (H*s, W*s) sample grid, and theta (H, W) of the pixel centres."""
    # keyed by content, not identity: default_true_model() builds a new but equal model each call
    key = (model.lensmodel, np.asarray(model.params).tobytes(), tuple(model.image_size), model.rho_max, s)
    if key in _ray_cache:
        return _ray_cache[key]
    w, h = model.image_size
    off = (np.arange(s) + 0.5) / s - 0.5  # box filter: samples tile the pixel's square
    xs = (np.arange(w)[:, None] + off).ravel()
    rows_per_chunk = 64  # bounds jax's working memory
    rays = np.empty((h * s * w * s, 3))
    for r0 in range(0, h, rows_per_chunk):
        ys = (np.arange(r0, min(r0 + rows_per_chunk, h))[:, None] + off).ravel()
        q = np.stack(np.broadcast_arrays(xs[None, :], ys[:, None]), axis=-1).reshape(-1, 2)
        rays[r0 * s * w * s:r0 * s * w * s + len(q)] = model.cam2world(q)
    xc, yc = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    centre = model.cam2world(np.stack([xc.ravel(), yc.ravel()], 1))
    theta = np.arccos(np.clip(centre[:, 2], -1, 1)).reshape(h, w)  # NaN beyond the valid region
    # float32 on the device: 0.1 um at 1 m is far below a pixel, and it halves the memory traffic
    rays = jnp.asarray(rays, dtype=jnp.float32)
    _ray_cache.clear()
    _ray_cache[key] = (rays, theta)
    return rays, theta


def ray_columns(model, s: int):
    """:func:`subsample_rays` as three contiguous float32 numpy columns (rays beyond the
    lens set to +z), the mask of those (None if none) and theta (H, W); cached."""
    key = (model.lensmodel, np.asarray(model.params).tobytes(), tuple(model.image_size), model.rho_max, s)
    if key not in _column_cache:
        rays_j, theta = subsample_rays(model, s)
        rays = np.asarray(rays_j)
        lens = ~np.isfinite(rays[:, 2])
        cols = [np.ascontiguousarray(np.where(lens, np.float32(v), rays[:, k])) for k, v in enumerate((0, 0, 1))]
        _column_cache.clear()
        _column_cache[key] = (tuple(cols), lens if lens.any() else None, theta)
    return _column_cache[key]


def pixel_mean(samples, h, w, s):
    """(H*s*W*s, C) samples in :func:`subsample_rays` order -> (H, W, C) float32 pixel means."""
    c = samples.shape[-1]
    a = samples.reshape(h, s, w, s, c)
    img = np.zeros((h, w, c), np.float32)
    for i in range(s):
        for j in range(s):
            img += a[:, i, :, j]
    img *= np.float32(1.0 / (s * s))
    return img


def sensor_noise(rng, sigma, shape):
    """Gaussian read noise, grey levels: (shape) float32 drawn from rng, or None when sigma <= 0."""
    return rng.normal(0.0, sigma, shape).astype(np.float32) if sigma > 0 else None


def develop(light, theta, theta_max, *, exposure=1.0, vignetting=0.0, bloom=0.0, blur_px=0.0, full_scale=1.0,
            noise=None, blur_first=False):
    """Linear light (H, W) or (H, W, C) float32 -> the 8-bit image (light is not changed).

    light * exposure; blur (Gaussian, sigma blur_px px, reflected border) here when
    blur_first; vignetting gain 1 - vignetting (theta / theta_max)^2 (1 where theta is
    NaN); bloom (bloom x the excess over 1.0 blurred at 3 and 14 px); blur here unless
    blur_first; x full_scale (1.0 in full_scale is grey level full_scale); + noise
    (grey levels, an array of light's shape, or None); rounding and clipping to 0..255.
    """
    img = light * np.float32(exposure)
    if blur_first:
        img = _blur(img, blur_px)
    if vignetting:
        gain = np.nan_to_num(1.0 - vignetting * (theta / theta_max) ** 2, nan=1.0).astype(np.float32)
        img *= gain if img.ndim == 2 else gain[:, :, None]
    if bloom:
        over = np.maximum(img - 1.0, 0.0)
        if over.any():
            glow = 0.22 * cv2.GaussianBlur(over, (0, 0), 3.0) + 0.10 * cv2.GaussianBlur(over, (0, 0), 14.0)
            img += np.float32(bloom) * glow
    if not blur_first:
        img = _blur(img, blur_px)
    if full_scale != 1.0:
        img *= full_scale
    if noise is not None:
        img += noise
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _blur(img, blur_px):
    if blur_px > 0:
        return cv2.GaussianBlur(img, (0, 0), sigmaX=float(blur_px), borderType=cv2.BORDER_REFLECT)
    return img

