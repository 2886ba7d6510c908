"""Which board sizes an image shows: for messages like "board size 9x7 matches no image; 8x6 would"."""

import functools
import os
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path

import cv2
import numpy as np

from ..atomic import MAX_IMAGE_BYTES, read_user_bytes
from ..errors import CalibkitError
from .corners import CLASSIC_FLAGS
from ..images import as_gray_u8, decode_gray

DEFAULT_SIZE_CANDIDATES = tuple((c, r) for c in range(3, 13) for r in range(3, c + 1))


def fits_in(small, big) -> bool:
    """Whether the board size small (cols, rows) lies within big: it can be a part of it."""
    return small[0] <= big[0] and small[1] <= big[1]


def _small_gray(path, max_side):
    """The image (a path or an array) as 8-bit grey, downscaled to `max_side` px; None when unreadable."""
    if isinstance(path, np.ndarray):
        gray = as_gray_u8(path)
    else:
        try:
            gray, _ = decode_gray(read_user_bytes(path, "image", MAX_IMAGE_BYTES))
        except CalibkitError:
            gray = None
        if gray is None:
            return None
    scale = max_side / max(gray.shape)
    if scale < 1:
        gray = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return gray


def quick_finds(path, size, *, max_side=640):
    """True when OpenCV's quick check (CALIB_CB_FAST_CHECK on the image downscaled to
    `max_side` px) finds a board of `size` inner corners, False when not, None when the image
    is unreadable. Tens of milliseconds where a full detection of a size the image does not
    show takes about a second."""
    gray = _small_gray(path, max_side)
    if gray is None:
        return None
    try:
        return bool(cv2.findChessboardCorners(gray, tuple(size), flags=CLASSIC_FLAGS | cv2.CALIB_CB_FAST_CHECK)[0])
    except cv2.error:
        return False


def wrong_board_size(paths, size, *, ask=3):
    """The sizes the images show when `size` is not among them, judged quickly: None when any
    image passes the quick check for `size`, or when no size at all is found, or one found fits
    inside `size` (the quick check misses some foreshortened boards, and then finds a part of
    them: only a full detection can tell); else the maximal sizes found in the first `ask`
    readable images (matching_board_sizes), most corners first. A part of the board (9x5 of a
    9x6) is not a match: the full detection would spend seconds per image to find nothing, or
    a wrong grid."""
    readable = []
    for p in paths:
        got = quick_finds(p, size)
        if got:
            return None
        if got is not None:
            readable.append(p)
    norm = (max(size), min(size))
    for p in readable[:ask]:
        sizes = matching_board_sizes(p)
        if sizes:
            # a size inside the asked one may be the quick check missing a foreshortened board
            return None if any(fits_in(f, norm) for f in sizes) else sizes
    return None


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
    Unreadable image: []. About 1 s on a 1032x778 image, 2 cores; a file asked again in the
    same process (the quick check before detection, then the error after it) is answered from
    memory while its size and modification time are the same.
    """
    if isinstance(path, np.ndarray):
        return _matching_sizes(path, tuple(candidates), max_side)
    try:
        st = os.stat(path)
    except OSError:
        return []
    return list(_matching_sizes_of_file(str(Path(path).resolve()), st.st_mtime_ns, st.st_size, tuple(candidates),
                                        max_side))


@functools.lru_cache(maxsize=64)
def _matching_sizes_of_file(path, mtime_ns, nbytes, candidates, max_side) -> tuple:
    return tuple(_matching_sizes(path, candidates, max_side))


def _matching_sizes(path, candidates, max_side) -> list:
    gray = _small_gray(path, max_side)
    if gray is None:
        return []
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
                if not any(fits_in(size, h) for h in hits):
                    running[pool.submit(found, size)] = size
            if running:
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in done:
                    size = running.pop(fut)
                    if fut.result():
                        hits.append(size)
    maximal = [h for h in hits if not any(h != o and fits_in(h, o) for o in hits)]
    return sorted(maximal, key=lambda s: (-s[0] * s[1], -s[0]))
