"""The report's figures: one function per figure, each draws with matplotlib's
object API (no pyplot, no global backend switch: the Agg canvas renders) and
saves one PNG, returning its path.

Pixels in calibkit's convention: (x = column, y = row), 0-based, integer =
pixel centre, so the image spans -0.5 .. w - 0.5; images are drawn with y down.
Angles are radians in the data, degrees on the axes.
"""

import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from matplotlib.ticker import FormatStrFormatter, NullFormatter

DPI = 100
OUTLIER_COLOUR = "#d62728"


def _figure(w_in, h_in):
    fig = Figure(figsize=(w_in, h_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path) -> Path:
    path = Path(path)
    fig.savefig(path, format="png", dpi=DPI)
    return path


def _frame(ax, image_size, margin=0.04):
    """Image axes: y down, equal aspect, the sensor's frame drawn."""
    w, h = image_size
    mx, my = margin * w, margin * h
    ax.add_patch(Rectangle((-0.5, -0.5), w, h, fill=False, lw=1.2, ec="0.2"))
    ax.set_xlim(-0.5 - mx, w - 0.5 + mx)
    ax.set_ylim(h - 0.5 + my, -0.5 - my)
    ax.set_aspect("equal")
    ax.set_xlabel("x (column), px")
    ax.set_ylabel("y (row), px")


def _extent(gx, gy):
    """imshow extent of a grid of cell centres."""
    dx = (gx[-1] - gx[0]) / max(len(gx) - 1, 1)
    dy = (gy[-1] - gy[0]) / max(len(gy) - 1, 1)
    return (gx[0] - dx / 2, gx[-1] + dx / 2, gy[-1] + dy / 2, gy[0] - dy / 2)


def _nice(x):
    """1, 2 or 5 times a power of ten, nearest below x (x > 0)."""
    k = math.floor(math.log10(x))
    for m in (5, 2, 1):
        if m * 10 ** k <= x:
            return m * 10 ** k
    return 10 ** k


def iso_theta_curve(model, theta, n=361):
    """(n, 2) pixels of the rays at off-axis angle theta (rad), all azimuths; NaN outside."""
    phi = np.linspace(0.0, 2 * np.pi, n)
    v = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.full(n, np.cos(theta))], 1)
    return model.world2cam(v, exact=True)


def _theta_contours(ax, model, theta_obs=None, step_deg=30):
    """Iso-angle curves every step_deg, the valid region's edge and the data's extent."""
    for deg in range(step_deg, int(math.degrees(model.theta_max)) + 1, step_deg):
        c = iso_theta_curve(model, math.radians(deg))
        ax.plot(c[:, 0], c[:, 1], color="0.6", lw=0.7, ls=":")
        k = (3 * (len(c) - 1)) // 4  # azimuth 270 deg: straight up from the centre
        if np.isfinite(c[k, 0]) and -0.5 <= c[k, 1] <= model.image_size[1] - 0.5:
            ax.text(c[k, 0], c[k, 1], f" {deg}°", color="0.45", fontsize=7, va="bottom")
    edge = iso_theta_curve(model, model.theta_max * (1 - 1e-9))
    ax.plot(edge[:, 0], edge[:, 1], color="k", lw=1.0, ls="--",
            label=f"valid region edge (θ = {math.degrees(model.theta_max):.1f}°)")
    if theta_obs is not None and np.isfinite(theta_obs):
        c = iso_theta_curve(model, theta_obs)
        ax.plot(c[:, 0], c[:, 1], color="#1f77b4", lw=1.2, ls="-.",
                label=f"extent of the data (θ = {math.degrees(theta_obs):.1f}°)")
    region = getattr(model, "trusted", None)
    if region is not None:  # the region the model file stores (lens.trusted): what info's headline measures
        for k, poly in enumerate(p for p in (region.polygon, region.inner_polygon) if p is not None):
            ax.plot(poly[:, 0], poly[:, 1], color="#2ca02c", lw=1.4,
                    label=None if k else f"trusted region (field of view {region.fov_deg:.1f}°)")
    ax.plot(*model.center, "k+", ms=10, mew=1.2, label="distortion centre")


