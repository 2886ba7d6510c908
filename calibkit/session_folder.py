"""The session folder: `images/` (or the folder itself) and `session.toml`, read into a Session.

Also the one reading of a user's TOML file and its tables, for session.toml and
slam's sequence.toml.
"""

import os
import re
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path

from .boards import Board, board_from_toml
from .errors import CalibkitError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


@dataclass(frozen=True)
class Session:
    path: Path
    board: Board
    images: tuple  # Paths, sorted by natural order
    name: str
    meta: dict


def _natural_key(p: Path):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", p.name)]


def session_images(path) -> tuple:
    """(folder, [image files in natural order]) of a session folder: its images/ when it has
    one, else the folder itself."""
    path = Path(path)
    folder = path / "images" if (path / "images").is_dir() else path
    return folder, sorted((p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES),
                          key=_natural_key)


def read_toml(path, what="TOML file") -> dict:
    """The document of a user's TOML file (atomic.read_user_text: a regular file of sane size,
    a BOM dropped); CalibkitError naming it when it is not valid TOML."""
    from .atomic import read_user_text
    try:
        return tomllib.loads(read_user_text(path, what))
    except tomllib.TOMLDecodeError as e:
        raise CalibkitError(f"{path}: not valid TOML ({e})") from None


def toml_table(doc, name, where, required=False) -> dict | None:
    """Table [name] of a TOML document: {} (or CalibkitError when `required`) when absent,
    CalibkitError when it is a value of another type (`board = 5`). The one check of a TOML
    table's type, for session.toml and sequence.toml."""
    t = doc.get(name)
    if t is None:
        if required:
            raise CalibkitError(f"{where}: missing [{name}]")
        return {}
    if not isinstance(t, dict):
        raise CalibkitError(f"{where}: {name} = {t!r} must be a table [{name}]")
    return t


def read_session(path, board=None, square_m=None, *, board_size=None) -> Session:
    """Read a session folder. `board` overrides session.toml's board: a Board (used as it is),
    or its size in the kind's own units, (cols, rows) or '[KIND:]COLSxROWS'
    (`boards.parse_board_override`); `square_m` (metres) overrides its square.
    board_size : the older name of a size `board`, kept working (DeprecationWarning)."""
    if board_size is not None:
        import warnings
        warnings.warn("read_session(board_size=...) is read_session(board=...)", DeprecationWarning, stacklevel=2)
        board = board_size if board is None else board
    path = Path(path)
    if not path.is_dir():
        raise CalibkitError(f"session {path}: no such folder")
    toml_path = path / "session.toml"
    meta = read_toml(toml_path, "session.toml") if os.path.lexists(toml_path) else {}
    where = str(toml_path) if toml_path.exists() else str(path)
    if isinstance(board, Board):
        board = board if square_m is None else replace(board, square_m=float(square_m))
    else:
        board = board_from_toml(toml_table(meta, "board", where), where, board, square_m)
    img_dir, images = session_images(path)
    if not images:
        raise CalibkitError(f"{img_dir}: no images ({', '.join(IMAGE_SUFFIXES)})")
    name = toml_table(meta, "camera", where).get("name", path.resolve().name)
    if not isinstance(name, str):
        raise CalibkitError(f"{where}: [camera] name = {name!r} must be a string")
    return Session(path, board, tuple(images), name, meta)
