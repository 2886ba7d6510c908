"""Printable calibration targets at exact 1:1 scale: PDF and SVG of a checkerboard, a
ChArUco board or a Kalibr AprilGrid, with a scale bar and the board's spec on the margin,
and the matching session.toml snippet.

The black rectangles come from `calibkit.targets.target_layout` (the one description of
a target that the renderer and the detector tests also use), merged where a run of black
marker cells makes one larger rectangle. For a checkerboard of cols x rows inner corners
the top-left square is black (square (a, b) is black when a + b is even), the convention
calibkit's detector and renderer use; corner 0 is then the top-left inner corner of the
page. A ChArUco board is OpenCV's CharucoBoard; an AprilGrid is Kalibr's, tag 0 at the
bottom left.

Layout, in millimetres on the page (y down, as SVG): the target, a white quiet zone all
round it (nothing is printed there; `quiet_zone_m`), then a legend band of LEGEND_MM (the
spec text and a 100 mm scale bar with ticks every 10 mm) and PRINTER_MARGIN_MM beyond the
legend (printers do not print to the edge). The legend goes below the board, or along its
right side, reading upwards, whichever fits; the page is portrait unless only landscape
fits. Without a paper, the smallest ISO A paper (A5..A0) that holds all this is chosen
(`choose_paper`). A board that fits no way round is refused, naming the largest square
that would fit.
"""

import io
import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

from . import atomic
from .boards import Board, board_toml_items, make_board, parse_board_spec, parse_length
from .errors import CalibkitError

# paper sizes, metres, portrait (width, height): ISO 216 and ANSI
PAPER = {"A5": (0.148, 0.210), "A4": (0.210, 0.297), "A3": (0.297, 0.420), "A2": (0.420, 0.594),
         "A1": (0.594, 0.841), "A0": (0.841, 1.189), "Letter": (0.2159, 0.2794), "Legal": (0.2159, 0.3556),
         "Tabloid": (0.2794, 0.4318)}
ISO_A = ("A5", "A4", "A3", "A2", "A1", "A0")  # the papers choose_paper tries, smallest first
PRINTER_MARGIN_MM = 5.0  # nothing is printed closer than this to the paper's edge
LEGEND_MM = 17.0  # the band that holds the spec text and the scale bar
SCALE_BAR_MM = 100.0
SCALE_TICK_MM = 10.0
PT_PER_MM = 72.0 / 25.4
MIN_SQUARE_M = 0.002
_EPS_MM = 1e-9  # geometric comparisons on the page, mm: float round-off, not a tolerance on paper

def paper_size(paper) -> tuple:
    """A paper name (case-insensitive, PAPER) or (width, height) metres -> (width, height) metres."""
    if isinstance(paper, str):
        for name, size in PAPER.items():
            if name.lower() == paper.strip().lower():
                return size
        raise CalibkitError(f"paper {paper!r} unknown: use one of {', '.join(PAPER)}")
    try:
        w, h = (float(v) for v in paper)
    except (TypeError, ValueError):
        raise CalibkitError(f"paper {paper!r} is neither a name nor (width, height) metres") from None
    if not (w > 0 and h > 0):
        raise CalibkitError(f"paper {paper!r}: width and height must be positive")
    return w, h


def paper_name(paper) -> str:
    if isinstance(paper, str):
        for name in PAPER:
            if name.lower() == paper.strip().lower():
                return name
    w, h = paper_size(paper)
    return f"{w * 1000:g}x{h * 1000:g}mm"


# ---- the board from the command's words ----------------------------------------------------