def residuals(cal, path) -> Path:
    """Residual vectors (predicted - observed) at the observed corners, magnified by a
    stated factor; outliers in red."""
    obs, res = cal.observed, cal.predicted - cal.observed
    seen = np.isfinite(obs[..., 0])
    inl, out = cal.inlier & seen, seen & ~cal.inlier
    e = np.linalg.norm(res, axis=-1)
    w, h = cal.model.image_size
    p99 = float(np.percentile(e[inl], 99)) if inl.any() else 1.0
    key_px = _nice(p99)  # the key arrow's error
    # magnify so that the 99th percentile error draws as ~3 % of the image diagonal
    scale = _nice(0.03 * math.hypot(w, h) / max(p99, 1e-9))
    fig = _figure(9.5, 7.6)
    ax = fig.add_subplot()
    _frame(ax, (w, h))
    q = ax.quiver(obs[inl][:, 0], obs[inl][:, 1], res[inl][:, 0] * scale, res[inl][:, 1] * scale,
                  angles="xy", scale_units="xy", scale=1.0, width=0.0022, color="#1f4e9a")
    if out.any():
        ax.quiver(obs[out][:, 0], obs[out][:, 1], res[out][:, 0] * scale, res[out][:, 1] * scale,
                  angles="xy", scale_units="xy", scale=1.0, width=0.0025, color=OUTLIER_COLOUR)
        ax.scatter(obs[out][:, 0], obs[out][:, 1], s=40, facecolors="none", edgecolors=OUTLIER_COLOUR,
                   lw=1.2, label=f"outliers ({int(out.sum())})")
        ax.legend(loc="lower right", fontsize=8)
    ax.quiverkey(q, 0.14, 1.015, key_px * scale, f"{key_px:g} px error", labelpos="E", coordinates="axes",
                 fontproperties={"size": 8})
    st = cal.stats()
    ax.set_title(f"Residuals (predicted − observed), arrows magnified ×{scale:g}\n"
                 f"RMS {st['rms_px']:.3f} px over {st['corners_used']} corners; worst {st['max_px']:.3f} px",
                 fontsize=10)
    return _save(fig, path)


def histogram(cal, path) -> Path:
    """Euclidean reprojection errors with the RMS, median and worst marked, and the
    distribution Gaussian noise of the fitted sigma would give."""
    seen = np.isfinite(cal.observed[..., 0])
    e = cal.errors
    ein, eout = e[cal.inlier & seen], e[seen & ~cal.inlier]
    st = cal.stats()
    # the axis spans the inliers; outliers beyond it are counted in the last bin, and said so
    hi = max(1.25 * float(np.max(ein)) if ein.size else float(np.max(e[seen])), 1e-6)
    beyond = eout[eout > hi]
    bins = np.linspace(0.0, hi, 51)
    fig = _figure(8.5, 4.6)
    ax = fig.add_subplot()
    data = [ein, np.minimum(eout, hi * 0.999)] if eout.size else [ein]
    ax.hist(data, bins=bins, stacked=True, color=["#4c72b0", OUTLIER_COLOUR][:len(data)],
            label=["inliers", f"outliers ({eout.size})"][:len(data)])
    if beyond.size:
        ax.annotate(f"{beyond.size} outlier(s) beyond, up to {beyond.max():.2f} px  →", xy=(0.99, 0.5),
                    xycoords="axes fraction", ha="right", fontsize=8, color=OUTLIER_COLOUR)
    s = cal.sigma_px
    if np.isfinite(s) and s > 0:
        r = np.linspace(0, hi, 400)
        ray = ein.size * (bins[1] - bins[0]) * r / s ** 2 * np.exp(-r * r / (2 * s * s))
        ax.plot(r, ray, color="0.3", lw=1, label=f"Gaussian noise, σ = {s:.3f} px per coordinate")
    for v, ls, name in ((st["rms_px"], "-", "RMS"), (st["median_px"], "--", "median"), (st["max_px"], ":", "worst")):
        ax.axvline(v, color="k", ls=ls, lw=1.2, label=f"{name} {v:.3f} px")
    ax.set_xlabel("Euclidean reprojection error, px")
    ax.set_ylabel("corners")
    ax.set_title("Reprojection error of every corner", fontsize=10)
    ax.legend(fontsize=8)
    return _save(fig, path)


