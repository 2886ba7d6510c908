"""Printable checkerboards at exact 1:1 scale: PDF and SVG, with a scale bar and the
board's spec on the margin, and the matching session.toml snippet.

A board of cols x rows *inner* corners (as everywhere in calibkit) has
(cols + 1) x (rows + 1) squares. Square (a, b) (a along a row, b down a column,
from the top-left of the page) is black when a + b is even: the top-left square
is black, and so is the square whose corners are inner corners 0, 1, cols,
cols + 1, the convention calibkit's detector and renderer use. The board frame
(origin at the first inner corner, x along a row, y down a column) is then the
page's x right, y down, one square in from the top-left square's corner.

Layout, in millimetres on the page (y down, as SVG): the squares, a white
margin of one square all round them (nothing is printed there: the detector
needs a quiet zone), then a legend band of LEGEND_MM (the spec text and a
100 mm scale bar with ticks every 10 mm), and PRINTER_MARGIN_MM beyond the
legend (printers do not print to the edge). The legend goes below the board, or
along its right side, reading upwards, whichever fits; the page is portrait
unless only landscape fits. A board that fits neither way is refused, naming the
largest square that would fit.
"""

import io
import math
import re
from dataclasses import dataclass, field
from decimal import Decimal, InvalidOperation
from pathlib import Path

from . import atomic
from .boards import Board, parse_board_size
from .errors import CalibkitError

# paper sizes, metres, portrait (width, height): ISO 216 and ANSI
PAPER = {"A5": (0.148, 0.210), "A4": (0.210, 0.297), "A3": (0.297, 0.420), "A2": (0.420, 0.594),
         "A1": (0.594, 0.841), "A0": (0.841, 1.189), "Letter": (0.2159, 0.2794), "Legal": (0.2159, 0.3556),
         "Tabloid": (0.2794, 0.4318)}
PRINTER_MARGIN_MM = 5.0  # nothing is printed closer than this to the paper's edge
LEGEND_MM = 17.0  # the band that holds the spec text and the scale bar
SCALE_BAR_MM = 100.0
SCALE_TICK_MM = 10.0
PT_PER_MM = 72.0 / 25.4
MIN_SQUARE_M = 0.002

_UNITS = {"mm": Decimal("0.001"), "cm": Decimal("0.01"), "m": Decimal(1), "in": Decimal("0.0254"), "": Decimal(1)}


def parse_length(text) -> float:
    """'30mm', '3cm', '0.03m', '1.5in' or a bare number of metres ('0.03') -> metres."""
    s = str(text).strip().lower().replace(" ", "")
    m = re.fullmatch(r"([0-9]*\.?[0-9]+(?:e[-+]?[0-9]+)?)(mm|cm|m|in|)", s)
    if not m:
        raise CalibkitError(f"length {text!r} is not a number with a unit, e.g. 30mm, 3cm, 0.03m")
    try:
        v = Decimal(m.group(1)) * _UNITS[m.group(2)]
    except InvalidOperation:
        raise CalibkitError(f"length {text!r} is not a number") from None
    metres = float(v)  # via Decimal: '32.5mm' is 0.0325 exactly as written, not 0.032499999...
    if not math.isfinite(metres) or metres <= 0:
        raise CalibkitError(f"length {text!r} must be positive")
    if m.group(2) == "" and metres >= 1:
        raise CalibkitError(f"length {text!r}: a bare number is metres; did you mean {text}mm?")
    return metres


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


# ---- layout -----------------------------------------------------------------------

@dataclass
class Layout:
    """Everything on the page, millimetres, y down. squares: black (x, y, w, h).
    bar: the scale bar's segments (x, y, w, h, black?) in legend coordinates (u along
    the bar, v across), ticks (u, v0, v1), texts (u, v, size_mm, text, anchor);
    legend_origin and legend_side: where the legend frame sits on the page
    ('bottom': page = origin + (u, v); 'side': page = origin + (v, -u))."""

    page_mm: tuple
    orientation: str
    square_mm: float
    board_origin_mm: tuple  # top-left corner of the top-left square
    squares: list = field(default_factory=list)
    legend_side: str = "bottom"
    legend_origin_mm: tuple = (0.0, 0.0)
    bar: list = field(default_factory=list)
    ticks: list = field(default_factory=list)
    texts: list = field(default_factory=list)


def _fits(board: Board, page_mm, side: str) -> bool:
    W, H = page_mm
    s = board.square_m * 1000
    bw, bh = (board.cols + 3) * s, (board.rows + 3) * s  # squares + one square of white all round
    pm = PRINTER_MARGIN_MM
    inked_w, inked_h = (board.cols + 1) * s + 2 * pm, (board.rows + 1) * s + 2 * pm
    legend = _legend_length(board) + 2 * pm
    if side == "bottom":
        return bw <= W and bh + LEGEND_MM + pm <= H and inked_w <= W and inked_h + LEGEND_MM <= H and legend <= W
    return bw + LEGEND_MM + pm <= W and bh <= H and inked_w + LEGEND_MM <= W and inked_h <= H and legend <= H


def _candidates(paper):
    w, h = (v * 1000 for v in paper_size(paper))
    portrait, landscape = (min(w, h), max(w, h)), (max(w, h), min(w, h))
    out = [("portrait", portrait, "bottom"), ("portrait", portrait, "side"),
           ("landscape", landscape, "bottom"), ("landscape", landscape, "side")]
    if w == h:
        out = out[:2]
    return out


