"""Boards the whole-image detectors miss, found in locally rectified perspective views.

A fisheye bends a board near the rim so much that OpenCV's detectors lose it. Given a
first model of the lens, this renders virtual pinhole cameras (same centre, rotated,
a 70 or 100 degree field of view) whose directions tile the observed part of the
field of view, runs OpenCV's detectors on each, maps the corners found back to the
fisheye image through the model (virtual pixel -> ray -> `model.world2cam`), and then
treats them exactly as first-pass corners: sub-pixel refinement, per-corner checks
and the canonical order, all in the original image (`corners.finish_corners`).
Before a board is accepted its corners must fit one board pose under the model.

Pixels (x = column, y = row), 0-based, integer = pixel centre; a virtual camera's
frame is x right, y down, z forward, p_cam = R p_virtual.
"""

from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..boards import Board, board_points
from ..lens.model import CameraModel
from .corners import CLASSIC_FLAGS, ImageCorners, finish_corners
from ..images import as_gray_u8
from ..pool import first_in_order, thread_count
from .refine import local_square_px

# virtual fields of view (deg) and the step between view axes (fraction of the field of view):
# tight, densely tiled views first (less stretch), then wider ones for big boards. The
# MiniOmni8 board of ocam-miniomni is found only by the 100-degree tiling at half steps.
VIEWS = ((70.0, 1 / 3), (100.0, 1 / 2))
MAX_SIDE_PX = 1000        # a virtual image's side, px (bounds the work; the fisheye has no more detail)
# The sector detector without EXHAUSTIVE: a rectified board is near-perspective, and
# the exhaustive search costs ~10x on every virtual view that shows no board.
RECT_SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY
# A re-detected board is accepted when its corners fit one pose under the model to
# this fraction of the median local square (RMS): a first model extrapolated to the rim
# may be off by a few px, a corner order slipped by one row or column is off by a square.
MAX_FIT_FRACTION = 0.25
# The remap tables are projected exactly every TABLE_STEP_PX virtual pixels and interpolated bilinearly between:
# the map is smooth (the interpolation error is below 0.07 px over every view of calibkit's 185-degree synthetic
# lens, tests/test_rectified.py), at an eighth of the projections' cost, and a view only has to show the board to
# OpenCV's detectors: the corners found are mapped back through the model exactly and refined in the fisheye image
TABLE_STEP_PX = 8
TABLE_BLOCK_ROWS = 64
# A marker view's crop (`marker_crop`): a virtual view is rendered only around the markers that could add a corner,
# as the first-pass pose and the first model predict them. A predicted marker counts when its four corners lie within
# CROP_SLACK of its own side beyond the view (the predictions were 0.05-0.15 of the side off on rendered ChArUco views
# of the 185-degree lens: 1.6-3.5 px on 21-36 px markers), and the crop reaches that far plus DETECTOR_REACH_PX beyond
# it: half OpenCV's largest adaptive-threshold window (adaptiveThreshWinSizeMax 23) and its minDistanceToBorder (3),
# so the marker's pixels are thresholded as in the whole view and it is not refused for touching the crop's edge.
CROP_SLACK = 0.5
DETECTOR_REACH_PX = 23 // 2 + 1 + 3


