"""Calibration targets: the board kinds, their grammar and their session.toml table.

Three kinds of target, all seen by calibkit as a grid of corners, `cols` x `rows`,
numbered row-major (corner k at grid position (k % cols, k // cols)):

- "checkerboard": cols x rows inner corners, squares of square_m.
- "charuco": OpenCV's ChArUco board of (cols + 1) x (rows + 1) squares of square_m with
  ArUco markers of marker_m from `dictionary` in the white squares; corner k is OpenCV's
  ChArUco corner id k. Corners identify themselves: a partial view still counts.
- "aprilgrid": Kalibr's AprilGrid of tags_x x tags_y AprilTags (`dictionary` "36h11")
  of side square_m (Kalibr's tagSize), gaps of spacing_ratio x square_m (tagSpacing).
  Its corners are the tags' corners: a grid of cols = 2 tags_x by rows = 2 tags_y
  points, spaced square_m and spacing_ratio x square_m alternately.

Board frame: origin at corner 0, x along a row of corners, y along a column,
z = x cross y, metres; `board_points` gives every corner's position.
"""

import math
import re
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation

import numpy as np

from .errors import CalibkitError

KINDS = ("checkerboard", "charuco", "aprilgrid")


@dataclass(frozen=True)
class Board:
    cols: int  # corners along a row (checkerboard: inner corners, OpenCV patternSize[0])
    rows: int  # corners along a column (OpenCV patternSize[1])
    square_m: float  # checkerboard / ChArUco square, or AprilGrid tag side, metres
    kind: str = "checkerboard"
    marker_m: float | None = None  # ChArUco marker side, metres
    dictionary: str | None = None  # ChArUco: e.g. "5x5_100"; AprilGrid: "36h11"
    spacing_ratio: float | None = None  # AprilGrid: gap between tags / tag side

    @property
    def pattern_size(self):
        return (self.cols, self.rows)

    @property
    def n_corners(self):
        return self.cols * self.rows

    @property
    def self_identifying(self) -> bool:
        """True when every corner carries its own id (markers): partial views count."""
        return self.kind != "checkerboard"

    @property
    def squares(self):
        """ChArUco / checkerboard squares (cols + 1, rows + 1)."""
        return (self.cols + 1, self.rows + 1)

    @property
    def tags(self):
        """AprilGrid tags (tags_x, tags_y)."""
        return (self.cols // 2, self.rows // 2)

    @property
    def size(self):
        """The board's size in its kind's own units, as session.toml and --board give it:
        inner corners (checkerboard), squares (ChArUco), tags (AprilGrid)."""
        return {"charuco": self.squares, "aprilgrid": self.tags}.get(self.kind, (self.cols, self.rows))

    @property
    def symmetric(self) -> bool:
        """True when a 180-degree turn maps the printed board onto itself.

        Square (a, b) is dark when a + b is even; the turn maps it to
        (cols - a, rows - b), the same colour exactly when cols + rows is even.
        Then no detector can tell the two orders apart; either is a valid correspondence.
        Boards with markers are never symmetric.
        """
        return self.kind == "checkerboard" and (self.cols + self.rows) % 2 == 0

    def spec(self) -> str:
        if self.kind == "charuco":
            return (f"charuco:{self.cols + 1}x{self.rows + 1}@{self.square_m:g}m"
                    f"/{self.marker_m:g}m/{self.dictionary}")
        if self.kind == "aprilgrid":
            return (f"aprilgrid:{self.cols // 2}x{self.rows // 2}@{self.square_m:g}m"
                    f"/{self.spacing_ratio:g}/{self.dictionary}")
        return f"{self.cols}x{self.rows}@{self.square_m:g}m"


def grid_coordinates(board: Board, n: int) -> np.ndarray:
    """(n,) positions, metres, of the corner columns (or rows) along one board axis."""
    k = np.arange(n)
    if board.kind == "aprilgrid":
        return (k // 2) * board.square_m * (1.0 + board.spacing_ratio) + (k % 2) * board.square_m
    return k * board.square_m


def board_points(board: Board) -> np.ndarray:
    """(N, 3) corner positions in the board frame, metres, row-major."""
    x = grid_coordinates(board, board.cols)
    y = grid_coordinates(board, board.rows)
    X, Y = np.meshgrid(x, y)
    return np.stack([X.ravel(), Y.ravel(), np.zeros(board.n_corners)], axis=1)


def parse_board_size(text: str):
    """'8x6' -> (8, 6); inner corners, columns x rows."""
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise CalibkitError(f"board size {text!r} is not COLSxROWS, e.g. 8x6 inner corners") from None
    if cols < 2 or rows < 2:
        raise CalibkitError(f"board size {text!r}: need at least 2x2 inner corners")
    return cols, rows


_UNITS = {"mm": Decimal("0.001"), "cm": Decimal("0.01"), "m": Decimal(1), "in": Decimal("0.0254"), "": Decimal(1)}


def parse_length(text, *, board=True) -> float:
    """'30mm', '3cm', '0.03m', '1.5in' or a bare number of metres ('0.03') -> metres.
    board : a board's length (a square, a marker): positive, and a bare number of 1 or more is
    refused as a likely millimetre figure; else any length of zero or more (a height, a
    baseline, a sigma: their commands check the range)."""
    s = str(text).strip().lower().replace(" ", "")
    m = re.fullmatch(r"([-+]?[0-9]*\.?[0-9]+(?:e[-+]?[0-9]+)?)(mm|cm|m|in|)", s)  # a sign: "must be positive"
    if not m:
        raise CalibkitError(f"length {text!r} is not a number with a unit, e.g. 30mm, 3cm, 0.03m")
    try:
        v = Decimal(m.group(1)) * _UNITS[m.group(2)]
    except InvalidOperation:
        raise CalibkitError(f"length {text!r} is not a number") from None
    metres = float(v)  # via Decimal: '32.5mm' is 0.0325 exactly as written, not 0.032499999...
    if not math.isfinite(metres) or (board and metres <= 0):
        raise CalibkitError(f"length {text!r} must be positive")
    if board and m.group(2) == "" and metres >= 1:
        raise CalibkitError(f"length {text!r}: a bare number is metres; did you mean {text}mm?")
    return metres


def parse_board_spec(text) -> tuple:
    """'9x6' (checkerboard inner corners), 'charuco:11x8' (squares), 'aprilgrid:6x6' (tags)
    -> (kind, (cols, rows)) in the kind's own units (make_board's `size`)."""
    t = str(text).strip()
    kind, sep, size = t.partition(":")
    if not sep:
        return "checkerboard", parse_board_size(t)
    kind = kind.strip().lower()
    if kind not in KINDS:
        raise CalibkitError(f"board {t!r}: kind {kind!r} is not one of {', '.join(KINDS)}")
    if kind == "checkerboard":
        return kind, parse_board_size(size)
    unit = "squares" if kind == "charuco" else "tags"
    try:
        cols, rows = (int(v) for v in size.lower().split("x"))
    except ValueError:
        raise CalibkitError(f"board {t!r}: the size is not COLSxROWS {unit}, e.g. {kind}:"
                            f"{'11x8' if kind == 'charuco' else '6x6'}") from None
    return kind, (cols, rows)


def board_from_spec(spec) -> Board:
    """The Board that Board.spec() wrote: '8x6@0.0325m', 'charuco:11x8@0.03m/0.022m/5x5_100',
    'aprilgrid:6x6@0.04m/0.3/36h11' (sizes in the kind's own units, lengths in metres)."""
    t = str(spec).strip()
    head, at, rest = t.partition("@")
    kind, size = parse_board_spec(head)
    parts = rest.split("/") if at else []
    n = {"checkerboard": 1, "charuco": 3, "aprilgrid": 3}[kind]
    if len(parts) != n:
        raise CalibkitError(f"board {t!r} is not a board spec such as 8x6@0.0325m, "
                            "charuco:11x8@0.03m/0.022m/5x5_100 or aprilgrid:6x6@0.04m/0.3/36h11")
    square = parse_length(parts[0])
    if kind == "checkerboard":
        return make_board(kind, size, square, where=f"board {t!r}")
    if kind == "charuco":
        return make_board(kind, size, square, marker_m=parse_length(parts[1]), dictionary=parts[2], where=f"board {t!r}")
    try:
        spacing = float(parts[1])
    except ValueError:
        raise CalibkitError(f"board {t!r}: spacing {parts[1]!r} is not a number") from None
    return make_board(kind, size, square, dictionary=parts[2], spacing_ratio=spacing, where=f"board {t!r}")


# ArUco dictionaries by calibkit's name (OpenCV's cv2.aruco.DICT_<NAME upper>); AprilGrid
# uses the AprilTag families (OpenCV's DICT_APRILTAG_<name>).
ARUCO_DICTIONARIES = tuple(f"{b}x{b}_{n}" for b in (4, 5, 6, 7) for n in (50, 100, 250, 1000)) + ("aruco_original",)
APRILTAG_FAMILIES = ("36h11", "36h10", "25h9", "16h5")
APRILTAG_CAPACITY = {"36h11": 587, "36h10": 2320, "25h9": 35, "16h5": 30}  # OpenCV's DICT_APRILTAG_*


def _length(b, key, where):
    v = b.get(key)
    if v is None:
        raise CalibkitError(f"{where}: [board] needs {key} (metres)")
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0 < v < 10):
        raise CalibkitError(f"{where}: {key} = {v!r} is not a length in (0, 10) metres")
    return float(v)


def _pair(b, key, where, least):
    v = b.get(key)
    if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) and not isinstance(x, bool) and x >= least
                                                        for x in v)):
        raise CalibkitError(f"{where}: [board] {key} must be [columns, rows], integers >= {least}, got {v!r}")
    return int(v[0]), int(v[1])


