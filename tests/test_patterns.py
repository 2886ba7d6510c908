"""Printable patterns: exact millimetres in the SVG and the PDF, the colour convention
the detector expects, the session.toml snippet, refusal of boards that do not fit."""

import re
import tomllib
import xml.etree.ElementTree as ET
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibkit import boards as B
from calibkit import patterns as P
from calibkit.boards import Board, board_from_toml, board_points, make_board
from calibkit.cli import main
from calibkit.detect import detect_image
from calibkit.errors import CalibkitError
from calibkit.targets import opencv_charuco_board

PT_PER_MM = 72 / 25.4
SVG = "{http://www.w3.org/2000/svg}"
ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("text, metres", [("30mm", 0.03), ("3cm", 0.03), ("0.03m", 0.03), ("0.03", 0.03),
                                          ("32.5mm", 0.0325), ("32.5 mm", 0.0325), ("1in", 0.0254),
                                          ("25MM", 0.025)])
def test_parse_length(text, metres):
    assert B.parse_length(text) == metres  # exactly: 32.5mm is the float 0.0325, as written


@pytest.mark.parametrize("text", ["", "mm", "30 furlongs", "-3mm", "0mm", "30", "3e400mm", "nan"])
def test_parse_length_refuses(text):
    with pytest.raises(CalibkitError):
        B.parse_length(text)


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


def _charuco(sq, marker, squares=(11, 8), d="5x5_100"):
    return make_board("charuco", squares, sq, marker, d)


def _aprilgrid(tag, tags=(6, 6), ratio=0.3, d="36h11"):
    return make_board("aprilgrid", tags, tag, spacing_ratio=ratio, dictionary=d)


def _legend_band(lay, board):
    length = P._legend_length(board)
    ox, oy = lay.legend_origin_mm
    if lay.legend_side == "bottom":
        return (ox, oy, ox + length, oy + P.LEGEND_MM)
    return (ox, oy - length, ox + P.LEGEND_MM, oy)  # rotated: u runs up the page from (ox, oy), v to the right


def assert_printable(lay, board):
    """The page's geometry, from the layout's own numbers: the quiet zone on the paper, the
    ink and the legend inside the printer margin, the legend outside the quiet zone."""
    W, H = lay.page_mm
    x0, y0 = lay.board_origin_mm
    tw, th = (v * 1000 for v in lay.target.size_m)
    q = lay.quiet_mm
    assert q == pytest.approx(P.quiet_zone_m(board) * 1000, rel=1e-12)
    quiet = (x0 - q, y0 - q, x0 + tw + q, y0 + th + q)
    e = 1e-9  # float round-off of the placement's arithmetic, mm
    assert quiet[0] >= -e and quiet[1] >= -e and quiet[2] <= W + e and quiet[3] <= H + e
    m = P.PRINTER_MARGIN_MM
    band = _legend_band(lay, board)
    ink = np.array(lay.squares)
    ink = (ink[:, 0].min(), ink[:, 1].min(), (ink[:, 0] + ink[:, 2]).max(), (ink[:, 1] + ink[:, 3]).max())
    for b in (band, ink):
        assert b[0] >= m - e and b[1] >= m - e and b[2] <= W - m + e and b[3] <= H - m + e, b
    # every black rectangle inside the target
    assert ink[0] >= x0 - e and ink[1] >= y0 - e and ink[2] <= x0 + tw + e and ink[3] <= y0 + th + e
    disjoint = band[2] <= quiet[0] or band[0] >= quiet[2] or band[3] <= quiet[1] or band[1] >= quiet[3]
    assert disjoint, f"legend {band} overlaps the white margin {quiet}"


@pytest.mark.parametrize("board, paper", [(Board(9, 6, 0.030), "A3"), (Board(8, 6, 0.0325), "A3"),
                                          (Board(7, 5, 0.025), "A4"), (Board(5, 7, 0.025), "A4"),
                                          (Board(9, 6, 0.040), "A2"), (_charuco(0.03, 0.022), "A3"),
                                          (_aprilgrid(0.04, (4, 3)), "A4"), (_aprilgrid(0.088), "A0")])
