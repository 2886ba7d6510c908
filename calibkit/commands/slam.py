"""calibkit slam experiment | run SEQUENCE: ceilmark SLAM, simulated or over photos."""


def register(sub):
    sl = sub.add_parser("slam", help="ceilmark SLAM: the seed's experiment, or a run over an image sequence")
    sls = sl.add_subparsers(dest="what", required=True, metavar="WHAT")
    se = sls.add_parser("experiment", help="the seed's experiment, simulated: odometry vs SLAM, EKF vs UKF")
    se.add_argument("--runs", type=int, default=15)
    se.add_argument("--filter", choices=["ekf", "ukf"], action="append", help="(repeatable; default both)")
    se.add_argument("--landmarks", type=int, choices=[1, 3, 4], action="append", help="(repeatable; default 1, 3, 4)")
    se.add_argument("--seed", type=int, default=0)
    se.add_argument("--report", metavar="DIR")
    se.add_argument("--json", action="store_true")
    se.set_defaults(run=run_experiment)
    sn = sls.add_parser("run", help="laser + ceiling + SLAM over a sequence folder")
    sn.add_argument("sequence")
    sn.add_argument("--model", help="lens model (default: the one sequence.toml names)")
    sn.add_argument("--filter", choices=["ekf", "ukf"], default="ekf")
    sn.add_argument("--report", metavar="DIR")
    sn.add_argument("--json", action="store_true")
    sn.set_defaults(run=run_sequence)


def run_experiment(a):
    from ..slam.experiment import cmd_slam_experiment
    return cmd_slam_experiment(runs=a.runs, filters=tuple(a.filter or ("ekf", "ukf")),
                               landmarks=tuple(a.landmarks or (1, 3, 4)), as_json=a.json, report_dir=a.report,
                               seed=a.seed)


def run_sequence(a):
    from ..slam.run import cmd_slam_run
    return cmd_slam_run(a.sequence, a.model, filter=a.filter, as_json=a.json, report_dir=a.report)
