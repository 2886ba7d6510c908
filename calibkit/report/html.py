"""The report page: one self-contained HTML file beside its PNG figures, written
atomically (rendered into a temporary sibling folder, then moved into place),
so that a reader finds the previous report or the new one, never half of one.

The page uses no script, no web font and no server: images are referenced by
relative path, so the folder opens from file:// and can be moved or zipped whole.
"""

import datetime
import math
import re
import shutil
from pathlib import Path

import numpy as np

from ..crosscheck import covered_region
from ..errors import CalibkitError
from ..lens import layout
from . import figures
from . import frames as report_frames
from .folder import INDEX, MODEL_FILE, check_target, make_tmp, swap_into_place, write_manifest
from ..htmlpage import document, escape, img, num, table
from .uncertainty import uncertainty_map

DEFAULT_COMMAND = "calibkit.report.write_report (Python API)"  # the provenance when none is given

DATA_SECTIONS = [
    ("summary", "Summary"),
    ("per-image", "Reprojection error per image"),
    ("residuals", "Residual vectors on the image"),
    ("histogram", "Residual histogram"),
    ("coverage", "Observation coverage"),
    ("rho-theta", "Projection curve θ(ρ) against ideal fisheyes"),
    ("poses", "Board poses"),
    ("crosscheck", "Cross-check against independent models"),
    ("uncertainty", "Projection uncertainty"),
    ("parameters", "Model parameters"),
    ("limits", "What these numbers do not measure"),
    ("provenance", "Provenance"),
]
MODEL_SECTIONS = [
    ("summary", "Summary"),
    ("parameters", "Model parameters"),
    ("rho-theta", "Projection curve θ(ρ) against ideal fisheyes"),
    ("fov", "Field of view"),
    ("limits", "What these numbers do not measure"),
    ("provenance", "Provenance"),
]

def _slug(s):
    return re.sub(r"[^A-Za-z0-9]+", "-", str(s)).strip("-").lower() or "model"


def board_of(provenance) -> "Board | None":
    """The board a model file's provenance names (Board.spec), or None when it names none or one
    this calibkit cannot read."""
    from ..boards import board_from_spec
    spec = (provenance or {}).get("board")
    if not spec:
        return None
    try:
        return board_from_spec(spec)
    except CalibkitError:
        return None


def _fov_facts(model):
    """Horizontal and vertical fields of view through the centre, and the diagonal's, deg."""
    w, h = model.image_size
    cx, cy = model.center

    def off_axis(p):
        v = model.cam2world(np.array([p], float))[0]
        return math.degrees(math.acos(np.clip(v[2], -1, 1))) if np.all(np.isfinite(v)) else float("nan")
    hor = off_axis((-0.5, cy)) + off_axis((w - 0.5, cy))
    ver = off_axis((cx, -0.5)) + off_axis((cx, h - 0.5))
    return {"horizontal_deg": hor, "vertical_deg": ver, "valid_deg": model.fov_deg}


def _trusted_text(region):
    """The trusted field of view of a lens.trusted.TrustedRegion in words, or that it is unknown (None)."""
    if region is None:
        return "trusted field of view unknown (the model file has no trusted region)"
    cone = (f"{region.cone_deg:.1f}° trusted in every direction" if region.cone_deg > 0
            else f"blind centre: trusted from {region.blind_theta_deg:.1f}° off axis" if region.blind_theta_deg > 0
            else "no cone trusted in every direction")
    return f"trusted {region.fov_deg:.1f}° ({cone})"


TRUSTED_DEFINITION = (
    "The <b>trusted</b> field of view is twice the largest off-axis angle of the trusted region: the directions, "
    "per 10° of azimuth, within the calibration's corners (out to the largest angle a corner reached, plus half the "
    "spacing between corners) where the projection uncertainty is at most the region's threshold (1σ, 1 px by "
    "default); the cone is the largest one about the axis trusted in every direction. The <b>extrapolated</b> limit "
    "is where the polynomial stays a valid lens inside the image: beyond the trusted region it is not supported "
    "by observations.")


# ---- the page -------------------------------------------------------------------------