@dataclass(frozen=True)
class VirtualCamera:
    R: np.ndarray      # (3, 3): p_cam = R p_virtual (columns: the virtual x, y, z axes)
    f: float           # focal length, px
    size: tuple        # (width, height) px
    roi: tuple | None = None  # (x0, y0, x1, y1) virtual px, end exclusive: the part of the view rendered; None: all

    def rays(self, q) -> np.ndarray:
        """(N, 2) virtual pixels -> (N, 3) rays in the camera frame (not normalised)."""
        q = np.asarray(q, np.float64).reshape(-1, 2)
        c = (np.asarray(self.size, np.float64) - 1) / 2
        v = np.column_stack([(q - c) / self.f, np.ones(len(q))])
        return v @ self.R.T

    def pixels(self, rays, min_z=0.0) -> np.ndarray:
        """(..., 3) camera-frame rays -> (..., 2) virtual pixels of the whole view; NaN for a ray whose
        depth in the virtual frame is min_z or less (behind the camera)."""
        v = np.asarray(rays, np.float64) @ self.R
        with np.errstate(invalid="ignore", divide="ignore"):
            q = v[..., :2] / v[..., 2:] * self.f + (np.asarray(self.size, np.float64) - 1) / 2
        return np.where(v[..., 2:] > min_z, q, np.nan)

    def view_rays(self, q) -> np.ndarray:
        """`rays` of (N, 2) pixels of the rendered image (the roi's when cropped)."""
        q = np.asarray(q, np.float64).reshape(-1, 2)
        return self.rays(q if self.roi is None else q + np.asarray(self.roi[:2], np.float64))


def _frame(direction) -> np.ndarray:
    """A rotation whose z column is `direction` (unit), its x column in the camera's x-z plane
    when it can be (no roll about the view direction, so images look upright)."""
    z = np.asarray(direction, np.float64) / np.linalg.norm(direction)
    ref = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def camera_along(direction) -> "VirtualCamera":
    """A virtual camera (1 px, focal length 1) looking along direction: the frame a pose fit
    (`board_pose`) turns rays into, where a board around that direction is in front."""
    return VirtualCamera(_frame(direction), 1.0, (1, 1))


def _local_scale(model: CameraModel, d: np.ndarray) -> float:
    """Largest image scale (px per radian) of the fisheye around direction d, over
    the radial and tangential directions; NaN where the model does not see d."""
    return float(_local_scales(model, [d])[0])


def _local_scales(model: CameraModel, ds) -> np.ndarray:
    """`_local_scale` of each direction of ds (K, 3), the model's projections made at once."""
    eps = 2e-3
    pts = []
    for d in ds:
        frame = _frame(d)
        pts += [d, d + eps * frame[:, 0], d + eps * frame[:, 1]]
    if not pts:
        return np.zeros(0)
    q = model.world2cam(np.array(pts)).reshape(-1, 3, 2)
    steps = np.linalg.norm(q[:, 1:] - q[:, :1], axis=2)  # a neighbour beyond the field of view has no pixel: NaN
    with np.errstate(invalid="ignore"):
        best = np.fmax(steps[:, 0], steps[:, 1])
    return best / eps


def virtual_cameras(model: CameraModel, theta_range, fov_deg: float, step_fraction: float = 1 / 3) -> list:
    """Virtual cameras tiling off-axis angles theta_range (rad, lo..hi) at all azimuths.

    Directions step by step_fraction of the field of view, azimuths likewise on each
    ring: at a third, every direction is within about a quarter of the field of view
    of some view's axis, so a board up to half the field of view across lies wholly
    inside one. The
    focal length matches the fisheye's largest local scale in that direction (no
    detail lost), capped so the side stays within MAX_SIDE_PX.
    """
    fov = np.radians(fov_deg)
    step = fov * step_fraction
    lo, hi = theta_range
    n_rings = max(1, int(np.ceil((hi - lo) / step)) + 1)
    ds = []
    for th in np.linspace(lo, hi, n_rings):
        n_az = 1 if np.sin(th) < 1e-6 else max(1, int(np.ceil(2 * np.pi * np.sin(th) / step)))
        for phi in np.arange(n_az) * 2 * np.pi / n_az:
            ds.append(np.array([np.sin(th) * np.cos(phi), np.sin(th) * np.sin(phi), np.cos(th)]))
    cams = []
    for d, scale in zip(ds, _local_scales(model, ds)):
        if not np.isfinite(scale):
            continue
        f = min(scale, MAX_SIDE_PX / (2 * np.tan(fov / 2)))
        side = int(np.ceil(2 * f * np.tan(fov / 2)))
        cams.append(VirtualCamera(_frame(d), float(f), (side, side)))
    return cams


