"""calibkit pattern --board 9x7 --square 30mm -o F.pdf: a printable board at 1:1."""


def register(sub):
    pt = sub.add_parser("pattern", help="a printable checkerboard at 1:1 scale (PDF, SVG, session.toml)")
    pt.add_argument("--board", required=True, metavar="COLSxROWS", help="inner corners, e.g. 9x7")
    pt.add_argument("--square", required=True, metavar="LENGTH", help="e.g. 30mm, 3cm, 0.03 (metres)")
    pt.add_argument("--paper", default="A4")
    pt.add_argument("-o", "--output", required=True, metavar="FILE.pdf")
    pt.set_defaults(run=run)


def run(a):
    """Two lines: the board, paper and files written; how to print it."""
    from ..patterns import make_pattern
    from .common import check_output
    check_output(a.output)
    r = make_pattern(a.board, a.square, a.paper, a.output)
    board, lay = r["board"], r["layout"]
    W, H = lay.page_mm
    print(f"{board.cols}x{board.rows} inner corners, {board.square_m * 1000:g} mm squares on {r['paper']} "
          f"{lay.orientation} ({W:g}x{H:g} mm): " + ", ".join(str(p) for p in r["paths"]))
    print("print at 100% / actual size and check the 100 mm scale bar")
    return 0
