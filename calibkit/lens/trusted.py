"""The trusted region of a camera model: the directions where its projection is supported
by the calibration's observations (calibration.trusted computes it), as opposed to the
valid region (lens.ocam_np.valid_region), where the polynomial is merely defined.

Representation (angular, authoritative). A ray v (camera frame: x right, y down,
z forward) has the off-axis angle theta = atan2(|v_xy|, v_z) and the azimuth
phi = atan2(v_y, v_x) in [0, 2 pi). The azimuths are cut into n equal sectors, sector k
holding phi in [k, k + 1) * 2 pi / n. In sector k the rays with
theta_lo[k] <= theta <= theta_hi[k] (rad) are trusted; NaN in both: no ray of the sector.
A ray is trusted only where its pixel is inside the image, too (:func:`trusted_pixels`).

The pixel polygon (closed, (K, 2) px, x = column, y = row, 0-based, integer = pixel
centre) is the outer edge of that region drawn through the model and clipped to the image,
as mrcal's valid_intrinsics_region is; a region with a blind centre (theta_lo > 0, a
catadioptric lens) also has an inner polygon. They are pictures of the angular region,
made by :func:`boundary_polygon`, for other tools and figures; masks use the angles.

Figures (degrees only here, at the edge, for files and printing):
- ``fov_deg``: twice the largest trusted off-axis angle, 2 max_k theta_hi[k]: the trusted
  counterpart of the model's ``fov_deg`` (twice the largest valid angle, the extrapolated
  limit). In some direction a ray that far off axis is trusted.
- ``cone_deg``: the full angle of the largest cone about the optical axis trusted in
  every direction, 2 min_k theta_hi[k]; 0 when a sector is empty or the axis itself is not
  trusted (a blind centre).
"""

from dataclasses import dataclass

import numpy as np

from . import ocam_np

POLYGON_POINTS_PER_SECTOR = 4


@dataclass(frozen=True, eq=False)
class TrustedRegion:
    """theta_lo, theta_hi : (n,) rad per azimuth sector (NaN: empty sector).
    threshold_px : the projection uncertainty (1 sigma, px) the region stays below.
    margin_rad : how far beyond the observed corners' angles the region reaches.
    method : one line saying how it was made. polygon : (K, 2) closed outer boundary, px;
    inner_polygon : (K', 2) closed inner boundary or None. per_sector : the polygons' points
    per sector's arc, less one (boundary_polygon)."""

    theta_lo: np.ndarray
    theta_hi: np.ndarray
    threshold_px: float
    margin_rad: float
    method: str
    polygon: np.ndarray
    inner_polygon: np.ndarray | None = None
    per_sector: int = POLYGON_POINTS_PER_SECTOR

    @property
    def n_sectors(self) -> int:
        return int(self.theta_hi.shape[0])

    @property
    def fov_deg(self) -> float:
        """2 max theta_hi, deg (0 for an empty region)."""
        hi = self.theta_hi[np.isfinite(self.theta_hi)]
        return float(np.degrees(2 * hi.max())) if hi.size else 0.0

    @property
    def cone_deg(self) -> float:
        """Full angle, deg, of the largest cone about the axis trusted in every direction."""
        if not np.all(np.isfinite(self.theta_hi)) or np.any(self.theta_lo > 0):
            return 0.0
        return float(np.degrees(2 * self.theta_hi.min()))

    @property
    def blind_theta_deg(self) -> float:
        """The smallest trusted off-axis angle over all sectors, deg (0: the axis is trusted)."""
        lo = self.theta_lo[np.isfinite(self.theta_lo)]
        return float(np.degrees(lo.min())) if lo.size else float("nan")


def ray_angles(v):
    """(theta (N,), phi (N,)) rad of rays v (N, 3): off-axis angle and azimuth in [0, 2 pi)."""
    v = np.asarray(v, np.float64)
    theta = np.arctan2(np.hypot(v[:, 0], v[:, 1]), v[:, 2])
    return theta, np.mod(np.arctan2(v[:, 1], v[:, 0]), 2 * np.pi)


def sector_of(phi, n):
    """(N,) sector index of azimuths phi (N,) rad, n sectors."""
    return np.minimum((np.mod(phi, 2 * np.pi) * (n / (2 * np.pi))).astype(np.int64), n - 1)