def remap_tables(model: CameraModel, cam: VirtualCamera, step: int = TABLE_STEP_PX):
    """(map_x, map_y) float32 (H, W) for cv2.remap: each virtual pixel's fisheye pixel,
    -1 where the model does not see its ray. Projected exactly at every step-th virtual pixel
    (and the last row and column) and interpolated bilinearly between (step 1: every pixel);
    a pixel with an unseen node among its four is -1. A cropped camera (cam.roi) gets the tables
    of its roi only, (y1 - y0, x1 - x0): the whole view's tables there, value for value (its
    nodes are the whole view's)."""
    w, h = cam.size
    x0, y0, x1, y1 = (0, 0, w, h) if cam.roi is None else cam.roi
    us, vs = (_nodes(n, a, b, step) for n, a, b in ((w, x0, x1), (h, y0, y1)))
    w, h = x1 - x0, y1 - y0
    u, v = np.meshgrid(us, vs)
    q = model.world2cam(cam.rays(np.column_stack([u.ravel(), v.ravel()]))).reshape(len(vs), len(us), 2)
    if step == 1:
        q = np.where(np.isfinite(q), q, -1.0).astype(np.float32)
        return q[..., 0], q[..., 1]
    # bilinear = separable: along u between node columns, then along v between node rows; an unseen node (NaN)
    # spreads NaN to its cells only, which become -1. The rows go in blocks of TABLE_BLOCK_ROWS, a coordinate at
    # a time: the same arithmetic as on the whole table at once, with its temporaries in the cache (2.3x quicker)
    j, a = _cells(us, x0, x1)
    q = q[:, j] * (1 - a)[None, :, None] + q[:, j + 1] * a[None, :, None]  # (node rows, w, 2)
    i, b = _cells(vs, y0, y1)
    out = np.empty((2, h, w), np.float32)
    for c in range(2):
        qc = np.ascontiguousarray(q[..., c])
        for r0 in range(0, h, TABLE_BLOCK_ROWS):
            k, f = i[r0:r0 + TABLE_BLOCK_ROWS], b[r0:r0 + TABLE_BLOCK_ROWS, None]
            t = qc[k] * (1 - f) + qc[k + 1] * f
            t[~np.isfinite(t)] = -1.0
            out[c, r0:r0 + TABLE_BLOCK_ROWS] = t
    return out[0], out[1]


def _nodes(n, a, b, step):
    """The table nodes (px, float) of a view n px across that bracket its pixels a..b-1: every step-th pixel
    and the last one."""
    nodes = np.unique(np.append(np.arange(0, n, step), n - 1)).astype(np.float64)
    i = max(0, int(np.searchsorted(nodes, a, side="right")) - 1)  # each pixel's cell as in the whole view's
    return nodes[i:max(i + 2, int(np.searchsorted(nodes, b - 1, side="right")) + 1)]


def _cells(nodes, a, b):
    """For pixels a..b-1: the index k of the node at or left of each (ascending nodes, px) and the fraction
    (0..1) of the way to node k + 1."""
    x = np.arange(a, b, dtype=np.float64)
    k = np.clip(np.searchsorted(nodes, x, side="right") - 1, 0, len(nodes) - 2)
    return k, (x - nodes[k]) / (nodes[k + 1] - nodes[k])


def _find(view: np.ndarray, board: Board):
    """Yield (name, (N, 2) virtual px) for each detector that finds the whole board in view, the
    classic one first: lazily, so that the sector detector (0.2 s on a 1000 px view) runs only
    when the classic one's board is refused or not found."""
    for name, find, flags in (("classic", cv2.findChessboardCorners, CLASSIC_FLAGS),
                              ("sb", cv2.findChessboardCornersSB, RECT_SB_FLAGS)):
        try:
            ok, raw = find(view, board.pattern_size, flags=flags)
        except cv2.error:
            continue
        if ok and raw is not None and len(raw) == board.n_corners:
            yield name, raw.reshape(-1, 2).astype(np.float64)