def board_from_args(board_text, square=None, marker=None, dictionary=None, spacing=None, tag=None) -> Board:
    """The Board `calibkit pattern` describes: `board_text` as parse_board_spec reads it, lengths
    as parse_length reads them (`tag` is the AprilGrid's name for `square`), `spacing` the
    AprilGrid's gap / tag side. Options that do not belong to the kind are refused, not ignored."""
    kind, size = parse_board_spec(board_text)
    if square is not None and tag is not None:
        raise CalibkitError("give --square or --tag, not both")
    side = square if square is not None else tag
    if tag is not None and kind != "aprilgrid":
        raise CalibkitError(f"--tag is the AprilGrid's tag side; a {kind} board takes --square")
    for flag, value, kinds in (("--marker", marker, ("charuco",)), ("--dict", dictionary, ("charuco", "aprilgrid")),
                               ("--spacing", spacing, ("aprilgrid",))):
        if value is not None and kind not in kinds:
            raise CalibkitError(f"{flag} applies to {' and '.join(kinds)} boards, not to a {kind}")
    if side is None:
        raise CalibkitError(f"a {kind} board needs --{'tag' if kind == 'aprilgrid' else 'square'} LENGTH, e.g. "
                            f"{'88mm' if kind == 'aprilgrid' else '30mm'}")
    side_m = parse_length(side)
    marker_m = None
    if kind == "charuco":
        if marker is None:
            raise CalibkitError(f"a ChArUco board needs --marker LENGTH, below the square's {side_m * 1000:g} mm "
                                f"(e.g. {0.75 * side_m * 1000:.3g}mm)")
        marker_m = parse_length(marker)
    ratio = None
    if spacing is not None:
        try:
            ratio = float(spacing)
        except ValueError:
            raise CalibkitError(f"--spacing {spacing!r} is not a ratio (gap between tags / tag side, "
                                f"e.g. 0.3)") from None
        if not math.isfinite(ratio):
            raise CalibkitError(f"--spacing {spacing!r} is not a finite number")
    return make_board(kind, size, side_m, marker_m, dictionary, ratio, where="pattern")


# ---- layout -----------------------------------------------------------------------

@dataclass
class Layout:
    """Everything on the page, millimetres, y down. squares: the black rectangles
    (x, y, w, h) of the target (a checkerboard's squares, ChArUco's squares and marker
    cells, AprilGrid's tag cells and corner squares, merged). bar: the scale bar's
    segments (x, y, w, h, black?) in legend coordinates (u along the bar, v across),
    ticks (u, v0, v1), texts (u, v, size_mm, text, anchor); legend_origin and
    legend_side: where the legend frame sits on the page ('bottom': page = origin +
    (u, v); 'side': page = origin + (v, -u)). A board-frame point p (boards.board_points,
    metres) is on the page at board_origin_mm + 1000 * target.to_page(p)."""

    page_mm: tuple
    orientation: str
    square_mm: float
    board_origin_mm: tuple  # top-left corner of the printed target (a checkerboard's top-left square)
    squares: list = field(default_factory=list)
    legend_side: str = "bottom"
    legend_origin_mm: tuple = (0.0, 0.0)
    bar: list = field(default_factory=list)
    ticks: list = field(default_factory=list)
    texts: list = field(default_factory=list)
    paper: str = ""
    quiet_mm: float = 0.0  # the white margin kept round the target
    target: object = None  # the calibkit.targets.TargetLayout drawn


def quiet_zone_m(board: Board) -> float:
    """The white margin round the printed target, metres.

    checkerboard: one square (OpenCV's findChessboardCorners wants a square-thick white
    border to close the outer squares' quads; tests/test_patterns.py shows it found on a
    black table with this margin, and not without). ChArUco: half a square (its corners are
    inner ones and each marker sits in its own white square; the margin keeps the outer
    black squares off the sheet's edge and what lies behind it). AprilGrid: the gap between
    tags, so that Kalibr's outer corner squares, part of the target, have white beyond
    them as they have between tags. OpenCV finds ChArUco and AprilGrid on a clean raster
    even without a margin: theirs guard real prints and backgrounds.
    """
    if board.kind == "checkerboard":
        return board.square_m
    if board.kind == "charuco":
        return board.square_m / 2
    return board.spacing_ratio * board.square_m


