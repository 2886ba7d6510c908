"""The whole cross-check: every peer fitted to the corners of one calibration and
differenced against calibkit's model (:func:`run_crosscheck`), or two calibrations
on independent data differenced (:func:`cross_validate`); results as plain JSON
(:func:`crosscheck_to_json`).
"""

import sys

import numpy as np

from ..boards import Board
from ..errors import CalibkitError
from ..jsonable import jsonable
from .diff import GRID, covered_region, default_threshold, corner_to_corner_grid, projection_diff
from .mrcal_peers import calibkit_seed, fit_mrcal_opencv8, fit_mrcal_splined
from .opencv_fisheye import fit_opencv_fisheye, fit_opencv_fisheye_as_run
from .opencv_omnidir import fit_opencv_omnidir
from .peer import PeerFit, ocam_callables

PEERS = ("opencv-fisheye", "opencv-fisheye-as-run", "opencv-omnidir", "mrcal-opencv8", "mrcal-splined")
SEED_RMS_RATIO = 1.5        # mrcal-splined seeds from mrcal-opencv8 unless its RMS is worse than this x calibkit's
# A peer that follows the lens at all fits the same corners within a small multiple of
# calibkit's error over all of them (another lens family's mismatch costs pixels, measured
# up to 3x on the catadioptric sets), never hundreds of pixels: beyond this it did not
# converge, and is reported failed, with no projection difference.
FAILED_RMS_RATIO = 10.0
FAILED_RMS_FLOOR_PX = 5.0


def _calibkit_entry(cal, name=None):
    st = cal.stats()
    return {"name": name or f"calibkit-{cal.model.lensmodel}", "lensmodel": cal.model.lensmodel, "ok": True,
            **st, "images_used": list(cal.images), "images_dropped": list(cal.rejected),
            "seconds": float(cal.seconds), "sigma_px": float(cal.sigma_px),
            "params": {"params": np.asarray(cal.model.params).tolist(),
                       "params_info": list(cal.model.params_info)}}


_FITTERS = {"opencv-fisheye": fit_opencv_fisheye, "opencv-fisheye-as-run": fit_opencv_fisheye_as_run,
            "opencv-omnidir": fit_opencv_omnidir, "mrcal-opencv8": fit_mrcal_opencv8}


def converged(fit, cal):
    """fit, or a copy marked failed (ok False, its reason first) when its RMS is beyond what a
    converged peer reaches on cal's corners (FAILED_RMS_RATIO, FAILED_RMS_FLOOR_PX)."""
    from dataclasses import replace
    ck = cal.stats()["rms_all_px"]
    limit = max(FAILED_RMS_FLOOR_PX, FAILED_RMS_RATIO * ck)
    if not fit.ok or fit.rms_px <= limit:
        return fit
    why = (f"did not converge: RMS {fit.rms_px:.1f} px over {len(fit.images_used)} of {len(cal.images)} images, "
           f"on corners calibkit fits to {ck:.2f} px over all (a converged fit is within {limit:.1f} px)")
    return replace(fit, ok=False, reason="; ".join(r for r in (why, fit.reason) if r), project=None, unproject=None)


def run_crosscheck(cal, board: Board, *, peers=PEERS, log=None, progress=False, reference=None,
                   grid=GRID, threshold_px=None) -> dict:
    """Fit every peer to `cal`'s corners and difference each against calibkit's model
    ("calibkit-ocamN vs <peer>": calibkit's rays through a grid of pixels, projected by the
    peer after the best rotation).

    reference : an optional CameraModel (e.g. an existing model file) to difference the peers
    against instead of cal.model; then one more diff, the reference vs cal.model, is added.
    Returns {"calibkit": stats, "fits": [PeerFit], "diffs": [ProjectionDiff], "threshold_px",
    "reference"}; a peer that fails is listed with ok=False and its reason, never raised.
    """
    say = log or (lambda s: None)
    unknown = [p for p in peers if p not in PEERS]
    if unknown:
        raise CalibkitError(f"unknown peer(s) {', '.join(unknown)}; known: {', '.join(PEERS)}")
    thr = default_threshold(cal) if threshold_px is None else float(threshold_px)
    ck_name = f"calibkit-{cal.model.lensmodel}"
    fits = []
    it = peers
    if progress:
        from ..pool import progress
        it = progress(peers, desc="cross-check", unit="model", file=sys.stderr)
    for p in it:
        say(f"fitting {p}")
        if p == "mrcal-splined":
            # the simpler fit seeds, unless it fits clearly worse than calibkit (then calibkit does)
            seed = next((f for f in fits if f.name == "mrcal-opencv8"), None)
            if seed is None:
                seed = fit_mrcal_opencv8(cal, board)
            if not seed.ok or not seed.rms_px <= SEED_RMS_RATIO * cal.stats()["rms_px"]:
                seed = calibkit_seed(cal)
            fit = fit_mrcal_splined(cal, board, seed_fit=seed)
        else:
            fit = _FITTERS[p](cal, board)
        fits.append(converged(fit, cal))
    ref_model = reference if reference is not None else cal.model
    ref_name = "model-file" if reference is not None else ck_name
    rp, ru = ocam_callables(ref_model)
    covered = covered_region(cal, *corner_to_corner_grid(cal.model.image_size, grid))
    diffs = []
    if reference is not None:
        cp, cu = ocam_callables(cal.model)
        diffs.append(projection_diff(f"{ref_name} vs {ck_name}", rp, ru, cp, cu, cal.model.image_size, covered,
                                     grid, thr))
    for f in fits:
        if not f.ok:
            continue
        say(f"projection difference {ref_name} vs {f.name}")
        diffs.append(projection_diff(f"{ref_name} vs {f.name}", rp, ru, f.project, f.unproject,
                                     cal.model.image_size, covered, grid, thr))
    return {"calibkit": _calibkit_entry(cal, ck_name), "fits": fits, "diffs": diffs, "threshold_px": thr,
            "reference": ref_name}