def board_pose(model: CameraModel, cam: VirtualCamera, corners: np.ndarray, board: Board):
    """The board pose in the camera frame fitted to the corners under the model -> (R (3, 3),
    t (3,)), p_cam = R p_board + t, or None.

    The rays of the (finite) corners are turned into the virtual camera, where the
    board is in front, and fitted by a planar PnP (IPPE, then iterative).
    """
    ok = np.isfinite(corners[:, 0])
    rays = model.cam2world(corners[ok]) @ cam.R  # into the virtual frame
    if not np.isfinite(rays).all() or np.any(rays[:, 2] <= 1e-6) or ok.sum() < 4:
        return None
    img = (rays[:, :2] / rays[:, 2:3]).reshape(-1, 1, 2)
    P = board_points(board)[ok].reshape(-1, 1, 3)
    good, rvec, tvec = cv2.solvePnP(P, img, np.eye(3), None, flags=cv2.SOLVEPNP_IPPE)
    if not good:
        return None
    good, rvec, tvec = cv2.solvePnP(P, img, np.eye(3), None, rvec, tvec, useExtrinsicGuess=True,
                                    flags=cv2.SOLVEPNP_ITERATIVE)
    return cam.R @ cv2.Rodrigues(rvec)[0], cam.R @ tvec.ravel()


def pose_fit(model: CameraModel, cam: VirtualCamera, corners: np.ndarray, board: Board):
    """Fit one board pose to the corners under the model (`board_pose`) -> (rms_px, facing) or None.

    The board points are projected back through the model. facing: +1 when the board's z
    axis points away from the camera (n . t > 0), -1 when towards it.
    """
    pose = board_pose(model, cam, corners, board)
    if pose is None:
        return None
    R, t = pose
    ok = np.isfinite(corners[:, 0])
    p_cam = board_points(board)[ok] @ R.T + t
    err = np.linalg.norm(model.world2cam(p_cam, exact=True) - corners[ok], axis=1)
    facing = 1 if R[:, 2] @ t > 0 else -1
    return float(np.sqrt(np.nanmean(err ** 2))) if np.isfinite(err).all() else np.inf, facing


def _check(model, cam, corners, board, facing):
    """"" when the re-detected corners fit one pose facing as the first-pass boards do, else why not."""
    fit = pose_fit(model, cam, corners, board)
    if fit is None:
        return "no board pose fits its corners under the first model"
    rms, side = fit
    limit = MAX_FIT_FRACTION * float(np.nanmedian(local_square_px(corners, board)))
    if facing and side != facing:
        return "its corner order makes the board face the other way from the first-pass boards"
    if not rms <= limit:
        return (f"its corners fit one board pose to {rms:.2f} px RMS under the first model "
                f"(limit {limit:.2f} px, {MAX_FIT_FRACTION} x the median square)")
    return ""


