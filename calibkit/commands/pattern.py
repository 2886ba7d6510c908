"""calibkit pattern --board 9x7 --square 30mm -o F.pdf: a printable board at 1:1."""


def register(sub):
    pt = sub.add_parser("pattern", help="a printable checkerboard at 1:1 scale (PDF, SVG, session.toml)")
    pt.add_argument("--board", required=True, metavar="COLSxROWS", help="inner corners, e.g. 9x7")
    pt.add_argument("--square", required=True, metavar="LENGTH", help="e.g. 30mm, 3cm, 0.03 (metres)")
    pt.add_argument("--paper", default="A4")
    pt.add_argument("-o", "--output", required=True, metavar="FILE.pdf")
    pt.set_defaults(run=run)


def run(a):
    from ..patterns import cmd_pattern
    return cmd_pattern(a.board, a.square, a.paper, a.output)
