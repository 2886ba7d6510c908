"""The report's video and capture-plan sections: the frames chosen from a video and why
(frames.json of a session made by calibkit.frames), and the capture plan (the uncertainty
map, the coverage and the next board placements, calibration.plan) with its figure.

Pixels (x = column, y = row), 0-based; angles in degrees on the page.
"""

import numpy as np

from . import figures
from ..htmlpage import escape, img, num, table

STATUS_COLOURS = {"chosen": "#2ca02c", "blurred": "#d62728", "duplicate": "#ff7f0e", "no_board": "0.6",
                  "not_needed": "#9467bd"}


def frames_figure(doc, path):
    """Each sampled frame's board edge width against its time (or index), coloured by decision,
    with the blur limit; frames without a board along the bottom."""
    fig = figures._figure(10.0, 4.0)
    ax = fig.add_subplot()
    fr = doc["frames"]
    x = np.array([f["index"] if f["time_s"] is None else f["time_s"] for f in fr], float)
    wd = np.array([np.nan if f["edge_width_px"] is None else f["edge_width_px"] for f in fr], float)
    for status, colour in STATUS_COLOURS.items():
        m = np.array([f["status"] == status for f in fr])
        if not m.any():
            continue
        y = np.where(np.isfinite(wd[m]), wd[m], 0.0)
        ax.scatter(x[m], y, s=18, color=colour, label=status.replace("_", " "), zorder=3)
    s = doc["settings"]
    fin = wd[np.isfinite(wd)]
    if fin.size:
        ref = float(np.percentile(fin, s["sharp_quantile"]))
        ax.axhline(s["blur_factor"] * ref, color="#d62728", lw=0.8, ls="--",
                   label=f"blur limit ({s['blur_factor']:g}x the sharp frames' {ref:.1f} px)")
    if any(f["status"] not in ("blurred", "no_board") for f in fr):
        ax.set_ylim(bottom=-0.05 * float(np.nanmax(wd)))
    ax.set_xlabel("time, s" if fr and fr[0]["time_s"] is not None else "frame")
    ax.set_ylabel("board edge width, px")
    ax.legend(fontsize=8, loc="upper right", ncol=3)
    ax.set_title(f"{doc['counts']['chosen']} of {len(fr)} sampled frames chosen (no board: drawn at 0)", fontsize=10)
    return figures._save(fig, path)


def _outline(corners, board):
    """(M, 2) the corner grid's boundary, in order (NaN rows skipped)."""
    g = np.asarray(corners, float).reshape(board.rows, board.cols, 2)
    edge = np.concatenate([g[0], g[1:, -1], g[-1, -2::-1], g[-2:0:-1, 0], g[:1, 0]])
    return edge[np.isfinite(edge[:, 0])]


def plan_figure(plan, cal, path, board=None):
    """The uncertainty map now (log colours), the observed corners, the cells with no corner
    (hatched), the worst pixel, and the next placements' boards (outlined when `board` is given)."""
    from matplotlib.colors import LogNorm
    from matplotlib.patches import Rectangle
    w, h = cal.model.image_size
    fig = figures._figure(10.0, 7.5)
    ax = fig.add_subplot()
    figures._frame(ax, cal.model.image_size)
    s = plan.sigma_px
    fin = np.isfinite(s) & (s > 0)
    if fin.any():
        lo, hi = float(np.min(s[fin])), float(np.max(s[fin]))
        im = ax.imshow(np.where(fin, s, np.nan), extent=figures._extent(plan.grid_x, plan.grid_y), origin="upper",
                       norm=LogNorm(lo, max(hi, lo * 1.01)), cmap="viridis", interpolation="bilinear")
        fig.colorbar(im, ax=ax, shrink=0.8).set_label("1σ projection uncertainty now, px")
    ny, nx = plan.cells.shape
    for iy in range(ny):
        for ix in range(nx):
            if plan.cells[iy, ix] == 0:
                ax.add_patch(Rectangle((ix * w / nx - 0.5, iy * h / ny - 0.5), w / nx, h / ny, fill=False,
                                       hatch="//", ec="w", lw=0.0, alpha=0.6))
    q = cal.observed[cal.inlier]
    ax.scatter(q[:, 0], q[:, 1], s=1.0, color="k", alpha=0.6, label="observed corners")
    ax.plot(*plan.worst_at_px, "rx", ms=10, mew=2, label=f"worst {plan.worst_px:.3f} px")
    colours = ("#ff7f0e", "#e377c2", "#17becf", "#bcbd22", "#d62728")
    for i, p in enumerate(plan.next):
        c = colours[i % len(colours)]
        if board is not None:
            e = _outline(p.corners_px, board)
            ax.plot(e[:, 0], e[:, 1], color=c, lw=2.0)
        ax.text(*p.centre_px, str(i + 1), color=c, fontsize=14, weight="bold", ha="center", va="center")
        ax.plot([], [], color=c, lw=2, label=f"{i + 1}: worst -> {p.worst_px:.3f} px")
    ax.legend(loc="lower right", fontsize=8, markerscale=3)
    ax.set_title("Capture plan: uncertainty now, cells without corners hatched, the next boards outlined",
                 fontsize=10)
    return figures._save(fig, path)