def detect_rectified(gray, board: Board, model: CameraModel, name: str = "", *, theta_range=None,
                     facing: int = 0, cameras=None) -> ImageCorners:
    """Look for the board in rectified perspective views of one image through `model`.

    Parameters
    ----------
    gray : (H, W) image (uint8 grayscale or BGR), the size the model was made for.
    board : the board.  model : a first model of the lens (e.g. from the first-pass views).
    name : the image name to report.
    theta_range : (lo, hi) off-axis angles (rad) the virtual cameras cover; default
        the model's whole field of view.
    facing : +1 / -1: the side the first-pass boards show (`pose_fit`), 0 = any.
    cameras : precomputed [(VirtualCamera, (map_x, map_y) or their `LazyTables`)]
        (`rectified_views`); built when None.

    Returns
    -------
    ImageCorners with detector "rectified" when found (corners refined, checked and
    ordered in the original image, as in the first pass), else "not_found" with the
    reason of the last refusal. Views are tried in order, 70-degree ones first; the
    first board that passes wins.
    """
    gray = as_gray_u8(gray)
    size = (int(gray.shape[1]), int(gray.shape[0]))
    if cameras is None:
        cameras = rectified_views(model, theta_range)
    if board.self_identifying:
        return _detect_rectified_markers(gray, board, model, name, cameras, facing)
    why = f"no {board.cols}x{board.rows} board in {len(cameras)} rectified views"
    fill = int(np.median(gray))

    def search(i):
        cam, tables = cameras[i]
        mx, my = tables_of(tables)
        view = cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=fill)
        return _board_in_view(gray, view, board, model, cam, facing, lambda raw: model.world2cam(
            cam.view_rays(raw), exact=True), f"view {i}", lambda det: f"rectified view {i} ({det}, f {cam.f:.0f} px)",
            None)

    # a thread per core, the views in order: a missed image alone on its thread had one core idle
    for got, refused in first_in_order(search, range(len(cameras)), thread_count(len(cameras)),
                                       lambda r: r[0] is not None):
        why = refused or why
        if got is not None:
            return ImageCorners(name, "found", got[0], size, "rectified", got[1], got[2])
    return ImageCorners(name, "not_found", None, size, None, why)


def _board_in_view(gray, view, board, model, cam, facing, to_image, where, found_note, why):
    """((corners, note, dropped) or None, why): the first board OpenCV's detectors find in a
    virtual view that, mapped to the fisheye image (to_image: view px -> image px), refined and
    checked there (finish_corners), fits one pose under the model (`_check`); why: the last
    refusal, labelled `where` (the earlier why when nothing is refused)."""
    for det, raw in _find(view, board):
        start = to_image(raw)
        if not np.isfinite(start).all():
            why = f"{where} ({det}): a corner maps beyond the lens"
            continue
        corners, note, dropped = finish_corners(gray, start, board)
        if corners is None:
            why = f"{where} ({det}): {note}"
            continue
        refused = _check(model, cam, corners, board, facing)
        if refused:
            why = f"{where} ({det}): refused: {refused}"
            continue
        return (corners, "; ".join(filter(None, [found_note(det), note])), dropped), why
    return None, why


def rectified_markers(gray, board: Board, model: CameraModel, cameras):
    """(marker corners (M, 4, 2) px, ids (M,)) in the fisheye image: those OpenCV decodes in
    the image itself, then those it decodes only in rectified views (mapped back through the
    model; the first view that decodes an id gives its corners). A cropped view (`marker_crop`)
    is rendered and searched over its roi only, with OpenCV's marker-size limits of the whole view."""
    from .markers import find_markers, marker_layout
    px, ids = find_markers(gray, board)
    found = {int(i): c for i, c in zip(ids, px)}
    fill = int(np.median(gray))
    n_markers = len(marker_layout(board)[0])
    for cam, tables in cameras:
        if len(found) == n_markers:  # every marker decoded: no view can add one
            break
        mx, my = tables_of(tables)
        view = cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=fill)
        vpx, vids = find_markers(view, board, frame_px=max(cam.size))
        for i, c in zip(vids, vpx):
            if int(i) in found:
                continue
            q = model.world2cam(cam.view_rays(c), exact=True)
            if np.isfinite(q).all():
                found[int(i)] = q
    keys = sorted(found)
    return np.array([found[k] for k in keys]).reshape(-1, 4, 2), np.array(keys, int)


