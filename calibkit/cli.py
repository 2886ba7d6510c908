"""calibkit: fisheye calibration with Scaramuzza's OCam model, and what consumes it.

  calibkit detect SESSION                 find the checkerboard corners (cached)
  calibkit calibrate SESSION [-o MODEL]   calibrate the OCam model, print the error table
  calibkit crosscheck SESSION             fit OpenCV's and mrcal's models to the same corners, compare
  calibkit report SESSION|MODEL --out D   an HTML report with plots
  calibkit export MODEL --to T -o FILE    to calibkit, ocamcalib, mrcal or opencv-fisheye
  calibkit undistort IMAGE --model M      reproject a fisheye image (perspective, cylindrical, ...)
  calibkit pattern --board 9x7 --square 30mm -o F.pdf   a printable checkerboard
  calibkit laser IMAGE --model M          ceiling height from the laser dot
  calibkit ceiling IMAGE --model M --height H   ceiling corners, room size, camera in the room
  calibkit info MODEL                     print a model file (calibkit JSON or calib_results.txt)
  calibkit synth session OUT              render a synthetic checkerboard session with ground truth
  calibkit synth room OUT                 render rooms seen by an upward fisheye, with ground truth
  calibkit synth sequence OUT             render a SLAM sequence (odometry, photos, truth)
  calibkit slam experiment                the seed's EKF/UKF SLAM experiment, simulated, Monte Carlo
  calibkit slam run SEQUENCE --model M    laser + ceiling + SLAM over an image sequence
  calibkit demo [--out reports/demo]      everything end to end from a rendered lens, one HTML page

Every command that writes does so atomically; bad input gives one line on
stderr and exit status 2. `calibkit COMMAND --help` for the options.
"""

import argparse
import json
import os
import sys


