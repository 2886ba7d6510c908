"""Calibrate a session folder: detect (or read cached) corners, check them, solve."""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..boards import read_session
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


def usable_views(results, board):
    """Stack the found corners: (V, N, 2), names, rejected [{image, reason}], image size."""
    found = [r for r in results if r.status == "found"]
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
              progress=False, use_cache=True, log=None, command=None, rectified=True) -> Calibration:
    """Calibrate the session folder `session` (``images/`` + ``session.toml``).

    Two passes: the views the detectors find in the images are calibrated; then, with
    rectified=True, each image where no board was found is searched again in rectified
    perspective views through that first model (`detect.rectified`), and when that
    finds boards, everything is calibrated again.

    board : (cols, rows) inner corners, overriding session.toml; square_m likewise.
    order : 2..6, or "auto": chosen by error on held-out views (calibration.order; the
    first pass then uses the default order 4).
    Returns a Calibration whose ``rejected`` lists every image not used and why, and
    whose ``detections`` gives per image the method that found it and its dropped corners.
    """
    from ..detect import detect_session
    from ..lens.files import calibkit_version, now_iso
    s = read_session(session, board, square_m)
    results = detect_session(s, progress=progress, use_cache=use_cache)
    q, names, rejected, size = usable_views(results, s.board)
    readable = [r for r in results if r.status != "unreadable"]
    if not readable:
        raise CalibkitError(f"{s.path}: none of the {len(results)} image(s) could be read")
    if q is None:
        raise _no_board(s, readable)
    if len(names) < MIN_VIEWS:
        raise CalibkitError(f"only {len(names)} of {len(results)} image(s) show the board; "
                            f"calibration needs at least {MIN_VIEWS}")
    prov = {"date": now_iso(), "calibkit_version": calibkit_version(),
            "command": command or "calibkit.calibrate (Python API)",
            "session": str(Path(s.path).resolve()), "board": s.board.spec()}
    first_order = 4 if order == "auto" else order
    run = lambda q, names, k: solve(q, names, s.board, size, order=k, warp=warp, robust=robust,  # noqa: E731
                                    provenance=prov, log=log)
    cal = run(q, names, first_order)
    check_plausible(cal, s)  # before the rectified search: a wrong board costs minutes there
    second = False
    if rectified:
        again = redetect_missed(cal, results, s, log=log, use_cache=use_cache)
        results = [again.get(r.image, r) for r in results]
        q, names, rejected, size = usable_views(results, s.board)
        second = any(r.status == "found" for r in again.values())
    selection = None
    if order == "auto":
        from .order import select_order
        _, cal, selection = select_order(q, names, s.board, size, warp=warp, robust=robust, provenance=prov,
                                         log=log)
    elif second:
        (log or (lambda m: None))(f"second pass: calibrating {len(names)} views")
        cal = run(q, names, order)
    if second or selection is not None:
        check_plausible(cal, s)
    cal.rejected = rejected + cal.rejected
    cal.detections = {r.image: detection_summary(r) for r in results}
    st = cal.stats()
    theta_obs = observed_theta_max(cal)
    cal.model = cal.model.with_provenance(
        rms_px=st["rms_px"], rms_definition="root mean square of per-corner Euclidean error, px",
        outliers=st["outliers"], images_total=len(results), images_used=len(cal.images),
        images_rejected=cal.rejected, sigma_px=cal.sigma_px,
        board_warp_m=None if cal.warp_m is None else [float(v) for v in cal.warp_m],
        observed_fov_deg=math.degrees(2 * theta_obs))
    from .trusted import calibration_region
    cal.model = cal.model.with_trusted(calibration_region(cal, s.board.cols))
    if selection is not None:
        cal.model = cal.model.with_provenance(order_selection=selection)
    cal.order_selection = selection
    return cal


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
        names = set(cal.images)
        used = [p for p in s.images if p.name in names] or list(s.images)
        norm = (max(b.cols, b.rows), min(b.cols, b.rows))
        for p in used[:3]:
            sizes = matching_board_sizes(p)
            if sizes and norm not in sizes:
                other = ", ".join(f"{c}x{r}" for c, r in sizes)
                raise CalibkitError(f"board {b.cols}x{b.rows} looks wrong for {s.path}: the calibration's RMS is "
                                    f"{rms:.2f} px (above {BOARD_CHECK_RMS_PX:g} px) and {p.name} shows a {other} "
                                    f"board; calibrate with --board {sizes[0][0]}x{sizes[0][1]} (nothing written)")
            if sizes:
                break
    if rms > MAX_RMS_PX:
        raise CalibkitError(f"{s.path}: the calibration's RMS is {rms:.1f} px, above the {MAX_RMS_PX:g} px that no "
                            f"right calibration reaches: check the board ({b.spec()}: its size, kind and dictionary) "
                            "against the printed one (nothing written)")


