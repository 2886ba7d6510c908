"""mrcal's calibration on calibkit's corners, as mrcal-calibrate-cameras runs it:
:func:`fit_mrcal` (stereographic seed, geometry, core, then the full model with
outlier rejection and the board's warp). Errors are Euclidean per corner, px
(mrcal's own ``rms_reproj_error__pixels`` is per coordinate and never reported).
"""

import time

import numpy as np

from ..errorstats import error_stats
from .peer import quiet_stderr


def _mrcal_observations(corners, board):
    """(V, rows, cols, 3) mrcal observations of corners (V, N, 2): x, y, weight (-1 = not used)."""
    V = corners.shape[0]
    obs = np.concatenate([corners.reshape(V, board.rows, board.cols, 2),
                          np.ones((V, board.rows, board.cols, 1))], axis=-1)
    obs[~np.isfinite(obs[..., 0])] = -1.0  # mrcal: weight < 0 is an outlier
    return np.ascontiguousarray(obs)


def _stereographic_start(lensmodel, common, ifc, focal, seed):
    """mrcal's tool's start: a stereographic seed, its geometry then core optimised, and the
    extra distortion terms of `lensmodel` drawn near 0 (seeded). (intrinsics (1, n), rt_ref_frame)."""
    import mrcal
    obs, sizes = common["observations_board"], common["imagersizes"]
    intr, rt_cam_ref, rt_ref_frame = mrcal.seed_stereographic(
        imagersizes=sizes, focal_estimate=focal, indices_frame_camera=ifc, observations=obs,
        object_spacing=common["calibration_object_spacing"])
    for core in (False, True):
        mrcal.optimize(intrinsics=intr, rt_cam_ref=rt_cam_ref[:0], rt_ref_frame=rt_ref_frame,
                       lensmodel="LENSMODEL_STEREOGRAPHIC", do_optimize_intrinsics_core=core,
                       do_optimize_intrinsics_distortions=False, do_optimize_calobject_warp=False,
                       do_apply_outlier_rejection=False, do_apply_regularization=False, **common)
    n_new = mrcal.lensmodel_num_params(lensmodel) - intr.shape[-1]
    rng = np.random.default_rng(seed)
    extra = (rng.random((1, n_new)) - 0.5) * 2e-6
    if "OPENCV" in lensmodel and n_new >= 8:
        extra[..., 5:8] *= 1e-3  # keep the rational terms near 0, as mrcal's tool does
    return np.concatenate([intr, extra], axis=-1), rt_ref_frame


def _errors(inputs, board, obs, observed):
    """Per-corner Euclidean error (V, N) px (NaN where not used) and mrcal's inliers (V, N)."""
    import mrcal
    V = obs.shape[0]
    pts = mrcal.ref_calibration_object(board.cols, board.rows, board.square_m,
                                       calobject_warp=inputs.get("calobject_warp"))
    pred = mrcal.project(mrcal.transform_point_rt(inputs["rt_ref_frame"][:, None, None, :], pts),
                         inputs["lensmodel"], inputs["intrinsics"][0])
    err = np.linalg.norm(pred - obs[..., :2], axis=-1)
    inl = obs[..., 2] > 0
    return np.where(observed.reshape(inl.shape), err, np.nan).reshape(V, -1), inl.reshape(V, -1)


def fit_mrcal(corners, board, image_size, lensmodel="LENSMODEL_OPENCV8", focal_px=None, seed=0,
              warp=True, intrinsics0=None, rt_ref_frame0=None, calobject_warp0=None, optimize_core=True,
              use=None):
    """Fit an mrcal model to corners (V, N, 2) px of `board`, as mrcal-calibrate-cameras does:
    stereographic seed, geometry, then core, then the full model with outlier rejection.

    focal_px : the seed's focal length; calibkit passes its own a0 so the seed, and
    with it the result, is stable run to run. seed : the random start of the
    distortion terms (mrcal's tool draws them unseeded).
    intrinsics0, rt_ref_frame0 (V, 6) : a complete seed of `lensmodel`'s intrinsics
    and the board poses (T_cam_board); given, the stereographic stage is skipped.
    calobject_warp0 : the warp to start the warp stage from. optimize_core : False
    locks fx, fy, cx, cy (as mrcal's tool does for splined models). use : (V, N) bool,
    the corners given to mrcal (default: every observed one); the others are neither
    fitted nor counted.
    Returns dict(lensmodel, intrinsics, rms_px, rms_all_px (over the corners used, mrcal's
    outliers included), median_px, max_px, outliers, seconds, optimization_inputs,
    errors (V, N), inlier (V, N)).
    """
    import mrcal
    t0 = time.perf_counter()
    corners = np.asarray(corners, dtype=np.float64)
    V = corners.shape[0]
    observed = np.isfinite(corners[..., 0])
    if use is not None:
        observed = observed & np.asarray(use, bool).reshape(observed.shape)
    obs = _mrcal_observations(np.where(observed[..., None], corners, np.nan), board)
    ifc = np.column_stack([np.arange(V), np.zeros(V)]).astype(np.int32)
    ifcc = np.column_stack([ifc, ifc[:, 1] - 1]).astype(np.int32)
    common = dict(observations_board=obs, indices_frame_camintrinsics_camextrinsics=ifcc,
                  imagersizes=np.array([image_size], dtype=np.int32),
                  calibration_object_spacing=board.square_m, verbose=False)
    with quiet_stderr():
        if intrinsics0 is None:
            focal = focal_px if focal_px is not None else 0.3 * image_size[0]
            intrinsics, rt_ref_frame = _stereographic_start(lensmodel, common, ifc, focal, seed)
        else:
            intrinsics = np.asarray(intrinsics0, dtype=np.float64).reshape(1, -1).copy()
            rt_ref_frame = np.ascontiguousarray(np.asarray(rt_ref_frame0, dtype=np.float64).reshape(V, 6)).copy()
        inputs = dict(intrinsics=np.ascontiguousarray(intrinsics), rt_cam_ref=np.zeros((0, 6)),
                      rt_ref_frame=rt_ref_frame, lensmodel=lensmodel, do_optimize_intrinsics_core=optimize_core,
                      do_optimize_intrinsics_distortions=True, do_optimize_extrinsics=False,
                      do_optimize_frames=True, do_optimize_calobject_warp=False,
                      do_apply_outlier_rejection=True, do_apply_regularization=True, **common)
        mrcal.optimize(**inputs)
        if warp:
            w0 = np.zeros(2) if calobject_warp0 is None else np.asarray(calobject_warp0, dtype=np.float64).copy()
            inputs.update(calobject_warp=w0, do_optimize_calobject_warp=True)
            mrcal.optimize(**inputs)
    seconds = time.perf_counter() - t0
    errors, inlier = _errors(inputs, board, obs, observed)
    st = error_stats(errors, inlier)
    return {"lensmodel": lensmodel, "intrinsics": inputs["intrinsics"][0], "rms_px": st["rms_px"],
            "rms_all_px": st["rms_all_px"], "median_px": st["median_px"], "max_px": st["max_px"],
            "outliers": int((~inlier & observed.reshape(inlier.shape)).sum()),
            "seconds": seconds, "optimization_inputs": inputs, "errors": errors, "inlier": inlier}
