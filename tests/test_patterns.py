"""Printable patterns: exact millimetres in the SVG and the PDF, the colour convention
the detector expects, the session.toml snippet, refusal of boards that do not fit."""

import re
import tomllib
import xml.etree.ElementTree as ET
import zlib
from pathlib import Path

import numpy as np
import pytest

from calibkit import patterns as P
from calibkit.boards import Board
from calibkit.cli import main
from calibkit.detect import detect_image
from calibkit.errors import CalibkitError

PT_PER_MM = 72 / 25.4
SVG = "{http://www.w3.org/2000/svg}"
ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("text, metres", [("30mm", 0.03), ("3cm", 0.03), ("0.03m", 0.03), ("0.03", 0.03),
                                          ("32.5mm", 0.0325), ("32.5 mm", 0.0325), ("1in", 0.0254),
                                          ("25MM", 0.025)])
def test_parse_length(text, metres):
    assert P.parse_length(text) == metres  # exactly: 32.5mm is the float 0.0325, as written


@pytest.mark.parametrize("text", ["", "mm", "30 furlongs", "-3mm", "0mm", "30", "3e400mm", "nan"])
def test_parse_length_refuses(text):
    with pytest.raises(CalibkitError):
        P.parse_length(text)


def test_paper_sizes():
    assert P.PAPER["A4"] == (0.210, 0.297) and P.PAPER["A3"] == (0.297, 0.420)
    assert P.PAPER["Letter"] == pytest.approx((8.5 * 0.0254, 11 * 0.0254))
    assert P.paper_size("a4") == P.PAPER["A4"]
    with pytest.raises(CalibkitError):
        P.paper_size("A7-ish")


def _svg_squares(svg_text):
    root = ET.fromstring(svg_text)
    g = next(e for e in root.iter(f"{SVG}g") if e.get("id") == "board")
    assert g.get("fill") == "#000000"
    return root, [tuple(float(r.get(k)) for k in ("x", "y", "width", "height")) for r in g.iter(f"{SVG}rect")]


def _expected_black(board, x0, y0):
    s = board.square_m * 1000
    return {(round(x0 + a * s, 6), round(y0 + b * s, 6))
            for b in range(board.rows + 1) for a in range(board.cols + 1) if (a + b) % 2 == 0}


@pytest.mark.parametrize("board, paper, page", [(Board(9, 6, 0.030), "A3", (420, 297)),
                                                (Board(5, 7, 0.025), "A4", (210, 297)),
                                                (Board(7, 5, 0.025), "A4", (297, 210))])
def test_svg_squares_in_exact_millimetres(board, paper, page):
    root, rects = _svg_squares(P.pattern_svg(board, paper))
    W, H = page
    assert root.get("width") == f"{W}mm" and root.get("height") == f"{H}mm"
    assert [float(v) for v in root.get("viewBox").split()] == [0, 0, W, H]  # 1 user unit = 1 mm
    s = board.square_m * 1000
    n = (board.cols + 1) * (board.rows + 1)
    assert len(rects) == (n + 1) // 2
    assert all(w == s and h == s for _, _, w, h in rects)
    x0 = min(x for x, *_ in rects)
    y0 = min(y for _, y, *_ in rects)
    assert (x0, y0) in {(x, y) for x, y, *_ in rects}  # the top-left square is black
    assert {(round(x, 6), round(y, 6)) for x, y, *_ in rects} == _expected_black(board, x0, y0)
    # one square of white all round stays on the paper
    bw, bh = (board.cols + 1) * s, (board.rows + 1) * s
    assert x0 - s >= 0 and y0 - s >= 0 and x0 + bw + s <= W and y0 + bh + s <= H
    text = " ".join(t.text for t in root.iter(f"{SVG}text"))
    assert f"{board.cols}x{board.rows} inner corners" in text and f"{s:.1f} mm squares" in text
    assert "100%" in text and "scale bar" in text and "100 mm" in text


@pytest.mark.parametrize("board, paper", [(Board(9, 6, 0.030), "A3"), (Board(8, 6, 0.0325), "A3"),
                                          (Board(7, 5, 0.025), "A4"), (Board(5, 7, 0.025), "A4"),
                                          (Board(9, 6, 0.040), "A2")])
