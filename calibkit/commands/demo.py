"""calibkit demo: every stage end to end from a rendered lens, one HTML page."""

from .common import check_output, check_replace, eprint


def register(sub):
    dm = sub.add_parser("demo", help="end to end: render a lens's session, calibrate, cross-check, report, "
                                     "render a ceiling sequence, laser + ceiling + SLAM with the calibrated model")
    dm.add_argument("--out", default="reports/demo", metavar="DIR")
    dm.add_argument("--seed", type=int, default=0)
    dm.add_argument("--overwrite", action="store_true", help="replace DIR even if it holds something else")
    dm.set_defaults(run=run)


def run(a):
    """Run the demo; print each stage's figures against the truth."""
    from pathlib import Path
    from ..demo import DEMO_MARK, run_demo
    check_output(a.out, kind="dir", flag="--out")
    check_replace(a.out, a.overwrite, mark=DEMO_MARK)
    s = run_demo(a.out, seed=a.seed, overwrite=a.overwrite, log=lambda msg: eprint(f"calibkit demo: {msg}"))
    c, st = s["calibration"], s["stages"]
    print(f"calibration: RMS {c['rms_px']:.3f} px on {c['images_used']}/{c['images_total']} views; calibrated vs "
          f"true lens RMS {c['vs_truth_rms_px']:.3f} px, worst {c['vs_truth_worst_px']:.3f} px")
    lh, ce = st["laser_height_error_cm"], st["corner_error_cm"]
    if lh["n"]:
        print(f"laser: {lh['n']} heights, error mean {lh['mean']:+.2f} cm, worst {lh['worst']:.2f} cm")
    if ce["n"]:
        print(f"ceiling: {ce['n']} corners, error mean {ce['mean']:.2f} cm, worst {ce['worst']:.2f} cm")
    for p in st["photos_rejected"]:
        print(f"photo at step {p['step']} rejected: {p['reason']}")
    for f, er in s["slam"].items():
        if er:
            room = er.get("room")
            print(f"SLAM {f.upper()}: position RMSE {100 * er['position_rmse_m']:.1f} cm, heading RMSE "
                  f"{er['heading_rmse_deg']:.2f} deg, odometry alone {100 * er['odometry_position_rmse_m']:.1f} cm"
                  + (f"; room {room['width_m']:.3f} x {room['length_m']:.3f} m (true {room['true_width_m']:g} x "
                     f"{room['true_length_m']:g})" if room else ""))
    print(f"wrote {Path(a.out) / 'index.html'} ({s['seconds']['total_s']:.0f} s)")
    return 0
