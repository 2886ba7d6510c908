"""Ceiling corners from one upward fisheye image: the ceiling-wall edges as great
circles, the room's corners on the ceiling plane, with covariances.

Geometry (camera frame of the README: x right, y down in the image, z along the
optical axis, which here points UP at the ceiling; the camera is level, so the
ceiling is the plane z = H, H the ceiling height above the camera centre):

- A straight 3D line images onto a great circle of the unit sphere: the rays r
  with n . r = 0. No undistorted image is made; edge pixels are unprojected
  through the lens model and great circles are fitted to the rays.
- A ceiling-wall edge {a . p = c, z = H} (a a unit 2D vector pointing from the
  camera's vertical axis to the wall, c > 0 the wall's distance) has the circle
  normal n ~ (a, -c/H): a fitted circle *is* a line on the ceiling, in units of
  the height (s = c / H). Everything below works at unit height and scales by H
  at the end, so the height's error moves every position by the same factor.
- Vertical 3D lines (door and window jambs, wall-wall edges) image as circles
  through the zenith: n_z = 0. They are dropped by s < MIN_S.

Steps (:func:`find_ceiling`), each in its module:

1. The ceiling region (calibkit.ceiling.region): a flood from the zenith over
   bright unsaturated pixels, stopped by Canny's stronger edges, lamps filled in.
2. Edges (calibkit.ceiling.edges): Canny near the region's boundary, away from
   saturation, moved to the sub-pixel position of a shaded blurred step, to rays.
3. Great circles by sequential RANSAC (calibkit.ceiling.greatcircle).
4. Each circle checked against the region along its support, and off-grid circles
   dropped (calibkit.ceiling.walls).
5. The room: at most one circle per wall direction, the most supported consistent
   combination (calibkit.ceiling.walls).
6. A joint right-angled fit of the chosen walls, the corners with covariances, the
   room's size and the camera in the room (calibkit.ceiling.roomfit).

Not told apart in one image: a cabinet flush with the ceiling whose front spans all
of a wall's visible edge (its ends and the wall beyond them hidden or out of view)
looks like that wall, and its front is reported as the wall.
"""

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .. import atomic
from ..errors import CalibkitError
from ..images import read_image
from ..lens.files import load_model
from ..lens.model import decimate, decimation_factor, full_px
from .draw import draw_debug
from .edges import as_grey, edge_data, edge_points, edges_and_gradient, geometry
from .greatcircle import MIN_INLIERS, ransac_circles
from ..laser.find import find_dot
from .region import ceiling_region
from ..laser.rig import LaserRig
from .roomfit import Corner, Line, camera_in_room, fit_room, line_of, room_corners, room_size, wall_lines
from .walls import assign_grid, candidates, select_walls

__all__ = ["find_ceiling", "CeilingResult", "Corner", "Line", "draw_debug", "ceiling_from_files"]


@dataclass
class CeilingResult:
    """What :func:`find_ceiling` found. corners: [Corner], counter-clockwise seen from below
    the ceiling... i.e. in the order of the walls' directions; lines: the walls first, then the
    rejected candidates; room: {width_m (the shorter side), length_m, area_m2, their sigmas,
    width_direction_rad} when all four walls are seen, else None; camera_in_room: the camera's
    horizontal position and yaw in the frame of one corner (see :func:`find_ceiling`) when two
    perpendicular walls are seen, else None; seconds; reason: why nothing (or less) was found,
    '' when all went well; height_m, sigma_height_m: the height used."""
    corners: list
    lines: list
    room: dict | None
    camera_in_room: dict | None
    seconds: float
    reason: str
    height_m: float
    sigma_height_m: float
    debug: dict | None = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        return bool(self.corners)

    def to_dict(self):
        return {"corners": [c.to_dict() for c in self.corners], "lines": [ln.to_dict() for ln in self.lines],
                "room": self.room, "camera_in_room": self.camera_in_room, "seconds": float(self.seconds),
                "reason": self.reason, "height_m": float(self.height_m),
                "sigma_height_m": float(self.sigma_height_m)}


def _empty(t0, height_m, sigma_h, reason, lines=(), debug=None):
    return CeilingResult([], list(lines), None, None, time.perf_counter() - t0, reason, float(height_m),
                         float(sigma_h), debug)


def _check_height(height_m, sigma_height_m):
    h_m = float(height_m)
    sig_h = float(sigma_height_m)
    if not (math.isfinite(h_m) and h_m > 0):
        raise CalibkitError(f"height {height_m} m: the ceiling's height above the camera must be > 0")
    if not (math.isfinite(sig_h) and sig_h >= 0):
        raise CalibkitError(f"height sigma {sigma_height_m} m: must be >= 0")
    return h_m, sig_h


DECIMATE_ABOVE_PX = 2048  # an image larger than this a side is decimated by an integer factor ...
TARGET_SIDE_PX = 1024     # ... to at most this many px a side (the edge and region steps' scale)


