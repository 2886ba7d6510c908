"""calibkit detect SESSION, calibrate SESSION: corners, then the OCam model and its error table."""

from . import frames
from .common import add_board_args, board_args, check_output, command_line, eprint, print_json


def _session_args(sp, several=False):
    if several:
        sp.add_argument("session", nargs="+", metavar="SESSION",
                        help="session folder: images/ and session.toml; several: one model each (a batch)")
    else:
        sp.add_argument("session", help="session folder: images/ and session.toml")
    add_board_args(sp)
    sp.add_argument("--no-cache", action="store_true", help="detect again, ignoring the corner cache")
    sp.add_argument("--json", action="store_true", help="one JSON object on stdout")


def _order(text):
    import argparse
    if text == "auto":
        return text
    if text.isdigit() and 2 <= int(text) <= 6:
        return int(text)
    raise argparse.ArgumentTypeError(f"{text!r}: an order 2..6 or 'auto'")


def field_shape_arg(text):
    import argparse
    from ..lens import field
    nx, _, ny = str(text).lower().partition("x")
    if nx.isdigit() and ny.isdigit() and all(field.MIN_KNOTS <= int(v) <= field.MAX_KNOTS for v in (nx, ny)):
        return int(nx), int(ny)
    raise argparse.ArgumentTypeError(f"{text!r}: NXxNY, the sensor field's coefficients across and down the image, "
                                     f"each {field.MIN_KNOTS}..{field.MAX_KNOTS} (e.g. 16x12)")


def _order_table(rows):
    out = ["order  params  RMS px  RMS all px  outliers  held-out RMS px  held-out median px"]
    for r in rows:
        if "failed" in r:
            out.append(f"{r['order']:5d}  {r['params']:6d}  failed: {r['failed']}")
            continue
        out.append(f"{r['order']:5d}  {r['params']:6d}  {r['rms_px']:6.3f}  {r['rms_all_px']:10.3f}  "
                   f"{r['outliers']:8d}  {r['heldout_rms_px']:15.3f}  {r['heldout_median_px']:18.3f}"
                   + ("  <- chosen" if r["chosen"] else ""))
    return "\n".join(out)


def register(sub):
    d = sub.add_parser("detect", help="detect checkerboard corners in a session")
    _session_args(d)
    d.add_argument("--model", metavar="MODEL.json",
                   help="a model of the lens: the images without a board, and the partial views whose whole board may be "
                        "in the image, are searched again in rectified views (calibrate's second pass)")
    d.set_defaults(run=run_detect)

    from .batch import add_batch_args
    c = sub.add_parser("calibrate", help="calibrate the OCam model from a session",
                       description="calibkit calibrate SESSION [-o MODEL.json]: the OCam model and its error table. "
                       "Several sessions (S1 S2 ...) are a batch: one model each (-o a folder, or a pattern with "
                       "{name}, the session folder's name; default ./<name>.model.json), one row or JSON line "
                       "per session in input order (several sessions: exit 0 when every session was calibrated, 2 "
                       "when some could not be, each reported in its row, the batch going on; 3 on an internal error).")
    _session_args(c, several=True)
    c.add_argument("--order", type=_order, default=4, metavar="N|auto",
                   help="polynomial order, 2..6 (default 4), or auto: chosen by error on held-out views")
    c.add_argument("--field", type=field_shape_arg, metavar="NXxNY",
                   help="add a smooth sensor field (a cubic B-spline of NX by NY coefficients over the image) to the "
                        "OCam model, for a lens it cannot follow alone (a decentred catadioptric camera); the model "
                        "is ocamN-fieldNXxNY, which OCamCalib's format cannot hold")
    c.add_argument("--no-warp", action="store_true", help="do not estimate the board's out-of-plane bow")
    c.add_argument("--no-robust", action="store_true", help="plain least squares, no outlier rejection")
    c.add_argument("-o", "--output", metavar="MODEL.json",
                   help="model file to write (default: ./<session name>.model.json); several sessions: a folder "
                        "or a pattern such as models/{name}.json")
    c.add_argument("--ocamcalib", metavar="FILE", help="also write OCamCalib's calib_results.txt; several sessions: "
                   "a folder (<name>.calib_results.txt) or a pattern with {name}")
    frames.add_args(c)
    add_batch_args(c, "auto", what="sessions calibrated at once, several sessions only")
    c.set_defaults(run=run_calibrate)