def _detect_rectified_markers(gray, board, model, name, cameras, facing):
    """`detect_rectified` for marker boards: the markers of the image and of its rectified
    views (`rectified_markers`), their corners refined and checked in the image
    (as `markers.detect_marker_corners`), accepted when they fit one board pose under the model
    to MAX_FIT_FRACTION of their median corner spacing."""
    from .markers import refined_marker_corners, min_spacing_m
    size = (int(gray.shape[1]), int(gray.shape[0]))
    px, ids = rectified_markers(gray, board, model, cameras)
    corners, note, dropped, scale = refined_marker_corners(gray, board, px, ids)
    if corners is None:
        return ImageCorners(name, "not_found", None, size, None, f"{len(cameras)} rectified views: {note}")
    ok = np.isfinite(corners[:, 0])
    d = model.cam2world(corners[ok]).mean(axis=0)
    cam = camera_along(d)
    fit = pose_fit(model, cam, corners, board)
    limit = MAX_FIT_FRACTION * float(np.nanmedian(scale[ok])) * min_spacing_m(board)
    if fit is None or not fit[0] <= limit or (facing and fit[1] != facing):
        why = ("no board pose fits its corners under the first model" if fit is None else
               "its corners make the board face the other way from the first-pass boards"
               if fit[0] <= limit else f"its corners fit one board pose to {fit[0]:.2f} px RMS (limit {limit:.2f} px)")
        return ImageCorners(name, "not_found", None, size, None, f"rectified markers refused: {why}")
    return ImageCorners(name, "found", corners, size, "rectified", f"rectified views: {note}", dropped)


def rectified_cameras(model: CameraModel, theta_range=None) -> list:
    """The virtual cameras of `detect_rectified` over theta_range (rad; default the whole
    field of view), 70-degree views first."""
    if theta_range is None:
        theta_range = (0.0, float(model.theta_max))
    return [cam for fov, step in VIEWS for cam in virtual_cameras(model, theta_range, fov, step)]


def sees(cam: VirtualCamera, rays) -> bool:
    """Whether any of rays (N, 3), camera frame, falls inside cam's image."""
    q = cam.pixels(np.asarray(rays, np.float64).reshape(-1, 3))
    return bool(np.any(np.all((q >= 0) & (q <= np.asarray(cam.size) - 1), axis=1)))  # NaN: behind it


def marker_crop(cam: VirtualCamera, points):
    """cam cropped (VirtualCamera.roi) to the part of its view that can show one of the markers whose
    corners are at points ((4 M, 3) camera frame, 4 a marker, OpenCV's order), or None when none can be
    decoded in it: a marker counts when its four corners' virtual pixels lie within CROP_SLACK of its side
    (px, its longest edge there) beyond the view (a marker cut by the view's edge decodes in no view);
    the crop spans the bounding box of those that count, CROP_SLACK side + DETECTOR_REACH_PX wider on
    each side, within the view."""
    q = cam.pixels(np.asarray(points, np.float64).reshape(-1, 4, 3), min_z=1e-9)
    w, h = cam.size
    q = q[np.isfinite(q).all(axis=(1, 2))]  # markers wholly in front of the view
    if not len(q):
        return None
    side = np.linalg.norm(q - np.roll(q, 1, axis=1), axis=2).max(axis=1)
    lo, hi, slack = q.min(axis=1), q.max(axis=1), CROP_SLACK * side[:, None]
    keep = ((lo >= -slack) & (hi <= np.array([w - 1, h - 1]) + slack)).all(axis=1)
    if not keep.any():
        return None
    reach = slack[keep] + DETECTOR_REACH_PX
    (x0, y0), (x1, y1) = (lo[keep] - reach).min(axis=0), (hi[keep] + reach).max(axis=0)
    x0, y0 = max(0, int(np.floor(x0))), max(0, int(np.floor(y0)))
    x1, y1 = min(w, int(np.ceil(x1)) + 1), min(h, int(np.ceil(y1)) + 1)
    return replace(cam, roi=(x0, y0, x1, y1)) if x1 - x0 > 1 and y1 - y0 > 1 else None


def holds(cam: VirtualCamera, rays) -> bool:
    """Whether every one of rays (N, 3), camera frame, falls inside cam's image: a view that can
    show a whole board whose corners lie along them."""
    q = cam.pixels(np.asarray(rays, np.float64).reshape(-1, 3))
    return bool(len(q) and np.all((q >= 0) & (q <= np.asarray(cam.size) - 1)))  # NaN (behind it, unseen): False