def _place(tw, th, q, length, page, side):
    """Top-left of the target and the legend's origin on `page` (W, H) mm for a target of
    tw x th mm with quiet zone q and a legend `length` long, or None when something would
    leave the paper, enter the printer margin, or the legend would enter the quiet zone."""
    W, H = page
    L, pm = LEGEND_MM, PRINTER_MARGIN_MM
    a = max(q, pm)  # the target's distance from the paper's edge: quiet zone and printer margin
    if side == "bottom":  # edge, target, quiet zone, legend, printer margin; the slack shared above and below
        x0, y0 = (W - tw) / 2, a + (H - (a + th + q + L + pm)) / 2
        lo = ((W - length) / 2, y0 + th + q)
        band = (lo[0], lo[1], lo[0] + length, lo[1] + L)
    else:
        x0, y0 = a + (W - (a + tw + q + L + pm)) / 2, (H - th) / 2
        lo = (x0 + tw + q, H / 2 + length / 2)
        band = (lo[0], lo[1] - length, lo[0] + L, lo[1])
    e = _EPS_MM
    quiet_on_paper = x0 - q >= -e and y0 - q >= -e and x0 + tw + q <= W + e and y0 + th + q <= H + e
    inked = (x0, y0, x0 + tw, y0 + th)
    printable = all(b[0] >= pm - e and b[1] >= pm - e and b[2] <= W - pm + e and b[3] <= H - pm + e
                    for b in (inked, band))
    return ((x0, y0), lo) if quiet_on_paper and printable else None


def _candidates(paper):
    w, h = (v * 1000 for v in paper_size(paper))
    portrait, landscape = (min(w, h), max(w, h)), (max(w, h), min(w, h))
    out = [("portrait", portrait, "bottom"), ("portrait", portrait, "side"),
           ("landscape", landscape, "bottom"), ("landscape", landscape, "side")]
    if w == h:
        out = out[:2]
    return out


def _unit_size(board: Board) -> tuple:
    """(width, height, quiet zone) of the target per metre of square: every length of a
    target is proportional to its square (marker / square and spacing ratio fixed)."""
    from .targets import target_layout
    w, h = target_layout(board).size_m
    return w / board.square_m, h / board.square_m, quiet_zone_m(board) / board.square_m


def _fits_at(unit, square_m, length, paper) -> bool:
    uw, uh, uq = unit
    s = square_m * 1000
    return any(_place(uw * s, uh * s, uq * s, length, page, side) for _, page, side in _candidates(paper))


def _with_square(board: Board, square_m: float) -> Board:
    """The same board with squares (tags) of square_m, markers scaled with them."""
    marker = None if board.marker_m is None else board.marker_m * square_m / board.square_m
    return replace(board, square_m=square_m, marker_m=marker)


def largest_square_m(board: Board, paper) -> float:
    """The largest square edge (metres, rounded down to 0.1 mm; ChArUco markers scaled with
    it) with which the board fits the paper; 0 when none does."""
    unit, length = _unit_size(board), _legend_length(board)
    lo, hi = 0.0, 10.0  # every constraint is linear in the square: bisect on "fits"
    if not _fits_at(unit, 1e-9, length, paper):
        return 0.0
    for _ in range(80):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if _fits_at(unit, mid, length, paper) else (lo, mid)
    return round(math.floor(lo * 1e4 + 1e-6) / 1e4, 7)


def _describe(board: Board) -> str:
    if board.kind == "charuco":
        nx, ny = board.squares
        return (f"a ChArUco board of {nx}x{ny} squares of {board.square_m * 1000:g} mm "
                f"(markers {board.marker_m * 1000:g} mm)")
    if board.kind == "aprilgrid":
        tx, ty = board.tags
        return f"an AprilGrid of {tx}x{ty} tags of {board.square_m * 1000:g} mm (spacing {board.spacing_ratio:g})"
    return f"a {board.cols}x{board.rows} board of {board.square_m * 1000:g} mm squares"


def _largest_hint(board: Board, paper) -> str:
    big = largest_square_m(board, paper)
    if big < MIN_SQUARE_M:
        return "no square size fits"
    what = "tag" if board.kind == "aprilgrid" else "square"
    hint = f"the largest {what} that fits is {big * 1000:.1f} mm"
    if board.kind == "charuco":
        hint += f" (markers {board.marker_m / board.square_m * big * 1000:.1f} mm)"
    return hint


