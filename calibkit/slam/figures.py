"""Figures and the index.html of the SLAM experiment, from its results (the cases of
:func:`calibkit.slam.experiment.run_experiment`): matplotlib Agg PNGs, written atomically
(the folder is built beside the target and renamed into place). World metres, plan view."""

import io
import warnings
from pathlib import Path

import numpy as np

from .. import atomic
from ..errors import CalibkitError
from ..htmlpage import CSS, escape as _e, img as _img, num as _num, table as _table
from .scenario import ROOM_M, THESIS, false_ceilmark, room_corners

RESULT_JSON = "slam-experiment.json"
CHI2_2DOF_95 = 5.991  # chi2.ppf(0.95, 2): the 95 % ellipse


def pyplot():
    """matplotlib.pyplot on the Agg backend (files, no display)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def png_bytes(fig) -> bytes:
    """A matplotlib figure as PNG bytes (90 dpi, tight), the figure closed."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    pyplot().close(fig)
    return buf.getvalue()


def _ellipse(ax, xy, cov, **kw):
    w, V = np.linalg.eigh(cov)
    t = np.linspace(0, 2 * np.pi, 64)
    pts = xy[:, None] + V @ (np.sqrt(np.maximum(w, 0) * CHI2_2DOF_95)[:, None] * np.stack([np.cos(t), np.sin(t)]))
    ax.plot(pts[0], pts[1], **kw)


def draw_map(ax, lm):
    """The landmarks {'xy' (L, 2), 'cov' (L, 2, 2)} with their 95 % ellipses (x10) on a plan
    view in world metres, equal aspect."""
    for k, (xy, cov) in enumerate(zip(lm["xy"], lm["cov"])):
        ax.plot(*xy, "C1o", ms=3)
        _ellipse(ax, xy, cov * 100.0, color="C1", lw=1, label="landmark 95 % (x10)" if k == 0 else None)
    ax.set_aspect("equal")
    ax.set_xlabel("world x, m")
    ax.set_ylabel("world y, m")


def trajectory_figure(case) -> bytes:
    """True vs estimated trajectory of run 0, the landmarks with their 95 % ellipses."""
    plt = pyplot()
    r, true = case["_run0"], case["_true0"]
    fig, ax = plt.subplots(figsize=(5, 8))
    ax.plot([0, ROOM_M[0], ROOM_M[0], 0, 0], [0, 0, ROOM_M[1], ROOM_M[1], 0], color="0.7", lw=1)
    ax.plot(true[:, 0], true[:, 1], "k-", lw=1.5, label="true")
    ax.plot(r["est"][:, 0], r["est"][:, 1], "C0-", lw=1, label="estimate")
    c = room_corners()
    ax.plot(c[:, 0], c[:, 1], "k+", ms=10, label="true corners")
    ax.plot(*false_ceilmark(), "rx", ms=8, label="false ceilmark")
    draw_map(ax, r["landmarks"])
    ax.set_title(case["case"] + " (run 0)")
    ax.legend(fontsize=7, loc="center")
    return png_bytes(fig)