def write_report(out_dir, *, cal, board=None, crosscheck=None, command=None, title=None,
                 model=None, notes=None) -> Path:
    """Write out_dir/index.html, its PNG figures and report-model.json; return the index path.

    cal : a Calibration (the data pages), or None for a model-only page (then
    `model` is required). model : the model the parameter pages describe
    (default cal.model; a model file's own model when cal re-calibrated its session).
    board : the calibration's Board (default: parsed from the model's provenance);
    without one the pose figure is left out, saying why. crosscheck : the result of
    calibkit.crosscheck.run_crosscheck, or None, or {"skipped": reason}.
    command : the command line stated on the page (the caller's provenance; default
    DEFAULT_COMMAND, "calibkit.report.write_report (Python API)"). notes : extra lines
    shown at the top.

    Rendered into a temporary sibling folder and moved into place only when complete;
    an existing report at out_dir is replaced, other files there are kept.
    """
    if cal is None and model is None:
        raise CalibkitError("a report needs a calibration or a model")
    out = Path(out_dir).absolute()
    out.parent.mkdir(parents=True, exist_ok=True)
    carry = check_target(out)
    tmp = make_tmp(out)
    try:
        written = _render(tmp, cal=cal, model=model if model is not None else cal.model, board=board,
                          crosscheck=crosscheck, command=command, title=title, notes=list(notes or []))
        write_manifest(tmp, written)
        swap_into_place(tmp, out, carry)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out / INDEX


def _render(d: Path, *, cal, model, board, crosscheck, command, title, notes):
    from ..lens.files import save_model
    from ..provenance import calibkit_version
    version = calibkit_version()
    now = datetime.datetime.now(datetime.timezone.utc).astimezone().isoformat(timespec="seconds")
    prov = model.provenance or {}
    if board is None:
        board = board_of(prov)
    if command is None:
        command = DEFAULT_COMMAND
    name = title or f"calibkit report: {Path(str(prov.get('session') or 'model')).name}"
    written = [INDEX, MODEL_FILE]
    save_model(model, d / MODEL_FILE)
    sections = DATA_SECTIONS if cal is not None else MODEL_SECTIONS
    body = {}

    def fig(fn, fname, *a, **k):
        fn(*a, path=d / fname, **k)
        written.append(fname)
        return fname

    theta_obs = None
    if cal is not None:
        from ..calibration.session import observed_theta_max
        theta_obs = observed_theta_max(cal)
    elif prov.get("observed_fov_deg") is not None:
        theta_obs = math.radians(float(prov["observed_fov_deg"]) / 2)

    fov = _fov_facts(model)
    body["parameters"] = _parameters_section(model, fov, theta_obs, cal)
    rho_obs = None
    if cal is not None:
        from ..lens import ocam_np
        q = cal.observed[cal.inlier]
        rho_obs = np.linalg.norm(ocam_np.pixel_to_sensor(np.asarray(cal.model.params, np.float64), cal.model.order,
                                                         q), axis=1)
    f = fig(figures.rho_theta, "rho_theta.png", model, rho_observed=rho_obs, theta_obs=theta_obs)
    body["rho-theta"] = (
        "<p>The model's off-axis angle θ against the sensor radius ρ (the distance from the distortion centre "
        "after the affine correction), beside the three ideal fisheye projections with the same focal length "
        f"at the centre, f = a0 = {layout.a0(model.params):.2f} px. "
        + ("The shaded band is the range of ρ where corners were observed; outside it the polynomial is "
           "extrapolated. " if theta_obs is not None else "")
        + "The right panel shows which ideal projection the lens is closest to, and where it departs.</p>"
        + img(f, "theta(rho) against ideal projections"))

    if cal is not None:
        sigma_facts = _data_sections(body, cal, model, board, crosscheck, theta_obs, fig)
    else:
        sigma_facts = {}
        body["fov"] = _fov_section(model, fov, theta_obs, fig)
    body["limits"] = _limits_section(cal, model, theta_obs, crosscheck, sigma_facts)
    body["provenance"] = _provenance_section(model, version, now, command)
    body["summary"] = _summary_section(cal, model, fov, theta_obs, sigma_facts, notes)

    meta = (f'Made by calibkit <b id="calibkit-version">{escape(version)}</b> on {escape(now)} with '
            f'<code id="command">{escape(command)}</code>')
    parts = [(sid, heading, body[sid]) for sid, heading in sections]
    if cal is not None:  # the frames chosen from a video, the capture plan (report.frames)
        parts = report_frames.insert_after(parts, "uncertainty", report_frames.sections(cal, board, fig))
    page = document(name, meta, parts, generator=f"calibkit {version}")
    (d / INDEX).write_text(page, encoding="utf-8")
    return written