def choose_paper(board: Board) -> str:
    """The smallest ISO A paper (ISO_A: A5..A0), portrait or landscape, that holds the target,
    its quiet zone, the legend and the printer margin; beyond A0, CalibkitError naming the
    largest square that would fit on A0."""
    unit, length = _unit_size(board), _legend_length(board)
    for name in ISO_A:
        if _fits_at(unit, board.square_m, length, name):
            return name
    raise CalibkitError(f"{_describe(board)} with its white margin and the legend does not fit A0 "
                        f"(841x1189 mm), the largest ISO paper: {_largest_hint(board, 'A0')}")


def merge_rects(rects):
    """(K, 4) [x0, y0, x1, y1] rectangles that do not overlap -> (K', 4), K' <= K, the same union:
    runs along a row joined first, then equal runs in consecutive rows. Only rectangles
    sharing an edge exactly (the same float) are joined; touching at a corner is not joining.
    The result keeps the input's order (of each merged rectangle's first part)."""
    import numpy as np
    r = np.asarray(rects, float).reshape(-1, 4)
    if len(r) == 0:
        return r
    r = np.concatenate([r, np.arange(len(r))[:, None]], axis=1)  # column 4: the input's order

    def join(r, a0, a1, b0, b1):
        # group by the span across (b0, b1), then join runs along (a0, a1)
        r = r[np.lexsort((r[:, a0], r[:, b1], r[:, b0]))]
        out = [r[0].copy()]
        for x in r[1:]:
            last = out[-1]
            if x[b0] == last[b0] and x[b1] == last[b1] and x[a0] == last[a1]:
                last[a1] = x[a1]
                last[4] = min(last[4], x[4])
            else:
                out.append(x.copy())
        return np.array(out)

    r = join(r, 0, 2, 1, 3)  # along x within a row
    r = join(r, 1, 3, 0, 2)  # then along y within a column of equal runs
    return r[np.argsort(r[:, 4], kind="stable"), :4]


def layout(board: Board, paper=None) -> Layout:
    """Place the board and its legend on the paper (see the module docstring), or refuse.
    `paper` None: the smallest ISO A paper that holds it (choose_paper)."""
    from .targets import target_layout
    if board.square_m < MIN_SQUARE_M:
        raise CalibkitError(f"square {board.square_m * 1000:g} mm is too small to print and detect "
                            f"(at least {MIN_SQUARE_M * 1000:g} mm)")
    paper = choose_paper(board) if paper is None else paper
    target = target_layout(board)
    tw, th = (v * 1000 for v in target.size_m)
    q = quiet_zone_m(board) * 1000
    length = _legend_length(board)
    for orientation, page, side in _candidates(paper):
        placed = _place(tw, th, q, length, page, side)
        if placed:
            break
    else:
        W, H = (v * 1000 for v in paper_size(paper))
        raise CalibkitError(
            f"{_describe(board)} with a {q:g} mm white margin and the legend does not fit {paper_name(paper)} "
            f"({W:g}x{H:g} mm) either way round: {_largest_hint(board, paper)}, or use larger paper")
    (x0, y0), legend_origin = placed
    lay = Layout(page, orientation, board.square_m * 1000, (x0, y0), legend_side=side,
                 legend_origin_mm=legend_origin, paper=paper_name(paper), quiet_mm=q, target=target)
    for rx0, ry0, rx1, ry1 in merge_rects(target.rects) * 1000:
        lay.squares.append((x0 + rx0, y0 + ry0, rx1 - rx0, ry1 - ry0))
    _legend(lay, board)
    return lay


def _mm(v_m: float) -> str:
    """A length in mm for the legend: one decimal, more only when the value needs them."""
    v = v_m * 1000
    return f"{v:.1f}" if abs(v - round(v, 1)) < 1e-9 else f"{v:g}"


