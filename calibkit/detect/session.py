"""Corners in every image of a session, in parallel threads, through the corner cache."""

import contextlib
import hashlib
import sys
import types
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

from ..atomic import MAX_IMAGE_BYTES, read_user_bytes
from ..errors import CalibkitError
from ..boards import Board
from ..session_folder import Session
from .cache import cache_path, corners_doc, from_entry, load_cache, save_cache, to_entry
from .corners import ImageCorners, image_corners
from ..images import decode_gray
from ..pool import thread_count


def _bar(progress, total, name):
    """tqdm's bar on stderr, or (progress False) a stand-in: importing tqdm costs a new
    process 30 ms of CPU alone (its version lookup through importlib.metadata), 13 ms
    of `calibkit calibrate --json` on cached corners (which imports importlib.metadata
    anyway, for calibkit's own version)."""
    if not progress:
        return contextlib.nullcontext(types.SimpleNamespace(update=lambda n=1: None))
    from ..pool import progress
    return progress(total=total, desc=f"corners {name}", unit="img", file=sys.stderr)


def image_name(session: Session, p: Path) -> str:
    """An image's name in the session: its path relative to the images folder (or the session's)."""
    folder = Path(session.path) / "images"
    folder = folder if folder.is_dir() else Path(session.path)
    try:
        return Path(p).relative_to(folder).as_posix()
    except ValueError:
        return Path(p).name


def _detect_file(p: Path, name: str, board: Board, cached: dict):
    """-> (ImageCorners, sha256 | None, from_cache)."""
    try:
        data = read_user_bytes(p, "image", MAX_IMAGE_BYTES)
    except CalibkitError as e:
        return ImageCorners(name, "unreadable", None, None, None, f"cannot read: {e}"), None, False
    sha = hashlib.sha256(data).hexdigest()
    if sha in cached:
        hit = from_entry(name, cached[sha], board.n_corners)
        if hit is not None:
            return hit, sha, True
    gray, why = decode_gray(data)
    if gray is None:
        return ImageCorners(name, "unreadable", None, None, None, why), sha, False
    return image_corners(name, gray, board), sha, False


def detect_session(session: Session, *, workers=None, progress=True, use_cache=True) -> list[ImageCorners]:
    """Detect corners in every image of a session, in parallel, cached.

    Parameters
    ----------
    session : from `session_folder.read_session`.
    workers : threads (OpenCV releases the GIL); default os.cpu_count().
    progress : tqdm bar on stderr.
    use_cache : read and write the cache at `cache_path(session)`; entries
        are keyed by each image's sha256, the board spec, DETECTOR_VERSION and
        the OpenCV version, so only new or changed images are detected.

    Returns
    -------
    One ImageCorners per image, in `session.images` order; never raises for
    a bad image (status "unreadable"). Raises CalibkitError before the full detection when
    the board size is plainly wrong (`board_size.wrong_board_size`: the quick check finds it
    in no image, and finds another size).
    """
    board = session.board
    images = list(session.images)
    path = cache_path(session) if use_cache else None
    old = load_cache(path, board) if use_cache else []
    cached = {e["sha256"]: e for e in old}
    if not board.self_identifying and not cached:
        # a wrong --board costs a second or more per image to find nothing: when OpenCV's quick
        # check finds it in no image and finds another size, say so before the full detection
        from .board_size import wrong_board_size
        sizes = wrong_board_size(images, board.pattern_size)
        if sizes:
            raise CalibkitError(f"board {board.cols}x{board.rows} matches no image in {session.path} (OpenCV's quick "
                                f"check, all {len(images)} image(s)); {', '.join(f'{c}x{r}' for c, r in sizes)} "
                                "would match")
    results = [None] * len(images)
    with ThreadPoolExecutor(max_workers=thread_count(len(images), workers)) as pool, _bar(progress, len(images), session.name) as bar:
        futures = {pool.submit(_detect_file, p, image_name(session, p), board, cached): i
                   for i, p in enumerate(images)}
        for fut in as_completed(futures):
            results[futures[fut]] = fut.result()
            bar.update()
    if use_cache:
        doc = corners_doc(board, (to_entry(r, sha) for r, sha, _ in results if sha is not None))
        if doc["images"] != old:
            save_cache(path, session, doc)
    return _without_duplicates([(r, sha) for r, sha, _ in results])


def _without_duplicates(results) -> list[ImageCorners]:
    """The same image twice (identical bytes) is one view, not two: every copy after the
    first becomes status "duplicate", naming the file it repeats."""
    first, out = {}, []
    for r, sha in results:
        if sha is not None and sha in first and r.status != "unreadable":
            r = ImageCorners(r.image, "duplicate", None, r.image_size, None,
                             f"the same image as {first[sha]} (identical content): used once")
        elif sha is not None:
            first.setdefault(sha, r.image)
        out.append(r)
    return out