def _data_sections(body, cal, model, board, crosscheck, theta_obs, fig):
    """The sections only a calibration has (per image, residuals, histogram, coverage, poses,
    uncertainty, cross-check), into body; returns the uncertainty facts."""
    st = cal.stats()
    per = cal.per_image()
    body["per-image"] = _per_image_section(cal, per)
    f = fig(figures.residuals, "residuals.png", cal)
    body["residuals"] = (
        "<p>Each arrow starts at an observed corner and points to where the model puts it "
        "(predicted − observed), magnified by the factor in the title; the key arrow gives the scale. "
        "Outliers (rejected from the fit) are circled in red. A pattern in the arrows "
        "(all pointing outwards at the edge, swirls) is model error; random directions are noise.</p>"
        + img(f, "residual vectors"))
    f = fig(figures.histogram, "histogram.png", cal)
    body["histogram"] = (
        f"<p>Euclidean error of every corner, px: RMS {st['rms_px']:.3f}, median {st['median_px']:.3f}, "
        f"worst {st['max_px']:.3f} (inliers); with the {st['outliers']} outlier(s) the RMS is "
        f"{st['rms_all_px']:.3f}. The grey curve is the error distribution Gaussian noise of the fitted "
        f"level (σ = {cal.sigma_px:.3f} px per coordinate) would give; a heavy tail beyond it means "
        "gross detection errors or model error.</p>" + img(f, "residual histogram"))
    f = fig(figures.coverage, "coverage.png", cal.model, observed=cal.observed, images=cal.images,
            theta_obs=theta_obs)
    body["coverage"] = (
        f"<p>Every corner used, coloured by image, over the image frame; dotted curves are off-axis angles every "
        f"30°, the dashed curve is the edge of the model's valid region, the dash-dotted one the largest "
        f"angle a corner reached (θ = {math.degrees(theta_obs):.1f}°: a field of view of "
        f"{2 * math.degrees(theta_obs):.1f}° of the {model.fov_deg:.1f}° the image spans)"
        + (f"; the green outline is the trusted region the model file stores (field of view "
           f"{model.trusted.fov_deg:.1f}°, see the summary)" if getattr(model, "trusted", None) is not None else "")
        + ". Where there are no corners the model is constrained only by the polynomial's shape.</p>"
        + img(f, "observation coverage"))
    if board is not None:
        f = fig(figures.poses, "poses.png", cal, board)
        body["poses"] = (
            f"<p>Each board ("
            + (f"{board.cols}×{board.rows} inner corners, {1000 * board.square_m:g} mm squares"
               if board.kind == "checkerboard" else f"{board.spec()}: a grid of {board.cols}×{board.rows} corners")
            + ") as the "
            "outline of its inner-corner grid in the camera frame (x right, y down, z forward; drawn with up = −y), "
            "the dot at its first corner. Left: 3D view at equal scale; right: seen from above.</p>"
            + img(f, "board poses"))
    else:
        body["poses"] = ('<p class="note">Not drawn: the board geometry is unknown (no board given and '
                         "none in the model's provenance).</p>")
    gx, gy, sig = uncertainty_map(cal)
    f = fig(figures.uncertainty, "uncertainty.png", gx, gy, sig, image_size=model.image_size,
            observed=cal.observed, model=cal.model)
    body["uncertainty"], sigma_facts = _uncertainty_section(cal, gx, gy, sig, f)
    body["crosscheck"] = _crosscheck_section(crosscheck, cal, fig)
    return sigma_facts