def spec_text(board: Board) -> str:
    if board.kind == "charuco":
        nx, ny = board.squares
        return (f"ChArUco {nx}x{ny} squares ({board.cols}x{board.rows} inner corners), {_mm(board.square_m)} mm "
                f"squares, {_mm(board.marker_m)} mm markers, DICT_{board.dictionary.upper()}")
    if board.kind == "aprilgrid":
        tx, ty = board.tags
        return (f"AprilGrid {tx}x{ty} tags {board.dictionary}, {_mm(board.square_m)} mm tags, spacing "
                f"{board.spacing_ratio:g} ({_mm(board.spacing_ratio * board.square_m)} mm), tag 0 bottom left")
    return (f"{board.cols}x{board.rows} inner corners ({board.cols + 1}x{board.rows + 1} squares), "
            f"{board.square_m * 1000:.1f} mm squares")


PRINT_TEXT = "Print at 100% / actual size, not fit to page; check the scale bar."


def _config_text(board: Board) -> str:
    if board.kind == "checkerboard":
        return f"session.toml: [board] inner_corners = [{board.cols}, {board.rows}], square_m = {board.square_m!r}"
    return "session.toml: [board] " + ", ".join(f"{k} = {v}" for k, v in board_toml_items(board))


_SPEC_MM = 3.0  # text heights (font size), mm
_TEXT_MM = 2.2
_SMALL_MM = 2.0


def _legend_length(board: Board) -> float:
    # the longest line, at a generous 0.6 em per character (DejaVu Sans averages ~0.55), or the bar
    return max(SCALE_BAR_MM + 3.0, 0.6 * _SPEC_MM * len(spec_text(board)), 0.6 * _TEXT_MM * len(PRINT_TEXT),
               0.6 * _SMALL_MM * len(_config_text(board)))


def _legend(lay: Layout, board: Board):
    """The legend in its own frame: u along the bar (0 at the bar's start), v across, mm."""
    lay.texts.append((0.0, 3.2, _SPEC_MM, spec_text(board), "start"))
    lay.texts.append((0.0, 6.4, _TEXT_MM, PRINT_TEXT, "start"))
    n = int(round(SCALE_BAR_MM / SCALE_TICK_MM))
    for k in range(n):
        lay.bar.append((k * SCALE_TICK_MM, 7.8, SCALE_TICK_MM, 1.5, k % 2 == 0))
    for k in range(n + 1):
        u = k * SCALE_TICK_MM
        lay.ticks.append((u, 7.3, 10.3 if k % 5 == 0 else 9.8))
        lay.texts.append((u, 12.4, _SMALL_MM, f"{int(u)} mm" if k == n else f"{int(u)}", "middle"))
    lay.texts.append((0.0, 15.6, _SMALL_MM, _config_text(board), "start"))


# ---- SVG ------------------------------------------------------------------------------

def _n(v: float) -> str:
    """A coordinate in mm, exact to 0.1 um, without trailing zeros."""
    t = f"{v:.4f}".rstrip("0").rstrip(".")
    return "0" if t in ("-0", "") else t


def _esc(t: str) -> str:
    return t.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;").replace('"', "&quot;")


def pattern_svg(board: Board, paper=None, lay: Layout | None = None) -> str:
    """The SVG document of the pattern: width/height in mm and a viewBox in mm, so one
    user unit is one millimetre; the black rectangles are <rect>s. `lay`: layout(board, paper)
    when already made."""
    lay = layout(board, paper) if lay is None else lay
    W, H = lay.page_mm
    ox, oy = lay.legend_origin_mm
    tf = f"translate({_n(ox)} {_n(oy)})" + (" rotate(-90)" if lay.legend_side == "side" else "")
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" version="1.1" width="{_n(W)}mm" height="{_n(H)}mm" '
        f'viewBox="0 0 {_n(W)} {_n(H)}">',
        f"<title>{_esc(spec_text(board))}</title>",
        f'<rect id="paper" x="0" y="0" width="{_n(W)}" height="{_n(H)}" fill="#ffffff"/>',
        f'<g id="board" fill="#000000" shape-rendering="crispEdges" data-inner-corners="{board.cols}x{board.rows}" '
        f'data-square-mm="{_n(lay.square_mm)}"'
        + ("" if board.kind == "checkerboard" else f' data-kind="{board.kind}" data-spec="{_esc(board.spec())}"')
        + ">",
    ]
    out += [f'<rect x="{_n(x)}" y="{_n(y)}" width="{_n(w)}" height="{_n(h)}"/>' for x, y, w, h in lay.squares]
    out.append("</g>")
    out.append(f'<g id="legend" transform="{tf}" font-family="Helvetica, Arial, DejaVu Sans, sans-serif">')
    for u, v, w, h, black in lay.bar:
        out.append(f'<rect x="{_n(u)}" y="{_n(v)}" width="{_n(w)}" height="{_n(h)}" '
                   f'fill="{"#000000" if black else "#ffffff"}" stroke="#000000" stroke-width="0.1"/>')
    for u, v0, v1 in lay.ticks:
        out.append(f'<line x1="{_n(u)}" y1="{_n(v0)}" x2="{_n(u)}" y2="{_n(v1)}" stroke="#000000" '
                   f'stroke-width="0.15"/>')
    for u, v, size, text, anchor in lay.texts:
        out.append(f'<text x="{_n(u)}" y="{_n(v)}" font-size="{_n(size)}" text-anchor="{anchor}">'
                   f"{_esc(text)}</text>")
    out += ["</g>", "</svg>", ""]
    return "\n".join(out)


