"""The projection-uncertainty map: the 1-sigma uncertainty, px, of where a
calibration's model projects each pixel's ray, over a grid of cell centres.

Pixels in calibkit's conventions: (x = column, y = row), 0-based, integer = pixel
centre; grid_x (W',) along x, grid_y (H',) along y, maps (H', W').
"""

import numpy as np

from ..calibration.uncertainty import cell_centre_grid  # noqa: F401 (the report's grid, re-exported)


def uncertainty_map(cal, grid=(64, 48)):
    """(grid_x (W',), grid_y (H',), sigma_px (H', W')): the 1-sigma projection
    uncertainty, px, of cal.model at a grid of pixels.

    Each pixel's ray (cal.model.cam2world) is held fixed in the camera frame and
    the intrinsics' covariance cal.cov_intrinsics is propagated through world2cam
    (calibration.uncertainty.projection_sigma). NaN outside the valid region (or
    everywhere when the calibration has no covariance).
    """
    from ..calibration.uncertainty import projection_sigma
    m = cal.model
    gx, gy = cell_centre_grid(m.image_size, grid)
    X, Y = np.meshgrid(gx, gy)
    px = np.column_stack([X.ravel(), Y.ravel()])
    rays = m.cam2world(px)
    ok = np.all(np.isfinite(rays), axis=1)
    sigma = np.full(px.shape[0], np.nan)
    if ok.any() and cal.cov_intrinsics is not None:
        sigma[ok] = projection_sigma(m, np.asarray(cal.cov_intrinsics), rays[ok])
    return gx, gy, sigma.reshape(len(gy), len(gx))