def test_legend_is_printable_and_outside_the_quiet_zone(board, paper):
    lay = P.layout(board, paper)
    assert_printable(lay, board)
    if board.kind == "checkerboard":  # one square of white, OpenCV's advice for findChessboardCorners
        assert lay.quiet_mm == lay.square_mm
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
    board = Board(8, 6, B.parse_length("32.5mm"))
    paths = P.write_pattern(board, "A3", tmp_path / "ocam.pdf")
    doc = tomllib.loads(paths[2].read_text())
    assert doc["board"] == {"kind": "checkerboard", "inner_corners": [8, 6], "square_m": 0.0325}
    # and it is a session.toml calibkit reads: with an image folder it is a session
    from calibkit.session_folder import read_session
    sess = tmp_path / "sess"
    (sess / "images").mkdir(parents=True)
    (sess / "images" / "a.png").write_bytes(b"")
    (sess / "session.toml").write_text(paths[2].read_text())
    assert read_session(sess).board == board


def _raster_rects(rects, page_mm, mm_per_px):
    """Exact-area rasterisation of black rectangles (x, y, w, h) mm on a white page of page_mm:
    (H, W) uint8, pixel (i, j) covers [j, j + 1) x mm_per_px along x (its centre at
    (j + 0.5) mm_per_px), likewise i along y."""
    W, H = page_mm
    nx, ny = int(round(W / mm_per_px)), int(round(H / mm_per_px))
    ink = np.zeros((ny, nx))
    for x, y, w, h in rects:
        j0, j1 = int(x // mm_per_px), min(int(np.ceil((x + w) / mm_per_px)), nx)
        i0, i1 = int(y // mm_per_px), min(int(np.ceil((y + h) / mm_per_px)), ny)
        ex, ey = np.arange(j0, j1 + 1) * mm_per_px, np.arange(i0, i1 + 1) * mm_per_px
        cx = np.clip(np.minimum(ex[1:], x + w) - np.maximum(ex[:-1], x), 0, None) / mm_per_px
        cy = np.clip(np.minimum(ey[1:], y + h) - np.maximum(ey[:-1], y), 0, None) / mm_per_px
        ink[i0:i1, j0:j1] += np.outer(cy, cx)
    return np.clip(np.rint(255 * (1 - ink)), 0, 255).astype(np.uint8)


def _raster(lay, mm_per_px):
    return _raster_rects(lay.squares, lay.page_mm, mm_per_px)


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


# ---- ChArUco and AprilGrid -----------------------------------------------------------

def _truth_px(lay, board, mm_per_px):
    """(N, 2) pixels where corner k of the board must be, from the board's geometry alone."""
    mm = np.asarray(lay.board_origin_mm) + 1000 * lay.target.to_page(board_points(board)[:, :2])
    return mm / mm_per_px - 0.5


def _pdf_rects_mm(data, page_mm):
    """The PDF's filled rectangles (its drawing), pt with y up -> (x, y, w, h) mm with y down."""
    H = page_mm[1]
    return [(x / PT_PER_MM, H - (y + h) / PT_PER_MM, w / PT_PER_MM, h / PT_PER_MM)
            for x, y, w, h in _pdf_filled_rects(data)]


def _board_rects(source, board, tmp_path):
    """(layout, black rectangles mm of the target) read back from the written SVG or PDF of
    `board` on its chosen paper."""
    lay = P.layout(board)
    paths = P.write_pattern(board, None, tmp_path / "t.pdf")
    W, H = lay.page_mm
    if source == "svg":
        root, rects = _svg_squares(paths[1].read_text())
        # one user unit is one millimetre: the page in mm and a viewBox of the same numbers
        assert (root.get("width"), root.get("height")) == (f"{W:g}mm", f"{H:g}mm")
        assert [float(v) for v in root.get("viewBox").split()] == [0, 0, W, H]
        return lay, rects
    data = paths[0].read_bytes()
    box = [float(v) for v in re.search(rb"/MediaBox\s*\[\s*([^\]]*)\]", data).group(1).split()]
    np.testing.assert_allclose(box, [0, 0, W * PT_PER_MM, H * PT_PER_MM], atol=1e-6)
    # the PDF also fills the page (white) and the scale bar's segments: keep what lies in the target
    x0, y0 = lay.board_origin_mm
    tw, th = (v * 1000 for v in lay.target.size_m)
    e = 1e-3  # mm; the PDF's coordinates are points to 6 decimals
    return lay, [r for r in _pdf_rects_mm(data, lay.page_mm)
                 if x0 - e <= r[0] and r[0] + r[2] <= x0 + tw + e and y0 - e <= r[1] and r[1] + r[3] <= y0 + th + e]


# 0.25 mm per pixel: a 30 mm square is 120 px and a 5x5 marker's cell 12.6 px, so the raster
# is clean; a scale error of 0.1 % moves a corner 300 mm from the origin by 1.2 px
K_MM = 0.25


@pytest.mark.slow
@pytest.mark.parametrize("source", ["svg", "pdf"])
def test_charuco_file_is_detected_where_the_layout_says(source, tmp_path):
    board = _charuco(0.030, 0.022)
    lay, rects = _board_rects(source, board, tmp_path)
    assert lay.paper == "A3"  # 330x240 mm + 15 mm margin and the legend: not A4, does fit A3
    assert len(rects) == len(lay.squares)
    img = _raster_rects(rects, lay.page_mm, K_MM)
    det = cv2.aruco.CharucoDetector(opencv_charuco_board(board))
    cc, ci, mc, mi = det.detectBoard(img)
    n_markers = (board.squares[0] * board.squares[1]) // 2
    assert sorted(mi.ravel()) == list(range(n_markers))  # every marker, each once
    assert ci is not None and sorted(ci.ravel()) == list(range(board.n_corners))
    # noiseless exact-area raster: OpenCV's interpolated and refined corners land within 1e-12 px
    # of the truth (measured); 0.05 px leaves room for other OpenCV versions, while a 0.1 %
    # scale error puts the far corners 1.1 px off (measured), a wrong offset or id pixels off
    err = np.abs(cc.reshape(-1, 2) - _truth_px(lay, board, K_MM)[ci.ravel()])
    assert err.max() < 0.05, err.max()


@pytest.mark.parametrize("source", ["svg", "pdf"])
def test_aprilgrid_file_is_detected_where_the_layout_says(source, tmp_path):
    board = _aprilgrid(0.040, (4, 3))
    lay, rects = _board_rects(source, board, tmp_path)
    # 220 x 168 mm and a 12 mm gap of white: A4 only landscape, with the legend up the side
    assert (lay.paper, lay.orientation, lay.legend_side) == ("A4", "landscape", "side")
    assert len(rects) == len(lay.squares)
    img = _raster_rects(rects, lay.page_mm, K_MM)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11), params)
    corners, ids, _ = det.detectMarkers(img)
    tx, ty = board.tags
    assert sorted(ids.ravel()) == list(range(tx * ty))
    truth = _truth_px(lay, board, K_MM)
    worst = 0.0
    for c, i in zip(corners, ids.ravel()):
        r0, c0 = 2 * (i // tx), 2 * (i % tx)  # Kalibr: tag 0 bottom-left, ids along a row, then up
        ll, lr, ul, ur = (truth[(r0 + dr) * board.cols + c0 + dc] for dr, dc in ((0, 0), (0, 1), (1, 0), (1, 1)))
        worst = max(worst, np.abs(c.reshape(4, 2) - np.array([ul, ur, lr, ll])).max())
    # sub-pixel refined on a noiseless raster: 0.011 px from the truth (measured); a 0.1 % scale
    # error puts the far tags' corners 0.9 px off (measured), a wrong id or order a tag (160 px)
    assert worst < 0.05, worst


@pytest.mark.parametrize("board", [Board(7, 5, 0.025), Board(9, 6, 0.030), Board(4, 3, 0.010)],
                         ids=lambda b: b.spec())
def test_the_checkerboards_quiet_zone_is_enough_on_a_dark_table(board):
    # the sheet cut at the quiet zone's edge and laid on black: OpenCV still closes the outer
    # squares' quads; cut at the squares, it does not (so the margin is what makes it work).
    # ChArUco and AprilGrid are found on a clean raster even with no margin (measured), so
    # their smaller quiet zones guard real prints and backgrounds, which no raster here tests.
    from calibkit.targets import rasterize, target_layout
    px_per_m = 4000.0  # a 10 mm square is 40 px
    for margin, found in ((P.quiet_zone_m(board), True), (0.0, False)):
        img = np.pad(rasterize(target_layout(board), px_per_m, margin), 40, constant_values=0)
        assert cv2.findChessboardCorners(img, board.pattern_size)[0] == found, margin


def test_merge_rects_keeps_the_union(tmp_path):
    rng = np.random.default_rng(1234)
    cells = rng.random((40, 30)) < 0.5
    r, c = np.nonzero(cells)
    h = 0.37  # a cell side that is not a power of two: edges shared as computed, x0 + k * h
    rects = np.stack([10 + c * h, 5 + r * h, 10 + (c + 1) * h, 5 + (r + 1) * h], axis=1)
    merged = P.merge_rects(rects)
    assert len(merged) < len(rects) / 2
    # the same area (no overlap was made) and the same pixels
    area = lambda a: ((a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])).sum()  # noqa: E731
    assert area(merged) == pytest.approx(area(rects), rel=1e-12)
    as_xywh = lambda a: [(x0, y0, x1 - x0, y1 - y0) for x0, y0, x1, y1 in a]  # noqa: E731
    np.testing.assert_array_equal(_raster_rects(as_xywh(merged), (30, 25), 0.37 / 4),
                                  _raster_rects(as_xywh(rects), (30, 25), 0.37 / 4))
    # squares touching at a corner only (a checkerboard) stay apart
    cb = np.array([[0, 0, 1, 1], [1, 1, 2, 2.0]])
    assert len(P.merge_rects(cb)) == 2