def _split_halves(n, seed):
    rng = np.random.default_rng(seed)
    perm = rng.permutation(n)
    a, b = np.sort(perm[: n // 2]), np.sort(perm[n // 2:])
    return a, b


def _check_independent(session_a, session_b):
    """CalibkitError when the two sessions share a photo by content (the same folder, a copy, a
    few images copied across): a difference of two calibrations on the same photos measures
    nothing, and reads as perfect repeatability."""
    import hashlib
    from ..atomic import MAX_IMAGE_BYTES, read_user_bytes
    from ..session_folder import read_session

    def digests(path):
        return {hashlib.sha256(read_user_bytes(p, "image", MAX_IMAGE_BYTES)).hexdigest(): p
                for p in read_session(path).images}

    a, b = digests(session_a), digests(session_b)
    shared = [k for k in b if k in a]
    if shared:
        k = shared[0]
        raise CalibkitError(f"--cross-validate {session_b}: {len(shared)} of its {len(b)} image(s) are photos of "
                            f"{session_a} (identical content, e.g. {b[k]} = {a[k]}); cross-validation needs "
                            "independent photos")


def cross_validate(session_a, session_b=None, *, seed=0, order=4, log=None, grid=GRID, threshold_px=None,
                   field=None) -> dict:
    """Calibrate twice on independent data and difference the two models.

    Two sessions of the same camera, or (session_b None) two seeded random halves of
    session_a's usable views. Both are calibrated by calibkit (ocam`order`, with a sensor field
    of shape `field` (nx, ny) when given: calibration.fieldfit); the diff
    is fitted and summarised over the region covered by BOTH (the intersection of the
    two covered regions): where both calibrations are supported by data. This is the
    honest repeatability of the calibration: its sampling error plus anything that
    changes between the two sets of photos.
    Returns {"mode", "a": stats, "b": stats, "diff": ProjectionDiff, "threshold_px"}.
    """
    from ..session_folder import read_session
    from ..calibration.pipeline import solve
    from ..calibration.session import calibrate, usable_views
    from ..detect import detect_session
    say = log or (lambda s: None)
    if session_b is not None:
        _check_independent(session_a, session_b)
        say(f"calibrating {session_a}")
        cal_a = calibrate(session_a, order=order, field=field)
        say(f"calibrating {session_b}")
        cal_b = calibrate(session_b, order=order, field=field)
        mode = "sessions"
        la, lb = str(session_a), str(session_b)
        if tuple(cal_a.model.image_size) != tuple(cal_b.model.image_size):
            raise CalibkitError(f"the two sessions' image sizes differ ({cal_a.model.image_size} vs "
                                f"{cal_b.model.image_size}): not the same camera")
    else:
        s = read_session(session_a)
        q, names, _, size = usable_views(detect_session(s, progress=False), s.board)
        if q is None or len(names) < 6:
            raise CalibkitError(f"{s.path}: {0 if q is None else len(names)} usable view(s); halves need at least 6")
        ia, ib = _split_halves(len(names), seed)
        say(f"calibrating half A ({len(ia)} views) and half B ({len(ib)} views), seed {seed}")
        cal_a = solve(q[ia], [names[i] for i in ia], s.board, size, order=order)
        cal_b = solve(q[ib], [names[i] for i in ib], s.board, size, order=order)
        if field is not None:
            from ..calibration.fieldfit import refine_with_field
            cal_a, cal_b = (refine_with_field(c, s.board, field) for c in (cal_a, cal_b))
        mode = "halves"
        la, lb = "half A", "half B"
    gx, gy = corner_to_corner_grid(cal_a.model.image_size, grid)
    cov = covered_region(cal_a, gx, gy) & covered_region(cal_b, gx, gy)
    thr = max(default_threshold(cal_a), default_threshold(cal_b)) if threshold_px is None else float(threshold_px)
    pa, ua = ocam_callables(cal_a.model)
    pb, ub = ocam_callables(cal_b.model)
    diff = projection_diff(f"{la} vs {lb}", pa, ua, pb, ub, cal_a.model.image_size, cov, grid, thr)
    return {"mode": mode, "seed": seed if session_b is None else None,
            "a": _calibkit_entry(cal_a, la), "b": _calibkit_entry(cal_b, lb), "diff": diff, "threshold_px": thr}



def _plain(x):
    """x with every PeerFit as its to_json() (no callables, no internals)."""
    if isinstance(x, PeerFit):
        return x.to_json()
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def crosscheck_to_json(result) -> dict:
    """A run_crosscheck or cross_validate result as plain JSON: NaN -> None, callables dropped."""
    return jsonable(_plain(result))
