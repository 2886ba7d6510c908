"""calibkit slam experiment | run SEQUENCE: ceilmark SLAM, simulated or over photos."""

from .common import check_output, eprint, metres


def register(sub):
    sl = sub.add_parser("slam", help="ceilmark SLAM: the 2017 thesis's experiment, or a run over an image sequence")
    sls = sl.add_subparsers(dest="what", required=True, metavar="WHAT")
    se = sls.add_parser("experiment", help="the 2017 thesis's experiment, simulated: odometry vs SLAM, EKF vs UKF",
                        description="The simulated SLAM experiment of A. González Isorna's 2017 thesis "
                                    "(Universidad de Sevilla): a tricycle's lap in a 4 m x 10 m room, its ceiling "
                                    "corners as landmarks, one false ceilmark; Monte Carlo over seeded runs.")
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
    sn.add_argument("--height", type=metres, metavar="LENGTH",
                    help="the ceiling's height above the camera, measured once (a tape, the laser): used for every "
                         "photo instead of the photos' laser heights")
    sn.add_argument("--sigma-height", type=metres, default=0.01, metavar="LENGTH",
                    help="1-sigma of --height (default 0.01 m: a tape measure over a room's ceiling)")
    sn.add_argument("--report", metavar="DIR")
    sn.add_argument("--json", action="store_true")
    from .batch import add_batch_args
    add_batch_args(sn, "auto", what="photos measured at once", scheduler=False)
    sn.set_defaults(run=run_sequence)


def run_experiment(a):
    """The table (or a JSON document), the report with --report; exit 1 if a false ceilmark entered a map."""
    import time
    from pathlib import Path
    from ..jsonable import dumps
    from ..slam.experiment import experiment_doc, false_in_map, format_table, run_experiment as run
    check_output(a.report, kind="dir", flag="--report")
    if a.report is not None:
        from ..slam.figures import check_report_target
        check_report_target(a.report)
    t0 = time.perf_counter()
    cases, settings = run(a.runs, tuple(a.filter or ("ekf", "ukf")), tuple(a.landmarks or (1, 3, 4)), a.seed,
                          progress=True)
    elapsed = time.perf_counter() - t0
    settings["elapsed_s"] = round(elapsed, 2)
    doc = experiment_doc(cases, settings)
    if a.report is not None:
        from ..slam.figures import write_report
        write_report(a.report, cases, settings, doc)
    if a.json:
        print(dumps(doc, indent=2), flush=True)
    else:
        print(format_table(cases, settings))
        print(f"time {elapsed:.1f} s" + (f"; report: {Path(a.report) / 'index.html'}" if a.report else ""))
    bad = false_in_map(cases, settings["runs"])
    if bad:
        eprint(f"the false ceilmark entered the map in: {', '.join(bad)}")
        return 1
    return 0


def run_sequence(a):
    """Exit 0 with a map, 1 when no photo gave a landmark (the path is still dead reckoning)."""
    import math
    from ..lens.files import load_model
    from ..slam.run import model_path_for, run_sequence as run, to_doc, write_run_report
    from ..slam.sequence import read_sequence
    from .common import print_json
    check_output(a.report, inputs=(a.sequence,), kind="dir", flag="--report")
    if a.report:
        from ..slam.run import check_run_report_target
        check_run_report_target(a.report)
    seq = read_sequence(a.sequence)
    model_path = model_path_for(seq, a.model)
    model = load_model(model_path)
    height = None if a.height is None else (a.height, a.sigma_height)
    result = run(seq, model, filter=a.filter, progress=not (a.json or a.quiet), workers=a.workers, pool=a.pool,
                 height=height)
    doc = to_doc(result, seq, model_path)
    for w in doc["warnings"]:
        eprint(f"calibkit: warning: {w}")
    if a.report:
        page = write_run_report(a.report, result, seq, doc)
        if not a.json:
            eprint(f"calibkit: report {page}")
    if a.json:
        print_json(doc)
        return 0 if doc["map"] else 1
    h = doc["ceiling_height_m"]
    print(f"{seq.path}: {doc['steps']} steps, {doc['photos_used']}/{doc['photos_total']} photos used, "
          f"{len(doc['map'])} landmarks, ceiling {'?' if h is None else f'{h:.3f}'} m, {doc['seconds']:.1f} s")
    for p in doc["photos_rejected"]:
        print(f"  photo at step {p['step']} ({p['image']}) not used: {p['reason']}")
    for m in doc["map"]:
        print(f"  landmark {m['id']}: ({m['xy_m'][0]:.3f}, {m['xy_m'][1]:.3f}) m "
              f"+- {100 * math.sqrt(m['cov_m2'][0][0] + m['cov_m2'][1][1]):.1f} cm")
    if doc["room_from_map"]:
        print(f"  room from the map: {doc['room_from_map']['width_m']:.3f} x {doc['room_from_map']['length_m']:.3f} m")
    er = doc.get("errors")
    if er:
        print(f"  against the truth: position RMSE {100 * er['position_rmse_m']:.1f} cm (odometry alone "
              f"{100 * er['odometry_position_rmse_m']:.1f} cm), heading RMSE {er['heading_rmse_deg']:.2f} deg, "
              f"ANEES {er['anees']:.2f}" + (f", room error {100 * er['room']['width_error_m']:+.1f} / "
                                             f"{100 * er['room']['length_error_m']:+.1f} cm" if er.get("room") else ""))
    return 0 if doc["map"] else 1
