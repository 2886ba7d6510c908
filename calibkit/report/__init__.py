"""Calibration reports: one self-contained HTML page plus PNG figures (matplotlib)
that opens from file:// in any browser, and the projection-uncertainty map.

    gx, gy, sigma = uncertainty_map(cal)              # 1-sigma px over a pixel grid, NaN outside
    index = write_report("reports/x", cal=cal, board=board, crosscheck=cc, command="...")
    status = cmd_report("sessions/synth-fisheye", "reports/synth-fisheye")   # the `calibkit report` command

Pixels in calibkit's conventions: (x = column, y = row), 0-based, integer =
pixel centre; grids are cell centres, grid_x (W',) along x, grid_y (H',) along y,
maps (H', W').
"""

import shlex
import sys
from pathlib import Path

import numpy as np

from ..errors import CalibkitError

__all__ = ["uncertainty_map", "covered_mask", "write_report", "cmd_report"]


def pixel_grid(image_size, grid=(64, 48)):
    """Cell centres of a W' x H' grid over the image: grid_x (W',), grid_y (H',), px."""
    w, h = image_size
    nw, nh = int(grid[0]), int(grid[1])
    return (np.arange(nw) + 0.5) * (w / nw) - 0.5, (np.arange(nh) + 0.5) * (h / nh) - 0.5


def uncertainty_map(cal, grid=(64, 48)):
    """(grid_x (W',), grid_y (H',), sigma_px (H', W')): the 1-sigma projection
    uncertainty, px, of cal.model at a grid of pixels.

    Each pixel's ray (cal.model.cam2world) is held fixed in the camera frame and
    the intrinsics' covariance cal.cov_intrinsics is propagated through world2cam
    (calibration.uncertainty.projection_sigma). NaN outside the valid region (or
    everywhere when the calibration has no covariance).
    """
    from ..calibration.uncertainty import projection_sigma
    m = cal.model
    gx, gy = pixel_grid(m.image_size, grid)
    X, Y = np.meshgrid(gx, gy)
    px = np.column_stack([X.ravel(), Y.ravel()])
    rays = m.cam2world(px)
    ok = np.all(np.isfinite(rays), axis=1)
    sigma = np.full(px.shape[0], np.nan)
    if ok.any() and cal.cov_intrinsics is not None:
        sigma[ok] = projection_sigma(m, np.asarray(cal.cov_intrinsics), rays[ok])
    return gx, gy, sigma.reshape(len(gy), len(gx))


def _ring(cols, rows):
    """Indices of a cols x rows corner grid's outer ring, in order around it."""
    top = list(range(cols))
    right = [r * cols + cols - 1 for r in range(1, rows)]
    bottom = [(rows - 1) * cols + c for c in range(cols - 2, -1, -1)]
    left = [r * cols for r in range(rows - 2, 0, -1)]
    return np.array(top + right + bottom + left)


def covered_mask(observed, px, board=None):
    """(M,) bool: pixels px (M, 2) inside the image of some board (observed (V, N, 2)).

    With the board's geometry, a view covers the polygon through its outer ring
    of corners (a fisheye's curved board edges are followed corner by corner);
    without it, a pixel within twice the typical corner spacing of a corner counts.
    """
    px = np.asarray(px, float)
    observed = np.asarray(observed, float)
    if board is not None and observed.shape[1] == board.cols * board.rows:
        from matplotlib.path import Path as MplPath
        ring = _ring(board.cols, board.rows)
        inside = np.zeros(len(px), bool)
        for q in observed:
            poly = q[ring]
            poly = poly[np.isfinite(poly[:, 0])]
            if len(poly) >= 3:
                inside |= MplPath(poly).contains_points(px)
        return inside
    from scipy.spatial import cKDTree
    q = observed[np.isfinite(observed[..., 0])]
    if len(q) < 2:
        return np.zeros(len(px), bool)
    tree = cKDTree(q)
    spacing = float(np.median(tree.query(q, k=2)[0][:, 1]))
    return tree.query(px, k=1)[0] <= 2.0 * spacing


def write_report(out_dir, *, cal, board=None, crosscheck=None, command=None, title=None, model=None, notes=None):
    """See calibkit.report.html.write_report."""
    from .html import write_report as _write
    return _write(out_dir, cal=cal, board=board, crosscheck=crosscheck, command=command, title=title,
                  model=model, notes=notes)


def _say(msg):
    print(f"calibkit: {msg}", file=sys.stderr, flush=True)