class LazyTables:
    """A virtual camera's remap tables (`remap_tables`), built when a search first reaches the
    camera, once, whichever thread asks first: a missed checkerboard's search stops at its first
    view that shows the board, and the views after it need no tables (checker34's view_03: 20 of
    94 views)."""

    def __init__(self, model: CameraModel, cam: VirtualCamera):
        import threading
        self._model, self._cam, self._lock, self._tables = model, cam, threading.Lock(), None

    @property
    def built(self) -> bool:
        """Whether a search has reached the camera (its tables are made)."""
        return self._tables is not None

    def get(self):
        """(map_x, map_y), as `remap_tables` gives them."""
        with self._lock:
            if self._tables is None:
                self._tables = remap_tables(self._model, self._cam)
        return self._tables


def tables_of(tables):
    """A view's (map_x, map_y) from what a search was given: the tables or their `LazyTables`."""
    return tables.get() if isinstance(tables, LazyTables) else tables


def rectified_views(model: CameraModel, theta_range=None, cameras=None) -> list:
    """[(VirtualCamera, remap tables)] for `detect_rectified`: of cameras, default
    `rectified_cameras(model, theta_range)`. The tables are built on a thread per core
    (numpy's array loops release the GIL; each view's tables are its own)."""
    from concurrent.futures import ThreadPoolExecutor
    cams = rectified_cameras(model, theta_range) if cameras is None else list(cameras)
    if not cams:
        return []
    with ThreadPoolExecutor(thread_count(len(cams))) as ex:
        return list(zip(cams, ex.map(lambda cam: remap_tables(model, cam), cams)))


def lattice_projector(model, corners, lattice: dict, board: Board):
    """lattice coordinates (M, 2) -> (M, 2) px through the board pose fitted to a partial view's
    corners (board order, at its stored placement, `partial`) under the model (`board_pose`, a
    virtual camera along their mean ray), or None when no pose fits."""
    from .partial import lattice_board, lattice_corners
    size = lattice["size"]
    lc = lattice_corners(corners, lattice, board)
    ok = np.isfinite(lc[:, 0])
    d = np.nanmean(model.cam2world(lc[ok]), axis=0)
    if not np.all(np.isfinite(d)):
        return None
    pose = board_pose(model, camera_along(d), lc, lattice_board(size, board))
    if pose is None:
        return None
    R, t = pose

    def project(ab):
        ab = np.asarray(ab, np.float64).reshape(-1, 2) * board.square_m
        return model.world2cam(np.column_stack([ab, np.zeros(len(ab))]) @ R.T + t, exact=True)
    return project


def resolve_place(gray, model, r, board: Board):
    """A partial view (ImageCorners, detector "partial") with its placements narrowed by the
    board's edges the image shows (`partial.edge_evidence` through its pose under the model,
    `partial.narrowed`), its corners and dropped list moved to the first one left, and what was seen
    in its reason. Unchanged when nothing is judged; when the evidence fits no placement (a
    board size or lattice at odds with the image), the placements stay as they were and the
    reason says so."""
    from dataclasses import replace
    from .partial import board_indices, bow_known, edge_evidence, lattice_corners, narrowed, place
    project = lattice_projector(model, r.corners, r.lattice, board)
    if project is None:
        return r
    ev = edge_evidence(gray, project, r.lattice["size"], r.lattice["first_dark"])
    if not ev:
        return r
    keep = narrowed(r.lattice, ev, board)
    seen = ", ".join(f"{k} {v}" for k, v in sorted(ev.items()))
    if not keep:
        return replace(r, reason=f"{r.reason}; the board's edges seen ({seen}) fit none of its places: not narrowed")
    if keep == [list(p) for p in r.lattice["placements"]]:
        return replace(r, reason=f"{r.reason}; board edges seen: {seen}")
    size = r.lattice["size"]
    old = board_indices(r.lattice["placements"][0], size, board)
    new = board_indices(keep[0], size, board)
    to_new = dict(zip(old.tolist(), new.tolist()))
    lattice = {**r.lattice, "placements": keep}
    known = bow_known(lattice, board)
    corners = place(lattice_corners(r.corners, r.lattice, board), size, keep[0], board)
    dropped = tuple({"corner": to_new[d["corner"]], "reason": d["reason"]} for d in r.dropped)
    where = "its place on the board known" if all(known) else f"its place on the board one of {len(keep)}"
    return replace(r, corners=corners, dropped=dropped, lattice=lattice,
                   reason=f"{r.reason}; board edges seen: {seen}: {where}")


