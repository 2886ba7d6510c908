"""One photo through the measurement stages, for the SLAM loop: the laser's height,
checked against the ceiling's height estimate, then the ceiling corners in the robot
frame with their covariances.

The ceiling is one plane, so its height above the (level) camera is the same wherever
the robot is: every photo's laser height measures the same number. A laser height far
from the ceiling's means the beam did not reach the ceiling: the robot is under a
table or a shelf (the dot is on its underside, ~0.4 m above the camera), a person is
in the way, or the photo is from another room. Then the whole photo is REJECTED: the
"ceiling" it sees is not this ceiling, and corners computed at its height would be wrong.

The ceiling's height is not whichever photo came first: :func:`ceiling_height` takes
all photos' laser heights (``slam run`` has them all on disk and finds every dot before
the filter starts) and keeps the largest cluster of heights consistent under the gate
below, fused by inverse variance (:func:`fuse_height`). A majority outvotes an early
photo under a table; a tie goes to the higher cluster (what blocks a beam is below the
ceiling, never above it). The photos outside the cluster are rejected with their reason.

Gate: |H_laser - H_prior| > GATE_SIGMAS sqrt(s_laser^2 + s_prior^2 + HEIGHT_FLOOR_M^2)
rejects (a 3-sigma gate on one dof: 0.27 % of good photos rejected when the sigmas are
right). HEIGHT_FLOOR_M = 0.03 m covers what neither sigma holds: a real ceiling is
flat to 1-2 cm over a room (building tolerance; the laser hits a different spot each
photo) and the fused prior's sigma shrinks as 1 / sqrt(photos) while such errors do
not; 9 cm at 3 sigma is still 30 times smaller than the table case's 2.6 m.

The laser is searched over HEIGHTS_M = 0.3 .. 8 m (find_dot's default starts at 0.8 m)
so that a table's underside is found as such, not missed (a missed dot would fall back
on the prior and the photo would be measured as if it saw the ceiling).

Frames: camera (calibkit's: x right, y down in the image, z up the optical axis) to
robot (x forward, y left, z up): camera x is the robot's forward turned by
yaw_offset_rad counter-clockwise seen from above, so xy_robot = Rz(yaw_offset)
xy_cam and cov_robot = Rz cov_cam Rz^T (the xy block of Corner.cov_m2). What the
covariances hold and do not (lens polynomial, a tilted camera, a room that is not a
box): see calibkit.ceiling.corners.
"""

import math
import time
from dataclasses import dataclass

import numpy as np

from ..errors import CalibkitError

GATE_SIGMAS = 3.0
HEIGHT_FLOOR_M = 0.03
HEIGHTS_M = (0.3, 8.0)
# the ceiling's height from the photos (ceiling_height): at least two photos' laser heights must agree (one photo's
# dot may be a glint or the beam on a table top; a level ceiling gives every photo the same height)
MIN_AGREEING_PHOTOS = 2
# the fused height's sigma is never below a real ceiling's flatness over a room (1-2 cm, building tolerance): the
# corners are measured where the dots did not hit, and that error does not shrink as 1 / sqrt(photos)
CEILING_FLATNESS_M = 0.01
# a room's ceiling is at least ~2.1 m above the floor (habitable rooms' minimum, 2.1-2.4 m by country) and the camera
# rides at most ~0.5 m up on the robot: a laser height below 1.5 m is furniture (a table top at 0.7-0.8 m above the
# floor is 0.4-0.6 m above the camera), an obstacle, never the ceiling
MIN_CEILING_M = 1.5
STATUSES = ("ok", "prior", "rejected", "no_height")


@dataclass(frozen=True, eq=False)
class PhotoCorner:
    """A ceiling corner in the robot frame: xy_m (2,) metres (x forward, y left),
    cov_m2 (2, 2); sigma_m = sqrt(trace cov); extrapolated (outside the image or hidden:
    see calibkit.ceiling.corners.Corner); pixel (x, y) or None; xyz_cam_m: the camera-frame
    corner find_ceiling gave."""
    xy_m: np.ndarray
    cov_m2: np.ndarray
    sigma_m: float
    extrapolated: bool
    pixel: tuple | None
    xyz_cam_m: tuple


@dataclass(frozen=True, eq=False)
class PhotoMeasurement:
    """What :func:`measure_photo` made of one photo.

    status : 'ok' (the laser's height, consistent with the prior if one was given),
    'prior' (no credible dot: the prior's height was used), 'rejected' (the laser's
    height disagrees with the prior: no corners), 'no_height' (no dot and no prior: no
    corners). reason : why (for 'prior', 'rejected', 'no_height', or when no corners
    were found: find_ceiling's reason); '' otherwise. height_m, sigma_height_m : the
    height the corners were computed at (None when none was); laser_height_m,
    laser_sigma_m : the dot's (None without a dot). corners : [PhotoCorner]; ceiling :
    the CeilingResult (None when not run); dot : the DotResult; seconds : wall time.
    """
    status: str
    reason: str
    height_m: float | None
    sigma_height_m: float | None
    corners: list
    ceiling: object | None
    dot: object
    seconds: float
    laser_height_m: float | None = None
    laser_sigma_m: float | None = None

    @property
    def ok(self) -> bool:
        """Corners were measured."""
        return bool(self.corners)


