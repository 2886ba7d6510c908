"""Checkerboard geometry and the session folder (`images/` + `session.toml`).

Board frame: origin at the first inner corner, x along a row of inner corners
(OpenCV's pattern "columns"), y along a column, z = x cross y, metres.
Corner k sits at (k % cols, k // cols) * square_m: row-major, as OpenCV returns them.
"""

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import CalibkitError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


@dataclass(frozen=True)
class Board:
    cols: int  # inner corners along a row (OpenCV patternSize[0])
    rows: int  # inner corners along a column (OpenCV patternSize[1])
    square_m: float

    @property
    def pattern_size(self):
        return (self.cols, self.rows)

    @property
    def n_corners(self):
        return self.cols * self.rows

    @property
    def symmetric(self) -> bool:
        """True when a 180-degree turn maps the printed board onto itself.

        Square (a, b) is dark when a + b is even; the turn maps it to
        (cols - a, rows - b), the same colour exactly when cols + rows is even.
        Then no detector can tell the two orders apart; either is a valid correspondence.
        """
        return (self.cols + self.rows) % 2 == 0

    def spec(self) -> str:
        return f"{self.cols}x{self.rows}@{self.square_m:g}m"


def board_points(board: Board) -> np.ndarray:
    """(N, 3) corner positions in the board frame, metres, row-major."""
    i, j = np.meshgrid(np.arange(board.cols), np.arange(board.rows))
    xy = np.stack([i.ravel(), j.ravel()], axis=1) * board.square_m
    return np.concatenate([xy, np.zeros((board.n_corners, 1))], axis=1)


def parse_board_size(text: str):
    """'8x6' -> (8, 6); inner corners, columns x rows."""
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise CalibkitError(f"board size {text!r} is not COLSxROWS, e.g. 8x6 inner corners") from None
    if cols < 2 or rows < 2:
        raise CalibkitError(f"board size {text!r}: need at least 2x2 inner corners")
    return cols, rows


@dataclass(frozen=True)
class Session:
    path: Path
    board: Board
    images: tuple  # Paths, sorted by natural order
    name: str
    meta: dict


def _natural_key(p: Path):
    import re
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", p.name)]


def read_session(path, board_size=None, square_m=None) -> Session:
    """Read a session folder; `board_size` ((cols, rows)) and `square_m` override the file."""
    path = Path(path)
    if not path.is_dir():
        raise CalibkitError(f"session {path}: no such folder")
    toml_path = path / "session.toml"
    meta = {}
    if toml_path.exists():
        try:
            meta = tomllib.loads(toml_path.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise CalibkitError(f"{toml_path}: not valid TOML ({e})") from None
    b = meta.get("board", {})
    if b.get("kind", "checkerboard") != "checkerboard":
        raise CalibkitError(f"{toml_path}: board kind {b.get('kind')!r} unsupported (only 'checkerboard')")
    if board_size is None:
        ic = b.get("inner_corners")
        if ic is None:
            raise CalibkitError(f"{path}: no board size: give --board COLSxROWS or [board] inner_corners in session.toml")
        if not (isinstance(ic, list) and len(ic) == 2 and all(isinstance(v, int) and v >= 2 for v in ic)):
            raise CalibkitError(f"{toml_path}: inner_corners must be [cols, rows], integers >= 2, got {ic!r}")
        board_size = tuple(ic)
    if square_m is None:
        square_m = b.get("square_m")
        if square_m is None:
            raise CalibkitError(f"{path}: no square size: give --square METRES or [board] square_m in session.toml")
    if isinstance(square_m, bool) or not isinstance(square_m, (int, float)) or not (0 < square_m < 10):
        raise CalibkitError(f"square size {square_m!r} m is not a length in (0, 10) metres")
    img_dir = path / "images" if (path / "images").is_dir() else path
    images = sorted((p for p in img_dir.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES),
                    key=_natural_key)
    if not images:
        raise CalibkitError(f"{img_dir}: no images ({', '.join(IMAGE_SUFFIXES)})")
    name = meta.get("camera", {}).get("name", path.resolve().name)
    return Session(path, Board(int(board_size[0]), int(board_size[1]), float(square_m)),
                   tuple(images), name, meta)
