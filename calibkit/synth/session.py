"""Synthetic calibration sessions (checkerboard, ChArUco, AprilGrid): photos rendered
through a known CameraModel at known poses, saved as a session folder with the ground
truth beside it.

Frames and units as in the rest of calibkit: pixels (x = column, y = row),
0-based, integer = pixel centre; camera frame x right, y down, z forward; board
frame as in :mod:`calibkit.boards`; metres, radians. A pose (rvec, tvec) is
T_cam_board: p_cam = R(rvec) p_board + tvec, R(rvec) the Rodrigues rotation
(as OpenCV's).

The printed side of a checkerboard or ChArUco board is its -z side: with R = I the
camera sees board x to the right and y down, as in a photo of the pattern. The square
whose corners are inner corners 0, 1, cols, cols+1 is black. An AprilGrid's board frame
is Kalibr's (y up the page), so its printed side is its +z side: the camera sees it
with R = diag(1, -1, -1). Marker boards are drawn from `calibkit.targets.target_layout`
(the same rectangles the pattern writer prints), sampled as a texture.

Boards cut by the image edge (``cut=True``): a pose may leave part of the board outside
the image (or beyond the lens); its truth corners there are null (NaN) in truth.json.
"""

import json
import sys
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from .._jax import jax, jnp
from .. import atomic
from ..boards import Board, board_points, board_table, board_toml, grid_coordinates
from ..targets import rasterize, target_layout
from ..errors import CalibkitError
from ..pool import progress as progress_bar
from ..lens.files import CONVENTIONS, model_to_dict, save_model
from ..lens.model import CameraModel
from ..lens.presets import DEFAULT_PARAMS, DEFAULT_SIZE, default_true_model, is_default_true_model
from .sensor import OUTSIDE_LENS, develop, sensor_noise, subsample_rays

BLACK = 30.0  # grey levels of the printed squares, as a well-exposed photo of paper
WHITE = 220.0
BOARD_BACK = 170.0  # the unprinted back, seen only when a pose shows it
MARGIN_SQUARES = 1.0  # white border around the outer squares, in squares

TRUTH_FORMAT = "calibkit-synthetic-truth"
TRUTH_VERSION = 1
IMAGE_FORMATS = {"png": ".png", "bmp": ".bmp", "tif": ".tif", "tiff": ".tif", "jpg": ".jpg", "jpeg": ".jpg"}

__all__ = ["DEFAULT_PARAMS", "DEFAULT_SIZE", "OUTSIDE_LENS", "default_true_model", "random_poses",
           "default_background", "render_view", "render_session"]


# ---- poses ----------------------------------------------------------------------

def _board_outline(board: Board, margin_squares: float, per_side=24) -> np.ndarray:
    """(4 * per_side, 3) points along the outer edge of the printed sheet (white margin
    included), board frame; dense enough that the fisheye's curved image of an edge
    cannot leave the image between samples."""
    x0, x1, y0, y1 = _sheet_box(board, margin_squares)
    u = np.linspace(0.0, 1.0, per_side, endpoint=False)
    edges = [np.stack([x0 + (x1 - x0) * u, np.full_like(u, y0)], 1),
             np.stack([np.full_like(u, x1), y0 + (y1 - y0) * u], 1),
             np.stack([x1 - (x1 - x0) * u, np.full_like(u, y1)], 1),
             np.stack([np.full_like(u, x0), y1 - (y1 - y0) * u], 1)]
    xy = np.concatenate(edges)
    return np.concatenate([xy, np.zeros((len(xy), 1))], axis=1)


def _sheet_box(board: Board, margin_squares: float):
    """(x0, x1, y0, y1): the printed sheet (target plus a white margin of margin_squares
    squares) in the board frame, metres."""
    if board.kind == "checkerboard":
        m = (1.0 + margin_squares) * board.square_m
        return -m, (board.cols - 1) * board.square_m + m, -m, (board.rows - 1) * board.square_m + m
    lay = target_layout(board)
    m = margin_squares * board.square_m
    (w, h), (ox, oy) = lay.size_m, lay.origin_m
    ys = sorted(((-m - oy), (h + m - oy)) if lay.y_down else ((oy + m), (oy - h - m)))
    return -m - ox, w + m - ox, ys[0], ys[1]


