"""Calibrate a session folder: detect (or read cached) corners, check them, solve."""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..session_folder import read_session
from ..errors import CalibkitError
from .pipeline import MIN_VIEWS, Calibration, solve


# A calibration that cannot be right is refused, nothing written (README, "A calibration that
# cannot be right"): above BOARD_CHECK_RMS_PX the board size is checked against what the images
# show, and a checkerboard the images show at another size is refused, naming it; above
# MAX_RMS_PX any board is refused. Corners found to a tenth of a pixel on a lens the model can
# follow give 0.1-0.5 px; a model that cannot follow the lens (order 3 on 190 degrees) about 1.
BOARD_CHECK_RMS_PX = 1.0
MAX_RMS_PX = 5.0

# The rectified search covers the off-axis angles the first-pass corners span, widened
# by this much each way (rad): a missed board is often just beyond them, at the rim.
RECTIFIED_MARGIN = np.radians(15.0)


def usable_views(results, board, partial=False):
    """Stack the found corners: (V, N, 2), names, rejected [{image, reason}], image size.
    partial : also the views of a part of a checkerboard (detector "partial"); without, they are
    left out (and not listed as rejected): they join a calibration once `check_partial` has
    checked them against a model of the whole views."""
    found = [r for r in results if r.status == "found" and (partial or r.detector != "partial")]
    rejected = [{"image": r.image, "reason": r.status.replace("_", " ") + (f": {r.reason}" if r.reason else "")}
                for r in results if r.status != "found"]
    sizes = {r.image_size for r in found}
    if len(sizes) > 1:
        # one camera, one resolution: the most common size wins, the others are rejected
        common = max(sizes, key=lambda s: sum(r.image_size == s for r in found))
        for r in found:
            if r.image_size != common:
                rejected.append({"image": r.image, "reason": f"image size {r.image_size} differs from {common}"})
        found = [r for r in found if r.image_size == common]
    if not found:
        return None, [], rejected, None
    q = np.stack([r.corners for r in found])
    return q, [r.image for r in found], rejected, found[0].image_size