def decimation(image_size) -> int:
    """The integer factor find_ceiling decimates an image of `image_size` by (1: none)."""
    return 1 if max(image_size) <= DECIMATE_ABOVE_PX else decimation_factor(image_size, TARGET_SIDE_PX)


def _decimated(image, model, k, height_m, sigma_height_m, debug, rng) -> CeilingResult:
    """find_ceiling on the image decimated by k (INTER_AREA) with the model scaled to match
    (lens.model.decimate); pixels (corners, debug points, masks) mapped back to the full image."""
    small, sm = decimate(image, model, k)
    res = find_ceiling(small, sm, height_m, sigma_height_m, debug=debug, rng=rng)

    def up(q):
        return None if q is None else full_px(q, k)

    from dataclasses import replace
    corners = [replace(c, pixel=None if c.pixel is None else tuple(float(v) for v in up(c.pixel)))
               for c in res.corners]
    lines = [replace(ln, rms_px=ln.rms_px * k) for ln in res.lines]
    dbg = res.debug
    if dbg is not None:
        h, w = image.shape[:2]
        for key in ("region", "saturated"):
            if dbg.get(key) is not None:
                dbg[key] = cv2.resize(dbg[key].astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
        for key in ("edges_px", "q"):
            if dbg.get(key) is not None:
                dbg[key] = up(dbg[key])
        dbg["decimated_by"] = k
    note = f"decimated {k}x ({small.shape[1]}x{small.shape[0]} px) for speed"
    return replace(res, corners=corners, lines=lines, debug=dbg,
                   reason=f"{res.reason}; {note}" if res.reason else "")


def _no_walls_reason(cands):
    return ("no ceiling-wall edge found" if not cands else
            "no candidate edge passed the checks: " + "; ".join(sorted({c.reason for c in cands})))


def find_ceiling(image_bgr, model, height_m, sigma_height_m=0.0, *, debug=False, rng=0) -> CeilingResult:
    """The ceiling's corners in one image of an upward-looking, level camera.

    image_bgr : (H, W, 3) uint8 BGR (or (H, W) grey), the size of model.image_size.
    model : a CameraModel. height_m : the ceiling's height above the camera centre, m
    (from a tape, or the laser: calibkit.laser.find); sigma_height_m : its 1-sigma error.
    debug : keep the intermediate masks and points in result.debug (for :func:`draw_debug`).
    rng : seed of RANSAC's sampling (the result is deterministic per seed).

    Returns a :class:`CeilingResult`. Corners are in the camera frame (x right and y down
    in the image, z up along the optical axis; z = height_m), ordered by wall direction;
    ``extrapolated`` ones are outside the image or hidden. Walls are mutually
    perpendicular by construction (a joint fit of yaw and one offset per wall).

    camera_in_room (two perpendicular walls seen): the frame of corner ``corner`` (an
    index into corners): origin at that corner (on the floor below it, say), x along
    one of its walls into the room, y along the other (x, y, z up right-handed, as the
    synthetic rooms' world frame); x_m, y_m: the camera centre's horizontal position in
    it (its distances to the two walls), yaw_rad: the angle of camera x (the robot's
    forward) from the room's x, counter-clockwise seen from above, and their sigmas.

    Bad input (size, type, height) raises CalibkitError; an image without a ceiling or
    without walls gives a result with no corners and the ``reason``. An image larger than
    DECIMATE_ABOVE_PX a side is searched decimated by an integer factor with the model scaled to
    match (:func:`calibkit.lens.model.scale_model`) to about TARGET_SIDE_PX; pixels are given
    in the full image.
    """
    t0 = time.perf_counter()
    h_m, sig_h = _check_height(height_m, sigma_height_m)
    grey = as_grey(image_bgr, model)
    k = decimation(model.image_size)
    if k > 1:
        return _decimated(image_bgr, model, k, h_m, sig_h, debug, rng)
    geo = geometry(model)
    dbg = {} if debug else None
    canny_edges, grad = edges_and_gradient(grey, geo)  # detect_edges(grey, geo), smoothed_gradient(grey)
    region, sat, reason = ceiling_region(grey, geo, canny_edges, grad)
    if dbg is not None:
        dbg.update(region=region, saturated=sat)
    if region is None:
        return _empty(t0, h_m, sig_h, reason, debug=dbg)
    q, qi = edge_points(grey, canny_edges, region, sat, grad)
    if dbg is not None:
        dbg["edges_px"] = q
    if len(q) < MIN_INLIERS:
        return _empty(t0, h_m, sig_h, "no ceiling-wall edge in view (the ceiling fills the view, or its "
                      "boundary shows no edges)", debug=dbg)
    data, Pq, JPq, q, qi = edge_data(model, geo, q, qi)
    cands = candidates(ransac_circles(data, np.random.default_rng(rng)), data, Pq, geo, region, sat)
    ok = [c for c in cands if not c.reason]
    phi0 = assign_grid(ok) if ok else None
    ok = [c for c in cands if not c.reason]
    walls = select_walls(ok, Pq, JPq)
    if dbg is not None:
        dbg.update(cands=cands, walls=walls, Pq=Pq, q=q)
    if all(w is None for w in walls):
        return _empty(t0, h_m, sig_h, _no_walls_reason(cands), [line_of(c, h_m) for c in cands], dbg)
    fit = fit_room(walls, data, Pq, phi0, model)
    lines, wall_line_index = wall_lines(fit, walls, cands, h_m, sig_h)
    corners, corner_px, dropped = room_corners(fit, model, q, h_m, sig_h, wall_line_index)
    room = room_size(fit, h_m, sig_h)
    camera = camera_in_room(fit, corners, corner_px, h_m, sig_h)
    reason = "; ".join(dropped)
    if not corners and not reason:
        reason = ("only one wall seen: no corner" if len(fit.ks) == 1 else
                  "only two opposite walls seen: no corner")
    if dbg is not None:
        dbg.update(sets=fit.sets, ks=fit.ks, x=fit.x, cov=fit.cov, sigma_px=fit.sigma_px)
    return CeilingResult(corners, lines, room, camera, time.perf_counter() - t0, reason, h_m, sig_h, dbg)


# ---- what `calibkit ceiling IMAGE` reports ----------------------------------------------------------

def _laser_height(image, model, baseline_m):
    """(height_m, sigma_m, reason) from the laser stage (calibkit.laser.find)."""
    dot = find_dot(image, model, LaserRig(baseline_m=float(baseline_m)))
    if not dot.ok:
        return None, None, "laser dot not found" + (f": {dot.reason}" if dot.reason else "")
    return float(dot.height_m), float(dot.sigma_m), ""


def _check_request(height_m, baseline_m, debug_image):
    if (height_m is None) == (baseline_m is None):
        raise CalibkitError("give the ceiling's height above the camera (--height METRES) or the laser's "
                            "baseline (--baseline METRES), one of them")
    if baseline_m is not None and not (math.isfinite(float(baseline_m)) and float(baseline_m) > 0):
        raise CalibkitError(f"--baseline {baseline_m}: the laser's distance from the camera must be > 0 m")
    if debug_image is not None:
        ext = Path(debug_image).suffix.lower()
        if not ext or not cv2.haveImageWriter(f"x{ext}"):
            raise CalibkitError(f"{debug_image}: cannot write images of type {ext or '(no extension)'!r} "
                                "(use .png, .jpg, .tif, .bmp)")


def _write_debug_image(path, image, model, res, drawn=True):
    pic = draw_debug(image if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR), model, res) \
        if drawn else image
    ok, enc = cv2.imencode(Path(path).suffix.lower(), pic)
    if not ok:
        raise CalibkitError(f"{path}: OpenCV could not encode the picture")
    atomic.write_bytes(path, enc.tobytes())