def dictionary_name(kind: str, text):
    """The one spelling of a dictionary, for session.toml, --dict and --dictionary alike:
    '5x5_100', 'DICT_5X5_100' -> '5x5_100'; '36h11', 'tag36h11', 'DICT_APRILTAG_36h11' -> '36h11'.
    A name it does not know is returned as given (make_board then refuses it)."""
    if text is None or not isinstance(text, str):
        return text
    t = text.strip().lower()
    t = t[5:] if t.startswith("dict_") else t
    if kind == "aprilgrid":
        t = t[9:] if t.startswith("apriltag_") else t
        t = t[3:] if t.startswith("tag") else t
        return {f.lower(): f for f in APRILTAG_FAMILIES}.get(t, text)
    return t if t in ARUCO_DICTIONARIES else text


def make_board(kind, size, square_m, marker_m=None, dictionary=None, spacing_ratio=None, where="board") -> Board:
    """A validated Board. `size`: checkerboard inner corners, ChArUco squares, AprilGrid tags (columns, rows)."""
    if kind not in KINDS:
        raise CalibkitError(f"{where}: board kind {kind!r} is not one of {', '.join(KINDS)}")
    dictionary = dictionary_name(kind, dictionary)
    cols, rows = int(size[0]), int(size[1])
    if kind == "checkerboard":
        return Board(cols, rows, float(square_m))
    if kind == "charuco":
        dictionary = dictionary or "5x5_100"
        if dictionary not in ARUCO_DICTIONARIES:
            raise CalibkitError(f"{where}: ChArUco dictionary {dictionary!r} is not one of "
                                f"{', '.join(ARUCO_DICTIONARIES)}")
        if marker_m is None or not (0 < marker_m < square_m):
            raise CalibkitError(f"{where}: ChArUco marker size {marker_m!r} m must be below the square's "
                                f"{square_m:g} m")
        if cols < 3 or rows < 3:
            raise CalibkitError(f"{where}: a ChArUco board needs at least 3x3 squares, got {cols}x{rows}")
        capacity = 1024 if dictionary == "aruco_original" else int(dictionary.split("_")[-1])
        if (cols * rows) // 2 > capacity:
            raise CalibkitError(f"{where}: {cols}x{rows} squares hold {(cols * rows) // 2} markers, more than "
                                f"dictionary {dictionary} has")
        return Board(cols - 1, rows - 1, float(square_m), "charuco", float(marker_m), dictionary)
    dictionary = dictionary or "36h11"
    if dictionary not in APRILTAG_FAMILIES:
        raise CalibkitError(f"{where}: AprilGrid family {dictionary!r} is not one of {', '.join(APRILTAG_FAMILIES)}")
    spacing_ratio = 0.3 if spacing_ratio is None else float(spacing_ratio)
    if not 0 < spacing_ratio < 2:
        raise CalibkitError(f"{where}: AprilGrid spacing_ratio {spacing_ratio!r} must be in (0, 2)")
    if cols < 2 or rows < 2:
        raise CalibkitError(f"{where}: an AprilGrid needs at least 2x2 tags, got {cols}x{rows}")
    capacity = APRILTAG_CAPACITY[dictionary]
    if cols * rows > capacity:
        raise CalibkitError(f"{where}: {cols}x{rows} = {cols * rows} tags, more than the {capacity} of AprilTag family "
                            f"{dictionary}")
    return Board(2 * cols, 2 * rows, float(square_m), "aprilgrid", None, dictionary, spacing_ratio)


