"""What a calibration target looks like on paper: its black rectangles, in metres.

One description serves the pattern writer (PDF/SVG at 1:1), the renderer (calibkit.synth)
and the tests that check detection against OpenCV's own boards.

Page frame: metres from the top-left of the printed target (the quiet zone around it is
not included), x right, y down the page. `to_page` maps board-frame points (boards.py)
onto it: checkerboards and ChArUco boards have their board y down the page, AprilGrids
(Kalibr's frame: tag 0 at the bottom-left, y up the page) have it up.
"""

from dataclasses import dataclass

import numpy as np

from .boards import Board


@dataclass(frozen=True)
class TargetLayout:
    size_m: tuple         # (width, height) of the printed target, metres
    rects: np.ndarray     # (K, 4) black rectangles [x0, y0, x1, y1], page metres
    origin_m: tuple       # board-frame origin (corner 0) on the page, metres
    y_down: bool          # board y along the page's y (True) or against it (AprilGrid)

    def to_page(self, xy) -> np.ndarray:
        """(N, 2) board-frame x, y, metres -> (N, 2) page metres."""
        xy = np.asarray(xy, float)
        s = 1.0 if self.y_down else -1.0
        return np.stack([xy[:, 0] + self.origin_m[0], self.origin_m[1] + s * xy[:, 1]], axis=1)


def cv_dictionary(board: Board):
    """The OpenCV aruco dictionary of a marker board (ArUco for ChArUco, AprilTag families for AprilGrid)."""
    import cv2
    name = board.dictionary
    const = ("DICT_ARUCO_ORIGINAL" if name == "aruco_original" else
             f"DICT_APRILTAG_{name}" if board.kind == "aprilgrid" else f"DICT_{name.upper()}")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, const))


def marker_cells(board: Board, marker_id: int) -> np.ndarray:
    """(c, c) bool, True = black: marker `marker_id` of the board's dictionary with its
    one-cell black border, as OpenCV draws it (row 0 at the top of the printed marker)."""
    d = cv_dictionary(board)
    c = d.markerSize + 2
    return d.generateImageMarker(int(marker_id), c) == 0


def _cell_rects(cells: np.ndarray, x0: float, y0: float, side: float) -> list:
    c = cells.shape[0]
    h = side / c
    r, k = np.nonzero(cells)
    return [np.stack([x0 + k * h, y0 + r * h, x0 + (k + 1) * h, y0 + (r + 1) * h], axis=1)]


def opencv_charuco_board(board: Board):
    """The same ChArUco board as OpenCV's cv2.aruco.CharucoBoard (non-legacy pattern)."""
    import cv2
    return cv2.aruco.CharucoBoard(board.squares, board.square_m, board.marker_m, cv_dictionary(board))


def charuco_markers(board: Board) -> list:
    """[(id, a, b, x0, y0)] of a ChArUco board's markers: marker id sits in the white square
    (a, b) (column, row; the id-th white square in row-major order, OpenCV's), its top-left
    corner at page metres (x0, y0), centred in the square."""
    s, m = board.square_m, board.marker_m
    off = (s - m) / 2
    nx, ny = board.squares
    white = [(a, b) for b in range(ny) for a in range(nx) if (a + b) % 2]
    return [(i, a, b, a * s + off, b * s + off) for i, (a, b) in enumerate(white)]


def target_layout(board: Board) -> TargetLayout:
    """The black rectangles of a board, page metres (see the module docstring).

    checkerboard / ChArUco: (cols + 1) x (rows + 1) squares, square (a, b) black when
    a + b is even (the top-left square is black); ChArUco puts marker n, of side marker_m,
    centred in the n-th white square in row-major order (OpenCV's layout: marker corners
    and ids equal cv2.aruco.CharucoBoard's). AprilGrid (Kalibr): tag i at column i % tags_x,
    row i // tags_x counted from the bottom, tag side square_m, gaps spacing_ratio x square_m,
    and a black square of the gap's size diagonally outside every tag corner (so that each
    tag corner is a saddle point, located as a checkerboard's corner is).
    """
    s = board.square_m
    rects = []
    if board.kind in ("checkerboard", "charuco"):
        nx, ny = board.squares
        markers = iter(charuco_markers(board) if board.kind == "charuco" else ())
        for b in range(ny):  # row-major, each marker after the black square before it
            for a in range(nx):
                if (a + b) % 2 == 0:
                    rects.append(np.array([[a * s, b * s, (a + 1) * s, (b + 1) * s]]))
                elif board.kind == "charuco":
                    i, _, _, x0, y0 = next(markers)
                    rects += _cell_rects(marker_cells(board, i), x0, y0, board.marker_m)
        return TargetLayout((nx * s, ny * s), np.concatenate(rects), (s, s), True)
    tx, ty = board.tags
    g = board.spacing_ratio * s
    W, H = tx * s + (tx + 1) * g, ty * s + (ty + 1) * g
    corners = set()
    for i in range(tx * ty):
        x, y = g + (i % tx) * (s + g), H - g - (i // tx) * (s + g) - s  # tag's top-left on the page
        rects += _cell_rects(marker_cells(board, i), x, y, s)
        for cx in (x - g, x + s):
            for cy in (y - g, y + s):
                corners.add((round(cx, 12), round(cy, 12)))  # shared by neighbours: once
    rects += [np.array([[cx, cy, cx + g, cy + g] for cx, cy in sorted(corners)])]
    return TargetLayout((W, H), np.concatenate(rects), (g, H - g), False)


def rasterize(layout: TargetLayout, px_per_m: float, margin_m: float = 0.0) -> np.ndarray:
    """(H, W) uint8, 0 black, 255 white: the layout at px_per_m with a white margin all round.
    Pixel (i, j) covers page metres [j, j + 1) / px_per_m - margin_m along x (likewise y);
    a rectangle's edges are rounded to whole pixels."""
    w, h = layout.size_m
    W, H = (int(round((v + 2 * margin_m) * px_per_m)) for v in (w, h))
    img = np.full((H, W), 255, np.uint8)
    r = np.round((layout.rects + margin_m) * px_per_m).astype(int)
    for x0, y0, x1, y1 in r:
        img[max(y0, 0):max(y1, 0), max(x0, 0):max(x1, 0)] = 0
    return img