def _check_field_export(a):
    """--ocamcalib with --field is refused before any work: OCamCalib's file has no sensor field."""
    from ..errors import CalibkitError
    if a.field is not None and a.ocamcalib:
        raise CalibkitError("--ocamcalib with --field: OCamCalib's calib_results.txt holds no sensor field; "
                            "leave one out (`calibkit export` writes mrcal's and OpenCV's formats from the model)")


def run_detect(a):
    from ..session_folder import read_session
    from ..calibration.session import detection_summary
    from ..detect import detect_session
    s = read_session(a.session, *board_args(a))
    res = detect_session(s, progress=not a.json, use_cache=not a.no_cache)
    if a.model:  # the rectified second pass calibrate runs, through the given model over its field of view
        from ..detect.second_pass import search_missed
        from ..lens.files import load_model
        again = search_missed(load_model(a.model), res, s, use_cache=not a.no_cache)
        res = [again.get(r.image, r) for r in res]
    found = sum(r.status == "found" for r in res)
    if a.json:
        print_json({"session": str(s.path), "board": s.board.spec(), "images_total": len(res),
                    "images_found": found,
                    "images": [{"image": r.image, **detection_summary(r), "detector": r.detector} for r in res]})
    else:
        for r in res:
            print(f"{r.image:32s} {r.status:11s} {r.detector or '':9s} {r.n_used:4d} used {len(r.dropped):3d} dropped"
                  f"  {r.reason}" + "".join(f"\n    corner {d['corner']}: {d['reason']}" for d in r.dropped))
        shown = s.board.spec() if s.board.self_identifying else f"{s.board.cols}x{s.board.rows}"
        print(f"{found}/{len(res)} images show the {shown} board")
    return 0 if found else 1


def _table(cal):
    rows = cal.per_image()
    w = max(len(r["image"]) for r in rows)
    out = [f"{'image':{w}s}  corners  mean px  std px  max px  outliers  method     dropped",
           *(f"{r['image']:{w}s}  {r['n']:7d}  {r['mean_px']:7.3f}  {r['std_px']:6.3f}  {r['max_px']:6.3f}  "
             f"{r['outliers']:8d}  {r['method'] or '':9s}  {r['dropped']:7d}" for r in rows)]
    return "\n".join(out)


def run_calibrate(a):
    from pathlib import Path
    from .. import atomic
    from ..calibration.session import calibrate
    from ..lens.files import model_text, to_ocamcalib_text
    from .batch import scheduled
    from .common import session_inputs
    _check_field_export(a)
    if len(a.session) > 1 or scheduled(a):
        return run_batch_calibrate(a)
    a.session = a.session[0]
    board, square = board_args(a)
    video = None
    if frames.wanted(a):  # a video (or a folder with --every): calibrate the frames chosen from it
        src = Path(a.session).resolve()
        a.output = a.output or f"{src.stem if src.is_file() else src.name}.model.json"
        # every output against every input: the video, or the folder's frames (and session.toml)
        srcs = [src] if src.is_file() else session_inputs(src)
        check_output(a.output, inputs=srcs)
        check_output(a.ocamcalib, inputs=[*srcs, a.output], flag="--ocamcalib")
        folder, video = frames.prepare(a, command_line(), progress=not a.json)
        a.session, board, square = str(folder), None, None
    out = Path(a.output or f"{Path(a.session).resolve().name}.model.json")
    # both outputs are checked before the calibration runs, against the session's images and
    # session.toml, and both texts are made before either is written: a bad --ocamcalib never
    # leaves the JSON model written alone
    inputs = session_inputs(a.session)
    check_output(out, inputs=inputs)
    check_output(a.ocamcalib, inputs=[*inputs, out], flag="--ocamcalib")
    log = (lambda s: None) if a.json else (lambda s: eprint(f"calibkit: {s}"))
    cal = calibrate(a.session, board=board, square_m=square, order=a.order, warp=not a.no_warp,
                    robust=not a.no_robust, progress=not a.json, use_cache=not a.no_cache, log=log,
                    command=command_line(), field=a.field)
    if video is not None:
        cal.model = cal.model.with_provenance(frames={k: video[k] for k in ("source", "every", "counts")})
    texts = [(out, model_text(cal.model))]
    if a.ocamcalib:
        texts.append((Path(a.ocamcalib), to_ocamcalib_text(cal.model)))
    for path, text in texts:
        atomic.write_text(path, text)
    summary = _summary(cal, out)
    st, m = cal.stats(), cal.model
    if video is not None:
        summary["frames"] = video
    if a.json:
        print_json(summary)
        return 0
    if video is not None:
        print("\n".join(frames.summary_lines(video)))
        print()
    if cal.order_selection:
        print("order chosen by error on held-out views (each fold's poses refitted, intrinsics fixed):")
        print(_order_table(cal.order_selection))
        print()
    print(_table(cal))
    print()
    print(f"RMS     {st['rms_px']:.3f} px over inliers, {st['rms_all_px']:.3f} px over all corners"
          f"  (root mean square of the per-corner Euclidean error;"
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
          f" order {m.order}" + ("" if m.field_shape is None else f", {m.lensmodel}"))
    from .info import fov_line
    print(fov_line(m).strip() + f"; corners reached {summary['observed_fov_deg']:.1f} deg")
    if summary["board_warp_m"] is not None:
        print(f"board   bow {1000 * summary['board_warp_m'][0]:.2f} mm x, {1000 * summary['board_warp_m'][1]:.2f} mm y")
    print(f"model   {out}  ({cal.seconds:.1f} s)")
    for w in summary["warnings"]:
        eprint(f"calibkit: warning: {w}")
    return 0