def contains(theta_lo, theta_hi, v):
    """(N,) True where ray v (N, 3) lies in the angular region (theta_lo, theta_hi (n,) rad);
    False for a NaN ray or an empty sector. The image bound is :func:`trusted_pixels`'s."""
    theta, phi = ray_angles(v)
    ok = np.isfinite(theta) & np.isfinite(phi)
    k = sector_of(np.where(ok, phi, 0.0), len(theta_hi))
    lo, hi = np.asarray(theta_lo)[k], np.asarray(theta_hi)[k]
    with np.errstate(invalid="ignore"):
        return ok & (theta >= lo) & (theta <= hi)


def in_image(q, image_size):
    """(N,) True where pixel q (N, 2) is finite and inside the image rectangle (edges included)."""
    w, h = image_size
    q = np.asarray(q, np.float64)
    with np.errstate(invalid="ignore"):
        return (np.isfinite(q).all(axis=1) & (q[:, 0] >= -0.5) & (q[:, 0] <= w - 0.5)
                & (q[:, 1] >= -0.5) & (q[:, 1] <= h - 0.5))


def trusted_pixels(region: TrustedRegion, v, q, image_size):
    """(N,) True where ray v (N, 3), seen at pixel q (N, 2), is in the region and the image."""
    return contains(region.theta_lo, region.theta_hi, v) & in_image(q, image_size)


def boundary_polygon(model, theta_per_sector, per_sector=POLYGON_POINTS_PER_SECTOR):
    """(K, 2) closed polygon, px: the rays at theta_per_sector[k] (rad; NaN: the axis)
    across each sector's azimuths, projected by model (exact numpy world2cam) and clamped
    to the image rectangle. Consecutive sectors are joined at their shared azimuth, so a
    step between two sectors' limits is a radial edge. model : CameraModel (or any object
    with params, order, rho_max, theta_max, image_size)."""
    n = len(theta_per_sector)
    th = np.where(np.isfinite(theta_per_sector), theta_per_sector, 0.0)
    th = np.minimum(th, model.theta_max)
    k = np.repeat(np.arange(n), per_sector + 1)
    frac = np.tile(np.linspace(0.0, 1.0, per_sector + 1), n)
    phi = (k + frac) * (2 * np.pi / n)
    t = th[k]
    v = np.stack([np.sin(t) * np.cos(phi), np.sin(t) * np.sin(phi), np.cos(t)], axis=1)
    q, _ = ocam_np.world2cam(model.params, model.order, v, model.rho_max, model.theta_max)
    q = np.where(np.isfinite(q), q, np.asarray(model.center)[None])
    w, h = model.image_size
    q = np.column_stack([np.clip(q[:, 0], -0.5, w - 0.5), np.clip(q[:, 1], -0.5, h - 0.5)])
    keep = np.ones(len(q), bool)
    keep[1:] = np.any(np.abs(np.diff(q, axis=0)) > 1e-9, axis=1)  # drop repeated points
    q = q[keep]
    return np.concatenate([q, q[:1]])


def make_region(model, theta_lo, theta_hi, threshold_px, margin_rad, method,
                per_sector=POLYGON_POINTS_PER_SECTOR) -> TrustedRegion:
    """The TrustedRegion of per-sector limits (rad), with its polygons drawn through model
    (per_sector + 1 points along each sector's arc)."""
    lo = np.asarray(theta_lo, np.float64).copy()
    hi = np.asarray(theta_hi, np.float64).copy()
    inner = None
    if np.any(np.nan_to_num(lo) > 0):
        inner = boundary_polygon(model, lo, per_sector)
    return TrustedRegion(lo, hi, float(threshold_px), float(margin_rad), str(method),
                         boundary_polygon(model, hi, per_sector), inner, int(per_sector))


def clipped(region: TrustedRegion, model, theta_max) -> TrustedRegion:
    """The region with every sector's limit at most theta_max (rad): the part of it an
    export limited to theta <= theta_max holds."""
    hi = np.minimum(region.theta_hi, theta_max)
    lo = region.theta_lo.copy()
    empty = ~(lo <= hi)
    hi[empty], lo[empty] = np.nan, np.nan
    return make_region(model, lo, hi, region.threshold_px, region.margin_rad, region.method, region.per_sector)


def rescaled(region: TrustedRegion, s: float) -> TrustedRegion:
    """The region of the same camera with images resized by s (lens.model.scale_model): the
    angles stay, pixels map x' = (x + 0.5) s - 0.5."""
    f = lambda p: None if p is None else (np.asarray(p) + 0.5) * s - 0.5  # noqa: E731
    return TrustedRegion(region.theta_lo, region.theta_hi, region.threshold_px * s, region.margin_rad,
                         region.method, f(region.polygon), f(region.inner_polygon), region.per_sector)