def ceiling_from_files(image_path, model_path, height_m=None, baseline_m=None, sigma_height_m=0.0,
                       debug_image=None, *, model=None) -> tuple:
    """The ceiling of the image file with the model file: (CeilingResult, its JSON document:
    the result's fields plus image, model, height_source ('given' or 'laser'), seconds and
    baseline_m for the laser; height_m and sigma_height_m None when the laser found no dot).

    height_m: the ceiling's height above the camera centre (m; sigma_height_m its 1-sigma
    error, default 0: taken as exact); baseline_m instead: measure it with the laser dot
    (calibkit.laser.find, its sigma included). debug_image: also write
    :func:`draw_debug`'s picture there, atomically. Nothing found (no ceiling, no walls,
    one wall, no laser dot) is a result without corners and the reason. Bad input (no
    such image or model, an image of another size than the model's, no or both heights,
    a non-positive height) raises CalibkitError. model: already read (a batch reads it once).
    """
    _check_request(height_m, baseline_m, debug_image)
    model = load_model(model_path) if model is None else model
    image = read_image(image_path)
    t0 = time.perf_counter()
    source = "given"
    laser_reason = ""
    if baseline_m is not None:
        as_grey(image, model)  # the size check first: the laser stage need not say it
        height_m, sigma_height_m, laser_reason = _laser_height(image, model, baseline_m)
        source = "laser"
    if laser_reason:
        res = CeilingResult([], [], None, None, time.perf_counter() - t0, laser_reason, float("nan"), float("nan"))
    else:
        try:
            res = find_ceiling(image, model, height_m, sigma_height_m, debug=debug_image is not None)
        except CalibkitError as e:
            raise CalibkitError(f"{image_path}: {e}") from None
    seconds = time.perf_counter() - t0
    if debug_image is not None:
        _write_debug_image(debug_image, image, model, res, drawn=not laser_reason)
    doc = res.to_dict()
    doc.update(image=str(image_path), model=str(model_path), height_source=source, seconds=seconds)
    if source == "laser":
        doc["baseline_m"] = float(baseline_m)
    if not math.isfinite(doc["height_m"]):
        doc["height_m"] = doc["sigma_height_m"] = None
    return res, doc