def coverage(model, path, observed=None, images=None, theta_obs=None, title=None) -> Path:
    """The image frame, the valid region and iso-angle curves, and (if given) every
    observed corner (observed (V, N, 2)), coloured by view."""
    fig = _figure(10.5, 7.0)
    ax = fig.add_subplot()
    _frame(ax, model.image_size, margin=0.06)
    _theta_contours(ax, model, theta_obs)
    if observed is not None:
        import matplotlib
        cmap = matplotlib.colormaps["tab20"]
        for i, q in enumerate(observed):
            ok = np.isfinite(q[:, 0])
            name = images[i] if images is not None else f"view {i}"
            ax.scatter(q[ok, 0], q[ok, 1], s=7, color=cmap(i % 20), label=name, zorder=3)
    fig.legend(loc="outside right center", fontsize=7, frameon=False,
               ncols=1 if observed is None or len(observed) <= 30 else 2)
    ax.set_title(title or ("Observation coverage: every corner used, coloured by view; iso-angle curves every 30°"
                           if observed is not None else "Field of view: iso-angle curves every 30°"), fontsize=10)
    return _save(fig, path)


def rho_theta(model, path, rho_observed=None, theta_obs=None) -> Path:
    """theta(rho) of the model beside the ideal fisheye projections with f = a0, and
    their difference from the model; the observed range shaded."""
    from ..lens import layout, ocam_np
    from ..lens.model import image_rho
    f = float(layout.a0(model.params))
    rho_img = image_rho(model.params, model.order, model.image_size)
    rho = np.linspace(0.0, rho_img, 600)
    th = np.degrees(np.unwrap(ocam_np.theta_of_rho(np.asarray(model.params, np.float64), model.order, rho)))
    th[rho > model.rho_max * (1 + 1e-9)] = np.nan
    ideal = {
        "equidistant  r = f θ": rho / f,
        "equisolid  r = 2f sin(θ/2)": np.where(rho <= 2 * f, 2 * np.arcsin(np.minimum(rho / (2 * f), 1.0)), np.nan),
        "stereographic  r = 2f tan(θ/2)": 2 * np.arctan(rho / (2 * f)),
    }
    fig = _figure(12.5, 4.8)
    a1, a2 = fig.subplots(1, 2)
    shade = None
    if rho_observed is not None and np.size(rho_observed):
        shade = (float(np.nanmin(rho_observed)), float(np.nanmax(rho_observed)), "observed corners")
    elif theta_obs is not None and np.isfinite(theta_obs):
        r_obs = float(np.interp(math.degrees(theta_obs), np.nan_to_num(th, nan=1e9), rho))
        shade = (0.0, r_obs, "covered by the calibration's corners")
    for ax in (a1, a2):
        if shade:
            ax.axvspan(shade[0], shade[1], color="#ffe9a8", alpha=0.7, lw=0, label=shade[2])
        ax.axvline(model.rho_max, color="0.4", ls="--", lw=0.8, label=f"valid limit ρ = {model.rho_max:.0f} px")
    a1.plot(rho, th, color="k", lw=2.2, label=f"{model.lensmodel} model")
    styles = ["#1f77b4", "#2ca02c", "#d62728"]
    for (name, t), c in zip(ideal.items(), styles):
        a1.plot(rho, np.degrees(t), color=c, lw=1.2, ls="--", label=name)
        a2.plot(rho, np.degrees(t) - th, color=c, lw=1.2, label=name)
    a1.axhline(90, color="0.5", lw=0.6, ls=":")
    a1.set_xlabel("ρ, sensor radius from the centre, px")
    a1.set_ylabel("θ, off-axis angle, deg")
    a1.set_title(f"θ(ρ) of the model and ideal fisheyes with f = a0 = {f:.1f} px", fontsize=10)
    a1.legend(fontsize=7.5, loc="upper left")
    a1.set_xlim(0, rho_img)
    a2.axhline(0, color="k", lw=1)
    a2.set_xlabel("ρ, px")
    a2.set_ylabel("θ_ideal − θ_model, deg")
    a2.set_title("Ideal projections minus the model", fontsize=10)
    a2.set_xlim(0, rho_img)
    a2.legend(fontsize=7.5, loc="lower left")
    return _save(fig, path)


