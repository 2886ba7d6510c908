"""Calibrate a session folder: detect (or read cached) corners, check them, solve."""

import math
from pathlib import Path

import numpy as np

from ..boards import read_session
from ..errors import CalibkitError
from .pipeline import MIN_VIEWS, Calibration, solve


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
              progress=False, use_cache=True, log=None, command=None) -> Calibration:
    """Calibrate the session folder `session` (``images/`` + ``session.toml``).

    board : (cols, rows) inner corners, overriding session.toml; square_m likewise.
    order : 2..6, or "auto": chosen by error on held-out views (calibration.order).
    Returns a Calibration whose ``rejected`` lists every image not used and why.
    """
    from ..detect import detect_session, matching_board_sizes
    from ..lens.files import calibkit_version, now_iso
    s = read_session(session, board, square_m)
    results = detect_session(s, progress=progress, use_cache=use_cache)
    q, names, rejected, size = usable_views(results, s.board)
    readable = [r for r in results if r.status != "unreadable"]
    if not readable:
        raise CalibkitError(f"{s.path}: none of the {len(results)} image(s) could be read")
    if q is None:
        # a strongly distorted board can escape the quick check in one image: ask a few
        sizes = []
        for r in readable[:3]:
            sizes = matching_board_sizes(next(p for p in s.images if p.name == r.image))
            if sizes:
                break
        hint = (f"; {', '.join(f'{c}x{r}' for c, r in sizes)} would match" if sizes
                else "; no other board size matched either")
        raise CalibkitError(f"board {s.board.cols}x{s.board.rows} matches no image in {s.path}{hint}")
    if len(names) < MIN_VIEWS:
        raise CalibkitError(f"only {len(names)} of {len(results)} image(s) show the board; "
                            f"calibration needs at least {MIN_VIEWS}")
    prov = {"date": now_iso(), "calibkit_version": calibkit_version(),
            "command": command or "calibkit.calibrate (Python API)",
            "session": str(Path(s.path).resolve()), "board": s.board.spec()}
    selection = None
    if order == "auto":
        from .order import select_order
        _, cal, selection = select_order(q, names, s.board, size, warp=warp, robust=robust, provenance=prov,
                                         log=log)
    else:
        cal = solve(q, names, s.board, size, order=order, warp=warp, robust=robust, provenance=prov, log=log)
    cal.rejected = rejected + cal.rejected
    st = cal.stats()
    theta_obs = observed_theta_max(cal)
    cal.model = cal.model.with_provenance(
        rms_px=st["rms_px"], rms_definition="root mean square of per-corner Euclidean error, px",
        outliers=st["outliers"], images_total=len(results), images_used=len(cal.images),
        images_rejected=cal.rejected, sigma_px=cal.sigma_px,
        board_warp_m=None if cal.warp_m is None else [float(v) for v in cal.warp_m],
        observed_fov_deg=math.degrees(2 * theta_obs))
    if selection is not None:
        cal.model = cal.model.with_provenance(order_selection=selection)
    cal.order_selection = selection
    return cal


def observed_theta_max(cal: Calibration) -> float:
    """Largest off-axis angle (rad) among the observed corners: the model is
    extrapolated beyond it."""
    from ..lens.derived import theta_of_pixels
    m = cal.model
    return float(np.nanmax(theta_of_pixels(m.params, m.order, cal.observed[cal.inlier], m.rho_max)))