def calibrate(session, *, board=None, square_m=None, order=4, warp=True, robust=True,
              progress=False, use_cache=True, log=None, command=None, rectified=True, field=None) -> Calibration:
    """Calibrate the session folder `session` (``images/`` + ``session.toml``).

    Two passes: the views the detectors find in the images are calibrated; then, with
    rectified=True, each image where no board was found is searched again in rectified
    perspective views through that first model (`detect.rectified`), and when that
    finds boards, everything is calibrated again.

    board : overrides session.toml's board, as `session_folder.read_session` takes it: a Board,
    or its size in the kind's own units, (cols, rows) or '[KIND:]COLSxROWS' (8x6 inner corners,
    charuco:11x8 squares, aprilgrid:6x4 tags); square_m (metres) overrides its square.
    order : 2..6, or "auto": chosen by error on held-out views (calibration.order; the
    first pass then uses the default order 4).
    field : (nx, ny) or None: the final OCam calibration refined with a sensor field of nx by ny
    coefficients (calibration.fieldfit, lens.field), for a lens the OCam model cannot follow.
    Returns a Calibration whose ``rejected`` lists every image not used and why, and
    whose ``detections`` gives per image the method that found it and its dropped corners.
    """
    from ..detect import detect_session
    from ..provenance import calibkit_version, now_iso
    s = read_session(session, board, square_m)
    results = detect_session(s, progress=progress, use_cache=use_cache)
    q, names, rejected, size = usable_views(results, s.board)
    readable = [r for r in results if r.status != "unreadable"]
    if not readable:
        raise CalibkitError(f"{s.path}: none of the {len(results)} image(s) could be read")
    parts = sum(r.status == "found" and r.detector == "partial" for r in results)
    if q is None:
        raise _no_board(s, readable, parts)
    if len(names) < MIN_VIEWS:
        missed = [r for r in readable if r.image not in names]
        part = (f" (and {parts} more show a part of it: a part is checked against a calibration of whole views, "
                f"which needs at least {MIN_VIEWS})") if parts else ""
        raise CalibkitError(f"only {len(names)} of {len(results)} image(s) show the {'whole ' if parts else ''}"
                            f"{s.board.cols}x{s.board.rows} board{part}; calibration needs at least {MIN_VIEWS}"
                            + _size_hint(s, missed))
    prov = {"date": now_iso(), "calibkit_version": calibkit_version(),
            "command": command or "calibkit.calibrate (Python API)",
            "session": str(Path(s.path).resolve()), "board": s.board.spec()}
    first_order = 4 if order == "auto" else order
    run = lambda q, names, k: solve(q, names, s.board, size, order=k, warp=warp, robust=robust,  # noqa: E731
                                    provenance=prov, log=log)
    cal = run(q, names, first_order)
    check_plausible(cal, s)  # before the rectified search: a wrong board costs minutes there
    checked = check_partial(cal, results, s)
    results = [checked.get(r.image, r) for r in results]
    second = any(r.status == "found" for r in checked.values())
    second_pass = None
    if rectified:
        second_pass = {}
        again = redetect_missed(cal, results, s, log=log, use_cache=use_cache, record=second_pass)
        results = [again.get(r.image, r) for r in results]
        second = second or any(r.status == "found" for r in again.values())
    q, names, rejected, size = usable_views(results, s.board, partial=True)
    bow = bow_terms(results, names, s.board)
    run = lambda q, names, k: solve(q, names, s.board, size, order=k, warp=warp, robust=robust,  # noqa: E731
                                    provenance=prov, log=log, bow=bow)
    selection = None
    if order == "auto":
        from .order import select_order
        _, cal, selection = select_order(q, names, s.board, size, warp=warp, robust=robust, provenance=prov,
                                         log=log, bow=bow)
    elif second:
        (log or (lambda m: None))(f"second pass: calibrating {len(names)} views")
        cal = run(q, names, order)
    if field is None:  # with a field its own residual split replaces the OCam one this refines
        _model_error_at_highest_order(cal, q, names, run)
    if second or selection is not None:
        check_plausible(cal, s)
    if field is not None:
        from .fieldfit import refine_with_field
        cal = refine_with_field(cal, s.board, field, log=log)
    cal.rejected = rejected + cal.rejected
    cal.detections = {r.image: detection_summary(r, s.board) for r in results}
    st = cal.stats()
    theta_obs = observed_theta_max(cal)
    cal.model = cal.model.with_provenance(
        rms_px=st["rms_px"], rms_definition="root mean square of per-corner Euclidean error, px",
        outliers=st["outliers"], images_total=len(results), images_used=len(cal.images),
        images_rejected=cal.rejected, sigma_px=cal.sigma_px,
        board_warp_m=None if cal.warp_m is None else [float(v) for v in cal.warp_m],
        observed_fov_deg=math.degrees(2 * theta_obs), model_error=cal.model_error)
    from .trusted import calibration_region
    cal.model = cal.model.with_trusted(calibration_region(cal, s.board.cols))
    if selection is not None:
        cal.model = cal.model.with_provenance(order_selection=selection)
    cal.order_selection = selection
    cal.second_pass = second_pass
    return cal


def _model_error_at_highest_order(cal, q, names, run):
    """Where the residual is mostly model error (calibration.modelerror, above the trusted
    region's accuracy), calibrate once more at the highest order and keep its systematic part
    in cal.model_error["highest_order_systematic_px"]: the measurement that tells a polynomial
    too low (it falls) from a lens outside the model's form (it stays). Costs one more solve,
    only then."""
    from ..lens.layout import ORDERS
    from .trusted import DEFAULT_THRESHOLD_PX
    me = cal.model_error
    if me is None or me["systematic_px"] <= DEFAULT_THRESHOLD_PX:
        return
    top = max(ORDERS)
    other = cal if cal.model.order == top else None
    if other is None:
        try:
            other = run(q, names, top)
        except CalibkitError:
            return
    if other.model_error is not None:
        cal.model_error = {**me, "highest_order_systematic_px": other.model_error["systematic_px"]}