def _summary(cal, out):
    """calibrate --json's object for the calibration `cal` written to `out`."""
    st = cal.stats()
    m = cal.model
    from .info import fov_fields
    return {
        **fov_fields(m),
        "rms_px": st["rms_px"], "rms_all_px": st["rms_all_px"], "mean_px": st["mean_px"],
        "median_px": st["median_px"], "max_px": st["max_px"],
        "rms_definition": "root mean square of the per-corner Euclidean error (mrcal's per-coordinate RMS "
                          "is smaller by sqrt(2))",
        "images_total": m.provenance["images_total"], "images_used": len(cal.images),
        "images_rejected": cal.rejected, "outliers": st["outliers"], "outlier_list": cal.outliers,
        "corners_used": st["corners_used"], "order": m.order, "lensmodel": m.lensmodel,
        "center": [float(v) for v in m.center], "params": dict(zip(m.params_info, map(float, m.params))),
        "params_stdev": dict(zip(m.params_info, map(float, m.stdev))),
        "board_warp_m": m.provenance.get("board_warp_m"), "fov_deg": m.fov_deg,
        "observed_fov_deg": m.provenance.get("observed_fov_deg"), "fast_path_error_px": m.fast_error_px,
        "sigma_px": cal.sigma_px, "iterations": cal.iterations, "model_error": cal.model_error,
        "per_image": cal.per_image(), "model_path": str(out.resolve()), "seconds": cal.seconds,
        "warnings": cal.warnings(), "order_selection": cal.order_selection, "second_pass": cal.second_pass,
    }


# ---- several sessions: a batch (calibkit.commands.batch) ------------------------------------

def _session_outputs(sessions, out, suffix, flag):
    """The output of each session for `flag OUT`: OUT with '{name}' is a pattern (the session
    folder's name); otherwise a folder receiving <name><suffix> (OUT None: the current folder).
    CalibkitError for a pattern with other fields, a file name, two sessions given one output,
    or a folder that cannot be made; nothing is made here (_make_outputs)."""
    import os
    import string
    from pathlib import Path
    from ..errors import CalibkitError
    names = [Path(s).resolve().name for s in sessions]
    if out is not None and ("{" in out or "}" in out):
        try:
            fields = [(f, sp, c) for _, f, sp, c in string.Formatter().parse(out) if f is not None]
        except ValueError as e:
            raise CalibkitError(f"{flag} {out}: a pattern may hold {{name}} only ({e})") from None
        if any(f != "name" or sp or c for f, sp, c in fields):
            raise CalibkitError(f"{flag} {out}: a pattern may hold {{name}} only (the session folder's name)")
        outs = [out.format(name=n) for n in names]
    else:
        if out is not None and Path(out).suffix and not os.path.isdir(out):
            raise CalibkitError(f"{flag} {out}: several sessions need a folder or a pattern such as "
                                f"{Path(out).parent / ('{name}' + Path(out).suffix)}")
        outs = [os.path.join(out or ".", n + suffix) for n in names]
    from .batch import distinct_outputs
    distinct_outputs(sessions, outs, flag, out or "(default)")
    return outs