def fuse_height(prior, height_m, sigma_m):
    """The running ceiling-height estimate: prior (mean_m, sigma_m) or None, fused with
    one measurement by inverse-variance weighting; returns (mean_m, sigma_m). Pure.
    A zero sigma on either side dominates (an exact value stays exact)."""
    h, s = float(height_m), float(sigma_m)
    if not (math.isfinite(h) and math.isfinite(s) and s >= 0):
        raise CalibkitError(f"height {height_m} +- {sigma_m} m: need finite numbers, sigma >= 0")
    if prior is None:
        return h, s
    m0, s0 = float(prior[0]), float(prior[1])
    if not (math.isfinite(m0) and math.isfinite(s0) and s0 >= 0):
        raise CalibkitError(f"height prior {prior}: need a finite (mean_m, sigma_m >= 0)")
    if s0 == 0 and s == 0:
        return 0.5 * (m0 + h), 0.0
    if s0 == 0:
        return m0, 0.0
    if s == 0:
        return h, 0.0
    w0, w = 1.0 / s0 ** 2, 1.0 / s ** 2
    return (w0 * m0 + w * h) / (w0 + w), math.sqrt(1.0 / (w0 + w))


def height_gate(prior, height_m, sigma_m):
    """(consistent, normalised difference): is the laser height within the gate of the
    prior (module docstring)?"""
    m0, s0 = float(prior[0]), float(prior[1])
    d = abs(float(height_m) - m0) / math.sqrt(float(sigma_m) ** 2 + s0 ** 2 + HEIGHT_FLOOR_M ** 2)
    return d <= GATE_SIGMAS, d


@dataclass(frozen=True)
class HeightEstimate:
    """The ceiling's height from many photos (:func:`ceiling_height`): mean_m, sigma_m
    (the fused sigma of the members: it does not hold a common bias of the laser rig);
    members : indices of the heights in the cluster; outliers : the others' indices."""
    mean_m: float
    sigma_m: float
    members: tuple
    outliers: tuple

    @property
    def prior(self):
        return (self.mean_m, self.sigma_m)


def _fuse_all(h, s, idx):
    est = None
    for i in idx:
        est = fuse_height(est, h[i], s[i])
    return est


def ceiling_height(heights_m, sigmas_m):
    """The ceiling's height from many photos' laser heights: the largest set consistent with
    their fused mean under :func:`height_gate` (module docstring), among the heights of at
    least MIN_CEILING_M (lower ones are obstacles), with at least MIN_AGREEING_PHOTOS
    members; its sigma floored at CEILING_FLATNESS_M. Returns a HeightEstimate, or the
    reason (str) there is none. Each height seeds a candidate cluster (the heights within
    the gate of it), which is fused and re-gated until it stops changing; the largest wins,
    ties to the higher mean. Pure, O(n^2) in the photos."""
    h, s = np.asarray(heights_m, float).ravel(), np.asarray(sigmas_m, float).ravel()
    if len(h) != len(s) or not (np.all(np.isfinite(h)) and np.all(np.isfinite(s)) and np.all(s >= 0)):
        raise CalibkitError("ceiling_height: need as many finite heights as sigmas >= 0")
    if not len(h):
        return "no photo has a laser dot"
    cand = [j for j in range(len(h)) if h[j] >= MIN_CEILING_M]
    if not cand:
        return (f"every laser height is below {MIN_CEILING_M} m ({', '.join(f'{v:.2f}' for v in h[:5])} m): "
                "obstacles (a table top), not the ceiling")
    best = None
    for i in cand:
        est, members = (h[i], s[i]), None
        for _ in range(10):
            new = tuple(j for j in cand if height_gate(est, h[j], s[j])[0])
            if new == members or not new:
                break
            members, est = new, _fuse_all(h, s, new)
        if not members:
            continue
        key = (len(members), est[0])
        if best is None or key > best[0]:
            best = (key, est, members)
    if best is None or len(best[2]) < MIN_AGREEING_PHOTOS:
        n = 0 if best is None else len(best[2])
        return (f"no {MIN_AGREEING_PHOTOS} photos' laser heights agree ({n} at most, of {len(cand)} at or above "
                f"{MIN_CEILING_M} m): one photo's height is not the ceiling's")
    _, est, members = best
    outliers = tuple(sorted(set(range(len(h))) - set(members)))
    return HeightEstimate(float(est[0]), float(max(est[1], CEILING_FLATNESS_M)), members, outliers)