def test_legend_is_printable_and_outside_the_quiet_zone(board, paper):
    lay = P.layout(board, paper)
    W, H = lay.page_mm
    s = lay.square_mm
    x0, y0 = lay.board_origin_mm
    quiet = (x0 - s, y0 - s, x0 + (board.cols + 2) * s, y0 + (board.rows + 2) * s)
    length = P._legend_length(board)
    ox, oy = lay.legend_origin_mm
    if lay.legend_side == "bottom":
        band = (ox, oy, ox + length, oy + P.LEGEND_MM)
    else:  # rotated: u runs up the page from (ox, oy), v to the right
        band = (ox, oy - length, ox + P.LEGEND_MM, oy)
    m = P.PRINTER_MARGIN_MM
    assert band[0] >= m - 1e-9 and band[1] >= m - 1e-9 and band[2] <= W - m + 1e-9 and band[3] <= H - m + 1e-9
    disjoint = band[2] <= quiet[0] or band[0] >= quiet[2] or band[3] <= quiet[1] or band[1] >= quiet[3]
    assert disjoint, f"legend {band} overlaps the white margin {quiet}"
    # the scale bar: 10 segments of exactly 10 mm, alternating, 100 mm in all
    assert [round(u, 9) for u, *_ in lay.bar] == [10.0 * k for k in range(10)]
    assert all(w == 10.0 for _, _, w, _, _ in lay.bar) and [b for *_, b in lay.bar] == [k % 2 == 0 for k in range(10)]
    assert len(lay.ticks) == 11


def _pdf_streams(data):
    for m in re.finditer(rb"stream\r?\n(.*?)\r?\nendstream", data, re.S):
        try:
            yield zlib.decompress(m.group(1)).decode("latin-1")
        except zlib.error:
            yield m.group(1).decode("latin-1")


_NUM = r"(-?\d+(?:\.\d*)?)"
_RECT = re.compile(rf"{_NUM} {_NUM} m\s+{_NUM} {_NUM} l\s+{_NUM} {_NUM} l\s+{_NUM} {_NUM} l\s+h\s+f\b")


def _pdf_filled_rects(data):
    """Axis-aligned filled rectangles (x, y, w, h) in pt from the PDF's content streams."""
    out = []
    for s in _pdf_streams(data):
        for m in _RECT.finditer(s):
            v = np.array([float(t) for t in m.groups()]).reshape(4, 2)
            lo, hi = v.min(axis=0), v.max(axis=0)
            out.append((lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]))
    return out


@pytest.mark.parametrize("board, paper, page", [(Board(9, 6, 0.030), "A3", (420, 297)),
                                                (Board(5, 7, 0.025), "A4", (210, 297))])
def test_pdf_is_the_paper_at_72_over_25_4_pt_per_mm(board, paper, page, tmp_path):
    paths = P.write_pattern(board, paper, tmp_path / "board.pdf")
    assert [p.name for p in paths] == ["board.pdf", "board.svg", "board.session.toml"]
    data = paths[0].read_bytes()
    assert data.startswith(b"%PDF")
    box = [float(v) for v in re.search(rb"/MediaBox\s*\[\s*([^\]]*)\]", data).group(1).split()]
    W, H = page
    np.testing.assert_allclose(box, [0, 0, W * PT_PER_MM, H * PT_PER_MM], atol=1e-6)
    s_pt = board.square_m * 1000 * PT_PER_MM
    squares = [r for r in _pdf_filled_rects(data) if abs(r[2] - s_pt) < 0.01 and abs(r[3] - s_pt) < 0.01]
    n = (board.cols + 1) * (board.rows + 1)
    assert len(squares) == (n + 1) // 2
    # the same squares as the SVG, millimetres -> points with the PDF's y up
    _, svg_rects = _svg_squares(paths[1].read_text())
    want = sorted((x * PT_PER_MM, (H - y - h) * PT_PER_MM, w * PT_PER_MM, h * PT_PER_MM) for x, y, w, h in svg_rects)
    np.testing.assert_allclose(sorted(squares), want, atol=2e-6)  # the PDF writes 6 decimals of a point


def test_session_toml_snippet_matches(tmp_path):
    board = Board(8, 6, P.parse_length("32.5mm"))
    paths = P.write_pattern(board, "A3", tmp_path / "ocam.pdf")
    doc = tomllib.loads(paths[2].read_text())
    assert doc["board"] == {"kind": "checkerboard", "inner_corners": [8, 6], "square_m": 0.0325}
    # and it is a session.toml calibkit reads: with an image folder it is a session
    from calibkit.boards import read_session
    sess = tmp_path / "sess"
    (sess / "images").mkdir(parents=True)
    (sess / "images" / "a.png").write_bytes(b"")
    (sess / "session.toml").write_text(paths[2].read_text())
    assert read_session(sess).board == board


def _raster(lay, mm_per_px):
    """Exact-area rasterisation of the black squares: (H, W) uint8, pixel centres at (i + 0.5) mm_per_px."""
    W, H = lay.page_mm
    nx, ny = int(round(W / mm_per_px)), int(round(H / mm_per_px))
    ex, ey = np.arange(nx + 1) * mm_per_px, np.arange(ny + 1) * mm_per_px
    cover = lambda e, a, b: np.clip(np.minimum(e[1:], b) - np.maximum(e[:-1], a), 0, None) / mm_per_px  # noqa
    ink = np.zeros((ny, nx))
    for x, y, w, h in lay.squares:
        ink += np.outer(cover(ey, y, y + h), cover(ex, x, x + w))
    return np.clip(np.rint(255 * (1 - ink)), 0, 255).astype(np.uint8)


