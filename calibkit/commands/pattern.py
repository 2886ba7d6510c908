"""calibkit pattern --board 9x7|charuco:11x8|aprilgrid:6x6 ... -o F.pdf: a printable target at 1:1."""

from pathlib import Path


def register(sub):
    pt = sub.add_parser(
        "pattern", help="a printable checkerboard, ChArUco board or AprilGrid at 1:1 scale (PDF, SVG, session.toml)",
        description="Write NAME.pdf, NAME.svg (exact 1:1, with a 100 mm scale bar) and NAME.session.toml. "
                    "Without --paper, the smallest ISO paper (A5..A0) that holds the board is chosen.")
    pt.add_argument("--board", required=True, metavar="[KIND:]COLSxROWS",
                    help="9x7: checkerboard inner corners; charuco:11x8: ChArUco squares (as OpenCV counts "
                         "them); aprilgrid:6x6: AprilGrid tags")
    pt.add_argument("--square", metavar="LENGTH", help="square edge (AprilGrid: tag edge), e.g. 30mm, 3cm, 0.03 (m)")
    pt.add_argument("--tag", metavar="LENGTH", help="AprilGrid tag edge (Kalibr's tagSize), e.g. 88mm")
    pt.add_argument("--marker", metavar="LENGTH", help="ChArUco marker edge, below the square's, e.g. 22mm")
    pt.add_argument("--dict", dest="dictionary", metavar="NAME",
                    help="ChArUco: ArUco dictionary (default 5x5_100); AprilGrid: AprilTag family (default 36h11)")
    pt.add_argument("--spacing", metavar="RATIO", help="AprilGrid gap between tags / tag edge (default 0.3)")
    pt.add_argument("--paper", default=None, help="A5..A0, Letter, Legal, Tabloid (default: the smallest ISO "
                                                  "A paper that holds the board)")
    pt.add_argument("-o", "--output", required=True, metavar="FILE.pdf")
    pt.set_defaults(run=run)


def run(a):
    """Two lines: the board, paper and files written; how to print it."""
    from ..errors import CalibkitError
    from ..patterns import make_pattern, pattern_paths, spec_text, written_by_pattern
    from .common import check_output
    check_output(a.output)
    # the three files are one output: each checked, and the two that -o does not name replace
    # only a file an earlier `calibkit pattern` wrote
    for p in pattern_paths(a.output):
        check_output(p)
        if p.exists() and p.name != Path(a.output).name and not written_by_pattern(p):
            raise CalibkitError(f"-o {a.output}: would replace {p}, which calibkit pattern did not write; "
                                "move it or choose another -o")
    r = make_pattern(a.board, a.square, a.paper, a.output, marker=a.marker, dictionary=a.dictionary,
                     spacing=a.spacing, tag=a.tag)
    board, lay = r["board"], r["layout"]
    W, H = lay.page_mm
    if board.kind == "checkerboard":  # today's line, unchanged
        what = f"{board.cols}x{board.rows} inner corners, {board.square_m * 1000:g} mm squares"
    else:
        what = spec_text(board)
    chosen = " (the smallest ISO paper that holds it)" if r["chosen"] else ""
    print(f"{what} on {r['paper']} {lay.orientation} ({W:g}x{H:g} mm){chosen}: "
          + ", ".join(str(p) for p in r["paths"]))
    print("print at 100% / actual size and check the 100 mm scale bar")
    return 0