def board_centre(board: Board) -> np.ndarray:
    """(3,) the middle of the corner grid, board frame, metres."""
    P = board_points(board)
    return 0.5 * (P.min(axis=0) + P.max(axis=0))


def printed_side(board: Board) -> int:
    """-1 when the printed side is the board's -z side (checkerboard, ChArUco), +1 (AprilGrid)."""
    return -1 if board.kind != "aprilgrid" else 1


def _rot_about(axes, angles):
    """(K, 3, 3) rotations by angles (K,) about unit axes (K, 3)."""
    return Rotation.from_rotvec(axes * angles[:, None]).as_matrix()


def _candidate_poses(model, board, k, rng, distance, max_tilt_deg):
    """k random poses R (k, 3, 3), t (k, 3) m, with the pixel (k, 2) on whose ray the board
    centre lies and its distance d (k,) m; the board faces the camera within max_tilt_deg."""
    w, h = model.image_size
    px = np.stack([rng.uniform(0.02 * w, 0.98 * w - 1, k), rng.uniform(0.02 * h, 0.98 * h - 1, k)], 1)
    ray = model.cam2world(px)
    ray = np.where(np.isfinite(ray), ray, np.array([0.0, 0.0, 1.0]))  # beyond the lens: fails the checks later
    d = np.exp(rng.uniform(np.log(distance[0]), np.log(distance[1]), k))
    # a frame with z along the ray (board normal pointing away from the camera), then roll about it
    ref = np.where(np.abs(ray[:, 1:2]) < 0.9, np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    ex = np.cross(ref, ray)
    ex /= np.linalg.norm(ex, axis=1, keepdims=True)
    ey = np.cross(ray, ex)
    R_view = np.stack([ex, ey, ray], axis=2)
    R_roll = _rot_about(np.tile([0.0, 0.0, 1.0], (k, 1)), rng.uniform(0, 2 * np.pi, k))
    # tilt about a random axis perpendicular to the ray; arccos-uniform spreads tilts over solid angle
    phi = rng.uniform(0, 2 * np.pi, k)
    axis = ex * np.cos(phi)[:, None] + ey * np.sin(phi)[:, None]
    tilt = np.arccos(rng.uniform(np.cos(np.radians(max_tilt_deg)), 1.0, k))
    R = _rot_about(axis, tilt) @ R_view @ R_roll
    if printed_side(board) > 0:  # the printed +z side towards the camera: turn 180 degrees about board x
        R = R @ np.diag([1.0, -1.0, -1.0])
    t = d[:, None] * ray - R @ board_centre(board)
    return R, t, px, d


def _pose_ok(model, board, R, t, margin_squares, edge_margin_px, min_square_px, cut=False,
             min_visible=0.3):
    """(K,) bool: every corner inside the image by edge_margin_px, the sheet's outline
    inside by 2 px, the board facing the camera, and no square's side under min_square_px.
    cut: the board may reach beyond the image instead: at least min_visible of its corners
    inside by edge_margin_px (and in the lens's view), some outside, the sizes judged on
    the squares inside."""
    w, h = model.image_size
    pts = np.concatenate([board_points(board), _board_outline(board, margin_squares)])
    k, n = len(R), board.n_corners
    q = model.world2cam((np.einsum("kij,nj->kni", R, pts) + t[:, None]).reshape(-1, 3), exact=True)
    q = q.reshape(k, len(pts), 2)

    def inside(q, m):
        return (q[..., 0] >= m) & (q[..., 0] <= w - 1 - m) & (q[..., 1] >= m) & (q[..., 1] <= h - 1 - m)

    with np.errstate(invalid="ignore"):  # NaN (beyond the field of view) compares False: rejected
        seen = inside(q[:, :n], edge_margin_px)
        if cut:
            frac = seen.mean(axis=1)
            ok = (frac >= min_visible) & (frac < 1.0)
        else:
            ok = np.all(seen, axis=1) & np.all(inside(q[:, n:], 2.0), axis=1)
        qs = np.where(seen[..., None], q[:, :n], np.nan) if cut else q[:, :n]
        grid = qs.reshape(k, board.rows, board.cols, 2)
        if board.kind == "checkerboard" and not cut:
            side = np.minimum(np.linalg.norm(np.diff(grid, axis=1), axis=-1).min(axis=(1, 2)),
                              np.linalg.norm(np.diff(grid, axis=2), axis=-1).min(axis=(1, 2)))
        else:  # per metre of board, scaled to the square (AprilGrid: the tag side, not the gap); cut: seen ones
            gx = np.diff(grid_coordinates(board, board.cols))
            gy = np.diff(grid_coordinates(board, board.rows))
            side = board.square_m * np.fmin(
                np.nanmin(np.linalg.norm(np.diff(grid, axis=1), axis=-1) / gy[None, :, None], axis=(1, 2),
                          initial=np.inf),
                np.nanmin(np.linalg.norm(np.diff(grid, axis=2), axis=-1) / gx[None, None, :], axis=(1, 2),
                          initial=np.inf))
        ok &= side >= min_square_px
    ok &= printed_side(board) * np.einsum("ki,ki->k", R[:, :, 2], t) < 0
    return ok


def random_poses(model: CameraModel, board: Board, n_views: int, rng, *, distance=(0.2, 1.0),
                 max_tilt_deg=50.0, margin_squares=1.0, edge_margin_px=8.0, min_square_px=8.0,
                 pool_factor=8, max_batches=400, cut=False) -> list:
    """n_views poses T_cam_board [(rvec (3,), tvec (3,) metres)], spread over the field of view.

    Candidates put the board centre on the ray of a uniformly drawn pixel, at a
    distance log-uniform in ``distance`` (m), tilted up to max_tilt_deg from that
    ray, any roll; they are kept when every corner and the sheet's edge (white
    margin included) project inside the image and no square is smaller than
    min_square_px. From the pool the first pose is the one nearest the image
    centre, then each next is the farthest (in image position, distance and tilt)
    from those chosen, skipping near-duplicates. rng : np.random.Generator.
    cut : every pose reaches beyond the image (or the lens's view), at least 30 % of its
    corners inside (`_pose_ok`); the board centre may then be anywhere in the image.
    """
    if n_views < 1:
        raise CalibkitError(f"views = {n_views}: need at least 1")
    w, h = model.image_size
    diag = float(np.hypot(w, h))
    want = max(pool_factor * n_views, 64)
    Rs, ts, feats = [], [], []
    for _ in range(max_batches):
        R, t, px, d = _candidate_poses(model, board, 256, rng, distance, max_tilt_deg)
        ok = _pose_ok(model, board, R, t, margin_squares, edge_margin_px, min_square_px, cut=cut)
        Rs.append(R[ok])
        ts.append(t[ok])
        # image position dominates the spread; distance and tilt direction break ties
        feats.append(np.concatenate([px[ok] / (0.25 * diag), 0.25 * np.log(d[ok])[:, None],
                                     0.5 * R[ok, :, 2]], axis=1))
        if sum(len(r) for r in Rs) >= want:
            break
    R, t, f = np.concatenate(Rs), np.concatenate(ts), np.concatenate(feats)
    if len(R) < n_views:
        raise CalibkitError(f"found only {len(R)} valid board poses for {n_views} views: the board "
                            f"({board.spec()}) does not fit this camera's image at {distance[0]:g}-{distance[1]:g} m")
    rv = Rotation.from_matrix(R).as_rotvec()
    centre_px = f[:, :2] * (0.25 * diag)
    chosen = [int(np.argmin(np.linalg.norm(centre_px - np.array([(w - 1) / 2, (h - 1) / 2]), axis=1)))]
    dmin = np.linalg.norm(f - f[chosen[0]], axis=1)
    alive = np.ones(len(R), bool)
    alive[chosen[0]] = False
    while len(chosen) < n_views:
        cand = np.where(alive, dmin, -np.inf)
        i = int(np.argmax(cand))
        if not np.isfinite(cand[i]):
            raise CalibkitError(f"only {len(chosen)} distinct board poses found for {n_views} views")
        alive[i] = False
        if _near_duplicate(rv[i], t[i], centre_px[i], rv[chosen], t[chosen], centre_px[chosen], diag):
            continue
        chosen.append(i)
        dmin = np.minimum(dmin, np.linalg.norm(f - f[i], axis=1))
    return [(rv[i].copy(), t[i].copy()) for i in chosen]


def _near_duplicate(rv, t, c, rvs, ts, cs, diag):
    """Same place in the image (within 4% of the diagonal), orientation (10 deg) and distance (15%)."""
    dang = (Rotation.from_rotvec(rvs).inv() * Rotation.from_rotvec(rv)).magnitude()
    dlog = np.abs(np.log(np.linalg.norm(ts, axis=1) / np.linalg.norm(t)))
    dpx = np.linalg.norm(cs - c, axis=1)
    return bool(np.any((dpx < 0.04 * diag) & (dang < np.radians(10)) & (dlog < 0.15)))


# ---- rendering --------------------------------------------------------------------

def _board_hit(rays, R, t):
    """Where rays (M, 3) meet the board plane of pose (R, t): (height, the camera-to-plane
    distance, > 0 when the camera sees the printed (-z) side; nv = rays . normal; lam, the
    range along each ray; bx, by, the board coordinates of the hit, m)."""
    n = R[:, 2]
    height = jnp.dot(n, t)
    nv = rays @ n
    lam = height / nv
    p = lam[:, None] * rays - t
    return height, nv, lam, p @ R[:, 0], p @ R[:, 1]


def _pixel_means(sheet, grey, nv, h, w, s):
    """Per pixel (each (h, w)) over its s x s samples: the mean grey level (0 where a sample
    misses the sheet), the fraction hitting the sheet, the fraction beyond the lens (nv NaN)."""
    val = jnp.where(sheet, grey, 0.0)
    hitf = sheet.astype(val.dtype)
    lens = jnp.where(jnp.isfinite(nv), 0.0, 1.0)
    box = lambda a: a.reshape(h, s, w, s).mean(axis=(1, 3))  # noqa: E731
    return box(val), box(hitf), box(lens)


def _shade(rays, R, t, square, cols, rows, margin, h, w, s):
    """Per pixel (each (h, w)), over its s x s samples: the mean board grey level (0 where
    a sample misses the sheet), the fraction hitting the sheet, the fraction beyond the lens."""
    height, nv, lam, bx, by = _board_hit(rays, R, t)
    i, j = jnp.floor(bx / square), jnp.floor(by / square)
    checker = (i >= -1) & (i <= cols - 1) & (j >= -1) & (j <= rows - 1)
    black = checker & (jnp.mod(i + j, 2) == 0)  # square (0, 0) spans corners 0, 1, cols, cols+1
    lim = (1.0 + margin) * square
    sheet = ((lam > 0) & (bx >= -lim) & (bx <= (cols - 1) * square + lim)
             & (by >= -lim) & (by <= (rows - 1) * square + lim))
    front = height > 0
    grey = jnp.where(front, jnp.where(black, BLACK, WHITE), BOARD_BACK)
    return _pixel_means(sheet, grey, nv, h, w, s)


_shade_jit = jax.jit(_shade, static_argnums=(7, 8, 9))

# Texture resolution of a marker board: texels per square (ChArUco) or tag side (AprilGrid).
# 240 is divisible by every marker's cell count (4x4..7x7 + border: 6..9 cells, 36h11: 8)
# but 7 and 9, and makes the AprilGrid's gaps whole texels for spacing ratios in steps of
# 1/240; the corners themselves (square edges, tag edges) fall on texel edges exactly.
TEXELS_PER_SQUARE = 240


def _shade_texture(rays, R, t, texture, ppm, origin, front_sign, h, w, s):
    """As `_shade`, for a target drawn as a texture: texture (TH, TW) grey levels of the
    sheet (margin included), ppm texels per metre, origin (2,) the board origin in texels
    from the sheet's top-left, front_sign -printed_side(board): +1 when the printed side
    is the board's -z side, which is when board y runs down the page (x along the page's x,
    z then points into it)."""
    height, nv, lam, bx, by = _board_hit(rays, R, t)
    u = jnp.floor(origin[0] + bx * ppm)
    v = jnp.floor(origin[1] + front_sign * by * ppm)
    th, tw = texture.shape
    sheet = (lam > 0) & (u >= 0) & (u < tw) & (v >= 0) & (v < th)
    tex = texture[jnp.clip(v, 0, th - 1).astype(jnp.int32), jnp.clip(u, 0, tw - 1).astype(jnp.int32)]
    front = front_sign * height > 0
    grey = jnp.where(front, tex, BOARD_BACK)
    return _pixel_means(sheet, grey, nv, h, w, s)


_shade_texture_jit = jax.jit(_shade_texture, static_argnums=(7, 8, 9))
_texture_cache = {}


def target_texture(board: Board, margin_squares: float):
    """(texture (TH, TW) float32 grey levels, as a jax array, texels per metre, board origin
    (2,) texels): the target of `target_layout` with a white margin of margin_squares squares,
    BLACK on WHITE, TEXELS_PER_SQUARE texels per square; made (and put on the device) once
    per board, not per view."""
    key = (board, float(margin_squares))
    if key not in _texture_cache:
        lay = target_layout(board)
        ppm = TEXELS_PER_SQUARE / board.square_m
        m = margin_squares * board.square_m
        raster = rasterize(lay, ppm, m)
        tex = np.where(raster == 0, BLACK, WHITE).astype(np.float32)
        origin = ((np.array(lay.origin_m) + m) * ppm).astype(np.float64)
        _texture_cache.clear()
        _texture_cache[key] = (jnp.asarray(tex), ppm, origin)
    return _texture_cache[key]

_bg_cache = {}


def default_background(image_size) -> np.ndarray:
    """(H, W) float32 grey levels of a low-contrast static scene (fixed seed): smooth,
    isotropic blobs around grey 115, about +-25, with no edges or corners of its own."""
    w, h = (int(v) for v in image_size)
    if (w, h) not in _bg_cache:
        rng = np.random.default_rng(20260101)
        lw, lh = -(-w // 4), -(-h // 4)  # built at quarter resolution: blurring is then cheap
        img = np.zeros((lh, lw), np.float32)
        for sigma, amp in ((20.0, 14.0), (5.0, 5.0)):
            field = cv2.GaussianBlur(rng.normal(size=(lh, lw)).astype(np.float32), (0, 0), sigma,
                                     borderType=cv2.BORDER_REFLECT)
            img += amp * field / field.std()
        img = cv2.resize(img, (4 * lw, 4 * lh), interpolation=cv2.INTER_LINEAR)[:h, :w]
        _bg_cache[(w, h)] = np.clip(115.0 + img, 50.0, 180.0)
    return _bg_cache[(w, h)]


def render_view(model: CameraModel, board: Board, rvec, tvec, *, supersample=3, blur_px=0.7, noise_sigma=2.0,
                vignetting=0.3, rng, margin_squares=1.0, background=None) -> np.ndarray:
    """Render one photo of the board at pose T_cam_board (rvec, tvec metres): (H, W) uint8.

    Each pixel averages supersample^2 rays (model.cam2world) hitting the board plane
    (in front of the camera only): black/white squares (levels 30/220) of a checkerboard,
    or a marker board's `target_layout` as a texture (`target_texture`), a white margin
    of margin_squares squares, the rest background. Then a Gaussian blur of sigma
    blur_px px, vignetting as the gain 1 - vignetting * (theta / theta_max)^2 (theta
    the pixel centre's angle off-axis, theta_max the model's half field of view),
    additive Gaussian noise of noise_sigma grey levels drawn from rng
    (np.random.Generator), rounding and clipping to 0..255.
    background : None (default_background), a grey level, or an (H, W) array of grey levels.
    Pixels beyond the model's valid region stay dark.
    """
    s = int(supersample)
    if s < 1:
        raise CalibkitError(f"supersample = {supersample}: must be >= 1")
    w, h = model.image_size
    if background is None:
        bg = default_background(model.image_size)
    else:
        bg = np.broadcast_to(np.asarray(background, dtype=np.float32), (h, w))
    rays, theta = subsample_rays(model, s)
    R = Rotation.from_rotvec(np.asarray(rvec, dtype=np.float64).reshape(3)).as_matrix()
    t = np.asarray(tvec, dtype=np.float64).reshape(3)
    if board.kind == "checkerboard":
        val, hitf, lens = (np.asarray(a) for a in _shade_jit(
            rays, jnp.asarray(R, jnp.float32), jnp.asarray(t, jnp.float32), jnp.float32(board.square_m),
            jnp.float32(board.cols), jnp.float32(board.rows), jnp.float32(margin_squares), h, w, s))
    else:
        tex, ppm, origin = target_texture(board, margin_squares)
        val, hitf, lens = (np.asarray(a) for a in _shade_texture_jit(
            rays, jnp.asarray(R, jnp.float32), jnp.asarray(t, jnp.float32), tex,
            jnp.float32(ppm), jnp.asarray(origin, jnp.float32), jnp.float32(-printed_side(board)), h, w, s))
    img = (val + (1.0 - hitf - lens) * bg + lens * OUTSIDE_LENS).astype(np.float32)
    return develop(img, theta, model.theta_max, vignetting=vignetting, blur_px=blur_px, blur_first=True,
                   noise=sensor_noise(rng, noise_sigma, img.shape))


def truth_corners(model: CameraModel, board: Board, rvec, tvec) -> np.ndarray:
    """(N, 2) exact world2cam of the board corners at pose T_cam_board, px; NaN where a
    corner is outside the image (beyond the pixel centres' range) or the lens."""
    R = Rotation.from_rotvec(np.asarray(rvec, np.float64)).as_matrix()
    q = np.array(model.world2cam(board_points(board) @ R.T + np.asarray(tvec, np.float64), exact=True))
    w, h = model.image_size
    with np.errstate(invalid="ignore"):
        out = ~((q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1))
    q[out] = np.nan
    return q


def pose_for_board(rvec, tvec, board_from: Board, board_to: Board):
    """The pose (rvec, tvec) of board_to that puts its corner grid's middle where
    board_from's is, its printed side the same way and its x along board_from's: the same
    place in the image for another target (benchmarks compare targets on equal poses)."""
    R = Rotation.from_rotvec(np.asarray(rvec, np.float64)).as_matrix()
    flip = np.diag([1.0, -1.0, -1.0]) if printed_side(board_from) != printed_side(board_to) else np.eye(3)
    R2 = R @ flip
    t2 = R @ board_centre(board_from) + np.asarray(tvec, np.float64) - R2 @ board_centre(board_to)
    return Rotation.from_matrix(R2).as_rotvec(), t2


# ---- sessions ---------------------------------------------------------------------

def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(str(v))  # a JSON string is a valid TOML basic string


def _session_toml(name, board, synthetic) -> str:
    lines = ["# A synthetic session rendered by calibkit.synth.render_session; ground truth in truth.json.",
             "", "[camera]", f"name = {_toml_value(name)}", ""] + board_toml(board).splitlines() + ["", "[synthetic]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in synthetic.items()]
    return "\n".join(lines) + "\n"


def _command_hint(out_dir, model, board, views, seed, noise_sigma, blur_px, vignetting, supersample, image_format,
                  cut=False):
    if is_default_true_model(model):
        imports, m = "from calibkit.synth import default_true_model, render_session", "default_true_model()"
    else:
        imports = "from calibkit.lens import load_model; from calibkit.synth import render_session"
        m = "load_model('truth_model.json')"
    return (f"python -c \"from calibkit.boards import Board; {imports}; render_session('{out_dir}', {m}, "
            f"board={board!r}, views={views}, seed={seed}, "
            f"noise_sigma={noise_sigma!r}, blur_px={blur_px!r}, vignetting={vignetting!r}, "
            f"supersample={supersample}, image_format='{image_format}'" + (", cut=True" if cut else "") + ")\"")


def _truth_board(board: Board) -> dict:
    ids = {"checkerboard": {"first_square": "black (corners 0, 1, cols, cols+1)"},
           "charuco": {"corner_ids": "corner k is OpenCV's ChArUco corner id k"},
           "aprilgrid": {"corner_ids": "Kalibr's: tag i at column i % tags_x, row i // tags_x from the bottom"}}
    return {**board_table(board), **ids[board.kind], "margin_squares": MARGIN_SQUARES,
            "grey_levels": {"black": BLACK, "white": WHITE}}


def render_session(out_dir, model=None, *, board=Board(9, 6, 0.04), views=15, seed=0, noise_sigma=2.0,
                   blur_px=0.7, vignetting=0.3, supersample=3, progress=True, image_format="png",
                   overwrite=False, cut=False, poses=None) -> Path:
    """Render a session folder; returns its path.

    Writes out_dir/images/view_NN.<ext>, session.toml ([camera], [board], [synthetic]),
    truth.json (the model, board, render settings and per view the pose T_cam_board
    rvec/tvec (m) and corners_px (N, 2), exact world2cam of the board corners) and
    truth_model.json (the true model). model=None means default_true_model().
    board : any kind (boards.make_board). cut : the boards reach beyond the image edge
    (`random_poses`); a corner outside the image or the lens is null in corners_px.
    poses : [(rvec, tvec)] to render instead of drawing them (the same poses for several
    targets: `pose_for_board`).
    Everything is built in a temporary sibling folder renamed into place at the end,
    so a failure leaves no out_dir. An existing non-empty out_dir is a CalibkitError
    unless overwrite=True, which replaces it once the new one is complete.
    The same arguments give byte-identical images (same machine and library versions).
    """
    out = Path(out_dir)
    model = default_true_model() if model is None else model
    ext = IMAGE_FORMATS.get(str(image_format).lower())
    if ext is None:
        raise CalibkitError(f"image format {image_format!r} unknown (known: {', '.join(sorted(IMAGE_FORMATS))})")
    if views < 1:
        raise CalibkitError(f"views = {views}: need at least 1")

    atomic.check_dir_target(out, overwrite)
    seq = np.random.SeedSequence(seed)
    pose_seq, *view_seqs = seq.spawn(1 + views)  # one stream per view: view k's noise is independent of the others
    if poses is None:
        poses = random_poses(model, board, views, np.random.default_rng(pose_seq), margin_squares=MARGIN_SQUARES,
                             cut=cut)
    elif len(poses) != views:
        raise CalibkitError(f"{len(poses)} poses given for {views} views")
    digits = max(2, len(str(views - 1)))
    with atomic.building_dir(out, overwrite) as tmp:
        (tmp / "images").mkdir()
        records = []
        for k in progress_bar(range(views), desc=f"render {out.name}", unit="view", disable=not progress, file=sys.stderr):
            rvec, tvec = poses[k]
            img = render_view(model, board, rvec, tvec, supersample=supersample, blur_px=blur_px,
                              noise_sigma=noise_sigma, vignetting=vignetting, margin_squares=MARGIN_SQUARES,
                              rng=np.random.default_rng(view_seqs[k]))
            name = f"view_{k:0{digits}d}{ext}"
            ok, buf = cv2.imencode(ext, img)
            if not ok:
                raise CalibkitError(f"OpenCV could not encode {name}")
            (tmp / "images" / name).write_bytes(buf.tobytes())
            corners = truth_corners(model, board, rvec, tvec)
            records.append({"image": name, "rvec": [float(v) for v in rvec], "tvec": [float(v) for v in tvec],
                            "corners_px": [[float(x), float(y)] if np.isfinite(x) else None for x, y in corners]})
        settings = {"supersample": int(supersample), "blur_px": float(blur_px), "vignetting": float(vignetting),
                    "noise_sigma": float(noise_sigma)}
        truth = {
            "format": TRUTH_FORMAT,
            "version": TRUTH_VERSION,
            "conventions": CONVENTIONS + "; pose T_cam_board: p_cam = R(rvec) p_board + tvec (Rodrigues)",
            "model": model_to_dict(model),
            "board": _truth_board(board),
            "cut": bool(cut),
            "corners_px": "exact world2cam of the board corners; null where outside the image or the lens",
            "seed": int(seed),
            **settings,
            "vignetting_law": "gain = 1 - vignetting * (theta / theta_max)^2",
            "blur": "Gaussian, sigma blur_px px, after box-filter supersampling",
            "images_dir": "images",
            "views": records,
        }
        (tmp / "truth.json").write_text(json.dumps(truth, indent=1) + "\n")
        save_model(model, tmp / "truth_model.json")
        synthetic = {"generator": "calibkit.synth.render_session", "seed": int(seed), "views": int(views),
                     **settings, "lensmodel": model.lensmodel, "image_size": list(model.image_size),
                     "truth": "truth.json", "truth_model": "truth_model.json",
                     "command": _command_hint(out_dir, model, board, views, seed, noise_sigma, blur_px,
                                              vignetting, supersample, image_format, cut)}
        (tmp / "session.toml").write_text(_session_toml(out.name, board, synthetic))
    return out
