"""Checkerboard corner detection for fisheye images, cached per session.

Pixel coordinates are (x = column, y = row), 0-based, integer = pixel centre
(OpenCV's convention). Corners are float64 arrays of shape (N, 2) in board
order: corner k sits at board position (k % cols, k // cols), the order of
`boards.board_points`.

Pipeline for one image: OpenCV's classic detector, then `refine_corners`
(cornerSubPix with a window sized per corner), then `canonical_order`; the
sector-based detector (findChessboardCornersSB) runs only when that fails.
"""

import hashlib
import json
import os
import sys
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, as_completed, wait
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from .atomic import write_json
from .boards import Board, Session

# Bump whenever a change can alter any detected corner: it invalidates caches.
DETECTOR_VERSION = "detect-1"

CLASSIC_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
# FILTER_QUADS also finds 15/15 real boards, ~10 % slower; it filters quads
# by squareness, a risk for rim squares of a fisheye, so it is left off.
# SB with these flags: 11/15 real boards at ~400 ms each (fallback only).

# cornerSubPix half-window (OpenCV's winSize; window = 2 w + 1 px) per corner:
# w = WINDOW_FRACTION * local square size, clamped. Measured on rendered
# fisheye boards: the error is flat from ~5 px up to ~0.5 x the square and
# explodes past ~0.6 x (the window reaches the far edges of the squares).
# Pass 1 may use a wide window to pull in detector corners that are off by
# up to ~30 % of a big blurred square (8.6 px on the real session); pass 2
# caps the window because curved (fisheye) and defocused edges bias wide ones.
WINDOW_FRACTION = 0.45
MIN_HALF_WINDOW = 5    # below this, blur and bleeding squares beat the window
PASS_MAX_HALF_WINDOW = (40, 12)
MAX_MOVE_FRACTION = 0.5  # a corner that moves further landed on another feature
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-3)

# Colour test: dark and light squares must differ by this many grey levels.
_MIN_CONTRAST = 8.0

_IMREAD = cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION

DEFAULT_SIZE_CANDIDATES = tuple((c, r) for c in range(3, 13) for r in range(3, c + 1))


@dataclass(frozen=True)
class ImageCorners:
    image: str            # file name relative to the session's images folder
    status: str           # "found" | "not_found" | "unreadable"
    corners: np.ndarray | None   # (N, 2) float64 px, board order, or None
    image_size: tuple | None     # (width, height) or None when unreadable
    detector: str | None  # "classic" | "sb" | None
    reason: str = ""      # why not found/unreadable, or notes (e.g. "reordered: mirrored")


# ---------------------------------------------------------------- images

def _jpeg_truncated(data: bytes) -> bool:
    """True when a JPEG has no end-of-image marker after its last scan.

    Entropy-coded data cannot contain FFD9/FFDA, so an EOI after the last SOS
    means the main image is complete (trailing vendor data is allowed).
    Some OpenCV builds decode a truncated JPEG into a half-grey image instead
    of failing.
    """
    sos = data.rfind(b"\xff\xda")
    return sos < 0 or data.find(b"\xff\xd9", sos) < 0


def _decode(data: bytes):
    """Grayscale uint8 image from file bytes, or (None, reason)."""
    if not data:
        return None, "empty file"
    if data[:2] == b"\xff\xd8" and _jpeg_truncated(data):
        return None, "truncated JPEG (no end-of-image marker)"
    try:
        gray = cv2.imdecode(np.frombuffer(data, np.uint8), _IMREAD)
    except cv2.error as e:
        return None, f"cannot decode: {str(e).strip().splitlines()[-1]}"
    if gray is None or gray.size == 0:
        return None, "not a decodable image (corrupt or unsupported format)"
    return gray, ""