# ---- PDF (matplotlib) --------------------------------------------------------------------

def pattern_pdf(board: Board, paper=None, lay: Layout | None = None) -> bytes:
    """The PDF of the pattern: the page is the paper (figure size in inches = mm / 25.4),
    the axes span the page with data units of millimetres (y down), so 1 mm is 72/25.4 pt;
    each black rectangle is a filled path without outline. `lay`: layout(board, paper)
    when already made."""
    import matplotlib
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle
    from matplotlib.transforms import Affine2D

    lay = layout(board, paper) if lay is None else lay
    W, H = lay.page_mm
    with matplotlib.rc_context({"pdf.fonttype": 42, "font.family": "DejaVu Sans"}):
        fig = Figure(figsize=(W / 25.4, H / 25.4))
        ax = fig.add_axes((0, 0, 1, 1))
        ax.set_axis_off()
        ax.set_xlim(0, W)
        ax.set_ylim(H, 0)
        for x, y, w, h in lay.squares:
            ax.add_patch(Rectangle((x, y), w, h, facecolor="black", edgecolor="none", linewidth=0))
        ox, oy = lay.legend_origin_mm
        if lay.legend_side == "side":
            to_page = Affine2D.from_values(0, -1, 1, 0, ox, oy)  # (u, v) -> (ox + v, oy - u)
        else:
            to_page = Affine2D().translate(ox, oy)
        tr = to_page + ax.transData
        for u, v, w, h, black in lay.bar:
            ax.add_patch(Rectangle((u, v), w, h, facecolor="black" if black else "white", edgecolor="black",
                                   linewidth=0.1 * PT_PER_MM, transform=tr))
        for u, v0, v1 in lay.ticks:
            ax.plot([u, u], [v0, v1], color="black", linewidth=0.15 * PT_PER_MM, transform=tr,
                    solid_capstyle="butt")
        rot = 90 if lay.legend_side == "side" else 0
        for u, v, size, text, anchor in lay.texts:
            ax.text(u, v, text, transform=tr, fontsize=size * PT_PER_MM, rotation=rot, rotation_mode="anchor",
                    ha={"start": "left", "middle": "center"}[anchor], va="baseline")
        buf = io.BytesIO()
        fig.savefig(buf, format="pdf", facecolor="white",
                    metadata={"Title": spec_text(board), "Creator": "calibkit pattern", "CreationDate": None})
    return buf.getvalue()


# ---- files ----------------------------------------------------------------------------------