def map_det_figure(cases) -> bytes:
    """log10 det(P_map) per step, the mean over runs, one line per SLAM case."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for c in cases:
        if c["filter"] is None:
            continue
        d = c["_map_det"]
        with np.errstate(divide="ignore", invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # steps before the first landmark: all NaN
            ax.plot(np.nanmean(np.log10(d), axis=0), label=c["case"])
    ax.set_xlabel("step")
    ax.set_ylabel("log10 det(P_map)")
    ax.legend(fontsize=7)
    return png_bytes(fig)


def consistency_figure(case) -> bytes:
    """Per-step ANEES and per-photo ANIS with their 95 % bounds for an average over the runs."""
    from scipy.stats import chi2
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.2))
    an = case["_anees_steps"]
    lo, hi = case["_nees_bounds"]
    a1.plot(np.arange(1, len(an) + 1), an, "C0-", lw=1)
    a1.axhline(lo, color="k", ls="--", lw=0.8)
    a1.axhline(hi, color="k", ls="--", lw=0.8)
    a1.set_yscale("log")
    a1.set_xlabel("step")
    a1.set_title(f"ANEES (pose, 3 dof) over {case['runs']} runs")
    if case["filter"] is not None:
        nis, dof = case["_nis_steps"], case["_dof_steps"]
        steps = np.nonzero(np.any(dof > 0, axis=0))[0]
        M = nis.shape[0]
        v = [np.nansum(nis[:, k]) / M for k in steps]
        b = np.array([chi2.ppf([0.025, 0.975], max(dof[:, k].sum(), 1)) / M for k in steps])
        a2.plot(steps, v, "C1o-", ms=3, lw=1)
        a2.plot(steps, b[:, 0], "k--", lw=0.8)
        a2.plot(steps, b[:, 1], "k--", lw=0.8)
        a2.set_title("ANIS per photo (joint update)")
        a2.set_xlabel("step")
    else:
        a2.set_axis_off()
    return png_bytes(fig)


def check_report_target(out_dir) -> Path:
    """out_dir as a Path if a report may be written there: absent, empty, or holding a
    previous experiment report (replaced whole); CalibkitError for anything else. The
    command calls it before the experiment runs."""
    out = Path(out_dir)
    atomic.check_dir_target(out, overwrite=(out / RESULT_JSON).exists())
    return out


def write_report(out_dir, cases, settings, doc):
    """Write the PNGs, slam-experiment.json and index.html into out_dir (replaced whole when it
    holds a previous report of this kind; refused when it is another non-empty folder)."""
    out = check_report_target(out_dir)
    with atomic.building_dir(out, overwrite=(out / RESULT_JSON).exists()) as d:
        rows, figs = [], []
        M = settings["runs"]
        for c in cases:
            slug = "".join(ch if ch.isalnum() else "-" for ch in c["case"].lower()).strip("-")
            if c["filter"] is not None:
                atomic.write_bytes(d / f"trajectory-{slug}.png", trajectory_figure(c))
            atomic.write_bytes(d / f"consistency-{slug}.png", consistency_figure(c))
            figs.append((c, slug))
            rows.append([c["case"], _num(c["position_mean_m"]), _num(c["position_std_m"]), _num(c["position_rmse_m"]),
                         _num(c["heading_rmse_deg"], ".2f"), _num(c["ate_m"]),
                         f"{_num(c['anees'], '.2f')} [{_num(c['anees_bounds'][0], '.2f')}, "
                         f"{_num(c['anees_bounds'][1], '.2f')}]",
                         ("raw", '<span class="good">yes</span>' if c["anees_inside"] else '<span class="bad">no</span>'),
                         "—" if c["anis"] is None else f"{_num(c['anis'], '.2f')} [{_num(c['anis_bounds'][0], '.2f')}, "
                                                      f"{_num(c['anis_bounds'][1], '.2f')}]",
                         "—" if c["false_rejected"] is None else f"{c['false_rejected']}/{M}",
                         _num(c["map_rmse_m"])])
        atomic.write_bytes(d / "map-det.png", map_det_figure(cases))
        atomic.write_json(d / RESULT_JSON, doc)
        parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>SLAM experiment</title>"
                 f"<style>{CSS}</style></head><body>",
                 "<h1>The 2017 thesis's SLAM experiment, simulated</h1>",
                 f"<p class='meta'>{M} Monte Carlo runs, seed {_e(settings['seed'])}; odometry sigma "
                 f"{_e(settings['odometry_sigma_v_mps'])} m/s, {_num(settings['odometry_sigma_steer_deg'], '.1f')} deg; "
                 f"corner sigma {_e(settings['sigma_corner_px'])} px, height sigma "
                 f"{_num(settings['sigma_height_m'] * 100, '.1f')} cm; false ceilmark at step "
                 f"{_e(settings['false_photo_step'])}; {_num(settings.get('elapsed_s'), '.1f')} s.</p>",
                 _table(["case", "mean m", "std m", "RMSE m", "heading RMSE deg", "ATE m", "ANEES [95 %]", "inside",
                         "ANIS [95 %]", "false ceilmark rejected", "map RMSE m"], rows, num_cols=(1, 2, 3, 4, 5, 10)),
                 f"<p class='note'>The thesis ({_e(THESIS)}; hand-tuned, quadrant association, false ceilmark "
                 "removed by hand): "
                 "odometry 4.6 m RMS; SLAM 0.13 m RMS, 0.16 m std, ~3.5 deg heading. Errors are absolute, without "
                 "alignment (the start pose is known). Not measured here: image processing, lens-model error, the "
                 "per-photo correlation of the height error.</p>",
                 "<h2>det(P_map)</h2>", _img("map-det.png", "det of the map covariance")]
        for c, slug in figs:
            parts.append(f"<h2>{_e(c['case'])}</h2>")
            if c["filter"] is not None:
                parts.append(_img(f"trajectory-{slug}.png", "trajectory"))
            parts.append(_img(f"consistency-{slug}.png", "NEES and NIS"))
        parts.append("</body></html>")
        atomic.write_text(d / "index.html", "\n".join(parts))
    return out / "index.html"