def yaw_matrix(a):
    """(2, 2) rotation by a rad about the vertical axis, in the floor plane."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def to_robot(corner, yaw_offset_rad=0.0) -> PhotoCorner:
    """A calibkit.ceiling.corners.Corner (camera frame) as a PhotoCorner (robot frame)."""
    Rz = yaw_matrix(yaw_offset_rad)
    xy = Rz @ np.asarray(corner.xyz_m[:2], float)
    cov = Rz @ np.asarray(corner.cov_m2, float)[:2, :2] @ Rz.T
    cov = 0.5 * (cov + cov.T)
    return PhotoCorner(xy, cov, float(math.sqrt(max(np.trace(cov), 0.0))), bool(corner.extrapolated),
                       None if corner.pixel is None else tuple(float(v) for v in corner.pixel),
                       tuple(float(v) for v in corner.xyz_m))


def measure_photo(image_bgr, model, rig=None, height_prior=None, yaw_offset_rad=0.0, *, rng=0,
                  fuse_prior=False, dot=None) -> PhotoMeasurement:
    """Laser height, gate, ceiling corners in the robot frame (module docstring).

    image_bgr : (H, W, 3) uint8 BGR at model.image_size; model : CameraModel; rig :
    calibkit.laser.find.LaserRig (None: LaserRig(), 0.22 m); height_prior :
    (mean_m, sigma_m) of the ceiling's height above the camera, or None; yaw_offset_rad :
    camera x from the robot's forward; rng : find_ceiling's RANSAC seed.
    fuse_prior : compute the corners at fuse_height(prior, laser) instead of the laser's
    own height. Default False: each photo's corners then carry only that photo's height
    error, independent between photos as a filter's measurement noise is taken to be
    (the fused height's error would be common to all of them). dot : this photo's
    find_dot result when already found (None: found here, over HEIGHTS_M).
    Bad input (image size, type) raises CalibkitError.
    """
    from ..ceiling.corners import find_ceiling
    from ..laser.find import find_dot
    from ..laser.rig import LaserRig
    t0 = time.perf_counter()
    rig = LaserRig() if rig is None else rig
    if height_prior is not None:
        m0, s0 = (float(v) for v in height_prior)
        if not (math.isfinite(m0) and m0 > 0 and math.isfinite(s0) and s0 >= 0):
            raise CalibkitError(f"height prior {height_prior}: need (mean_m > 0, sigma_m >= 0)")
        height_prior = (m0, s0)
    dot = find_dot(image_bgr, model, rig, heights=HEIGHTS_M) if dot is None else dot
    lh = ls = None
    reason = ""
    if dot.ok:
        lh, ls = float(dot.height_m), float(dot.sigma_m)
        if height_prior is not None:
            ok, d = height_gate(height_prior, lh, ls)
            if not ok:
                what = ("the beam hit something below the ceiling" if lh < height_prior[0] else
                        "the beam met a surface above the ceiling (another room, an opening?)")
                return PhotoMeasurement(
                    "rejected", f"{what}: {lh:.2f} m vs {height_prior[0]:.2f} m (laser {lh:.3f} +- {ls:.2g} m, "
                                f"{d:.1f} sigma from the ceiling's {height_prior[0]:.3f} +- {height_prior[1]:.2g} m; "
                                f"gate {GATE_SIGMAS:g})", None, None, [], None, dot,
                    time.perf_counter() - t0, lh, ls)
            h, s = fuse_height(height_prior, lh, ls) if fuse_prior else (lh, ls)
        elif lh < MIN_CEILING_M:
            return PhotoMeasurement(
                "rejected", f"the beam hit an obstacle, not the ceiling: {lh:.2f} m above the camera, below any "
                            f"plausible ceiling ({MIN_CEILING_M} m)", None, None, [], None, dot,
                time.perf_counter() - t0, lh, ls)
        else:
            h, s = lh, ls
        status = "ok"
    elif height_prior is not None:
        h, s = height_prior
        status, reason = "prior", f"no laser dot ({dot.reason}): the prior height {h:.3f} +- {s:.3f} m used"
    else:
        return PhotoMeasurement("no_height", f"no laser dot ({dot.reason}) and no height prior", None, None, [],
                                None, dot, time.perf_counter() - t0)
    ceiling = find_ceiling(image_bgr, model, h, s, rng=rng)
    corners = [to_robot(c, yaw_offset_rad) for c in ceiling.corners]
    if not corners:
        reason = (reason + "; " if reason else "") + f"no corners: {ceiling.reason}"
    return PhotoMeasurement(status, reason, h, s, corners, ceiling, dot, time.perf_counter() - t0, lh, ls)