def _parser():
    p = argparse.ArgumentParser(prog="calibkit", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def session_args(sp):
        sp.add_argument("session", help="session folder: images/ and session.toml")
        sp.add_argument("--board", metavar="COLSxROWS", help="inner corners, overrides session.toml (e.g. 8x6)")
        sp.add_argument("--square", type=float, metavar="METRES", help="square edge, metres, overrides session.toml")
        sp.add_argument("--no-cache", action="store_true", help="detect again, ignoring the corner cache")
        sp.add_argument("--json", action="store_true", help="one JSON object on stdout")

    d = sub.add_parser("detect", help="detect checkerboard corners in a session")
    session_args(d)

    c = sub.add_parser("calibrate", help="calibrate the OCam model from a session")
    session_args(c)
    c.add_argument("--order", type=int, default=4, choices=range(2, 7), metavar="N",
                   help="polynomial order, 2..6 (default 4)")
    c.add_argument("--no-warp", action="store_true", help="do not estimate the board's out-of-plane bow")
    c.add_argument("--no-robust", action="store_true", help="plain least squares, no outlier rejection")
    c.add_argument("-o", "--output", metavar="MODEL.json",
                   help="model file to write (default: ./<session name>.model.json)")
    c.add_argument("--ocamcalib", metavar="FILE", help="also write OCamCalib's calib_results.txt")

    x = sub.add_parser("crosscheck", help="fit OpenCV's and mrcal's models to the same corners and compare")
    x.add_argument("session")
    x.add_argument("--model", help="compare this model file too (calibkit JSON or calib_results.txt)")
    x.add_argument("--report", metavar="DIR", help="also write the HTML report there")
    x.add_argument("--order", type=int, default=4, choices=range(2, 7), metavar="N")
    x.add_argument("--cross-validate", metavar="halves|SESSION_B",
                   help="instead of the peer fits: calibrate two random halves (or a second session) and difference them")
    x.add_argument("--seed", type=int, default=0, help="seed of the random halves")
    x.add_argument("--json", action="store_true")

    r = sub.add_parser("report", help="write an HTML report (plots, tables) for a session or a model")
    r.add_argument("target", help="session folder or model file")
    r.add_argument("--out", required=True, metavar="DIR")
    r.add_argument("--no-crosscheck", action="store_true", help="skip the OpenCV/mrcal fits")

    e = sub.add_parser("export", help="write a model for another tool")
    e.add_argument("model")
    e.add_argument("--to", required=True, choices=["calibkit", "ocamcalib", "mrcal", "opencv-fisheye"])
    e.add_argument("-o", "--output", required=True, metavar="FILE")
    e.add_argument("--fov", type=float, metavar="DEG", help="the field of view the export must hold over")
    e.add_argument("--json", action="store_true")

    u = sub.add_parser("undistort", help="reproject a fisheye image through the model")
    u.add_argument("image")
    u.add_argument("--model", required=True)
    u.add_argument("--to", default="perspective", choices=["perspective", "cylindrical", "equirectangular"])
    u.add_argument("--fov", type=float, metavar="DEG", help="horizontal field of view of the output")
    u.add_argument("--size", metavar="WxH", help="output size (default: the input's)")
    u.add_argument("-o", "--output", required=True, metavar="OUT")

    pt = sub.add_parser("pattern", help="a printable checkerboard at 1:1 scale (PDF, SVG, session.toml)")
    pt.add_argument("--board", required=True, metavar="COLSxROWS", help="inner corners, e.g. 9x7")
    pt.add_argument("--square", required=True, metavar="LENGTH", help="e.g. 30mm, 3cm, 0.03 (metres)")
    pt.add_argument("--paper", default="A4")
    pt.add_argument("-o", "--output", required=True, metavar="FILE.pdf")

    la = sub.add_parser("laser", help="ceiling height from the laser dot (or: laser calibrate SHOTS ...)",
                        description="calibkit laser IMAGE --model M [--baseline 0.22]: ceiling height from the "
                        "laser dot.  calibkit laser calibrate (SHOTS.csv | IMAGE=HEIGHT ...) --model M "
                        "--baseline 0.22 -o RIG.json: fit the laser's direction from shots at known heights.")
    la.add_argument("args", nargs="+", metavar="IMAGE | calibrate SHOTS")
    la.add_argument("--model", required=True)
    la.add_argument("--baseline", type=float, default=0.22, metavar="METRES")
    la.add_argument("--tilt", type=float, default=0.0, metavar="DEG", help="the laser's known tilt")
    la.add_argument("--rig", metavar="RIG.json", help="a rig from `calibkit laser calibrate` (replaces --tilt)")
    la.add_argument("--band", type=float, metavar="PX", help="search this far either side of the laser's curve")
    la.add_argument("--fit", default="direction", choices=["direction", "tilt", "line"], help="(calibrate)")
    la.add_argument("-o", "--output", metavar="RIG.json", help="(calibrate) where to write the rig")
    la.add_argument("--json", action="store_true")

    ce = sub.add_parser("ceiling", help="ceiling corners (ceilmarks) from an upward-looking fisheye image")
    ce.add_argument("image")
    ce.add_argument("--model", required=True)
    hb = ce.add_mutually_exclusive_group(required=True)
    hb.add_argument("--height", type=float, metavar="METRES", help="ceiling height above the camera")
    hb.add_argument("--baseline", type=float, metavar="METRES", help="measure the height with the laser dot")
    ce.add_argument("--sigma-height", type=float, default=0.0, metavar="METRES", help="1-sigma of --height")
    ce.add_argument("--debug-image", metavar="OUT.png")
    ce.add_argument("--json", action="store_true")

    i = sub.add_parser("info", help="print a model file")
    i.add_argument("model")
    i.add_argument("--json", action="store_true")

    s = sub.add_parser("synth", help="render synthetic data with ground truth")
    ss = s.add_subparsers(dest="what", required=True, metavar="WHAT")
    sp = ss.add_parser("session", help="a checkerboard session rendered through a known model")
    sp.add_argument("out", help="folder to create")
    sp.add_argument("--model", help="true model (default: calibkit's built-in 190-degree fisheye)")
    sp.add_argument("--views", type=int, default=15)
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--board", default="9x6", metavar="COLSxROWS")
    sp.add_argument("--square", type=float, default=0.04, metavar="METRES")
    sp.add_argument("--noise", type=float, default=2.0, help="Gaussian noise sigma, grey levels")
    sp.add_argument("--blur", type=float, default=0.7, help="Gaussian blur sigma, px")
    sp.add_argument("--overwrite", action="store_true")
    sr = ss.add_parser("room", help="an upward-looking fisheye's views of rooms, with laser dot and truth")
    sr.add_argument("out", help="folder to create")
    sr.add_argument("--model", help="camera model (default: calibkit's 170-degree upward fisheye)")
    sr.add_argument("--n", type=int, default=12, help="number of images")
    sr.add_argument("--seed", type=int, default=0)
    sr.add_argument("--overwrite", action="store_true")
    sq = ss.add_parser("sequence", help="a SLAM sequence: the seed's circle in the seed's room, with a table")
    sq.add_argument("out", help="folder to create")
    sq.add_argument("--model", help="camera model (default: calibkit's 170-degree upward fisheye)")
    sq.add_argument("--seed", type=int, default=0)
    sq.add_argument("--steps", type=int, default=150)
    sq.add_argument("--photo-every", type=int, default=10)
    sq.add_argument("--no-table", action="store_true", help="no table on the path")
    sq.add_argument("--overwrite", action="store_true")

    sl = sub.add_parser("slam", help="ceilmark SLAM: the seed's experiment, or a run over an image sequence")
    sls = sl.add_subparsers(dest="what", required=True, metavar="WHAT")
    se = sls.add_parser("experiment", help="the seed's experiment, simulated: odometry vs SLAM, EKF vs UKF")
    se.add_argument("--runs", type=int, default=15)
    se.add_argument("--filter", choices=["ekf", "ukf"], action="append", help="(repeatable; default both)")
    se.add_argument("--landmarks", type=int, choices=[1, 3, 4], action="append", help="(repeatable; default 1, 3, 4)")
    se.add_argument("--seed", type=int, default=0)
    se.add_argument("--report", metavar="DIR")
    se.add_argument("--json", action="store_true")
    sn = sls.add_parser("run", help="laser + ceiling + SLAM over a sequence folder")
    sn.add_argument("sequence")
    sn.add_argument("--model", help="lens model (default: the one sequence.toml names)")
    sn.add_argument("--filter", choices=["ekf", "ukf"], default="ekf")
    sn.add_argument("--report", metavar="DIR")
    sn.add_argument("--json", action="store_true")

    dm = sub.add_parser("demo", help="end to end: render a lens's session, calibrate, cross-check, report, "
                                     "render a ceiling sequence, laser + ceiling + SLAM with the calibrated model")
    dm.add_argument("--out", default="reports/demo", metavar="DIR")
    dm.add_argument("--seed", type=int, default=0)
    dm.add_argument("--overwrite", action="store_true", help="replace DIR even if it holds something else")
    return p


def _eprint(*a):
    print(*a, file=sys.stderr, flush=True)


def _board_args(a):
    from .boards import parse_board_size
    return (parse_board_size(a.board) if a.board else None), a.square


def cmd_detect(a):
    from .boards import read_session
    from .detect import detect_session
    s = read_session(a.session, *_board_args(a))
    res = detect_session(s, progress=not a.json, use_cache=not a.no_cache)
    found = sum(r.status == "found" for r in res)
    if a.json:
        print(json.dumps({"session": str(s.path), "board": s.board.spec(), "images_total": len(res),
                          "images_found": found,
                          "images": [{"image": r.image, "status": r.status, "detector": r.detector,
                                      "reason": r.reason} for r in res]}))
    else:
        for r in res:
            print(f"{r.image:32s} {r.status:11s} {r.detector or '':8s} {r.reason}")
        print(f"{found}/{len(res)} images show the {s.board.cols}x{s.board.rows} board")
    return 0 if found else 1


def _table(cal):
    rows = cal.per_image()
    w = max(len(r["image"]) for r in rows)
    out = [f"{'image':{w}s}  corners  mean px  std px  max px  outliers",
           *(f"{r['image']:{w}s}  {r['n']:7d}  {r['mean_px']:7.3f}  {r['std_px']:6.3f}  {r['max_px']:6.3f}  "
             f"{r['outliers']:8d}" for r in rows)]
    return "\n".join(out)


def cmd_calibrate(a):
    from pathlib import Path
    from .calibration.session import calibrate
    from .lens.files import save_model, save_ocamcalib
    board, square = _board_args(a)
    log = (lambda s: None) if a.json else (lambda s: _eprint(f"calibkit: {s}"))
    cal = calibrate(a.session, board=board, square_m=square, order=a.order, warp=not a.no_warp,
                    robust=not a.no_robust, progress=not a.json, use_cache=not a.no_cache, log=log)
    out = Path(a.output or f"{Path(a.session).resolve().name}.model.json")
    save_model(cal.model, out)
    if a.ocamcalib:
        save_ocamcalib(cal.model, a.ocamcalib)
    st = cal.stats()
    m = cal.model
    summary = {
        "rms_px": st["rms_px"], "rms_all_px": st["rms_all_px"], "mean_px": st["mean_px"], "median_px": st["median_px"], "max_px": st["max_px"],
        "rms_definition": "root mean square of the per-corner Euclidean error (mrcal's per-coordinate RMS "
                          "is smaller by sqrt(2))",
        "images_total": m.provenance["images_total"], "images_used": len(cal.images),
        "images_rejected": cal.rejected, "outliers": st["outliers"], "outlier_list": cal.outliers,
        "corners_used": st["corners_used"], "order": m.order, "lensmodel": m.lensmodel,
        "center": [float(v) for v in m.center], "params": dict(zip(m.params_info, map(float, m.params))),
        "params_stdev": dict(zip(m.params_info, map(float, m.stdev))),
        "board_warp_m": m.provenance.get("board_warp_m"), "fov_deg": m.fov_deg,
        "observed_fov_deg": m.provenance.get("observed_fov_deg"), "fast_path_error_px": m.fast_error_px,
        "sigma_px": cal.sigma_px, "iterations": cal.iterations,
        "per_image": cal.per_image(), "model_path": str(out.resolve()), "seconds": cal.seconds,
    }
    if a.json:
        print(json.dumps(summary))
        return 0
    print(_table(cal))
    print()
    print(f"RMS     {st['rms_px']:.3f} px  (root mean square of the per-corner Euclidean error;"
          f" mrcal's per-coordinate figure would be {st['rms_px'] / 2 ** 0.5:.3f})")
    print(f"median  {st['median_px']:.3f} px   mean {st['mean_px']:.3f} px   worst {st['max_px']:.3f} px")
    shown = 10
    print(f"outliers {st['outliers']} corner(s) of {st['corners_used'] + st['outliers']}"
          + (f"; RMS with them {st['rms_all_px']:.3f} px" if st["outliers"] else "")
          + "".join(f"\n  {o['image']} corner {o['corner']}: {o['reason']}" for o in cal.outliers[:shown])
          + (f"\n  ... and {len(cal.outliers) - shown} more (--json lists all)" if len(cal.outliers) > shown else ""))
    print(f"images  {len(cal.images)} used of {m.provenance['images_total']}"
          + "".join(f"\n  rejected {r['image']}: {r['reason']}" for r in cal.rejected))
    sd = dict(zip(m.params_info, m.stdev))
    print(f"centre  ({m.center[0]:.2f} +- {sd['cx']:.2f}, {m.center[1]:.2f} +- {sd['cy']:.2f}) px;"
          f" order {m.order}; field of view {m.fov_deg:.1f} deg to the image corners,"
          f" {summary['observed_fov_deg']:.1f} deg covered by corners")
    if summary["board_warp_m"] is not None:
        print(f"board   bow {1000 * summary['board_warp_m'][0]:.2f} mm x, {1000 * summary['board_warp_m'][1]:.2f} mm y")
    print(f"model   {out}  ({cal.seconds:.1f} s)")
    return 0


def cmd_info(a):
    from .lens.files import load_model, model_to_dict
    m = load_model(a.model)
    if a.json:
        print(json.dumps(model_to_dict(m)))
        return 0
    sd = m.stdev if m.stdev is not None else [float("nan")] * len(m.params)
    print(f"{m.lensmodel}  image {m.image_size[0]}x{m.image_size[1]}  field of view {m.fov_deg:.1f} deg"
          f"  fast-path error {m.fast_error_px:.2g} px")
    for name, v, s in zip(m.params_info, m.params, sd):
        print(f"  {name:3s} {v: .9g}" + ("" if s != s else f"  +- {s:.3g}"))
    for k in ("date", "command", "rms_px", "images_used", "outliers"):
        if k in m.provenance:
            print(f"  {k}: {m.provenance[k]}")
    return 0


def cmd_synth(a):
    if a.what == "sequence":
        from .synth.sequence import cmd_synth_sequence
        return cmd_synth_sequence(a.out, a.model, seed=a.seed, overwrite=a.overwrite, steps=a.steps,
                                  photo_every=a.photo_every, table=not a.no_table)
    if a.what == "room":
        from .synth.room import cmd_synth_room
        return cmd_synth_room(a.out, a.model, n=a.n, seed=a.seed, overwrite=a.overwrite)
    from .boards import Board, parse_board_size
    from .lens.files import load_model
    from .synth import default_true_model, render_session
    cols, rows = parse_board_size(a.board)
    model = load_model(a.model) if a.model else default_true_model()
    out = render_session(a.out, model, board=Board(cols, rows, a.square), views=a.views, seed=a.seed,
                         noise_sigma=a.noise, blur_px=a.blur, overwrite=a.overwrite)
    print(f"wrote {out}")
    return 0


def cmd_crosscheck(a):
    from .crosscheck import cmd_crosscheck as run
    return run(a.session, model=a.model, report_dir=a.report, as_json=a.json, order=a.order,
               cross_validate_with=a.cross_validate, seed=a.seed)


def cmd_report(a):
    from .report import cmd_report as run
    return run(a.target, a.out, crosscheck=not a.no_crosscheck)


def cmd_export(a):
    from .export import cmd_export as run
    return run(a.model, a.to, a.output, as_json=a.json, fov_deg=a.fov)


def cmd_undistort(a):
    from .undistort import cmd_undistort as run
    return run(a.image, a.model, a.to, a.fov, a.size, a.output)


def cmd_pattern(a):
    from .patterns import cmd_pattern as run
    return run(a.board, a.square, a.paper, a.output)


def cmd_laser(a):
    from .errors import CalibkitError
    from .ceiling.laser import cmd_laser as run, cmd_laser_calibrate
    if a.args[0] == "calibrate":
        if not a.output or len(a.args) < 2:
            raise CalibkitError("laser calibrate needs shots (SHOTS.csv or IMAGE=HEIGHT ...) and -o RIG.json")
        shots = a.args[1] if len(a.args) == 2 and "=" not in a.args[1] else a.args[1:]
        return cmd_laser_calibrate(shots, a.model, a.baseline, a.output, fit=a.fit, as_json=a.json)
    if len(a.args) != 1:
        raise CalibkitError("laser takes one IMAGE (or: laser calibrate SHOTS ...)")
    return run(a.args[0], a.model, a.baseline, a.tilt, as_json=a.json, rig_path=a.rig, band_px=a.band)


def cmd_ceiling(a):
    from .ceiling.corners import cmd_ceiling as run
    return run(a.image, a.model, height_m=a.height, baseline_m=a.baseline, as_json=a.json,
               debug_image=a.debug_image, sigma_height_m=a.sigma_height)


def cmd_slam(a):
    if a.what == "experiment":
        from .slam.experiment import cmd_slam_experiment
        return cmd_slam_experiment(runs=a.runs, filters=tuple(a.filter or ("ekf", "ukf")),
                                   landmarks=tuple(a.landmarks or (1, 3, 4)), as_json=a.json, report_dir=a.report,
                                   seed=a.seed)
    from .slam.run import cmd_slam_run
    return cmd_slam_run(a.sequence, a.model, filter=a.filter, as_json=a.json, report_dir=a.report)


def cmd_demo(a):
    from .demo import cmd_demo as run
    return run(a.out, seed=a.seed, overwrite=a.overwrite)


def main(argv=None):
    a = _parser().parse_args(argv)
    from .errors import CalibkitError
    try:
        return {"detect": cmd_detect, "calibrate": cmd_calibrate, "info": cmd_info, "synth": cmd_synth,
                "crosscheck": cmd_crosscheck, "report": cmd_report, "export": cmd_export,
                "undistort": cmd_undistort, "pattern": cmd_pattern, "laser": cmd_laser,
                "ceiling": cmd_ceiling, "slam": cmd_slam, "demo": cmd_demo}[a.command](a)
    except CalibkitError as e:
        _eprint(f"calibkit: error: {e}")
        return 2
    except KeyboardInterrupt:
        _eprint("calibkit: interrupted")
        return 130
    except Exception as e:  # a bug, not bad input: still one line unless asked
        if os.environ.get("CALIBKIT_DEBUG"):
            raise
        _eprint(f"calibkit: internal error: {e.__class__.__name__}: {e} (CALIBKIT_DEBUG=1 shows the traceback)")
        return 3


if __name__ == "__main__":
    sys.exit(main())