@pytest.mark.parametrize("board", [_charuco(0.030, 0.022), _aprilgrid(0.088)], ids=["charuco", "aprilgrid"])
def test_files_stay_small(board, tmp_path):
    from calibkit.targets import target_layout
    lay = P.layout(board)
    cells = len(target_layout(board).rects)
    # a 5x5 marker's black cells are mostly in runs: well under half as many rectangles
    assert len(lay.squares) < 0.45 * cells
    paths = P.write_pattern(board, None, tmp_path / "t.pdf")
    svg, pdf = (p.stat().st_size for p in paths[:2])
    # an SVG <rect> line is under 64 bytes; the legend and header about 4 kB. The PDF: the
    # embedded font subset (about 20 kB) and a compressed path per rectangle (under 40 bytes)
    assert svg < 64 * len(lay.squares) + 6000, svg
    assert pdf < 40 * len(lay.squares) + 25000, pdf


# boards, the paper each must get; each is checked against the geometry, below
CHOSEN = [(Board(3, 2, 0.010), "A5"), (Board(7, 5, 0.025), "A4"), (Board(9, 6, 0.030), "A3"),
          (Board(9, 7, 0.030), "A2"), (Board(9, 6, 0.040), "A2"), (_charuco(0.030, 0.022), "A3"),
          (_charuco(0.060, 0.045, (8, 6)), "A2"), (_aprilgrid(0.040, (4, 3)), "A4"), (_aprilgrid(0.088), "A0")]