def _fov_section(model, fov, theta_obs, fig):
    """The model-only page's field-of-view section."""
    f = fig(figures.coverage, "fov.png", model, theta_obs=theta_obs)
    return (
        f"<p>The image frame with off-axis angles every 30° and the edge of the valid region: "
        f"{fov['horizontal_deg']:.1f}° horizontally and {fov['vertical_deg']:.1f}° vertically through the "
        f"centre, {model.fov_deg:.1f}° to the farthest image corner (extrapolated; {_trusted_text(model.trusted)})"
        + (f"; the calibration's corners covered {2 * math.degrees(theta_obs):.1f}° (dash-dotted)"
           if theta_obs is not None else "") + ".</p>" + img(f, "field of view"))


def _summary_section(cal, model, fov, theta_obs, sigma_facts, notes):
    rows = [("lens model", f"{model.lensmodel} (order {model.order})"),
            ("image", f"{model.image_size[0]} × {model.image_size[1]} px"),
            ("distortion centre", f"({model.center[0]:.2f}, {model.center[1]:.2f}) px"),
            ("field of view", f"{_trusted_text(model.trusted)}; extrapolated {model.fov_deg:.1f}° to the image corners "
                              f"({fov['horizontal_deg']:.1f}° horizontal, {fov['vertical_deg']:.1f}° vertical "
                              "through the centre)")]
    if cal is not None:
        st = cal.stats()
        prov = cal.model.provenance or {}
        total = prov.get("images_total", len(cal.images) + len([r for r in cal.rejected]))
        rows += [("RMS reprojection error", f"{st['rms_px']:.3f} px (Euclidean, per corner; mrcal's per-coordinate "
                                            f"figure would be {st['rms_px'] / math.sqrt(2):.3f})"),
                 ("median / mean / worst", f"{st['median_px']:.3f} / {st['mean_px']:.3f} / {st['max_px']:.3f} px"),
                 ("corners", f"{st['corners_used']} used, {st['outliers']} outlier(s) rejected"),
                 ("images", f"{len(cal.images)} used of {total}, {len(cal.rejected)} rejected"),
                 ("noise level", f"σ = {cal.sigma_px:.3f} px per coordinate (from the residuals)"),
                 ("covered by corners", f"{2 * math.degrees(theta_obs):.1f}° of the {model.fov_deg:.1f}° field of view")]
        if sigma_facts:
            rows.append(("projection uncertainty", f"median {sigma_facts['median_covered']:.3f} px where the boards were, "
                                                   f"up to {sigma_facts['max_image']:.3f} px in the image (1σ)"))
        if cal.warp_m is not None:
            rows.append(("board bow", f"{1000 * cal.warp_m[0]:.2f} mm (x), {1000 * cal.warp_m[1]:.2f} mm (y)"))
    out = "".join(f'<p class="note">{escape(n)}</p>' for n in notes)
    return out + table(["", ""], rows)


def _per_image_section(cal, per):
    rows = [(r["image"], r["n"], num(r["mean_px"]), num(r["std_px"]), num(r["rms_px"]), num(r["max_px"]),
             r["outliers"]) for r in per]
    out = ["<p>Euclidean reprojection error over each image's inlier corners, px, worst image (largest mean) "
           "first, as OCamCalib's per-image table.</p>",
           table(["image", "corners", "mean px", "std px", "RMS px", "max px", "outliers"], rows,
                  num_cols=(1, 2, 3, 4, 5, 6), row_class=lambda k: "worst" if k == 0 else None,
                  table_id="per-image-table")]
    if cal.rejected:
        out.append("<h3>Images not used</h3>")
        out.append(table(["image", "reason"], [(r["image"], r["reason"]) for r in cal.rejected]))
    if cal.outliers:
        shown = sorted(cal.outliers, key=lambda o: -o["error_px"])[:40]
        out.append(f"<h3>Outlier corners ({len(cal.outliers)}{', worst 40 shown' if len(cal.outliers) > 40 else ''})</h3>")
        out.append(table(["image", "corner", "error px", "reason"],
                          [(o["image"], o["corner"], num(o["error_px"]), o["reason"]) for o in shown], num_cols=(1, 2)))
    return "\n".join(out)