def check_plausible(cal, s):
    """Refuse (CalibkitError) a calibration that cannot be right: RMS above BOARD_CHECK_RMS_PX
    with a checkerboard the images show at another size (the size that fits is named: a board
    given smaller than it is "finds" parts of it with wrong corner numbers), or RMS above
    MAX_RMS_PX whatever the board."""
    rms = cal.stats()["rms_px"]
    if not rms > BOARD_CHECK_RMS_PX:
        return
    b = s.board
    if not b.self_identifying:
        from ..detect import matching_board_sizes
        from ..detect.board_size import fits_in
        names = set(cal.images)
        used = [p for p in s.images if p.name in names] or list(s.images)
        norm = (max(b.cols, b.rows), min(b.cols, b.rows))
        for p in used[:3]:
            # a size inside the asked one is the quick check finding a part of a foreshortened
            # board (opencv-omnidir's 6x9 shows as 5x3): only a size beyond it says the board is other
            found = matching_board_sizes(p)
            sizes = [f for f in found if not fits_in(f, norm)]
            if sizes:
                other = ", ".join(f"{c}x{r}" for c, r in sizes)
                raise CalibkitError(f"board {b.cols}x{b.rows} looks wrong for {s.path}: the calibration's RMS is "
                                    f"{rms:.2f} px (above {BOARD_CHECK_RMS_PX:g} px) and {p.name} shows a {other} "
                                    f"board; calibrate with --board {sizes[0][0]}x{sizes[0][1]} (nothing written)")
            if found:
                break
    if rms > MAX_RMS_PX:
        raise CalibkitError(f"{s.path}: the calibration's RMS is {rms:.1f} px, above the {MAX_RMS_PX:g} px that no "
                            f"right calibration reaches: check the board ({b.spec()}: its size, kind and dictionary) "
                            "against the printed one (nothing written)")


def _no_board(s, readable, parts=0) -> CalibkitError:
    """The error for a board size that matches no image, naming the sizes that would; parts:
    how many images show a part of it. A size inside the board's is no evidence against it
    then: a board cut by every view shows such parts, and so does a smaller board seen whole."""
    if s.board.self_identifying:
        why = next((r.reason for r in readable if r.reason), "")
        return CalibkitError(f"no image in {s.path} shows enough of the {s.board.spec()} board"
                             + (f" (e.g. {readable[0].image}: {why})" if why else ""))
    size = f"{s.board.cols}x{s.board.rows}"
    sizes, where = _matching_sizes(s, readable)
    hint = _hint(sizes, where)
    if not parts:
        return CalibkitError(f"board {size} matches no image in {s.path}"
                             + (hint or "; no other board size matched either"))
    from ..detect.board_size import fits_in
    norm = (max(s.board.cols, s.board.rows), min(s.board.cols, s.board.rows))
    if any(not fits_in(f, norm) for f in sizes):
        return CalibkitError(f"board {size} matches no image in {s.path}{hint}")
    part = ", ".join(f"{c}x{r}" for c, r in sizes)
    return CalibkitError(f"no image in {s.path} shows the whole {size} board; {parts} image(s) show a part of it"
                         + (f" ({part} at most, in {where}: if that is the board, calibrate with --board "
                            f"{sizes[0][0]}x{sizes[0][1]})" if sizes else "")
                         + f", and a part is checked only against a calibration of at least {MIN_VIEWS} whole views")


def _matching_sizes(s, results):
    """(sizes, image): the board sizes the first of a few of these images (detection results)
    shows (`detect.matching_board_sizes`), ([], None) when none does."""
    from ..detect import matching_board_sizes
    for r in results[:3]:  # a strongly distorted board can escape the quick check in one image: ask a few
        sizes = matching_board_sizes(next(p for p in s.images if p.name == r.image))
        if sizes:
            return sizes, r.image
    return [], None


def _size_hint(s, results) -> str:
    """'; 8x6 would match (in a.jpg)': the board sizes the first of a few of these images
    (detection results) shows, or '' when none does."""
    return _hint(*_matching_sizes(s, results))


def _hint(sizes, where) -> str:
    return f"; {', '.join(f'{c}x{r}' for c, r in sizes)} would match (in {where})" if sizes else ""