def test_printed_board_is_what_the_detector_expects(tmp_path):
    # 9x6 is not 180-degree symmetric: the detector orders its corners by the colour of
    # the first square, so corner 0 lands on the page's top-left inner corner only if
    # the pattern's black square is where calibkit's convention puts it
    board = Board(9, 6, 0.030)
    lay = P.layout(board, "A3")
    k = 0.5  # mm per pixel
    img = _raster(lay, k)
    res = detect_image(tmp_path / "page.png", board, image=img)
    assert res.status == "found", res.reason
    x0, y0 = lay.board_origin_mm
    s = lay.square_mm
    i, j = np.meshgrid(np.arange(board.cols), np.arange(board.rows))
    want = np.stack([(x0 + s * (i.ravel() + 1)) / k - 0.5, (y0 + s * (j.ravel() + 1)) / k - 0.5], axis=1)
    np.testing.assert_allclose(res.corners, want, atol=0.05)
    # and the inner-corner count is the board's, not the squares'
    assert detect_image(tmp_path / "page.png", Board(10, 7, 0.03), image=img).status == "not_found"


def test_landscape_when_only_landscape_fits(tmp_path):
    assert P.layout(Board(5, 7, 0.025), "A4").orientation == "portrait"
    lay = P.layout(Board(7, 5, 0.025), "A4")
    assert lay.orientation == "landscape" and lay.page_mm == (297, 210)


def test_too_large_is_refused_and_nothing_written(tmp_path, capsys):
    out = tmp_path / "big.pdf"
    with pytest.raises(CalibkitError) as e:
        P.make_pattern("9x6", "40mm", "A4", out)
    msg = str(e.value)
    assert "\n" not in msg and "does not fit A4" in msg
    # the command: exit 2, that one line on stderr, nothing on stdout
    assert main(["pattern", "--board", "9x6", "--square", "40mm", "--paper", "A4", "-o", str(out)]) == 2
    got = capsys.readouterr()
    assert got.out == "" and got.err == f"calibkit: error: {msg}\n"
    big = P.largest_square_m(Board(9, 6, 0.04), "A4")
    assert f"largest square that fits is {big * 1000:.1f} mm" in msg
    assert list(tmp_path.iterdir()) == []
    # the size it names does fit, and 0.1 mm more does not
    P.layout(Board(9, 6, big), "A4")
    with pytest.raises(CalibkitError):
        P.layout(Board(9, 6, big + 0.0001), "A4")


def test_cmd_pattern_writes_three_files(tmp_path, capsys):
    out = tmp_path / "sub" / "seven.pdf"
    out.parent.mkdir()  # a missing output folder is refused (tests/test_bad_input.py)
    assert main(["pattern", "--board", "7x5", "--square", "25mm", "--paper", "a4", "-o", str(out)]) == 0
    names = sorted(p.name for p in (tmp_path / "sub").iterdir())
    assert names == ["seven.pdf", "seven.session.toml", "seven.svg"]  # and no temporary files
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 and "landscape" in lines[0] and str(out) in lines[0] and "100 mm" in lines[1]
    for board, paper, name in (("7x5", "A4", "seven.png"), ("7", "A4", "x.pdf"), ("7x5", "B9", "x.pdf")):
        with pytest.raises(CalibkitError):
            P.make_pattern(board, "25mm", paper, tmp_path / name)
        assert main(["pattern", "--board", board, "--square", "25mm", "--paper", paper,
                     "-o", str(tmp_path / name)]) == 2
        assert capsys.readouterr().err.startswith("calibkit: error: ")


SHIPPED = [("checkerboard-7x5-25mm-A4", Board(7, 5, 0.025), "A4"),
           ("checkerboard-9x6-30mm-A3", Board(9, 6, 0.030), "A3"),
           ("checkerboard-8x6-32.5mm-A3", Board(8, 6, 0.0325), "A3"),
           ("checkerboard-9x6-40mm-A2", Board(9, 6, 0.040), "A2")]


@pytest.mark.parametrize("name, board, paper", SHIPPED)
def test_shipped_patterns_are_current(name, board, paper):
    d = ROOT / "patterns"
    assert (d / f"{name}.svg").read_text() == P.pattern_svg(board, paper)
    assert tomllib.loads((d / f"{name}.session.toml").read_text())["board"] == {
        "kind": "checkerboard", "inner_corners": [board.cols, board.rows], "square_m": board.square_m}
    data = (d / f"{name}.pdf").read_bytes()
    W, H = P.layout(board, paper).page_mm
    box = [float(v) for v in re.search(rb"/MediaBox\s*\[\s*([^\]]*)\]", data).group(1).split()]
    np.testing.assert_allclose(box, [0, 0, W * PT_PER_MM, H * PT_PER_MM], atol=1e-6)
