"""Samples of calibkit's projection over a model's valid region, for fitting and checking
exports.

A sample is a pixel q (x = column, y = row, 0-based, integer = pixel centre) inside the
image with its unit ray v (camera frame: x right, y down, z forward) and its off-axis angle
theta = atan2(|v_xy|, v_z), radians. A region is every such pixel with theta <= theta_lim.
"""

import math

import numpy as np

from ..errors import CalibkitError
from ..lens import ocam_np, trusted


def rays(model, q):
    """(N, 3) calibkit rays of (N, 2) pixels and the (N,) mask of valid ones (numpy: the
    region grids are made once per export, and jax's start-up would cost more than they do)."""
    return ocam_np.cam2world(model.params, model.order, np.asarray(q, float).reshape(-1, 2), model.rho_max)


def pixels(model, v):
    """(N, 2) calibkit pixels (exact inverse) of (N, 3) rays and the (N,) mask of valid ones."""
    return ocam_np.world2cam(model.params, model.order, np.asarray(v, float).reshape(-1, 3), model.rho_max,
                             model.theta_max)


def theta(v):
    """(N,) angle off the optical axis, radians, of (N, 3) rays."""
    return np.arctan2(np.linalg.norm(v[:, :2], axis=1), v[:, 2])


def in_image(model, q):
    """(N,) True where the pixel is finite and inside the image rectangle (edges included)."""
    return trusted.in_image(q, model.image_size)


class Region:
    """Pixels of a model's valid region with their rays and off-axis angles, at a fit
    density and at a denser, offset evaluation density; subsets by a theta limit."""

    def __init__(self, model, fit_cells=128, eval_factor=3.0):
        self.model = model
        w, h = model.image_size
        self.step = max(w, h) / fit_cells
        self.fit = self._grid(self.step, 0.0)
        self.eval = self._grid(self.step / eval_factor, 0.37 * self.step / eval_factor)
        self.theta_max = float(min(model.theta_max, max(self.fit[2].max(), self.eval[2].max())))

    def _grid(self, step, offset):
        w, h = self.model.image_size
        xs = np.unique(np.concatenate([[-0.5], np.arange(-0.5 + offset, w - 0.5, step), [w - 0.5]]))
        ys = np.unique(np.concatenate([[-0.5], np.arange(-0.5 + offset, h - 0.5, step), [h - 0.5]]))
        q = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
        q = np.concatenate([q, self.model.center[None]])  # the centre itself
        v, ok = rays(self.model, q)
        q, v = q[ok], v[ok]
        return q, v, theta(v)

    def cone(self, theta_lim, n=720):
        """Directions exactly theta_lim off axis that land inside the image, and their pixels."""
        if theta_lim >= self.model.theta_max:
            return np.zeros((0, 2)), np.zeros((0, 3))
        az = np.linspace(0, 2 * np.pi, n, endpoint=False)
        v = np.stack([np.sin(theta_lim) * np.cos(az), np.sin(theta_lim) * np.sin(az),
                      np.full(n, np.cos(theta_lim))], 1)
        q, ok = pixels(self.model, v)
        keep = ok & in_image(self.model, q)
        return q[keep], v[keep]

    def samples(self, theta_lim, which="fit"):
        """(pixels (N, 2), rays (N, 3)) of the region theta <= theta_lim: the grid `which`
        ("fit" or "eval") plus the region's boundary cone (360 or 1440 directions)."""
        q, v, th = self.fit if which == "fit" else self.eval
        sel = th <= theta_lim
        qc, vc = self.cone(theta_lim, 360 if which == "fit" else 1440)
        return np.concatenate([q[sel], qc]), np.concatenate([v[sel], vc])

    def limit_for(self, fov_deg):
        """theta limit (rad) of a requested full field of view; the whole region for None."""
        if fov_deg is None:
            return self.theta_max
        lim = math.radians(float(fov_deg)) / 2
        if not (0 < lim <= self.theta_max * (1 + 1e-9)):
            raise CalibkitError(f"requested field of view {fov_deg:g} deg is outside (0, {2 * math.degrees(self.theta_max):.2f}]"
                                " deg, the model's field of view inside the image")
        return min(lim, self.theta_max)