def detection_summary(r, board=None) -> dict:
    """Per image: status, the method that found it, corners used and dropped (with reasons);
    a partial view (method "partial") also its lattice (cols' x rows' inner corners seen) and
    whether its place on the board is known along board x and y (`detect.partial.bow_known`,
    given the board)."""
    out = {"status": r.status, "method": r.detector, "corners_used": r.n_used, "dropped": len(r.dropped),
           "dropped_corners": [dict(d) for d in r.dropped], "reason": r.reason}
    if r.lattice:
        from ..detect.partial import bow_known
        out["lattice"] = {"size": list(r.lattice["size"]), "places": len(r.lattice["placements"])}
        if board is not None:
            out["lattice"]["place_known"] = list(bow_known(r.lattice, board))
    return out


def _facing(cal: Calibration) -> int:
    """The side (+1 / -1, see `detect.rectified.pose_fit`) most first-pass boards show."""
    from ..poses import matrix_of
    side = np.sign([matrix_of(r)[:, 2] @ t for r, t in zip(cal.rvecs, cal.tvecs)])
    return int(np.sign(side.sum()))


def _missing_rays(cal: Calibration, r, board):
    """(M, 3) camera-frame points of the markers whose decoding could give a corner that a found
    view of a marker board lacks, and that its first-pass pose puts wholly inside the image and
    the lens's view (a marker cut by the edge decodes in no view: only whole ones can add a
    corner); None when the view has no pose of its own (then it is searched whole)."""
    from ..detect.markers import marker_layout
    from ..poses import matrix_of
    missing = ~np.isfinite(r.corners[:, 0])
    if r.image not in cal.images:
        return None if missing.any() else np.zeros((0, 3))
    markers, adjacent = marker_layout(board)
    ids = sorted({int(m) for m in adjacent[missing].ravel() if m >= 0})
    if not ids:
        return np.zeros((0, 3))
    i = cal.images.index(r.image)
    xy = np.concatenate([markers[m] for m in ids])  # (4 M, 2) board metres
    p = np.column_stack([xy, np.zeros(len(xy))]) @ matrix_of(cal.rvecs[i]).T + cal.tvecs[i]
    q = cal.model.world2cam(p)
    w, h = cal.model.image_size
    inside = np.isfinite(q).all(axis=1) & (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)
    whole = inside.reshape(-1, 4).all(axis=1)
    return p.reshape(-1, 4, 3)[whole].reshape(-1, 3)


def recalibrate_model_session(model, session, *, progress=False, log=None, command=None):
    """(Calibration, Board, note): the session a model file names (its provenance) calibrated
    again, with the model's board (in its kind's own units), order, sensor field and board warp: for
    what needs the corners and covariance a model file does not hold (the report, the capture
    plan). note: why the figures are not the file's (the session's images changed), else None."""
    from ..boards import board_from_spec
    from ..session_folder import read_session
    prov = model.provenance or {}
    try:
        board = board_from_spec(prov["board"]) if prov.get("board") else read_session(session).board
    except CalibkitError:  # a board spec this calibkit cannot read: the session's own
        board = read_session(session).board
    (log or (lambda m: None))(f"calibrating the model's session {session} again")
    cal = calibrate(session, board=board.size, square_m=board.square_m, order=model.order,
                    warp=prov.get("board_warp_m") is not None, progress=progress, log=log, command=command,
                    field=model.field_shape)
    used = prov.get("images_used")
    note = None
    if isinstance(used, int) and not isinstance(used, bool) and used != len(cal.images):
        note = (f"the model file was calibrated from {used} image(s) of {session}, which now gives "
                f"{len(cal.images)}: the figures are those of calibrating its images as they are now, not the "
                "file's calibration")
    return cal, board, note


def bow_terms(results, names, board) -> np.ndarray:
    """(V, 2) for the views `names`: 1 where the view's corners' board column (row) numbers are
    known, so the bow's x (y) term bends it (calibration.residuals.view_basis), 0 where not (a
    partial view's place on the board, `detect.partial.bow_known`)."""
    from ..detect.partial import bow_known
    by = {r.image: r for r in results}
    return np.array([bow_known(by[n].lattice, board) for n in names], np.float64).reshape(-1, 2)