def parse_board_override(board) -> tuple:
    """(kind or None, (cols, rows) or None) of a user's `board`: None, a (cols, rows) pair, or the
    one board grammar's text '[KIND:]COLSxROWS' (`parse_board_spec`: '8x6', 'charuco:11x8',
    'aprilgrid:6x4'), the size in the kind's own units; the kind is None unless the text names one."""
    if board is None:
        return None, None
    if isinstance(board, str):
        kind, size = parse_board_spec(board)
        return (kind if ":" in board else None), size
    try:
        cols, rows = (int(v) for v in board)
    except (TypeError, ValueError):
        raise CalibkitError(f"board {board!r} is not a size: give '[KIND:]COLSxROWS' or (cols, rows)") from None
    return None, (cols, rows)


def board_from_toml(b: dict, where: str, board=None, square_m=None) -> Board:
    """The [board] table of session.toml as a Board; `board` (a size in the kind's own units:
    (cols, rows) or '[KIND:]COLSxROWS', `parse_board_override`) and `square_m` override the file.
    Without a table, a kind named in `board` is the board's kind; another kind than the table's
    is refused (a size alone cannot make a board of another kind: its markers are in the table).

    checkerboard: inner_corners = [cols, rows], square_m.
    charuco: squares = [cols, rows], square_m, marker_m, dictionary (default "5x5_100").
    aprilgrid: tags = [cols, rows], tag_m, spacing_ratio (default 0.3), dictionary (default "36h11").
    """
    named, board_size = parse_board_override(board)
    kind = b.get("kind", named or "checkerboard")
    if kind not in KINDS:
        raise CalibkitError(f"{where}: board kind {kind!r} is not one of {', '.join(KINDS)}")
    if named and named != kind:
        raise CalibkitError(f"--board {board}: {where} describes a {kind} board, not a {named} one; "
                            f"give its size alone, or the {named} board in session.toml's [board] table")
    key, least, skey = {"checkerboard": ("inner_corners", 2, "square_m"), "charuco": ("squares", 3, "square_m"),
                        "aprilgrid": ("tags", 2, "tag_m")}[kind]
    if board_size is None:
        if b.get(key) is None:
            raise CalibkitError(f"{where}: no board size: give --board [KIND:]COLSxROWS or [board] {key} in "
                                "session.toml")
        board_size = _pair(b, key, where, least)
    if square_m is None:
        if b.get(skey) is None:
            raise CalibkitError(f"{where}: no square size: give --square LENGTH (30mm, 0.03) or [board] {skey} in "
                                "session.toml")
        square_m = b.get(skey)
    if isinstance(square_m, bool) or not isinstance(square_m, (int, float)) or not (0 < square_m < 10):
        raise CalibkitError(f"square size {square_m!r} m is not a length in (0, 10) metres")
    marker_m = _length(b, "marker_m", where) if kind == "charuco" else None
    ratio = b.get("spacing_ratio")
    if ratio is not None and (isinstance(ratio, bool) or not isinstance(ratio, (int, float))):
        raise CalibkitError(f"{where}: spacing_ratio {ratio!r} is not a number")
    return make_board(kind, board_size, square_m, marker_m, b.get("dictionary"), ratio, where)


def board_table(board: Board) -> dict:
    """The [board] table of session.toml as Python values, kind first: what board_from_toml
    reads back as `board` (and what a truth file records of it)."""
    if board.kind == "charuco":
        keys = {"squares": list(board.size), "square_m": float(board.square_m),
                "marker_m": float(board.marker_m), "dictionary": board.dictionary}
    elif board.kind == "aprilgrid":
        keys = {"tags": list(board.size), "tag_m": float(board.square_m),
                "spacing_ratio": float(board.spacing_ratio), "dictionary": board.dictionary}
    else:
        keys = {"inner_corners": list(board.size), "square_m": float(board.square_m)}
    return {"kind": board.kind, **keys}


def board_toml_items(board: Board) -> list:
    """[(key, TOML value text)] of :func:`board_table`."""
    def value(v):
        return f'"{v}"' if isinstance(v, str) else f"[{v[0]}, {v[1]}]" if isinstance(v, list) else repr(v)
    return [(k, value(v)) for k, v in board_table(board).items()]


def board_toml(board: Board) -> str:
    """The [board] table of session.toml for any board kind; board_from_toml reads it back."""
    return "\n".join(["[board]"] + [f"{k} = {v}" for k, v in board_toml_items(board)]) + "\n"