# The board-plane view of a partial view (`detect_board_plane`): px per board square. OpenCV's
# detectors want squares of 10 px or more; twice that leaves room for the first model's and the
# partial pose's errors, which bend the view's grid a little. The corners found are mapped back
# and refined in the fisheye image, so the view's resolution does not limit their accuracy.
PLANE_SQUARE_PX = 20
# ... and how far beyond the board's corner grid it reaches, squares: the outer squares (1) and
# half of a margin as wide, which the classic detector needs around the outer squares.
PLANE_MARGIN_SQUARES = 1.5


def detect_board_plane(gray, board: Board, model: CameraModel, r, facing: int = 0) -> ImageCorners:
    """Look for the whole board in a view of its own plane, through the pose a partial view
    (ImageCorners, detector "partial") fits under the model (`lattice_projector`).

    The view samples the fisheye image on the plane of the lattice's board, in lattice
    coordinates at PLANE_SQUARE_PX per square, over every place on the board the lattice can
    have (`partial.lattice_ab`) and PLANE_MARGIN_SQUARES beyond: a board too close and too bent
    for any perspective view to hold (wider than the 100-degree views) is a flat grid there.
    OpenCV's detectors (`_find`) run on it; the corners found are mapped back through the same
    pose and model and finished in the fisheye image (`finish.finish_corners`), and must fit one
    board pose under the model as the rectified views' boards must (`_check`). Returns
    ImageCorners with detector "rectified" when found, else "not_found" with the reason."""
    from .partial import lattice_ab
    gray = as_gray_u8(gray)
    size = (int(gray.shape[1]), int(gray.shape[0]))
    project = lattice_projector(model, r.corners, r.lattice, board)
    if project is None:
        return ImageCorners(r.image, "not_found", None, size, None, "board plane: no pose fits the partial view")
    y, x = np.divmod(np.arange(board.n_corners), board.cols)
    ab = np.concatenate([np.column_stack(lattice_ab(p, r.lattice["size"], x, y)) for p in r.lattice["placements"]])
    lo, hi = ab.min(axis=0) - PLANE_MARGIN_SQUARES, ab.max(axis=0) + PLANE_MARGIN_SQUARES
    w, h = np.ceil((hi - lo) * PLANE_SQUARE_PX).astype(int) + 1
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    to_ab = lambda px: lo + np.asarray(px, np.float64).reshape(-1, 2) / PLANE_SQUARE_PX  # noqa: E731
    q = project(to_ab(np.column_stack([u.ravel(), v.ravel()]))).reshape(h, w, 2)
    q = np.where(np.isfinite(q), q, -1.0).astype(np.float32)
    view = cv2.remap(gray, q[..., 0], q[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=int(np.median(gray)))
    cam = camera_along(np.nanmean(model.cam2world(r.corners[np.isfinite(r.corners[:, 0])]), axis=0))
    why = f"no {board.cols}x{board.rows} board in the board-plane view ({w}x{h} px)"
    got, why = _board_in_view(gray, view, board, model, cam, facing, lambda raw: project(to_ab(raw)), "board plane",
                              lambda det: f"board-plane view of the partial view's pose ({det})", why)
    if got is not None:
        return ImageCorners(r.image, "found", got[0], size, "rectified", got[1], got[2])
    return ImageCorners(r.image, "not_found", None, size, None, why)