def _make_outputs(groups, inputs):
    """Check every output of groups [(flag, outputs)] against the inputs and the other groups'
    outputs (common.check_output), what can be told first, then make their folders and check
    the rest: a refused output leaves no folder made where the check could tell it first."""
    import os
    every = [o for _, outs in groups for o in outs]
    for flag, outs in groups:
        others = [*inputs, *(o for o in every if o not in outs)]
        for o in outs:
            if os.path.isdir(os.path.dirname(os.path.abspath(o))):
                check_output(o, inputs=others, flag=flag)
    for d in sorted({os.path.dirname(os.path.abspath(o)) for o in every}):
        os.makedirs(d, exist_ok=True)
    for flag, outs in groups:
        others = [*inputs, *(o for o in every if o not in outs)]
        for o in outs:
            check_output(o, inputs=others, flag=flag)


def _batch_setup(opts):
    """A batch's set-up: its options (nothing is loaded before a session's own images)."""
    return opts


def _batch_work(st, session):
    """One session calibrated: ("ok", calibrate --json's object with its session and the texts
    to write), on a worker; the texts are written where the batch runs (_batch_write)."""
    from ..calibration.session import calibrate
    from ..lens.files import model_text, to_ocamcalib_text
    from pathlib import Path
    out, ocam = st["outputs"][session]
    cal = calibrate(session, board=st["board"], square_m=st["square"], order=st["order"], warp=st["warp"],
                    robust=st["robust"], progress=False, use_cache=st["use_cache"], command=st["command"],
                    field=st["field"])
    texts = [(out, model_text(cal.model))] + ([(ocam, to_ocamcalib_text(cal.model))] if ocam else [])
    return "ok", {"session": str(session), **_summary(cal, Path(out)), "texts": texts}


def _batch_write(status, doc):
    """Write a session's model (and OCamCalib file) atomically, here: the workers need only read."""
    from .. import atomic
    doc = dict(doc)
    for path, text in doc.pop("texts"):
        atomic.write_text(path, text)
    return status, doc


def _batch_header(w):
    w = max(w, len("session"))
    return f"{'session':{w}s}  images  RMS px  worst px  outliers  order  model"


def _batch_row(status, d, seconds, w):
    w, warn = max(w, len("session")), len(d["warnings"])
    note = f"  {warn} warning(s) (--json lists them)" if warn else ""
    return (f"{d['session']:{w}s}  {d['images_used']:3d}/{d['images_total']:<3d}  {d['rms_px']:6.3f}  "
            f"{d['max_px']:8.3f}  {d['outliers']:8d}  {d['order']:5d}  {d['model_path']}{note}")


def run_batch_calibrate(a):
    """`calibkit calibrate S1 S2 ... [-o DIR|PATTERN] [--ocamcalib DIR|PATTERN]`: every session
    calibrated (on --workers, or --scheduler), one row (or JSON line: calibrate --json's object
    with its session) per session in input order; every output checked before any work. A
    session that cannot be calibrated is its row's error (exit 2); the batch goes on."""
    import os
    from ..errors import CalibkitError
    from .batch import batch_runner, run_batch
    from .common import session_inputs
    from ..frames.source import is_video
    if any(is_video(s) for s in a.session) or a.every or a.frames or a.max_frames is not None:
        raise CalibkitError("a video (or --every, --frames, --max-frames) is calibrated alone: several sessions "
                            "are session folders")
    seen = {}
    for s in a.session:
        key = os.path.realpath(s)
        if key in seen:
            raise CalibkitError(f"{s}: the same session as {seen[key]}; each session is calibrated once")
        seen[key] = s
    board, square = board_args(a)
    with batch_runner(a) as runner:  # connected before any folder is made
        models = _session_outputs(a.session, a.output, ".model.json", "-o")
        ocams = _session_outputs(a.session, a.ocamcalib, ".calib_results.txt", "--ocamcalib") if a.ocamcalib else []
        same = sorted({os.path.abspath(o) for o in models} & {os.path.abspath(o) for o in ocams})
        if same:
            raise CalibkitError(f"--ocamcalib {a.ocamcalib}: {same[0]} is also a model's output (-o)")
        _make_outputs([("-o", models), ("--ocamcalib", ocams)], [p for s in a.session for p in session_inputs(s)])
        ocams = ocams or [None] * len(a.session)
        opts = {"board": board, "square": square, "order": a.order, "field": a.field, "warp": not a.no_warp,
                "robust": not a.no_robust,
                "use_cache": not a.no_cache, "command": command_line(),
                "outputs": {s: (os.path.abspath(m), o and os.path.abspath(o)) for s, m, o in zip(a.session, models, ocams)}}
        return run_batch(list(a.session), _batch_work, _batch_setup, (opts,), row=_batch_row, header=_batch_header,
                         as_json=a.json, runner=runner, quiet=a.quiet, desc="calibrate", finish=_batch_write,
                         key="session", unit="session")