def _crosscheck(cal, board):
    """run_crosscheck's result, or {"skipped": reason}: a report without the
    cross-check, saying why, is better than none."""
    from .. import crosscheck as cc
    fn = getattr(cc, "run_crosscheck", None)
    if fn is None:
        return {"skipped": "calibkit.crosscheck.run_crosscheck is not available in this version"}
    _say("cross-check (independent models on the same corners)")
    try:
        return fn(cal, board)
    except Exception as e:  # noqa: BLE001 - stated on the page and on stderr
        msg = str(e).splitlines()[0] if str(e) else e.__class__.__name__
        _say(f"cross-check failed: {msg}; the report says so")
        return {"skipped": f"it failed ({e.__class__.__name__}: {msg})"}


def _model_vs_model_px(model, reference):
    """Worst projection difference, px, between two models over a grid of pixels both
    see: the reference's rays projected by `model`."""
    gx, gy = pixel_grid(reference.image_size, (64, 48))
    X, Y = np.meshgrid(gx, gy)
    q = np.column_stack([X.ravel(), Y.ravel()])
    v = reference.cam2world(q)
    ok = np.all(np.isfinite(v), axis=1)
    if not ok.any():
        return float("nan")
    d = np.linalg.norm(model.world2cam(v[ok], exact=True) - q[ok], axis=1)
    return float(np.nanmax(d)) if np.isfinite(d).any() else float("nan")


def cmd_report(target, out_dir, crosscheck=True, command=None) -> int:
    """`calibkit report SESSION|MODEL --out DIR`: write DIR/index.html and its figures.

    target : a session folder (calibrated here, then cross-checked if
    calibkit.crosscheck.run_crosscheck exists and crosscheck is true), or a model
    file (calibkit JSON or calib_results.txt: the model-only pages, unless the
    session its provenance names still exists; then that session is calibrated
    again for the data pages, and the page says so). command : the command line
    the page states (default: this process's, when it is `calibkit report ...`).
    Bad input raises CalibkitError (one line). Returns 0.
    """
    from ..boards import read_session
    from ..calibration.session import calibrate
    from ..lens.files import load_model
    from .html import parse_board_spec
    p = Path(target)
    if command is None:
        # the calibkit CLI's own command line; called from Python, the equivalent one
        command = (shlex.join(["calibkit"] + sys.argv[1:]) if Path(sys.argv[0]).name in ("calibkit", "cli.py")
                   else shlex.join(["calibkit", "report", str(target), "--out", str(out_dir)]
                                   + ([] if crosscheck else ["--no-crosscheck"])))
    if not p.exists():
        raise CalibkitError(f"{target}: no such session folder or model file")
    if p.is_dir():
        board = read_session(p).board
        cal = calibrate(p, progress=True, log=_say, command=command)
        cc = _crosscheck(cal, board) if crosscheck else {"skipped": "not asked for (--no-crosscheck)"}
        _say("figures and page")
        index = write_report(out_dir, cal=cal, board=board, crosscheck=cc, command=command)
    else:
        model = load_model(p)
        prov = model.provenance or {}
        session = prov.get("session")
        if session and Path(session).is_dir() and (Path(session) / "images").is_dir():
            board = parse_board_spec(prov.get("board")) or read_session(session).board
            _say(f"calibrating the model's session {session} again for the data pages")
            cal = calibrate(session, board=(board.cols, board.rows), square_m=board.square_m, order=model.order,
                            warp=prov.get("board_warp_m") is not None, progress=True, log=_say, command=command)
            d = _model_vs_model_px(cal.model, model)
            notes = [f"Model file {p}: the parameter table and the θ(ρ) curve show the file's model. The data pages "
                     f"(errors, coverage, poses, uncertainty{', cross-check' if crosscheck else ''}) come from "
                     f"calibrating its session {session} again now (order {model.order}); that calibration "
                     f"projects within {d:.3g} px of the file's model over the image (worst pixel)."]
            cc = _crosscheck(cal, board) if crosscheck else {"skipped": "not asked for (--no-crosscheck)"}
            _say("figures and page")
            index = write_report(out_dir, cal=cal, model=model, board=board, crosscheck=cc, command=command,
                                 notes=notes)
        else:
            why = (f"its session {session} is not found here" if session
                   else "the file names no session it was calibrated from")
            notes = [f"Model file {p} only: {why}, so there are no data pages (errors, coverage, poses, "
                     "uncertainty, cross-check)."]
            _say("model-only report: " + why)
            index = write_report(out_dir, cal=None, model=model, command=command, notes=notes)
    print(f"wrote {index}")
    return 0