def session_toml_snippet(board: Board, pdf_name: str = "", paper="A4") -> str:
    """The [board] table of session.toml for `board` (board_from_toml reads it back as `board`),
    with how to check the print."""
    noun = "tag" if board.kind == "aprilgrid" else "square"
    notes = {"inner_corners": "columns x rows of inner corners", "squares": "columns x rows of squares",
             "tags": "columns x rows of tags", "square_m": "edge of one square, metres",
             "tag_m": "edge of one tag (its black border included), metres",
             "marker_m": "edge of one marker, metres", "spacing_ratio": "gap between tags / tag edge",
             "dictionary": "ArUco dictionary" if board.kind == "charuco" else "AprilTag family"}
    head = (f"# session.toml for the board in {pdf_name or 'this pattern'} ({paper_name(paper)}).\n"
            f"# Print at 100 % (actual size), then measure: the scale bar must be {SCALE_BAR_MM:g} mm and a\n"
            f"# {noun} {board.square_m * 1000:g} mm; if the {noun}s came out otherwise, put the measured edge "
            f"in {'tag_m' if board.kind == 'aprilgrid' else 'square_m'}"
            + (",\n# and marker_m in proportion" if board.kind == "charuco" else "") + ".\n")
    keys = board_toml_items(board)
    return head + "[board]\n" + "".join(f"{k} = {v}" + (f"   # {notes[k]}" if k in notes else "") + "\n"
                                        for k, v in keys)


def _stem(out_path) -> Path:
    p = Path(out_path)
    if p.suffix.lower() in (".pdf", ".svg"):
        return p.with_suffix("")
    if p.name.endswith(".session.toml"):
        return p.with_name(p.name[:-len(".session.toml")])
    if re.fullmatch(r"\.[a-z]+", p.suffix.lower()):  # but '9x6-32.5mm' has no real suffix
        raise CalibkitError(f"{p}: the pattern is written as NAME.pdf, NAME.svg and NAME.session.toml; "
                            f"give NAME.pdf")
    return p


def pattern_paths(out_path) -> tuple:
    """(NAME.pdf, NAME.svg, NAME.session.toml): the three files a pattern `out_path` writes."""
    stem = _stem(out_path)
    return tuple(stem.with_name(stem.name + ext) for ext in (".pdf", ".svg", ".session.toml"))


# What the first bytes of each file calibkit pattern writes begin with (or hold)
_PATTERN_MARKS = {".pdf": b"calibkit pattern", ".svg": b'<rect id="paper"', ".toml": b"# session.toml for the board in"}


def written_by_pattern(path) -> bool:
    """True when the file at `path` is one `calibkit pattern` wrote (so another pattern may replace it)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 16)
    except OSError:
        return False
    mark = _PATTERN_MARKS.get(path.suffix.lower())
    return mark is not None and mark in head


def write_pattern(board: Board, paper, out_path, lay: Layout | None = None) -> list:
    """Write NAME.pdf, NAME.svg and NAME.session.toml (atomically) for `out_path` NAME[.pdf].
    `paper` None: the smallest ISO A paper that holds the board. Refuses (CalibkitError,
    nothing written) a board that does not fit the paper."""
    pdf_path, svg_path, toml_path = pattern_paths(out_path)
    lay = layout(board, paper) if lay is None else lay  # raises before anything is written
    svg = pattern_svg(board, lay=lay)
    pdf = pattern_pdf(board, lay=lay)
    paths = [atomic.write_bytes(pdf_path, pdf),
             atomic.write_text(svg_path, svg),
             atomic.write_text(toml_path, session_toml_snippet(board, pdf_path.name, lay.paper))]
    return paths


def make_pattern(board_text, square_text, paper, out_path, *, marker=None, dictionary=None, spacing=None,
                 tag=None) -> dict:
    """Parse the board ('9x6', 'charuco:11x8', 'aprilgrid:6x6'; board_from_args), lengths and
    paper (None: the smallest ISO A paper that holds it), and write the pattern's three files
    (`write_pattern`): {"board": Board, "paper": name, "chosen": paper was None, "layout": Layout,
    "paths": [...]}. Bad input or a board that does not fit raises CalibkitError, nothing written."""
    board = board_from_args(board_text, square_text, marker, dictionary, spacing, tag)
    chosen = paper is None
    lay = layout(board, None if chosen else paper_name(paper))
    paths = write_pattern(board, lay.paper, out_path, lay)
    return {"board": board, "paper": lay.paper, "chosen": chosen, "layout": lay, "paths": paths}
