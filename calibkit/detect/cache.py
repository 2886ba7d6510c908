"""The corner cache of a session: one JSON file of ImageCorners keyed by each image's sha256,
valid for one board, DETECTOR_VERSION and OpenCV version.

SESSION/.calibkit/corners.json where writable, else
$XDG_CACHE_HOME/calibkit/corners/<sha256 of the resolved session path>.json.
"""

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np

from ..atomic import read_user_json, writable_dir as _writable_dir, write_json
from ..boards import Board
from ..session_folder import Session
from ..errors import CalibkitError
from .corners import DETECTOR_VERSION, ImageCorners

def _user_cache_file(session: Session) -> Path:
    from ..xdg import cache_dir
    key = hashlib.sha256(str(Path(session.path).resolve()).encode()).hexdigest()
    return cache_dir("corners") / f"{key}.json"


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


def cache_header(board: Board) -> dict:
    """The fields that make a corner cache valid for board: its format, the detector's version
    (MARKER_DETECTOR_VERSION for marker boards), OpenCV's version and the board's spec."""
    from .markers import MARKER_DETECTOR_VERSION
    version = MARKER_DETECTOR_VERSION if board.self_identifying else DETECTOR_VERSION
    return {"format": 1, "detector_version": version, "opencv": cv2.__version__,
            "board": board.spec()}


def load_cache(path: Path, board: Board) -> list:
    """The cached entries; [] when missing, corrupt or for another detector/board."""
    try:
        doc = read_user_json(path, "corner cache")
    except CalibkitError:  # missing, damaged, too deep, not a file: detected again
        return []
    if not isinstance(doc, dict) or any(doc.get(k) != v for k, v in cache_header(board).items()):
        return []
    entries = doc.get("images")
    if not isinstance(entries, list):
        return []
    return [e for e in entries if isinstance(e, dict) and isinstance(e.get("sha256"), str)]


def to_entry(r: ImageCorners, sha: str) -> dict:
    """One image's corners as a cache entry (JSON), keyed by the image bytes' sha256; a dropped
    (NaN) corner is null."""
    return {"image": r.image, "sha256": sha, "status": r.status,
            "corners": None if r.corners is None else [c if np.isfinite(c[0]) else None for c in r.corners.tolist()],
            "image_size": None if r.image_size is None else list(r.image_size),
            "detector": r.detector, "reason": r.reason, "dropped": [dict(d) for d in r.dropped],
            "lattice": r.lattice}


def from_entry(name: str, e: dict, n_corners: int) -> ImageCorners | None:
    """The ImageCorners of a cache entry (to_entry's), or None when it is damaged or says found
    without corners (the image is then detected again)."""
    try:
        corners = None if e["corners"] is None else np.asarray(
            [(np.nan, np.nan) if c is None else c for c in e["corners"]], np.float64).reshape(n_corners, 2)
        size = None if e["image_size"] is None else tuple(int(v) for v in e["image_size"])
        dropped = tuple({"corner": int(d["corner"]), "reason": str(d["reason"])} for d in e["dropped"])
        if e["status"] == "found" and (corners is None or size is None or not np.isfinite(corners).any()):
            return None  # says found but holds no corners (or no image size): detected again
        lattice = e.get("lattice")
        if e["detector"] == "partial":
            lattice = {"size": [int(v) for v in lattice["size"]],
                       "placements": [[int(v) for v in p] for p in lattice["placements"]],
                       "first_dark": None if lattice["first_dark"] is None else bool(lattice["first_dark"])}
            if not lattice["placements"]:
                return None
        elif lattice is not None:
            return None
        return ImageCorners(name, e["status"], corners, size, e["detector"], e["reason"], dropped, lattice)
    except (KeyError, TypeError, ValueError, AttributeError):
        return None


def corners_doc(board: Board, entries) -> dict:
    """The corner cache's document: cache_header(board) and the entries sorted by image name."""
    return {**cache_header(board), "images": sorted(entries, key=lambda e: e["image"])}


def save_cache(path: Path, session: Session, doc: dict) -> None:
    """Write atomically; a read-only place falls back to the user cache, then gives up."""
    for target in dict.fromkeys([path, _user_cache_file(session)]):
        try:
            write_json(target, doc)
            return
        except OSError:
            continue



def rectified_cache_path(session: Session) -> Path:
    """The cache of the rectified second pass, beside the corner cache."""
    p = cache_path(session)
    return p.with_name(p.stem + "-rectified.json")


def load_rectified(session: Session, board: Board) -> dict:
    """{key: entry} of earlier rectified searches ({} when missing or for another detector);
    a key covers the image's bytes, the first model and the search's settings."""
    path = rectified_cache_path(session)
    try:
        doc = read_user_json(path, "corner cache")
    except CalibkitError:
        return {}
    if not isinstance(doc, dict) or any(doc.get(k) != v for k, v in cache_header(board).items()):
        return {}
    found = doc.get("searches")
    return found if isinstance(found, dict) else {}


def save_rectified(session: Session, board: Board, searches: dict) -> None:
    save_cache(rectified_cache_path(session), session, {**cache_header(board), "searches": searches})