def _no_board(s, readable) -> CalibkitError:
    """The error for a board size that matches no image, naming the sizes that would."""
    if s.board.self_identifying:
        why = next((r.reason for r in readable if r.reason), "")
        return CalibkitError(f"no image in {s.path} shows enough of the {s.board.spec()} board"
                             + (f" (e.g. {readable[0].image}: {why})" if why else ""))
    from ..detect import matching_board_sizes
    sizes = []
    for r in readable[:3]:  # a strongly distorted board can escape the quick check in one image: ask a few
        sizes = matching_board_sizes(next(p for p in s.images if p.name == r.image))
        if sizes:
            break
    hint = (f"; {', '.join(f'{c}x{r}' for c, r in sizes)} would match" if sizes
            else "; no other board size matched either")
    return CalibkitError(f"board {s.board.cols}x{s.board.rows} matches no image in {s.path}{hint}")


def detection_summary(r) -> dict:
    """Per image: status, the method that found it, corners used and dropped (with reasons)."""
    return {"status": r.status, "method": r.detector, "corners_used": r.n_used, "dropped": len(r.dropped),
            "dropped_corners": [dict(d) for d in r.dropped], "reason": r.reason}


def _facing(cal: Calibration) -> int:
    """The side (+1 / -1, see `detect.rectified.pose_fit`) most first-pass boards show."""
    from ..poses import matrix_of
    side = np.sign([matrix_of(r)[:, 2] @ t for r, t in zip(cal.rvecs, cal.tvecs)])
    return int(np.sign(side.sum()))


def redetect_missed(cal: Calibration, results, session, log=None, use_cache=True) -> dict:
    """{image: ImageCorners} for the images with no board found, searched again in rectified
    views through cal.model over the off-axis angles the first pass covers (+- RECTIFIED_MARGIN).
    Marker boards: every image, a found view replaced when the search identifies more corners.

    Cached (detect.cache.load_rectified) per image bytes, first model and search range: the
    first model is the same whenever the first pass's corners are."""
    import hashlib
    from ..detect.cache import _from_entry, _to_entry, load_rectified, save_rectified
    from ..detect.decode import _decode
    from ..detect.rectified import detect_rectified, rectified_views
    from ..detect.session import _image_name
    # marker boards: partial views too, since rectified views decode markers the rim hid
    again = ("not_found", "found") if session.board.self_identifying else ("not_found",)
    missed = [r for r in results if r.status in again and r.image_size == tuple(cal.model.image_size)]
    if not missed:
        return {}
    rays = cal.model.cam2world(cal.observed[cal.inlier])
    theta = np.arccos(np.clip(rays[:, 2], -1, 1))
    lo = max(0.0, float(np.nanmin(theta)) - RECTIFIED_MARGIN)
    hi = min(float(cal.model.theta_max), float(np.nanmax(theta)) + RECTIFIED_MARGIN)
    (log or (lambda m: None))(f"rectified search in {len(missed)} image(s)"
                              f"{'' if session.board.self_identifying else ' without a board'}, "
                              f"{np.degrees(lo):.0f}..{np.degrees(hi):.0f} deg off-axis")
    views = None  # built on the first cache miss: the views' maps cost seconds
    facing = _facing(cal)
    paths = {_image_name(session, p): p for p in session.images}
    cache = load_rectified(session, session.board) if use_cache else {}
    setting = np.concatenate([cal.model.params, [lo, hi, facing]]).tobytes()
    out, changed = {}, False
    for r in missed:
        data = Path(paths[r.image]).read_bytes()
        key = hashlib.sha256(data + setting).hexdigest()
        got = _from_entry(r.image, cache[key], session.board.n_corners) if key in cache else None
        if got is None:
            gray, _ = _decode(data)
            views = rectified_views(cal.model, (lo, hi)) if views is None else views
            got = detect_rectified(gray, session.board, cal.model, r.image, facing=facing, cameras=views)
            cache[key], changed = _to_entry(got, key), True
        if r.status == "found":  # a marker board's view: replaced only when the rectified one has more corners
            if got.status == "found" and got.n_used > r.n_used:
                out[r.image] = got
            continue
        out[r.image] = got if got.status == "found" else replace(r, reason=f"{r.reason}; rectified: {got.reason}")
    if use_cache and changed:
        save_rectified(session, session.board, cache)
    return out


def observed_theta_max(cal: Calibration) -> float:
    """Largest off-axis angle (rad) among the observed corners: the model is
    extrapolated beyond it."""
    from ..lens.derived import theta_of_pixels
    m = cal.model
    return float(np.nanmax(theta_of_pixels(m.params, m.order, cal.observed[cal.inlier], m.rho_max)))