def _board_outline(board):
    """(5, 3) closed outline of the inner-corner grid, board frame, metres."""
    x1, y1 = (board.cols - 1) * board.square_m, (board.rows - 1) * board.square_m
    return np.array([[0, 0, 0], [x1, 0, 0], [x1, y1, 0], [0, y1, 0], [0, 0, 0]], float)


def poses(cal, board, path) -> Path:
    """Board poses T_cam_board: each board's inner-corner outline in the camera frame,
    camera at the origin; a 3D view (equal aspect) and the view from above."""
    import matplotlib
    from ..poses import matrix_of
    outline = _board_outline(board)
    boards = np.array([outline @ matrix_of(r).T + t for r, t in zip(cal.rvecs, cal.tvecs)])  # (V, 5, 3)
    # plot axes: X = x (right), Y = z (forward), Z = -y (up)
    P = np.stack([boards[..., 0], boards[..., 2], -boards[..., 1]], -1)
    cmap = matplotlib.colormaps["tab20"]
    fig = _figure(13.0, 5.8)
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    allp = np.concatenate([P.reshape(-1, 3), np.zeros((1, 3))])
    lo, hi = allp.min(0), allp.max(0)
    span = max(float(np.max(hi - lo)), 1e-3)
    axis_len = 0.15 * span
    for k, (c, name) in enumerate(zip("rgb", ("x", "y", "z"))):
        d = np.zeros(3)
        d[k] = axis_len
        d = np.array([d[0], d[2], -d[1]])
        ax.plot([0, d[0]], [0, d[1]], [0, d[2]], color=c, lw=2)
        ax.text(*(1.15 * d), name, color=c, fontsize=8)
    for i, b in enumerate(P):
        col = cmap(i % 20)
        ax.plot(b[:, 0], b[:, 1], b[:, 2], color=col, lw=1.4)
        ax.scatter(*b[0], color=col, s=10)  # corner 0: the board's origin
        ax.text(*b[2], str(i), color=col, fontsize=7)
        ax2.plot(b[:, 0], b[:, 1], color=col, lw=1.4)
        ax2.text(b[2, 0], b[2, 1], f" {i}", color=col, fontsize=7)
    pad = 0.05 * span
    lo, hi = lo - pad, hi + pad
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(hi - lo))  # equal scale on the three axes
    ax.set_xlabel("x (right), m", fontsize=8)
    ax.set_ylabel("z (forward), m", fontsize=8)
    ax.set_zlabel("−y (up), m", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.view_init(elev=22, azim=-62)
    ax.set_title("Board poses in the camera frame (camera at the origin; axes x red, y green, z blue)",
                 fontsize=9)
    ax2.plot([0], [0], "k^", ms=9)
    ax2.plot([0, axis_len], [0, 0], "r-", lw=2)
    ax2.plot([0, 0], [0, axis_len], "b-", lw=2)
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.set_xlabel("x (right), m")
    ax2.set_ylabel("z (forward), m")
    ax2.grid(alpha=0.3)
    ax2.set_title(f"From above ({len(P)} views; labels are view numbers in the table's order)", fontsize=9)
    return _save(fig, path)


def uncertainty(gx, gy, sigma, path, image_size, observed=None, model=None) -> Path:
    """The 1-sigma projection uncertainty over the image (log colour scale, labelled
    contours), the observed corners as small dots."""
    fig = _figure(10.0, 7.0)
    ax = fig.add_subplot()
    _frame(ax, image_size)
    fin = np.isfinite(sigma) & (sigma > 0)
    if fin.any():
        lo, hi = float(np.min(sigma[fin])), float(np.max(sigma[fin]))
        if hi <= lo * 1.01:
            hi = lo * 1.01 + 1e-12
        im = ax.imshow(np.where(fin, sigma, np.nan), extent=_extent(gx, gy), origin="upper",
                       norm=LogNorm(lo, hi), cmap="viridis", interpolation="bilinear")
        cb = fig.colorbar(im, ax=ax, shrink=0.85)
        cb.set_label("1σ projection uncertainty, px")
        cb.ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
        cb.ax.yaxis.set_minor_formatter(FormatStrFormatter("%g") if hi / lo < 20 else NullFormatter())
        cb.ax.tick_params(which="minor", labelsize=7)
        levels = [v for v in (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100) if lo < v < hi]
        if levels:
            cs = ax.contour(gx, gy, np.where(fin, sigma, np.nan), levels=levels, colors="w", linewidths=0.7)
            ax.clabel(cs, fmt="%g px", fontsize=7)
    if observed is not None:
        ok = np.isfinite(observed[..., 0])
        ax.scatter(observed[ok][:, 0], observed[ok][:, 1], s=1.5, color="k", alpha=0.8, label="observed corners")
        ax.legend(loc="lower right", fontsize=8, markerscale=4)
    if model is not None:
        ax.plot(*model.center, "w+", ms=10, mew=1.2)
    ax.set_title("Projection uncertainty of the model (sampling error under the model, "
                 "rays fixed in the camera frame)", fontsize=10)
    return _save(fig, path)


def crosscheck_diff(diff, path, image_size, observed=None) -> Path:
    """A ProjectionDiff: imshow of diff_px with a colourbar in px, the region both
    models cover outlined, the verdict as the title."""
    gx, gy = np.asarray(diff.grid_x, float), np.asarray(diff.grid_y, float)
    d = np.asarray(diff.diff_px, float)
    cov = np.asarray(diff.covered, bool)
    fig = _figure(10.0, 7.0)
    ax = fig.add_subplot()
    _frame(ax, image_size)
    fin = np.isfinite(d)
    thr = float(diff.threshold_px)
    # the colours resolve the covered region (where a difference means something); beyond it they saturate
    ref = d[fin & cov] if (fin & cov).any() else d[fin]
    vmax = max(float(np.percentile(ref, 99)) if ref.size else 1.0, 2 * thr, 1e-6)
    im = ax.imshow(d, extent=_extent(gx, gy), origin="upper", cmap="magma", vmin=0, vmax=vmax,
                   interpolation="nearest")
    cb = fig.colorbar(im, ax=ax, shrink=0.85, extend="max")
    cb.set_label("projection difference, px")
    if fin.any() and 0 < thr < vmax:
        ax.contour(gx, gy, np.where(fin, d, np.nan), levels=[thr], colors="#7fdbff", linewidths=0.9)
    if cov.any() and not cov.all():
        ax.contour(gx, gy, cov.astype(float), levels=[0.5], colors="w", linewidths=1.6, linestyles="--")
    if observed is not None:
        ok = np.isfinite(observed[..., 0])
        ax.scatter(observed[ok][:, 0], observed[ok][:, 1], s=1, color="#9ad0ff", alpha=0.5)
    rot = math.degrees(float(np.linalg.norm(np.asarray(diff.rotation_rad, float))))
    import textwrap
    sub = (f"{diff.name}: {100 * float(diff.agree_fraction):.1f}% of the covered region (white dashes) within "
           f"{thr:.3g} px (cyan contour); median {float(diff.median_px):.3f}, p95 {float(diff.p95_px):.3f} px; "
           f"rotation {rot:.4f}°")
    ax.set_title("\n".join(textwrap.wrap(str(diff.verdict), 100) + textwrap.wrap(sub, 110)), fontsize=9)
    return _save(fig, path)
