"""Synthetic checkerboard sessions: photos rendered through a known CameraModel at
known poses, saved as a session folder with the ground truth beside it.

Frames and units as in the rest of calibkit: pixels (x = column, y = row),
0-based, integer = pixel centre; camera frame x right, y down, z forward; board
frame as in :mod:`calibkit.boards`; metres, radians. A pose (rvec, tvec) is
T_cam_board: p_cam = R(rvec) p_board + tvec, R(rvec) the Rodrigues rotation
(as OpenCV's).

The printed side of the board is its -z side: with R = I the camera sees board
x to the right and y down, as in a photo of the pattern. The square whose
corners are inner corners 0, 1, cols, cols+1 is black.
"""

import json
import sys
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from .._jax import jax, jnp
from .. import atomic
from ..boards import Board, board_points
from ..errors import CalibkitError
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
    m = (1.0 + margin_squares) * board.square_m
    x0, x1 = -m, (board.cols - 1) * board.square_m + m
    y0, y1 = -m, (board.rows - 1) * board.square_m + m
    u = np.linspace(0.0, 1.0, per_side, endpoint=False)
    edges = [np.stack([x0 + (x1 - x0) * u, np.full_like(u, y0)], 1),
             np.stack([np.full_like(u, x1), y0 + (y1 - y0) * u], 1),
             np.stack([x1 - (x1 - x0) * u, np.full_like(u, y1)], 1),
             np.stack([np.full_like(u, x0), y1 - (y1 - y0) * u], 1)]
    xy = np.concatenate(edges)
    return np.concatenate([xy, np.zeros((len(xy), 1))], axis=1)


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
    centre_b = np.array([(board.cols - 1) / 2, (board.rows - 1) / 2, 0.0]) * board.square_m
    t = d[:, None] * ray - R @ centre_b
    return R, t, px, d


def _pose_ok(model, board, R, t, margin_squares, edge_margin_px, min_square_px):
    """(K,) bool: every corner inside the image by edge_margin_px, the sheet's outline
    inside by 2 px, the board facing the camera, and no square's side under min_square_px."""
    w, h = model.image_size
    pts = np.concatenate([board_points(board), _board_outline(board, margin_squares)])
    k, n = len(R), board.n_corners
    q = model.world2cam((np.einsum("kij,nj->kni", R, pts) + t[:, None]).reshape(-1, 3), exact=True)
    q = q.reshape(k, len(pts), 2)

    def inside(q, m):
        return np.all((q[..., 0] >= m) & (q[..., 0] <= w - 1 - m) & (q[..., 1] >= m) & (q[..., 1] <= h - 1 - m), axis=1)

    with np.errstate(invalid="ignore"):  # NaN (beyond the field of view) compares False: rejected
        ok = inside(q[:, :n], edge_margin_px) & inside(q[:, n:], 2.0)
        grid = q[:, :n].reshape(k, board.rows, board.cols, 2)
        side = np.minimum(np.linalg.norm(np.diff(grid, axis=1), axis=-1).min(axis=(1, 2)),
                          np.linalg.norm(np.diff(grid, axis=2), axis=-1).min(axis=(1, 2)))
        ok &= side >= min_square_px
    ok &= np.einsum("ki,ki->k", R[:, :, 2], t) > 0
    return ok


def random_poses(model: CameraModel, board: Board, n_views: int, rng, *, distance=(0.2, 1.0),
                 max_tilt_deg=50.0, margin_squares=1.0, edge_margin_px=8.0, min_square_px=8.0,
                 pool_factor=8, max_batches=400) -> list:
    """n_views poses T_cam_board [(rvec (3,), tvec (3,) metres)], spread over the field of view.

    Candidates put the board centre on the ray of a uniformly drawn pixel, at a
    distance log-uniform in ``distance`` (m), tilted up to max_tilt_deg from that
    ray, any roll; they are kept when every corner and the sheet's edge (white
    margin included) project inside the image and no square is smaller than
    min_square_px. From the pool the first pose is the one nearest the image
    centre, then each next is the farthest (in image position, distance and tilt)
    from those chosen, skipping near-duplicates. rng : np.random.Generator.
    """
    if n_views < 1:
        raise CalibkitError(f"views = {n_views}: need at least 1")
    w, h = model.image_size
    diag = float(np.hypot(w, h))
    want = max(pool_factor * n_views, 64)
    Rs, ts, feats = [], [], []
    for _ in range(max_batches):
        R, t, px, d = _candidate_poses(model, board, 256, rng, distance, max_tilt_deg)
        ok = _pose_ok(model, board, R, t, margin_squares, edge_margin_px, min_square_px)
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

def _shade(rays, R, t, square, cols, rows, margin, h, w, s):
    """Per pixel (each (h, w)), over its s x s samples: the mean board grey level (0 where
    a sample misses the sheet), the fraction hitting the sheet, the fraction beyond the lens."""
    n = R[:, 2]
    height = jnp.dot(n, t)  # camera-to-plane distance; > 0 when the camera sees the printed (-z) side
    nv = rays @ n
    lam = height / nv
    p = lam[:, None] * rays - t
    bx, by = p @ R[:, 0], p @ R[:, 1]
    i, j = jnp.floor(bx / square), jnp.floor(by / square)
    checker = (i >= -1) & (i <= cols - 1) & (j >= -1) & (j <= rows - 1)
    black = checker & (jnp.mod(i + j, 2) == 0)  # square (0, 0) spans corners 0, 1, cols, cols+1
    lim = (1.0 + margin) * square
    sheet = ((lam > 0) & (bx >= -lim) & (bx <= (cols - 1) * square + lim)
             & (by >= -lim) & (by <= (rows - 1) * square + lim))
    front = height > 0
    grey = jnp.where(front, jnp.where(black, BLACK, WHITE), BOARD_BACK)
    valid = jnp.isfinite(nv)
    val = jnp.where(sheet, grey, 0.0)
    hitf = sheet.astype(val.dtype)
    lens = jnp.where(valid, 0.0, 1.0)
    box = lambda a: a.reshape(h, s, w, s).mean(axis=(1, 3))  # noqa: E731
    return box(val), box(hitf), box(lens)