def _needed_mm(board):
    """Independently of the layout code: the smallest (W, H) of paper for each arrangement, as
    sums of what lies across it: margin, target, quiet zone, legend, printer margin."""
    from calibkit.targets import target_layout
    tw, th = (v * 1000 for v in target_layout(board).size_m)
    q, pm, L = P.quiet_zone_m(board) * 1000, P.PRINTER_MARGIN_MM, P.LEGEND_MM
    a, length = max(q, pm), P._legend_length(board) + 2 * pm
    return [(max(tw + 2 * a, length), a + th + q + L + pm),  # legend below
            (a + tw + q + L + pm, max(th + 2 * a, length))]  # legend up the right side


@pytest.mark.parametrize("board, want", CHOSEN, ids=[b.spec() for b, _ in CHOSEN])
def test_the_chosen_paper_is_the_smallest_that_fits(board, want):
    lay = P.layout(board)
    assert lay.paper == want == P.choose_paper(board)
    assert_printable(lay, board)

    def fits(name):
        w, h = (v * 1000 for v in P.PAPER[name])
        return any((W <= pw + 1e-9 and H <= ph + 1e-9) for W, H in _needed_mm(board)
                   for pw, ph in ((w, h), (h, w)))
    i = P.ISO_A.index(want)
    assert fits(want) and not any(fits(p) for p in P.ISO_A[:i])
    for smaller in P.ISO_A[:i]:
        with pytest.raises(CalibkitError, match="does not fit"):
            P.layout(board, smaller)


