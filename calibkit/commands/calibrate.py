"""calibkit detect SESSION, calibrate SESSION: corners, then the OCam model and its error table."""

from . import frames
from .common import board_args, check_output, command_line, eprint, print_json


def _session_args(sp):
    sp.add_argument("session", help="session folder: images/ and session.toml")
    sp.add_argument("--board", metavar="COLSxROWS", help="inner corners, overrides session.toml (e.g. 8x6)")
    sp.add_argument("--square", type=float, metavar="METRES", help="square edge, metres, overrides session.toml")
    sp.add_argument("--no-cache", action="store_true", help="detect again, ignoring the corner cache")
    sp.add_argument("--json", action="store_true", help="one JSON object on stdout")


def _order(text):
    import argparse
    if text == "auto":
        return text
    if text.isdigit() and 2 <= int(text) <= 6:
        return int(text)
    raise argparse.ArgumentTypeError(f"{text!r}: an order 2..6 or 'auto'")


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
                   help="a model of the lens: images without a board are searched again in rectified views")
    d.set_defaults(run=run_detect)

    c = sub.add_parser("calibrate", help="calibrate the OCam model from a session")
    _session_args(c)
    c.add_argument("--order", type=_order, default=4, metavar="N|auto",
                   help="polynomial order, 2..6 (default 4), or auto: chosen by error on held-out views")
    c.add_argument("--no-warp", action="store_true", help="do not estimate the board's out-of-plane bow")
    c.add_argument("--no-robust", action="store_true", help="plain least squares, no outlier rejection")
    c.add_argument("-o", "--output", metavar="MODEL.json",
                   help="model file to write (default: ./<session name>.model.json)")
    c.add_argument("--ocamcalib", metavar="FILE", help="also write OCamCalib's calib_results.txt")
    frames.add_args(c)
    c.set_defaults(run=run_calibrate)


def run_detect(a):
    from ..boards import read_session
    from ..calibration.session import detection_summary
    from ..detect import detect_session
    s = read_session(a.session, *board_args(a))
    res = detect_session(s, progress=not a.json, use_cache=not a.no_cache)
    if a.model:
        res = _rectified(s, res, a.model)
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


def _rectified(s, res, model_path):
    """Search the images without a board again, in rectified views through the model."""
    from dataclasses import replace
    from ..images import decode_gray
    from ..detect.rectified import detect_rectified, rectified_views
    from ..detect.session import image_name
    from ..lens.files import load_model
    model = load_model(model_path)
    paths = {image_name(s, p): p for p in s.images}
    views, out = None, []
    for r in res:
        if r.status == "not_found" and r.image_size == tuple(model.image_size):
            views = views or rectified_views(model)
            got = detect_rectified(decode_gray(paths[r.image].read_bytes())[0], s.board, model, r.image, cameras=views)
            r = got if got.status == "found" else replace(r, reason=f"{r.reason}; rectified: {got.reason}")
        out.append(r)
    return out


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
    from .common import session_inputs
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
                    command=command_line())
    if video is not None:
        cal.model = cal.model.with_provenance(frames={k: video[k] for k in ("source", "every", "counts")})
    texts = [(out, model_text(cal.model))]
    if a.ocamcalib:
        texts.append((Path(a.ocamcalib), to_ocamcalib_text(cal.model)))
    for path, text in texts:
        atomic.write_text(path, text)
    st = cal.stats()
    m = cal.model
    from .info import fov_fields, fov_line
    summary = {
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
          f" order {m.order}")
    print(fov_line(m).strip() + f"; corners reached {summary['observed_fov_deg']:.1f} deg")
    if summary["board_warp_m"] is not None:
        print(f"board   bow {1000 * summary['board_warp_m'][0]:.2f} mm x, {1000 * summary['board_warp_m'][1]:.2f} mm y")
    print(f"model   {out}  ({cal.seconds:.1f} s)")
    for w in summary["warnings"]:
        eprint(f"calibkit: warning: {w}")
    return 0