def _uncertainty_section(cal, gx, gy, sig, fname):
    X, Y = np.meshgrid(gx, gy)
    cov = covered_region(cal, gx, gy)
    fin = np.isfinite(sig)
    c = cal.model.center
    k = np.unravel_index(np.nanargmin(np.where(fin, np.hypot(X - c[0], Y - c[1]), np.inf)), sig.shape)
    facts = {"centre": float(sig[k]),
             "median_covered": float(np.nanmedian(sig[cov & fin])) if (cov & fin).any() else float("nan"),
             "max_covered": float(np.nanmax(sig[cov & fin])) if (cov & fin).any() else float("nan"),
             "max_image": float(np.nanmax(sig)) if fin.any() else float("nan"),
             "covered_fraction": float(np.mean(cov[fin])) if fin.any() else float("nan")}
    text = (
        "<p>The 1σ uncertainty of where the model projects a ray, px: the covariance of the intrinsics "
        f"(σ² (JᵀJ)⁻¹ from the refinement's Jacobian, with σ = {cal.sigma_px:.3f} px the observed residual level) "
        "propagated through world2cam at each pixel's ray, as mrcal's <code>projection_uncertainty</code> does. "
        "The dots are the observed corners: the uncertainty grows where they are thin.</p>"
        + table(["where", "1σ px"], [
            ("at the distortion centre", num(facts["centre"])),
            (f"median over the region the boards covered ({100 * facts['covered_fraction']:.0f}% of the valid image)",
             num(facts["median_covered"])),
            ("worst inside that region", num(facts["max_covered"])),
            ("worst anywhere in the image (extrapolated)", num(facts["max_image"]))], num_cols=(1,))
        + "<p>The rays are held fixed in the camera frame, so this includes the part of the centre's uncertainty "
          "that a small rotation of the camera frame would absorb (the board poses absorb it in the fit); "
          "mrcal's figure removes that part, so it is smaller near the data. On a known lens "
          "(<code>benchmarks/uncertainty_mc.py</code>: repeated noise draws of 0.1 px, 14 views) the actual "
          "error of the fitted model at fixed rays is 0.97 of this prediction; after the best rotation of the "
          "camera frame it is about 0.65 of it.</p>"
        + img(fname, "projection uncertainty map"))
    return text, facts


def _attr(o, name, default=None):
    if isinstance(o, dict):
        return o.get(name, default)
    return getattr(o, name, default)


def _count(v):
    if v is None:
        return "—"
    return str(len(v)) if isinstance(v, (list, tuple)) else str(v)


def _crosscheck_section(cc, cal, fig):
    if cc is None or (isinstance(cc, dict) and "fits" not in cc):
        why = cc.get("skipped") if isinstance(cc, dict) else None
        return ('<p class="note">The cross-check was not run'
                + (f": {escape(why)}" if why else "") + ". Without it nothing on this page shows model error.</p>")
    st = cal.stats()
    ck = cc.get("calibkit") or {}
    rows = [(_attr(ck, "name", "calibkit"), _attr(ck, "lensmodel", cal.model.lensmodel), num(_attr(ck, "rms_px", st["rms_px"])),
             num(_attr(ck, "median_px", st["median_px"])), num(_attr(ck, "max_px", st["max_px"])),
             _count(_attr(ck, "outliers", st["outliers"])), _count(_attr(ck, "images_used", len(cal.images))),
             _count(_attr(ck, "images_dropped", cal.rejected)), num(_attr(ck, "seconds", cal.seconds), ".1f"), "")]
    dropped = []
    for p in cc.get("fits") or []:
        ok = bool(_attr(p, "ok", True))
        rows.append((_attr(p, "name", "?"), _attr(p, "lensmodel", ""), num(_attr(p, "rms_px")),
                     num(_attr(p, "median_px")), num(_attr(p, "max_px")), _count(_attr(p, "outliers")),
                     _count(_attr(p, "images_used")), _count(_attr(p, "images_dropped")),
                     num(_attr(p, "seconds"), ".1f"),
                     ("raw", '<span class="good">ok</span>') if ok
                     else ("raw", f'<span class="bad">failed</span>: {escape(_attr(p, "reason", ""))}')))
        for r in _attr(p, "images_dropped") or []:
            if isinstance(r, dict):
                dropped.append((_attr(p, "name", "?"), r.get("image", "?"), r.get("reason", "")))
    out = ["<p>Independent lens models fitted to the very corners calibkit used. Figures are comparable: RMS, "
           "median and worst of the per-corner Euclidean error over each fit's inliers, px.</p>",
           table(["fit", "lens model", "RMS px", "median px", "worst px", "outliers", "images used",
                   "images dropped", "time s", "status"], rows, num_cols=(2, 3, 4, 5, 6, 7, 8),
                  table_id="crosscheck-table")]
    if dropped:
        out.append("<h3>Images a peer fit dropped</h3>" + table(["fit", "image", "reason"], dropped))
    diffs = cc.get("diffs") or []
    if diffs:
        out.append("<h3>Projection differences</h3><p>For each pair “A vs B”: A's rays through a grid of pixels, "
                   "turned by the rotation between the two camera frames that fits best (the board poses absorb "
                   "such a rotation; given below), projected by B; the map is the distance to the pixel. Inside "
                   "the region the corners cover (white dashes) a difference beyond the sampling error is model "
                   "error of one of them; outside it both models extrapolate. The verdict compares it with the "
                   "threshold.</p>")
        out.append(table(["peer", "within threshold", "threshold px", "median px", "p95 px", "rotation deg", "verdict"],
                          [(_attr(x, "name"), f"{100 * float(_attr(x, 'agree_fraction', float('nan'))):.1f}%",
                            num(_attr(x, "threshold_px"), ".3g"), num(_attr(x, "median_px")), num(_attr(x, "p95_px")),
                            num(math.degrees(float(np.linalg.norm(np.asarray(_attr(x, "rotation_rad", [np.nan] * 3),
                                                                                float)))), ".4f"),
                            _attr(x, "verdict", "")) for x in diffs], num_cols=(1, 2, 3, 4, 5),
                          table_id="diff-table"))
        for i, x in enumerate(diffs):
            f = fig(figures.crosscheck_diff, f"crosscheck-{i}-{_slug(_attr(x, 'name'))}.png", x,
                    image_size=cal.model.image_size, observed=cal.observed)
            out.append(f'<h3 id="diff-{i}">{escape(_attr(x, "name"))}</h3>'
                       + img(f, f"projection difference {_attr(x, 'name')}"))
    else:
        out.append("<p>No projection differences were computed.</p>")
    return "\n".join(out)


