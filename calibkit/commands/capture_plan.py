"""calibkit capture-plan SESSION|MODEL: which parts of the image and which off-axis angles are least
constrained, and where to put the board next.

SESSION is calibrated (corners cached); MODEL's provenance must name its session, which is
calibrated again (a model file holds no covariance). Prints the worst 1-sigma projection
uncertainty and where, the coverage per image cell and per 10-degree off-axis band, and the
next placements (calibration.plan), each with the worst uncertainty predicted once it and
the ones before it are added. --figure writes the map with the coverage and the placements.
"""

from pathlib import Path

from .common import check_output, command_line, eprint, print_json


def register(sub):
    p = sub.add_parser("capture-plan", help="the uncertainty map, the coverage and where to put the board next")
    p.add_argument("target", help="session folder or model file (whose provenance names its session)")
    p.add_argument("--next", type=int, default=3, metavar="N", help="how many placements to suggest (default 3)")
    p.add_argument("--rotation", choices=("fixed", "compensated"), default="fixed",
                   help="the uncertainty to shrink: rays fixed in the camera frame (default, the report's map) or "
                        "after the small rotation the corners fix (the trusted region's)")
    p.add_argument("--figure", metavar="PNG", help="also draw the plan (map, coverage, placements) into PNG")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(run=run)


def _calibration(target, log, progress, command):
    from ..session_folder import read_session
    from ..calibration.session import calibrate
    from ..errors import CalibkitError
    from ..lens.files import load_model
    from .common import recalibrate_with_warning
    p = Path(target)
    if p.is_dir():
        return calibrate(p, progress=progress, log=log, command=command), read_session(p).board
    if not p.exists():
        raise CalibkitError(f"{target}: no such session folder or model file")
    model = load_model(p)
    prov = model.provenance or {}
    session = prov.get("session")
    if not (session and Path(session).is_dir()):
        why = f"its session {session} is not found here" if session else "it names no session it was calibrated from"
        raise CalibkitError(f"{target}: a plan needs the corners and a model file holds no covariance; {why}")
    return recalibrate_with_warning(model, session, progress=progress, log=log, command=command)


def _lines(plan) -> list:
    d = plan.to_dict()
    out = [f"worst   {d['worst_px']:.3f} px (1-sigma projection uncertainty, rotation {d['rotation']}) at pixel "
           f"({d['worst_at_px'][0]:.0f}, {d['worst_at_px'][1]:.0f}); 95th percentile {d['p95_px']:.3f} px "
           f"over the pixels the lens sees",
           f"cells   {d['cells_covered']} of the {d['cells_in_lens']} image cells the lens sees hold corners "
           f"({d['cells_grid'][0]}x{d['cells_grid'][1]} grid; corners per cell, '.' none, ' ' outside the lens):"]
    for row in plan.cells:
        out.append("        " + " ".join("   " if c < 0 else "  ." if c == 0 else f"{min(c, 999):3d}" for c in row))
    out.append("angles  off-axis band  corners  worst px")
    for b in d["bands"]:
        w = "-" if b["worst_px"] is None else f"{b['worst_px']:.3f}"
        out.append(f"        {b['from_deg']:3.0f}-{b['to_deg']:3.0f} deg  {b['corners']:7d}  {w:>8s}"
                   + ("  <- no corners" if b["corners"] == 0 else ""))
    t = d["tilts_deg"]
    out.append(f"tilts   boards {t['min']:.0f}-{t['max']:.0f} deg from their viewing ray (median {t['median']:.0f})")
    out.append(f"next    ({d['candidates']} placements scored; each adds to the ones above it)")
    for i, p in enumerate(d["next"], 1):
        turn = "facing the camera" if p["tilt_axis"] == "-" else f"tilted {p['tilt_deg']:.0f} deg about image {p['tilt_axis']}"
        out.append(f"  {i}. board centre at pixel ({p['centre_px'][0]:.0f}, {p['centre_px'][1]:.0f}), "
                   f"{100 * p['distance_m']:.0f} cm away, {turn}: worst -> {p['worst_px_after']:.3f} px "
                   f"(p95 {p['p95_px_after']:.3f})")
    if not d["next"]:
        out.append("  none: no candidate placement shows the whole board inside the image")
    return out


def run(a):
    from ..errors import CalibkitError
    if a.next < 0:
        raise CalibkitError(f"--next {a.next}: must be >= 0")
    if a.figure:
        check_output(a.figure, inputs=(a.target,), flag="--figure")
    log = (lambda s: None) if a.json else (lambda s: eprint(f"calibkit: {s}"))
    cal, board = _calibration(a.target, log, not a.json, command_line())
    from ..calibration.plan import capture_plan
    log("scoring candidate placements")
    plan = capture_plan(cal, board, n_next=a.next, rotation=a.rotation)
    if a.figure:
        from ..report.frames import plan_figure
        plan_figure(plan, cal, a.figure, board)
    if a.json:
        print_json({"target": str(a.target), **plan.to_dict(), "figure": a.figure})
        return 0
    print("\n".join(_lines(plan)))
    if a.figure:
        print(f"figure  {a.figure}")
    return 0
