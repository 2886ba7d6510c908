"""calibkit report SESSION|MODEL --out DIR: the HTML report.

SESSION : a session folder, calibrated here, then cross-checked (unless
--no-crosscheck). MODEL : a model file (calibkit JSON or calib_results.txt): the
model-only pages, unless the session its provenance names still exists; then that
session is calibrated again for the data pages, and the page says so. Writes
DIR/index.html and its figures, prints "wrote DIR/index.html".
"""

from pathlib import Path

from .common import check_output, command_line, eprint


def register(sub):
    r = sub.add_parser("report", help="write an HTML report (plots, tables) for a session or a model")
    r.add_argument("target", help="session folder or model file")
    r.add_argument("--out", required=True, metavar="DIR")
    r.add_argument("--no-crosscheck", action="store_true", help="skip the OpenCV/mrcal fits")
    r.set_defaults(run=run)


def _say(msg):
    eprint(f"calibkit: {msg}")


def run(a):
    """Bad input (no such target, a damaged folder) raises CalibkitError for the CLI; 0."""
    from ..errors import CalibkitError
    p = Path(a.target)
    command = command_line()
    crosscheck = not a.no_crosscheck
    check_output(a.out, inputs=(a.target,), kind="dir", flag="--out")
    if not p.exists():
        raise CalibkitError(f"{a.target}: no such session folder or model file")
    if p.is_dir():
        index = _session_report(p, a.out, crosscheck, command)
    else:
        index = _model_report(p, a.out, crosscheck, command)
    print(f"wrote {index}")
    return 0


def _crosscheck(cal, board, wanted):
    """run_crosscheck's result, or {"skipped": reason}: a report without the
    cross-check, saying why, is better than none."""
    if not wanted:
        return {"skipped": "not asked for (--no-crosscheck)"}
    from ..crosscheck import run_crosscheck
    _say("cross-check (independent models on the same corners)")
    try:
        return run_crosscheck(cal, board)
    except Exception as e:  # noqa: BLE001 - stated on the page and on stderr
        msg = str(e).splitlines()[0] if str(e) else e.__class__.__name__
        _say(f"cross-check failed: {msg}; the report says so")
        return {"skipped": f"it failed ({e.__class__.__name__}: {msg})"}


def _session_report(path, out, crosscheck, command):
    from ..session_folder import read_session
    from ..calibration.session import calibrate
    from ..report import write_report
    board = read_session(path).board
    cal = calibrate(path, progress=True, log=_say, command=command)
    cc = _crosscheck(cal, board, crosscheck)
    _say("figures and page")
    return write_report(out, cal=cal, board=board, crosscheck=cc, command=command)


def _worst_difference_px(model, reference):
    """Worst projection difference, px, between two models over a 64 x 48 grid of pixels:
    the reference's rays projected by `model`; NaN when no pixel compares."""
    import numpy as np
    from ..crosscheck import projection_diff_px
    from ..report import cell_centre_grid
    gx, gy = cell_centre_grid(reference.image_size, (64, 48))
    X, Y = np.meshgrid(gx, gy)
    d = projection_diff_px(model, reference, np.column_stack([X.ravel(), Y.ravel()]))
    return float(np.nanmax(d)) if np.isfinite(d).any() else float("nan")


def _model_report(path, out, crosscheck, command):
    from ..lens.files import load_model
    from ..report import write_report
    from .common import recalibrate_with_warning
    model = load_model(path)
    prov = model.provenance or {}
    session = prov.get("session")
    if not (session and Path(session).is_dir() and (Path(session) / "images").is_dir()):
        why = (f"its session {session} is not found here" if session
               else "the file names no session it was calibrated from")
        notes = [f"Model file {path} only: {why}, so there are no data pages (errors, coverage, poses, "
                 "uncertainty, cross-check)."]
        _say("model-only report: " + why)
        return write_report(out, cal=None, model=model, command=command, notes=notes)
    cal, board = recalibrate_with_warning(model, session, progress=True, log=_say, command=command)
    d = _worst_difference_px(cal.model, model)
    notes = [f"Model file {path}: the parameter table and the θ(ρ) curve show the file's model. The data pages "
             f"(errors, coverage, poses, uncertainty{', cross-check' if crosscheck else ''}) come from "
             f"calibrating its session {session} again now (order {model.order}); that calibration "
             f"projects within {d:.3g} px of the file's model over the image (worst pixel)."]
    cc = _crosscheck(cal, board, crosscheck)
    _say("figures and page")
    return write_report(out, cal=cal, model=model, board=board, crosscheck=cc, command=command, notes=notes)