def _parameters_section(model, fov, theta_obs, cal):
    sd = model.stdev if model.stdev is not None else [float("nan")] * len(model.params)
    rows = []
    # a sensor field's coefficients: one line below, not 2 nx ny rows (zip stops at the OCam part)
    for name, v, s in zip(layout.params_info(model.order), layout.ocam_part(model.params, model.order), sd):
        rel = abs(s / v) if np.isfinite(s) and v != 0 else float("nan")
        rows.append((name, f"{v:.9g}", "—" if not np.isfinite(s) else f"± {s:.3g}",
                     "—" if not np.isfinite(rel) else f"{100 * rel:.2g}%"))
    out = ["<p>In calibkit's conventions: g(ρ) = a0 + a2 ρ² + … ; pixel = A s + (cx, cy) with A = [[1, e], [d, c]], "
           "centre 0-based (x = column, y = row). Standard deviations are σ² (JᵀJ)⁻¹ at the solution "
           "(sampling error only; d is tied to e in the fit, so they share one figure).</p>",
           table(["parameter", "value", "1σ", "relative"], rows, num_cols=(1, 2, 3), table_id="params-table")]
    if model.field_shape is not None:
        from ..lens import field
        out.append(f"<p>{escape(field.describe(layout.field_block(model.params, model.order), model.image_size))}.</p>")
    if model.stdev is None:
        out.append('<p class="note">This model file carries no standard deviations.</p>')
    facts = [("field of view, trusted", _trusted_text(model.trusted)),
             ("field of view, valid region (extrapolated)", f"{model.fov_deg:.2f}° (θ max "
                                                            f"{math.degrees(model.theta_max):.2f}°, "
                                                            f"ρ max {model.rho_max:.1f} px)"),
             ("horizontal / vertical through the centre", f"{fov['horizontal_deg']:.2f}° / {fov['vertical_deg']:.2f}°"),
             ("fast inverse's worst error", f"{model.fast_error_px:.2g} px (against the exact root)")]
    if theta_obs is not None:
        facts.append(("covered by the calibration's corners", f"{2 * math.degrees(theta_obs):.2f}°"))
    return "\n".join(out) + table(["", ""], facts) + f"<p>{TRUSTED_DEFINITION}</p>"