def _as_gray_u8(image) -> np.ndarray:
    """(H, W) uint8 from a grayscale or BGR(A) array of any numeric dtype."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = cv2.normalize(img.astype(np.float64), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return img


# ------------------------------------------------------------ refinement

def _cell_sizes(corners: np.ndarray, board: Board) -> np.ndarray:
    """(rows-1, cols-1) smaller altitude of each grid cell, px.

    The altitude (distance between opposite sides), not the side length:
    foreshortened squares are parallelograms whose width is well below
    their sides.
    """
    g = corners.reshape(board.rows, board.cols, 2)
    p00, p10, p01, p11 = g[:-1, :-1], g[:-1, 1:], g[1:, :-1], g[1:, 1:]
    d1, d2 = p11 - p00, p01 - p10
    area = 0.5 * np.abs(d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0])
    length = lambda v: np.linalg.norm(v, axis=-1)
    across_rows = area / (0.5 * (length(p10 - p00) + length(p11 - p01)))
    across_cols = area / (0.5 * (length(p01 - p00) + length(p11 - p10)))
    return np.minimum(across_rows, across_cols)


def _pad_cells(cells: np.ndarray, axis: int) -> np.ndarray:
    """Add the outer squares beyond the inner-corner grid along `axis`.

    Their size is unseen: extrapolate the shrink from the last two cells
    (perspective makes the outer square smaller), never growing.
    """
    c = np.moveaxis(cells, axis, 0)
    edge = lambda a, b: a * np.clip(a / b, 0.5, 1.0)
    lo = edge(c[0], c[1] if len(c) > 1 else c[0])
    hi = edge(c[-1], c[-2] if len(c) > 1 else c[-1])
    return np.moveaxis(np.concatenate([lo[None], c, hi[None]]), 0, axis)


def local_square_px(corners, board: Board) -> np.ndarray:
    """(N,) local square size at each corner, px.

    The smallest altitude of the 4 squares around the corner, the outer
    squares of the board extrapolated (see `_pad_cells`).
    """
    corners = np.asarray(corners, np.float64).reshape(-1, 2)
    p = _pad_cells(_pad_cells(_cell_sizes(corners, board), 0), 1)
    m = np.minimum(np.minimum(p[:-1, :-1], p[:-1, 1:]), np.minimum(p[1:, :-1], p[1:, 1:]))
    return m.ravel()


def _subpix(gray: np.ndarray, corners: np.ndarray, half: np.ndarray) -> np.ndarray:
    """cornerSubPix with a per-corner half-window; one call per window size."""
    out = corners.copy()
    for w in np.unique(half):
        sel = half == w
        pts = np.ascontiguousarray(corners[sel], np.float32).reshape(-1, 1, 2)
        out[sel] = cv2.cornerSubPix(gray, pts, (int(w), int(w)), (-1, -1), _SUBPIX_CRITERIA).reshape(-1, 2)
    return out


def refine_corners(gray, corners, board: Board) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel corners with a window sized per corner from its local square.

    Two cornerSubPix passes; half-window = WINDOW_FRACTION x `local_square_px`
    clamped to [MIN_HALF_WINDOW, PASS_MAX_HALF_WINDOW[pass]], sizes recomputed
    from the corners of the previous pass.

    Parameters
    ----------
    gray : (H, W) uint8 image.
    corners : (N, 2) px, board-grid order (any of its start corners).
    board : the board; only its grid shape is used.

    Returns
    -------
    refined : (N, 2) float64 px.
    moved_px : (N,) distance each corner moved, px. This function does not
        judge it; `detect_image` rejects moves beyond MAX_MOVE_FRACTION x the
        local square.
    """
    gray = _as_gray_u8(gray)
    start = np.asarray(corners, np.float64).reshape(-1, 2)
    out = start
    for cap in PASS_MAX_HALF_WINDOW:
        size = local_square_px(out, board)
        half = np.clip(np.round(WINDOW_FRACTION * size), MIN_HALF_WINDOW, cap).astype(int)
        out = _subpix(gray, out, half)
    return out, np.linalg.norm(out - start, axis=1)


# ----------------------------------------------------------------- order