def frames_section(doc, fname) -> str:
    """HTML: the counts, the figure, and the table of every sampled frame's decision."""
    c = doc["counts"]
    rows = [(f["frame"], num(f["time_s"], ".2f"), f["status"].replace("_", " "), num(f["edge_width_px"], ".2f"),
             f["corners"], f["reason"]) for f in doc["frames"]]
    return (f"<p>These views were chosen from <code>{escape(doc['source'])}</code>, sampled every "
            f"{escape(doc['every'])}: {c['chosen']} chosen, {c['blurred']} rejected as blurred, {c['duplicate']} as "
            f"repeating a chosen pose, {c['no_board']} without a board"
            + (f", {c['not_needed']} not needed" if c["not_needed"] else "") + ". "
            "A frame is blurred when its board's edges (measured at the corners, across both grid directions) are "
            f"wider than {doc['settings']['blur_factor']:g}x the sharp frames'; the rest are taken greedily, the one "
            "adding the most image cells first, then the most novel pose (its corners' median displacement from "
            "the nearest chosen frame).</p>"
            + img(fname, "frames chosen, by edge width and time")
            + table(["frame", "time s", "decision", "edge width px", "corners", "why"], rows, num_cols=(1, 3, 4)))


def plan_section(plan, fname) -> str:
    """HTML: the capture plan's figures and tables (calibration.plan.CapturePlan)."""
    d = plan.to_dict()
    bands = [(f"{b['from_deg']:.0f}–{b['to_deg']:.0f}°", b["corners"], num(b["worst_px"])) for b in d["bands"]]
    nxt = [(i, f"({p['centre_px'][0]:.0f}, {p['centre_px'][1]:.0f})", num(100 * p["distance_m"], ".0f"),
            "facing" if p["tilt_axis"] == "-" else f"{p['tilt_deg']:.0f}° about image {p['tilt_axis']}",
            num(p["worst_px_after"]), num(p["p95_px_after"])) for i, p in enumerate(d["next"], 1)]
    return (f"<p>The worst 1σ projection uncertainty is {plan.worst_px:.3f} px, at pixel "
            f"({plan.worst_at_px[0]:.0f}, {plan.worst_at_px[1]:.0f}); {d['cells_covered']} of the "
            f"{d['cells_in_lens']} image cells the lens sees hold corners. The next placements are chosen from "
            f"{d['candidates']} candidates (every image cell, three distances, tilts of 0, 35 and 60° about the "
            "image axes) by the worst uncertainty predicted once the view is added: the information its corners "
            "would bring (J<sup>T</sup>J beyond its own pose) added to the calibration's. Each row adds to the "
            "ones above it. <code>benchmarks/coverage_advice.py</code> measures the advice against random views.</p>"
            + img(fname, "capture plan")
            + "<h3>Off-axis angles</h3>" + table(["band", "corners", "worst px"], bands, num_cols=(1, 2))
            + "<h3>Next placements</h3>"
            + table(["#", "board centre px", "distance cm", "turn", "worst px after", "p95 px after"], nxt,
                    num_cols=(0, 2, 4, 5)))


def sections(cal, board, fig) -> list:
    """[(id, heading, html)] for the report: the frames (when the session came from a video) and the
    capture plan (when the calibration has a covariance). fig(fn, fname, *args) draws a figure."""
    from ..frames import read_frame_decisions
    out = []
    session = (cal.model.provenance or {}).get("session")
    doc = read_frame_decisions(session) if session else None
    if doc is not None:
        f = fig(frames_figure, "frames.png", doc)
        out.append(("frames", "Frames chosen from the video", frames_section(doc, f)))
    if cal.cov_intrinsics is not None and board is not None:
        from ..calibration.plan import capture_plan
        from ..errors import CalibkitError
        try:
            plan = capture_plan(cal, board)
        except CalibkitError as e:  # a report without the plan, saying why, is better than none
            out.append(("capture-plan", "Capture plan: where to put the board next",
                        f"<p>No capture plan: {escape(e)}.</p>"))
            return out
        f = fig(lambda p, c, path: plan_figure(p, c, path, board), "capture_plan.png", plan, cal)
        out.append(("capture-plan", "Capture plan: where to put the board next", plan_section(plan, f)))
    return out


def insert_after(parts, sid, extra) -> list:
    """parts [(id, heading, html)] with extra inserted after the one whose id is sid (or at the end)."""
    ids = [p[0] for p in parts]
    k = ids.index(sid) + 1 if sid in ids else len(parts)
    return parts[:k] + list(extra) + parts[k:]