def check_partial(cal: Calibration, results, session) -> dict:
    """{image: ImageCorners} for the partial checkerboard views (detector "partial"): kept when
    their corners fit one board pose under the model of the whole views (cal.model) to
    detect.rectified.MAX_FIT_FRACTION of their median square (RMS) with the board facing as the
    whole views' boards do, else status "not_found" with the reason. A wrong lattice (a
    corner order slipped by a row or column) is off by a square; the pose does not depend on
    where on the board the lattice lies (`detect.partial`). A kept view's places on the board
    are then narrowed by the board edges its image shows (`detect.rectified.resolve_place`)."""
    from ..detect.rectified import MAX_FIT_FRACTION, camera_along, pose_fit, resolve_place
    from ..detect.refine import local_square_px
    from ..detect.session import image_name
    from ..images import decode_gray
    board = session.board
    paths = {image_name(session, p): p for p in session.images}
    facing = _facing(cal)
    out = {}
    for r in results:
        if r.status != "found" or r.detector != "partial":
            continue
        size = "x".join(str(v) for v in r.lattice["size"])
        if r.image_size != tuple(cal.model.image_size):
            out[r.image] = replace(r, status="not_found", corners=None, detector=None,
                                   reason=f"{r.reason}; partial {size}: image size {r.image_size} differs from "
                                          f"{tuple(cal.model.image_size)}")
            continue
        ok = np.isfinite(r.corners[:, 0])
        d = np.nanmean(cal.model.cam2world(r.corners[ok]), axis=0)
        fit = pose_fit(cal.model, camera_along(d), r.corners, board) if np.all(np.isfinite(d)) else None
        limit = MAX_FIT_FRACTION * float(np.nanmedian(local_square_px(r.corners, board)))
        if fit is None:
            why = "no board pose fits its corners under the first model"
        elif facing and fit[1] != facing:
            why = "its corner order makes the board face the other way from the whole views' boards"
        elif not fit[0] <= limit:
            why = (f"its corners fit one board pose to {fit[0]:.2f} px RMS under the first model (limit "
                   f"{limit:.2f} px, {MAX_FIT_FRACTION} x the median square)")
        else:
            kept = replace(r, reason=f"{r.reason}; fits one board pose under the first model to "
                                     f"{fit[0]:.2f} px RMS (limit {limit:.2f} px)")
            gray, _ = decode_gray(Path(paths[r.image]).read_bytes())
            out[r.image] = kept if gray is None else resolve_place(gray, cal.model, kept, board)
            continue
        out[r.image] = replace(r, status="not_found", corners=None, detector=None,
                               reason=f"{r.reason}; partial {size} refused: {why}")
    return out


def redetect_missed(cal: Calibration, results, session, log=None, use_cache=True, record=None) -> dict:
    """`detect.second_pass.search_missed` through the first model, cal.model: over the off-axis
    angles the first pass's inlier corners cover (+- RECTIFIED_MARGIN), the boards facing as
    most of the first pass's do, and, on a marker board, each found view's missing markers as
    its first-pass pose puts them (`_missing_rays`)."""
    from ..detect.second_pass import search_missed
    same = [r for r in results if r.image_size == tuple(cal.model.image_size)]
    where = ({r.image: _missing_rays(cal, r, session.board) for r in same if r.status == "found"}
             if session.board.self_identifying else None)
    rays = cal.model.cam2world(cal.observed[cal.inlier])
    theta = np.arccos(np.clip(rays[:, 2], -1, 1))
    lo = max(0.0, float(np.nanmin(theta)) - RECTIFIED_MARGIN)
    hi = min(float(cal.model.theta_max), float(np.nanmax(theta)) + RECTIFIED_MARGIN)
    return search_missed(cal.model, results, session, theta_range=(lo, hi), facing=_facing(cal),
                         missing_rays=where, log=log, use_cache=use_cache, record=record)


def observed_theta_max(cal: Calibration) -> float:
    """Largest off-axis angle (rad) among the observed corners: the model is
    extrapolated beyond it."""
    from ..lens.ocam_np import theta_of_pixels
    m = cal.model
    return float(np.nanmax(theta_of_pixels(m.params, m.order, cal.observed[cal.inlier], m.rho_max)))
