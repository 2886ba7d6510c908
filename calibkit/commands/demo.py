"""calibkit demo: every stage end to end from a rendered lens, one HTML page."""


def register(sub):
    dm = sub.add_parser("demo", help="end to end: render a lens's session, calibrate, cross-check, report, "
                                     "render a ceiling sequence, laser + ceiling + SLAM with the calibrated model")
    dm.add_argument("--out", default="reports/demo", metavar="DIR")
    dm.add_argument("--seed", type=int, default=0)
    dm.add_argument("--overwrite", action="store_true", help="replace DIR even if it holds something else")
    dm.set_defaults(run=run)


def run(a):
    from ..demo import cmd_demo
    return cmd_demo(a.out, seed=a.seed, overwrite=a.overwrite)