def largest_square_m(board: Board, paper) -> float:
    """The largest square edge (metres, rounded down to 0.1 mm) with which the board fits the paper."""
    best = 0.0
    for _, page, side in _candidates(paper):
        W, H = page
        pm, L = PRINTER_MARGIN_MM, LEGEND_MM
        c, r = board.cols, board.rows
        legend = _legend_length(board) + 2 * pm
        if side == "bottom":
            if legend > W:
                continue
            s = min(W / (c + 3), (H - L - pm) / (r + 3), (W - 2 * pm) / (c + 1), (H - L - 2 * pm) / (r + 1))
        else:
            if legend > H:
                continue
            s = min((W - L - pm) / (c + 3), H / (r + 3), (W - L - 2 * pm) / (c + 1), (H - 2 * pm) / (r + 1))
        best = max(best, s)
    return round(math.floor(best * 10 + 1e-9) / 10 / 1000, 7)


def spec_text(board: Board) -> str:
    return (f"{board.cols}x{board.rows} inner corners ({board.cols + 1}x{board.rows + 1} squares), "
            f"{board.square_m * 1000:.1f} mm squares")


PRINT_TEXT = "Print at 100% / actual size, not fit to page; check the scale bar."


def _config_text(board: Board) -> str:
    return f"session.toml: [board] inner_corners = [{board.cols}, {board.rows}], square_m = {board.square_m!r}"


def layout(board: Board, paper) -> Layout:
    """Place the board and its legend on the paper (see the module docstring), or refuse."""
    if board.square_m < MIN_SQUARE_M:
        raise CalibkitError(f"square {board.square_m * 1000:g} mm is too small to print and detect "
                            f"(at least {MIN_SQUARE_M * 1000:g} mm)")
    for orientation, page, side in _candidates(paper):
        if _fits(board, page, side):
            break
    else:
        big = largest_square_m(board, paper)
        hint = (f"the largest square that fits is {big * 1000:.1f} mm" if big >= MIN_SQUARE_M
                else "no square size fits")
        W, H = (v * 1000 for v in paper_size(paper))
        raise CalibkitError(
            f"a {board.cols}x{board.rows} board of {board.square_m * 1000:g} mm squares with a one-square white "
            f"margin and the legend does not fit {paper_name(paper)} ({W:g}x{H:g} mm) either way round: {hint}, "
            f"or use larger paper")
    W, H = page
    s = board.square_m * 1000
    bw, bh = (board.cols + 1) * s, (board.rows + 1) * s
    if side == "bottom":  # centre the board in what the legend leaves
        x0, y0 = (W - bw) / 2, (H - LEGEND_MM - PRINTER_MARGIN_MM - bh) / 2
        legend_origin = ((W - _legend_length(board)) / 2, y0 + bh + s)
    else:
        x0, y0 = (W - LEGEND_MM - PRINTER_MARGIN_MM - bw) / 2, (H - bh) / 2
        legend_origin = (x0 + bw + s, H / 2 + _legend_length(board) / 2)
    lay = Layout((W, H), orientation, s, (x0, y0), legend_side=side, legend_origin_mm=legend_origin)
    for b in range(board.rows + 1):
        for a in range(board.cols + 1):
            if (a + b) % 2 == 0:
                lay.squares.append((x0 + a * s, y0 + b * s, s, s))
    _legend(lay, board)
    return lay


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


def pattern_svg(board: Board, paper) -> str:
    """The SVG document of the pattern: width/height in mm and a viewBox in mm, so one
    user unit is one millimetre; the squares are <rect>s."""
    lay = layout(board, paper)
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
        f'data-square-mm="{_n(lay.square_mm)}">',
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

def pattern_pdf(board: Board, paper) -> bytes:
    """The PDF of the pattern: the page is the paper (figure size in inches = mm / 25.4),
    the axes span the page with data units of millimetres (y down), so 1 mm is 72/25.4 pt."""
    import matplotlib
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle
    from matplotlib.transforms import Affine2D

    lay = layout(board, paper)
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
    return (f"# session.toml for the board in {pdf_name or 'this pattern'} ({paper_name(paper)}).\n"
            f"# Print at 100 % (actual size), then measure: the scale bar must be {SCALE_BAR_MM:g} mm and a\n"
            f"# square {board.square_m * 1000:g} mm; if the squares came out otherwise, put the measured edge "
            f"in square_m.\n"
            "[board]\n"
            'kind = "checkerboard"\n'
            f"inner_corners = [{board.cols}, {board.rows}]   # columns x rows of inner corners\n"
            f"square_m = {board.square_m!r}   # edge of one square, metres\n")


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


def write_pattern(board: Board, paper, out_path) -> list:
    """Write NAME.pdf, NAME.svg and NAME.session.toml (atomically) for `out_path` NAME[.pdf].
    Refuses (CalibkitError, nothing written) a board that does not fit the paper."""
    stem = _stem(out_path)
    svg = pattern_svg(board, paper)  # raises before anything is written
    pdf = pattern_pdf(board, paper)
    pdf_path = stem.with_name(stem.name + ".pdf")
    paths = [atomic.write_bytes(pdf_path, pdf),
             atomic.write_text(stem.with_name(stem.name + ".svg"), svg),
             atomic.write_text(stem.with_name(stem.name + ".session.toml"),
                               session_toml_snippet(board, pdf_path.name, paper))]
    return paths


def make_pattern(board_text, square_text, paper, out_path) -> dict:
    """Parse the board (COLSxROWS), square (LENGTH) and paper, and write the pattern's three
    files (`write_pattern`): {"board": Board, "paper": name, "layout": Layout, "paths": [...]}.
    Bad input or a board that does not fit raises CalibkitError, nothing written."""
    cols, rows = parse_board_size(board_text)
    board = Board(cols, rows, parse_length(square_text))
    paper = paper_name(paper or "A4")
    lay = layout(board, paper)
    paths = write_pattern(board, paper, out_path)
    return {"board": board, "paper": paper, "layout": lay, "paths": paths}
