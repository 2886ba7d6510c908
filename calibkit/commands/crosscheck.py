"""calibkit crosscheck SESSION: OpenCV's and mrcal's models on the same corners, compared.

    calibkit crosscheck SESSION [--model M] [--report DIR] [--json] [--order N] [--field NXxNY]
                        [--cross-validate halves|SESSION_B] [--seed S]

The session is always calibrated (the peers are fitted to calibkit's corners and
seeded from its result). --model : an existing calibkit JSON / OCamCalib model file;
given, the peers are differenced against IT (and one more line compares it with this
calibration), which checks a model made elsewhere against independent fits on these
corners. --cross-validate : "halves" (two seeded random halves of SESSION) or a second
session of the same camera: calibkit.crosscheck.cross_validate instead of the peers.
Prints the table and one verdict line per pair, or one JSON object (--json).
"""

import math
import re
import sys

from .common import check_output, command_line, eprint, print_json


def register(sub):
    x = sub.add_parser("crosscheck", help="fit OpenCV's and mrcal's models to the same corners and compare")
    x.add_argument("session")
    x.add_argument("--model", help="compare this model file too (calibkit JSON or calib_results.txt)")
    x.add_argument("--report", metavar="DIR", help="also write the HTML report there")
    from .calibrate import field_shape_arg
    x.add_argument("--order", type=int, default=4, choices=range(2, 7), metavar="N")
    x.add_argument("--field", type=field_shape_arg, metavar="NXxNY", help="calibrate with a sensor field (calibrate --field)")
    x.add_argument("--cross-validate", metavar="halves|SESSION_B",
                   help="instead of the peer fits: calibrate two random halves (or a second session) and difference them")
    x.add_argument("--seed", type=int, default=0, help="seed of the random halves")
    x.add_argument("--json", action="store_true")
    x.set_defaults(run=run)


def run(a):
    """Calibrate, cross-check (or cross-validate), optionally write the report, print.
    CalibkitError (bad session, model of another image size) propagates for the CLI; 0."""
    from ..crosscheck import crosscheck_to_json, cross_validate, run_crosscheck
    log = (lambda s: None) if a.json else (lambda s: eprint(f"calibkit: {s}"))
    check_output(a.report, inputs=(a.session, a.model), kind="dir", flag="--report")
    if a.cross_validate is not None:
        other = None if str(a.cross_validate) == "halves" else a.cross_validate
        res = cross_validate(a.session, other, seed=a.seed, order=a.order, log=log, field=a.field)
    else:
        res = _crosscheck(a, log, run_crosscheck)
    if a.json:
        print_json(crosscheck_to_json(res))
    else:
        print_crosscheck(res)
    return 0


def _crosscheck(a, log, run_crosscheck):
    from ..session_folder import read_session
    from ..calibration.session import calibrate
    from ..errors import CalibkitError
    from ..lens.files import load_model
    s = read_session(a.session)
    ref = load_model(a.model) if a.model is not None else None
    log(f"calibrating {s.path}")
    cal = calibrate(a.session, order=a.order, progress=not a.json, log=None, field=a.field)
    if ref is not None and tuple(ref.image_size) != tuple(cal.model.image_size):
        raise CalibkitError(f"{a.model}: image size {tuple(ref.image_size)} differs from the session's "
                            f"{tuple(cal.model.image_size)}")
    res = run_crosscheck(cal, s.board, log=log, reference=ref)
    if a.report is not None:
        from ..report import write_report
        extra = {"model": ref} if ref is not None else {}
        path = write_report(a.report, cal=cal, board=s.board, crosscheck=res, command=command_line(), **extra)
        log(f"report written to {path or a.report}")
    return res


# ---- the human table ----------------------------------------------------------------------

def _short_lensmodel(lm):
    lm = lm.replace("LENSMODEL_", "")
    m = re.match(r"SPLINED_STEREOGRAPHIC_order=(\d+)_Nx=(\d+)_Ny=(\d+)_fov_x_deg=([\d.]+)", lm)
    return f"SPLINED_STEREOGRAPHIC o{m.group(1)} {m.group(2)}x{m.group(3)} {m.group(4)}deg" if m else lm


def _row(name, lensmodel, ok, rms, rms_all, med, mx, outl, n_img, secs, ratio, w=24, nw=16):
    f = (lambda v: f"{v:7.3f}" if v is not None and math.isfinite(v) else "      -")
    lm = _short_lensmodel(lensmodel)
    if not ok:
        return f"{name:{nw}s} {lm:{w}s}  failed"
    return (f"{name:{nw}s} {lm:{w}s} {f(rms)} {f(rms_all)} {f(med)} {f(mx)} {outl:8d} {n_img:6d} "
            f"{secs:7.2f} {ratio:6.2f}")


def _print_cross_validation(result, p):
    a, b, d = result["a"], result["b"], result["diff"]
    p(f"cross-validation ({result['mode']}"
      + (f", seed {result['seed']}" if result.get("seed") is not None else "") + ")")
    for e in (a, b):
        p(f"  {e['name']}: {len(e['images_used'])} images, RMS {e['rms_px']:.3f} px, "
          f"{e['outliers']} outliers, sigma {e['sigma_px']:.3f} px")
    p(f"  {d.verdict}")
    if result["mode"] == "halves":
        p("  (one seeded random split of the views; other seeds give other splits and other figures)")


def print_crosscheck(result, file=None):
    """The human table and one verdict line per pair (or the cross-validation summary);
    file : default sys.stdout."""
    file = file or sys.stdout
    p = (lambda *a: print(*a, file=file))
    if "diff" in result and "a" in result:
        _print_cross_validation(result, p)
        return
    ck = result["calibkit"]
    w = max([len(_short_lensmodel(ck["lensmodel"]))] + [len(_short_lensmodel(f.lensmodel)) for f in result["fits"]])
    nw = max([16, len(ck["name"])] + [len(f.name) for f in result["fits"]])
    hdr = (f"{'model':{nw}s} {'lens model':{w}s} {'RMS':>7s} {'RMS all':>7s} {'median':>7s} {'worst':>7s} "
           f"{'outliers':>8s} {'images':>6s} {'time s':>7s} {'ratio':>6s}")
    p("reprojection error on the same corners (Euclidean per corner, px; RMS over the fit's inliers, "
      "RMS all over every corner it was given; ratio = time / calibkit's)")
    p(hdr)
    base = ck["seconds"] or float("nan")
    p(_row(ck["name"], ck["lensmodel"], True, ck["rms_px"], ck["rms_all_px"], ck["median_px"], ck["max_px"],
           ck["outliers"], len(ck["images_used"]), ck["seconds"], 1.0, w, nw))
    for f in result["fits"]:
        p(_row(f.name, f.lensmodel, f.ok, f.rms_px, f.rms_all_px, f.median_px, f.max_px, f.outliers,
               len(f.images_used), f.seconds, f.seconds / base, w, nw))
    for f in result["fits"]:
        notes = [f.reason] if f.reason else []
        for d in f.images_dropped:
            notes.append(f"dropped {d['image']}: {d['reason']}")
        for n in notes:
            p(f"  {f.name}: {n}")
    p(f"projection difference after the best rotation, over the observed region "
      f"(threshold {result['threshold_px']:.2f} px):")
    for d in result["diffs"]:
        p(f"  {d.verdict}")
