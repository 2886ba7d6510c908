"""calibkit crosscheck SESSION: OpenCV's and mrcal's models on the same corners, compared."""


def register(sub):
    x = sub.add_parser("crosscheck", help="fit OpenCV's and mrcal's models to the same corners and compare")
    x.add_argument("session")
    x.add_argument("--model", help="compare this model file too (calibkit JSON or calib_results.txt)")
    x.add_argument("--report", metavar="DIR", help="also write the HTML report there")
    x.add_argument("--order", type=int, default=4, choices=range(2, 7), metavar="N")
    x.add_argument("--cross-validate", metavar="halves|SESSION_B",
                   help="instead of the peer fits: calibrate two random halves (or a second session) and difference them")
    x.add_argument("--seed", type=int, default=0, help="seed of the random halves")
    x.add_argument("--json", action="store_true")
    x.set_defaults(run=run)


def run(a):
    from ..crosscheck import cmd_crosscheck
    return cmd_crosscheck(a.session, model=a.model, report_dir=a.report, as_json=a.json, order=a.order,
                          cross_validate_with=a.cross_validate, seed=a.seed)
