"""calibkit report SESSION|MODEL --out DIR: the HTML report."""


def register(sub):
    r = sub.add_parser("report", help="write an HTML report (plots, tables) for a session or a model")
    r.add_argument("target", help="session folder or model file")
    r.add_argument("--out", required=True, metavar="DIR")
    r.add_argument("--no-crosscheck", action="store_true", help="skip the OpenCV/mrcal fits")
    r.set_defaults(run=run)


def run(a):
    from ..report import cmd_report
    return cmd_report(a.target, a.out, crosscheck=not a.no_crosscheck)