def grid_orientation(corners, board: Board) -> float:
    """Signed area (px^2) enclosed by the grid's boundary, walked in board order.

    Positive (x right, y down) when board x turns into board y clockwise on
    screen, i.e. the board's z axis (x cross y) points away from the camera.
    The whole boundary, not two vectors at the centre, so that fisheye
    bending cannot flip the sign.
    """
    g = np.asarray(corners, np.float64).reshape(board.rows, board.cols, 2)
    ring = np.concatenate([g[0, :-1], g[:-1, -1], g[-1, :0:-1], g[:0:-1, 0]])
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _bilinear(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    h, w = img.shape
    x = np.clip(pts[:, 0], 0, w - 1.001)
    y = np.clip(pts[:, 1], 0, h - 1.001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    return ((1 - fy) * ((1 - fx) * img[y0, x0] + fx * img[y0, x0 + 1])
            + fy * ((1 - fx) * img[y0 + 1, x0] + fx * img[y0 + 1, x0 + 1]))


def _square_contrast(gray: np.ndarray, corners: np.ndarray, board: Board) -> float:
    """Median grey of odd squares minus even squares of the given grid, levels.

    Squares are those between inner corners, indexed (col, row) by their
    top-left corner; even = (col + row) even, which includes the first
    square. Positive: the first square is dark.
    """
    g = corners.reshape(board.rows, board.cols, 2)
    centres = 0.25 * (g[:-1, :-1] + g[:-1, 1:] + g[1:, :-1] + g[1:, 1:])
    smooth = cv2.blur(gray.astype(np.float32), (3, 3))
    grey = _bilinear(smooth, centres.reshape(-1, 2)).reshape(centres.shape[:2])
    r, c = np.indices(grey.shape)
    odd = (r + c) % 2 == 1
    if not odd.any():
        return 0.0
    return float(np.median(grey[odd]) - np.median(grey[~odd]))


def canonical_order(gray, corners, board: Board) -> tuple[np.ndarray, str]:
    """Reorder detected corners to the one canonical board order.

    OpenCV returns `rows` rows of `cols` corners starting at any board corner.
    1. Mirror fix: if `grid_orientation` < 0 (board z towards the camera),
       reverse each row.
    2. Of the remaining proper turns (0/180 degrees; also 90/270 when
       cols == rows), keep those whose first square (corners 0, 1, cols,
       cols+1) is dark. The colour is judged over all squares (median of the
       first square's parity class vs the other), not from one sample. When
       the turns cannot differ in colour (cols + rows even: `Board.symmetric`)
       or the contrast is below _MIN_CONTRAST grey levels:
    3. pick the turn whose corner 0 has the smallest x + y (then y), i.e.
       the start nearest the image's top-left.

    Parameters
    ----------
    gray : (H, W) image the corners were found in.
    corners : (N, 2) px in any board-grid order.

    Returns
    -------
    corners : (N, 2) float64 px, canonical order.
    note : "" when unchanged, else e.g. "reordered: mirrored; turned 180
        (first square dark)".
    """
    gray = _as_gray_u8(gray)
    c = np.asarray(corners, np.float64).reshape(-1, 2)
    idx = np.arange(board.n_corners).reshape(board.rows, board.cols)
    mirrored = grid_orientation(c, board) < 0
    if mirrored:
        idx = idx[:, ::-1]
    turns = (0, 1, 2, 3) if board.cols == board.rows else (0, 2)
    cands = {k: np.rot90(idx, k) for k in turns}

    # Contrast is measured once on the detector's grid; a candidate's first
    # square is dark iff its parity there matches the dark class.
    contrast = _square_contrast(gray, c, board)
    parity = {}
    for k, ix in cands.items():
        first = np.array([divmod(int(v), board.cols) for v in (ix[0, 0], ix[0, 1], ix[1, 0], ix[1, 1])])
        parity[k] = int(first[:, 0].min() + first[:, 1].min()) % 2
    why = "first square dark"
    if len(set(parity.values())) > 1:
        if abs(contrast) >= _MIN_CONTRAST:
            dark = 0 if contrast > 0 else 1
            cands = {k: ix for k, ix in cands.items() if parity[k] == dark}
        else:
            why = f"colour contrast {abs(contrast):.1f} too low: corner 0 nearest top-left"
    else:
        why = "symmetric board: corner 0 nearest top-left"
    if len(cands) > 1:
        key = lambda k: (round(c[cands[k][0, 0]].sum(), 6), round(c[cands[k][0, 0]][1], 6))
        k = min(cands, key=key)
    else:
        (k,) = cands
    out = c[cands[k].ravel()]
    parts = (["mirrored"] if mirrored else []) + ([f"turned {90 * k} ({why})"] if k else [])
    note = "reordered: " + "; ".join(parts) if parts else ""
    if why.startswith("colour") and not k:
        note = "; ".join(filter(None, [note, why]))
    return out, note


# ------------------------------------------------------------- detection

def _finish(gray: np.ndarray, raw, board: Board):
    """Refine, check, order raw detector corners -> (corners | None, note)."""
    start = np.asarray(raw, np.float64).reshape(-1, 2)
    refined, moved = refine_corners(gray, start, board)
    size = local_square_px(start, board)
    bad = np.flatnonzero(moved > MAX_MOVE_FRACTION * size)
    if bad.size:
        k = int(bad[np.argmax(moved[bad] / size[bad])])
        return None, (f"refinement moved {bad.size} corner(s) implausibly far, e.g. one by "
                      f"{moved[k]:.1f} px in a {size[k]:.1f} px square")
    return canonical_order(gray, refined, board)


def _detect_gray(gray: np.ndarray, board: Board):
    """-> (status, corners, detector, reason) for a uint8 grayscale image."""
    size = f"{board.cols}x{board.rows}"
    notes = []
    for name, find, flags in (("classic", cv2.findChessboardCorners, CLASSIC_FLAGS),
                              ("sb", cv2.findChessboardCornersSB, SB_FLAGS)):
        try:
            ok, raw = find(gray, board.pattern_size, flags=flags)
        except cv2.error as e:
            ok, raw = False, None
            notes.append(f"{name}: OpenCV error {str(e).strip().splitlines()[-1]}")
            continue
        if not ok or raw is None or len(raw) != board.n_corners:
            notes.append(f"{name}: no {size} board")
            continue
        corners, note = _finish(gray, raw, board)
        if corners is not None:
            return "found", corners, name, "; ".join(notes + [note] if note else notes)
        notes.append(f"{name}: {note}")
    return "not_found", None, None, "; ".join(notes)


def detect_image(path, board: Board, *, image=None) -> ImageCorners:
    """Detect the board's inner corners in one image; never raises for bad files.

    Parameters
    ----------
    path : image file; its name becomes `ImageCorners.image`.
    board : the board to look for.
    image : optional already loaded image (grayscale or BGR); `path` is then
        not read.

    Returns
    -------
    ImageCorners with status "found" (corners (N, 2) px in canonical order,
    see `canonical_order`), "not_found" (no board, or refinement moved a
    corner more than MAX_MOVE_FRACTION x its local square, which makes the
    whole image not_found rather than trusting a flagged grid) or
    "unreadable" (missing, corrupt or truncated file).
    """
    name = Path(path).name
    if image is None:
        try:
            data = Path(path).read_bytes()
        except OSError as e:
            return ImageCorners(name, "unreadable", None, None, None, f"cannot read: {e.strerror or e}")
        gray, why = _decode(data)
        if gray is None:
            return ImageCorners(name, "unreadable", None, None, None, why)
    else:
        gray = _as_gray_u8(image)
    return _result(name, gray, board)


def _result(name: str, gray: np.ndarray, board: Board) -> ImageCorners:
    status, corners, detector, reason = _detect_gray(gray, board)
    return ImageCorners(name, status, corners, (int(gray.shape[1]), int(gray.shape[0])), detector, reason)


# ----------------------------------------------------------------- cache

def _writable_dir(d: Path) -> bool:
    """Writable and meant to be: root passes os.access on a r-x folder, so the
    mode's write bits are checked too (the shared sessions are r-x)."""
    try:
        mode = d.stat().st_mode
    except OSError:
        return False
    return d.is_dir() and os.access(d, os.W_OK) and bool(mode & 0o222)


def _user_cache_file(session: Session) -> Path:
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"
    key = hashlib.sha256(str(Path(session.path).resolve()).encode()).hexdigest()
    return base / "calibkit" / "corners" / f"{key}.json"


def cache_path(session: Session) -> Path:
    """Where `detect_session` caches corners for this session.

    SESSION/.calibkit/corners.json if that folder (or the session folder, to
    create it) is writable, else $XDG_CACHE_HOME/calibkit/corners/<sha256 of
    the resolved session path>.json (default ~/.cache).
    """
    own = Path(session.path) / ".calibkit"
    if _writable_dir(own) or (not own.exists() and _writable_dir(Path(session.path))):
        return own / "corners.json"
    return _user_cache_file(session)


def _cache_header(board: Board) -> dict:
    return {"format": 1, "detector_version": DETECTOR_VERSION, "opencv": cv2.__version__,
            "board": board.spec()}


def _load_cache(path: Path, board: Board) -> list:
    """The cached entries; [] when missing, corrupt or for another detector/board."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return []
    if not isinstance(doc, dict) or any(doc.get(k) != v for k, v in _cache_header(board).items()):
        return []
    entries = doc.get("images")
    if not isinstance(entries, list):
        return []
    return [e for e in entries if isinstance(e, dict) and isinstance(e.get("sha256"), str)]


def _to_entry(r: ImageCorners, sha: str) -> dict:
    return {"image": r.image, "sha256": sha, "status": r.status,
            "corners": None if r.corners is None else r.corners.tolist(),
            "image_size": None if r.image_size is None else list(r.image_size),
            "detector": r.detector, "reason": r.reason}


def _from_entry(name: str, e: dict, n_corners: int) -> ImageCorners | None:
    try:
        corners = None if e["corners"] is None else np.asarray(e["corners"], np.float64).reshape(n_corners, 2)
        size = None if e["image_size"] is None else tuple(int(v) for v in e["image_size"])
        return ImageCorners(name, e["status"], corners, size, e["detector"], e["reason"])
    except (KeyError, TypeError, ValueError):
        return None


def _save_cache(path: Path, session: Session, doc: dict) -> None:
    """Write atomically; a read-only place falls back to the user cache, then gives up."""
    for target in dict.fromkeys([path, _user_cache_file(session)]):
        try:
            write_json(target, doc)
            return
        except OSError:
            continue


# --------------------------------------------------------------- session

def _image_name(session: Session, p: Path) -> str:
    folder = Path(session.path) / "images"
    folder = folder if folder.is_dir() else Path(session.path)
    try:
        return Path(p).relative_to(folder).as_posix()
    except ValueError:
        return Path(p).name


def _detect_file(p: Path, name: str, board: Board, cached: dict):
    """-> (ImageCorners, sha256 | None, from_cache)."""
    try:
        data = Path(p).read_bytes()
    except OSError as e:
        return ImageCorners(name, "unreadable", None, None, None, f"cannot read: {e.strerror or e}"), None, False
    sha = hashlib.sha256(data).hexdigest()
    if sha in cached:
        hit = _from_entry(name, cached[sha], board.n_corners)
        if hit is not None:
            return hit, sha, True
    gray, why = _decode(data)
    if gray is None:
        return ImageCorners(name, "unreadable", None, None, None, why), sha, False
    return _result(name, gray, board), sha, False


def detect_session(session: Session, *, workers=None, progress=True, use_cache=True) -> list[ImageCorners]:
    """Detect corners in every image of a session, in parallel, cached.

    Parameters
    ----------
    session : from `boards.read_session`.
    workers : threads (OpenCV releases the GIL); default os.cpu_count().
    progress : tqdm bar on stderr.
    use_cache : read and write the cache at `cache_path(session)`; entries
        are keyed by each image's sha256, the board spec, DETECTOR_VERSION and
        the OpenCV version, so only new or changed images are detected.

    Returns
    -------
    One ImageCorners per image, in `session.images` order; never raises for
    a bad image (status "unreadable").
    """
    board = session.board
    images = list(session.images)
    path = cache_path(session) if use_cache else None
    old = _load_cache(path, board) if use_cache else []
    cached = {e["sha256"]: e for e in old}
    results = [None] * len(images)
    n = max(1, min(workers or os.cpu_count() or 1, len(images) or 1))
    with ThreadPoolExecutor(max_workers=n) as pool, \
            tqdm(total=len(images), desc=f"corners {session.name}", unit="img",
                 file=sys.stderr, disable=not progress) as bar:
        futures = {pool.submit(_detect_file, p, _image_name(session, p), board, cached): i
                   for i, p in enumerate(images)}
        for fut in as_completed(futures):
            results[futures[fut]] = fut.result()
            bar.update()
    if use_cache:
        entries = sorted((_to_entry(r, sha) for r, sha, _ in results if sha is not None),
                         key=lambda e: e["image"])
        if entries != old:
            _save_cache(path, session, {**_cache_header(board), "images": entries})
    return [r for r, _, _ in results]


# ------------------------------------------------------------ board size

def _fits_in(small, big) -> bool:
    return small[0] <= big[0] and small[1] <= big[1]


def matching_board_sizes(path, candidates=DEFAULT_SIZE_CANDIDATES, *, max_side=640) -> list[tuple]:
    """Inner-corner sizes (cols, rows) the classic detector finds in one image.

    For messages like "board size 9x7 matches no image; 8x6 would". Sizes are
    normalised to cols >= rows; the image is downscaled to `max_side` px and
    the sizes tried with CALIB_CB_FAST_CHECK, largest first, in parallel.
    OpenCV also "finds" some parts of a board, so a size that fits inside a
    found one is not tried or not returned: the result holds the maximal
    sizes, most corners first (usually just one).

    FAST_CHECK rejects some strongly foreshortened fisheye boards that
    `detect_image` finds (1 of the 15 real images), so ask several images.
    Unreadable image: []. About 1 s on a 1032x778 image, 2 cores.
    """
    if isinstance(path, np.ndarray):
        gray = _as_gray_u8(path)
    else:
        try:
            gray, _ = _decode(Path(path).read_bytes())
        except OSError:
            gray = None
        if gray is None:
            return []
    scale = max_side / max(gray.shape)
    if scale < 1:
        gray = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    queue = sorted({(max(c, r), min(c, r)) for c, r in candidates if min(c, r) >= 2},
                   key=lambda s: (-s[0] * s[1], -s[0]))
    flags = CLASSIC_FLAGS | cv2.CALIB_CB_FAST_CHECK

    def found(size):
        try:
            return bool(cv2.findChessboardCorners(gray, size, flags=flags)[0])
        except cv2.error:
            return False

    # Skipping sizes inside a found one saves most calls that succeed; the
    # result stays deterministic because a skipped size could only ever have
    # been dropped as non-maximal.
    hits, running = [], {}
    n = os.cpu_count() or 1
    with ThreadPoolExecutor(max_workers=n) as pool:
        while queue or running:
            while queue and len(running) < n:
                size = queue.pop(0)
                if not any(_fits_in(size, h) for h in hits):
                    running[pool.submit(found, size)] = size
            if running:
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in done:
                    size = running.pop(fut)
                    if fut.result():
                        hits.append(size)
    maximal = [h for h in hits if not any(h != o and _fits_in(h, o) for o in hits)]
    return sorted(maximal, key=lambda s: (-s[0] * s[1], -s[0]))