_shade_jit = jax.jit(_shade, static_argnums=(7, 8, 9))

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
    (in front of the camera only): black/white squares (levels 30/220), a white margin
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
    val, hitf, lens = (np.asarray(a) for a in _shade_jit(
        rays, jnp.asarray(R, jnp.float32), jnp.asarray(t, jnp.float32), jnp.float32(board.square_m),
        jnp.float32(board.cols), jnp.float32(board.rows), jnp.float32(margin_squares), h, w, s))
    img = (val + (1.0 - hitf - lens) * bg + lens * OUTSIDE_LENS).astype(np.float32)
    return develop(img, theta, model.theta_max, vignetting=vignetting, blur_px=blur_px, blur_first=True,
                   noise=sensor_noise(rng, noise_sigma, img.shape))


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
             "", "[camera]", f"name = {_toml_value(name)}", "",
             "[board]", 'kind = "checkerboard"', f"inner_corners = [{board.cols}, {board.rows}]",
             f"square_m = {board.square_m!r}", "", "[synthetic]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in synthetic.items()]
    return "\n".join(lines) + "\n"


def _command_hint(out_dir, model, board, views, seed, noise_sigma, blur_px, vignetting, supersample, image_format):
    if is_default_true_model(model):
        imports, m = "from calibkit.synth import default_true_model, render_session", "default_true_model()"
    else:
        imports = "from calibkit.lens import load_model; from calibkit.synth import render_session"
        m = "load_model('truth_model.json')"
    return (f"python -c \"from calibkit.boards import Board; {imports}; render_session('{out_dir}', {m}, "
            f"board=Board({board.cols}, {board.rows}, {board.square_m!r}), views={views}, seed={seed}, "
            f"noise_sigma={noise_sigma!r}, blur_px={blur_px!r}, vignetting={vignetting!r}, "
            f"supersample={supersample}, image_format='{image_format}')\"")


def render_session(out_dir, model=None, *, board=Board(9, 6, 0.04), views=15, seed=0, noise_sigma=2.0,
                   blur_px=0.7, vignetting=0.3, supersample=3, progress=True, image_format="png",
                   overwrite=False) -> Path:
    """Render a session folder; returns its path.

    Writes out_dir/images/view_NN.<ext>, session.toml ([camera], [board], [synthetic]),
    truth.json (the model, board, render settings and per view the pose T_cam_board
    rvec/tvec (m) and corners_px (N, 2), exact world2cam of the board corners) and
    truth_model.json (the true model). model=None means default_true_model().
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
    poses = random_poses(model, board, views, np.random.default_rng(pose_seq), margin_squares=MARGIN_SQUARES)
    pts = board_points(board)
    digits = max(2, len(str(views - 1)))
    with atomic.building_dir(out, overwrite) as tmp:
        (tmp / "images").mkdir()
        records = []
        for k in tqdm(range(views), desc=f"render {out.name}", unit="view", disable=not progress, file=sys.stderr):
            rvec, tvec = poses[k]
            img = render_view(model, board, rvec, tvec, supersample=supersample, blur_px=blur_px,
                              noise_sigma=noise_sigma, vignetting=vignetting, margin_squares=MARGIN_SQUARES,
                              rng=np.random.default_rng(view_seqs[k]))
            name = f"view_{k:0{digits}d}{ext}"
            ok, buf = cv2.imencode(ext, img)
            if not ok:
                raise CalibkitError(f"OpenCV could not encode {name}")
            (tmp / "images" / name).write_bytes(buf.tobytes())
            R = Rotation.from_rotvec(rvec).as_matrix()
            corners = model.world2cam(pts @ R.T + tvec, exact=True)
            records.append({"image": name, "rvec": [float(v) for v in rvec], "tvec": [float(v) for v in tvec],
                            "corners_px": [[float(x), float(y)] for x, y in corners]})
        settings = {"supersample": int(supersample), "blur_px": float(blur_px), "vignetting": float(vignetting),
                    "noise_sigma": float(noise_sigma)}
        truth = {
            "format": TRUTH_FORMAT,
            "version": TRUTH_VERSION,
            "conventions": CONVENTIONS + "; pose T_cam_board: p_cam = R(rvec) p_board + tvec (Rodrigues)",
            "model": model_to_dict(model),
            "board": {"kind": "checkerboard", "inner_corners": [board.cols, board.rows],
                      "square_m": float(board.square_m), "margin_squares": MARGIN_SQUARES,
                      "first_square": "black (corners 0, 1, cols, cols+1)",
                      "grey_levels": {"black": BLACK, "white": WHITE}},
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
                                              vignetting, supersample, image_format)}
        (tmp / "session.toml").write_text(_session_toml(out.name, board, synthetic))
    return out