def _limits_section(cal, model, theta_obs, cc, sf):
    items = []
    if cal is not None:
        st = cal.stats()
        items.append(
            f"<li><b>The residual RMS ({st['rms_px']:.3f} px over {st['corners_used']} corners) measures how well the "
            "model fits these corners</b>, not how accurate it is elsewhere. It is small wherever the polynomial can "
            "follow the data, even if the data leave parts of the image empty; beyond the largest observed angle "
            + (f"(θ = {math.degrees(theta_obs):.1f}°) " if theta_obs is not None else "")
            + "the model is an extrapolation. A fit with more parameters lowers it without being more accurate.</li>")
        r = model.trusted
        items.append("<li><b>The trusted region is where the corners support the model</b>"
                     + (f" ({r.fov_deg:.1f}° of the {model.fov_deg:.1f}° the polynomial reaches inside the image): "
                        "its uncertainty test is the sampling error below, so it does not catch model error inside the "
                        "covered angles; outside it, figures computed with the model (undistorted views, rays, heights) "
                        "rest on extrapolation.</li>" if r is not None else
                        ": this model file has none (made before calibkit stored it, or imported), so it is unknown, "
                        "and every angle beyond the calibration's corners is extrapolated.</li>"))
        items.append(
            "<li><b>The uncertainty map is sampling error under the model</b>"
            + (f" (median {sf['median_covered']:.3f} px where the boards were)" if sf else "")
            + ": how far the fitted parameters may be from the best "
            f"{model.lensmodel} because of the corners' random noise, σ = {cal.sigma_px:.3f} px per coordinate, "
            "assumed independent and Gaussian. It does not include <i>model error</i> (a lens the polynomial "
            "cannot follow: its residuals are then not noise, yet are counted as noise), nor errors shared by all "
            "corners: a detector's bias, a printed square that is not the stated size (that scales the poses, "
            "not the lens), a board less flat than the modelled bow, rolling shutter or motion blur.</li>")
    else:
        items.append("<li><b>This page describes a model file only.</b> Without the corners it was fitted to, nothing "
                     "here says how well it fits, where it was constrained by data, or how uncertain it is; "
                     "the standard deviations, if the file has them, are the fit's sampling error only.</li>")
    if cc is not None and isinstance(cc, dict) and "fits" in cc:
        items.append("<li><b>The cross-check differences are where model error shows.</b> An independent lens model "
                     "fitted to the same corners agrees with calibkit's within the sampling error only where both "
                     "can follow the lens; a difference above the uncertainty in the covered region means at least one "
                     "cannot. Both use the same corners, so a bias of the detector is invisible to the "
                     "cross-check too.</li>")
    else:
        items.append("<li><b>No cross-check on this page</b>: model error (a lens the polynomial cannot follow) is "
                     "visible only as structure in the residual vectors.</li>")
    items.append("<li>All figures are for this camera as it was when the images were taken: focus, temperature and "
                 "a lens mount that shifts all change the lens.</li>")
    return "<ul>" + "\n".join(items) + "</ul>"


def _provenance_section(model, version, now, command):
    prov = model.provenance or {}
    rows = [("report made by", f"calibkit {version}"), ("report date", now), ("report command", ("raw", f"<code>{escape(command)}</code>"))]
    for key, label in (("calibkit_version", "model made by calibkit"), ("date", "model date"),
                       ("command", "model command"), ("session", "session"), ("board", "board"),
                       ("images_total", "images in the session"), ("images_used", "images used"),
                       ("rms_px", "RMS px (model file)"), ("sigma_px", "σ px per coordinate"),
                       ("observed_fov_deg", "field of view covered by corners, deg"), ("source", "source"),
                       ("note", "note")):
        if key in prov and prov[key] is not None:
            v = prov[key]
            v = f"{v:.4g}" if isinstance(v, float) else v
            rows.append((label, ("raw", f"<code>{escape(v)}</code>") if key == "command" else v))
    rows.append(("model file", ("raw", f'<a href="{MODEL_FILE}">{MODEL_FILE}</a> (the model this page describes, '
                                       "calibkit JSON, beside it)")))
    return table(["", ""], rows)