def test_the_issue_board_gets_a_paper_instead_of_a_refusal(tmp_path, capsys):
    # "Today a 9x7 board of 30 mm squares is refused on A4 and the user must guess a size"
    out = tmp_path / "b.pdf"
    assert main(["pattern", "--board", "9x7", "--square", "30mm", "-o", str(out)]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert "on A2 portrait (420x594 mm) (the smallest ISO paper that holds it)" in line
    root = ET.fromstring((tmp_path / "b.svg").read_text())
    assert (root.get("width"), root.get("height")) == ("420mm", "594mm")
    # an explicit paper keeps today's answer: refused, with the square that would fit
    assert main(["pattern", "--board", "9x7", "--square", "30mm", "--paper", "A4", "-o", str(out)]) == 2
    assert "does not fit A4" in capsys.readouterr().err


@pytest.mark.parametrize("args, board", [
    (["--board", "charuco:11x8", "--square", "30mm", "--marker", "22mm", "--dict", "5x5_100"],
     _charuco(0.030, 0.022)),
    (["--board", "charuco:5x4", "--square", "4cm", "--marker", "28mm", "--dict", "DICT_4X4_50"],
     _charuco(0.040, 0.028, (5, 4), "4x4_50")),
    (["--board", "aprilgrid:6x6", "--tag", "88mm", "--spacing", "0.3", "--dict", "36h11"], _aprilgrid(0.088)),
    (["--board", "aprilgrid:4x3", "--square", "40mm", "--dict", "tag25h9"], _aprilgrid(0.040, (4, 3), 0.3, "25h9")),
    (["--board", "9x6", "--square", "32.5mm"], Board(9, 6, 0.0325)),
    (["--board", "checkerboard:9x6", "--square", "32.5mm"], Board(9, 6, 0.0325))])
def test_cmd_session_toml_reads_back_as_the_same_board(args, board, tmp_path, capsys):
    out = tmp_path / "p.pdf"
    assert main(["pattern", *args, "-o", str(out)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.pdf", "p.session.toml", "p.svg"]
    text = (tmp_path / "p.session.toml").read_text()
    assert board_from_toml(tomllib.loads(text)["board"], "p.session.toml") == board
    # and with an image folder it is a session calibkit reads
    from calibkit.session_folder import read_session
    sess = tmp_path / "sess"
    (sess / "images").mkdir(parents=True)
    (sess / "images" / "a.png").write_bytes(b"")
    (sess / "session.toml").write_text(text)
    assert read_session(sess).board == board
    # the legend states the spec
    legend = " ".join(t.text for t in ET.fromstring((tmp_path / "p.svg").read_text()).iter(f"{SVG}text"))
    assert P.spec_text(board) in legend and "100 mm" in legend
    lay = P.layout(board)
    first = capsys.readouterr().out.splitlines()[0]
    assert f" on {lay.paper} {lay.orientation} " in first and "(the smallest ISO paper that holds it)" in first


@pytest.mark.parametrize("args, words", [
    (["--board", "charuco:11x8", "--square", "30mm", "--marker", "30mm"], ["marker", "below the square"]),
    (["--board", "charuco:11x8", "--square", "30mm", "--marker", "22mm", "--dict", "5x5_99"], ["dictionary", "5x5_99"]),
    (["--board", "charuco:12x10", "--square", "20mm", "--marker", "15mm", "--dict", "4x4_50"],
     ["60 markers", "4x4_50"]),
    (["--board", "aprilgrid:6x6", "--tag", "30mm", "--dict", "16h5"], ["36", "16h5"]),
    (["--board", "aprilgrid:6x6", "--tag", "30mm", "--dict", "48h12"], ["48h12"]),
    (["--board", "charuco:11x8", "--square", "30mm"], ["--marker"]),
    (["--board", "9x6", "--square", "30mm", "--marker", "20mm"], ["--marker", "charuco"]),
    (["--board", "aprilgrid:6x6", "--tag", "88mm", "--spacing", "26mm"], ["--spacing", "ratio"]),
    (["--board", "aprilgrid:6x6"], ["--tag"]),
    (["--board", "charuco:11", "--square", "30mm", "--marker", "22mm"], ["COLSxROWS", "squares"]),
    (["--board", "hexgrid:5x5", "--square", "30mm"], ["hexgrid"]),
    (["--board", "charuco:11x8", "--square", "30 furlongs", "--marker", "22mm"], ["30 furlongs"]),
    (["--board", "charuco:11x8", "--square", "300mm", "--marker", "220mm"], ["does not fit A0", "largest square"]),
    (["--board", "aprilgrid:10x10", "--tag", "88mm"], ["does not fit A0", "largest tag"]),
    (["--board", "charuco:11x8", "--square", "30mm", "--marker", "22mm", "--paper", "A4"],
     ["does not fit A4", "largest square"])])
def test_cmd_bad_input_is_one_line_and_nothing_written(args, words, tmp_path, capsys):
    (tmp_path / "p.pdf").write_bytes(b"old")  # an earlier pattern stays as it was
    assert main(["pattern", *args, "-o", str(tmp_path / "p.pdf")]) == 2
    got = capsys.readouterr()
    lines = got.err.strip().splitlines()
    assert got.out == "" and len(lines) == 1 and lines[0].startswith("calibkit: error: "), got.err
    for w in words:
        assert w in lines[0], lines[0]
    assert [p.name for p in tmp_path.iterdir()] == ["p.pdf"] and (tmp_path / "p.pdf").read_bytes() == b"old"


@pytest.mark.parametrize("board", [_charuco(0.300, 0.220), _aprilgrid(0.088, (10, 10)), Board(30, 20, 0.05)],
                         ids=["charuco", "aprilgrid", "checkerboard"])
def test_beyond_a0_names_the_largest_square_that_fits_a0(board):
    with pytest.raises(CalibkitError) as e:
        P.layout(board)
    msg = str(e.value)
    assert "\n" not in msg and "does not fit A0" in msg
    big = P.largest_square_m(board, "A0")
    assert f"that fits is {big * 1000:.1f} mm" in msg
    # the size it names does fit A0, and 0.1 mm more does not
    P.layout(P._with_square(board, big), "A0")
    with pytest.raises(CalibkitError):
        P.layout(P._with_square(board, big + 0.0001), "A0")


@pytest.mark.parametrize("text, kind, size", [("9x6", "checkerboard", (9, 6)), ("charuco:11x8", "charuco", (11, 8)),
                                              ("AprilGrid:6x5", "aprilgrid", (6, 5)),
                                              ("checkerboard:7x5", "checkerboard", (7, 5))])
def test_parse_board_spec(text, kind, size):
    assert B.parse_board_spec(text) == (kind, size)


@pytest.mark.parametrize("board", [
    Board(8, 6, 0.0325),
    make_board("charuco", (11, 8), 0.03, 0.022, "DICT_5X5_100"),
    make_board("aprilgrid", (6, 6), 0.04, dictionary="tag36h11", spacing_ratio=0.25),
])
def test_board_spec_has_an_inverse(board):
    """Board.spec() is read back to the same Board for every kind (a model file's provenance names its board)."""
    assert B.board_from_spec(board.spec()) == board


@pytest.mark.parametrize("text", ["8x6", "8x6@", "charuco:11x8@0.03m", "aprilgrid:6x6@0.04m/x/36h11", "5@0.03m"])
def test_board_spec_refuses_what_is_not_one(text):
    with pytest.raises(CalibkitError):
        B.board_from_spec(text)
