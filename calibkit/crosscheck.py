"""Independent models fitted to the very corners calibkit used: mrcal's, and
(later) OpenCV's. What a fit here reports is comparable with calibkit's own
figures: RMS of the per-corner Euclidean error, px, over the fit's inliers."""

import time

import numpy as np


def fit_mrcal(corners, board, image_size, lensmodel="LENSMODEL_OPENCV8", focal_px=None, seed=0,
              warp=True):
    """Fit an mrcal model to corners (V, N, 2) px of `board`, as mrcal-calibrate-cameras does:
    stereographic seed, geometry, then core, then the full model with outlier rejection.

    focal_px : the seed's focal length; calibkit passes its own a0 so the seed, and
    with it the result, is stable run to run. seed : the random start of the
    distortion terms (mrcal's tool draws them unseeded).
    Returns dict(lensmodel, intrinsics, rms_px, median_px, max_px, outliers, seconds,
    optimization_inputs).
    """
    import mrcal
    t0 = time.perf_counter()
    V = corners.shape[0]
    obs = np.concatenate([corners.reshape(V, board.rows, board.cols, 2),
                          np.ones((V, board.rows, board.cols, 1))], axis=-1)
    obs[~np.isfinite(obs[..., 0])] = -1.0  # mrcal: weight < 0 is an outlier
    ifc = np.column_stack([np.arange(V), np.zeros(V)]).astype(np.int32)
    ifcc = np.column_stack([ifc, ifc[:, 1] - 1]).astype(np.int32)
    sizes = np.array([image_size], dtype=np.int32)
    focal = focal_px if focal_px is not None else 0.3 * image_size[0]
    intr, rt_cam_ref, rt_ref_frame = mrcal.seed_stereographic(
        imagersizes=sizes, focal_estimate=focal, indices_frame_camera=ifc, observations=obs,
        object_spacing=board.square_m)
    common = dict(observations_board=obs, indices_frame_camintrinsics_camextrinsics=ifcc, imagersizes=sizes,
                  calibration_object_spacing=board.square_m, verbose=False)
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
    inputs = dict(intrinsics=np.concatenate([intr, extra], axis=-1), rt_cam_ref=rt_cam_ref[:0],
                  rt_ref_frame=rt_ref_frame, lensmodel=lensmodel, do_optimize_intrinsics_core=True,
                  do_optimize_intrinsics_distortions=True, do_optimize_extrinsics=False,
                  do_optimize_frames=True, do_optimize_calobject_warp=False,
                  do_apply_outlier_rejection=True, do_apply_regularization=True, **common)
    mrcal.optimize(**inputs)
    if warp:
        inputs.update(calobject_warp=np.zeros(2), do_optimize_calobject_warp=True)
        mrcal.optimize(**inputs)
    seconds = time.perf_counter() - t0
    pts = mrcal.ref_calibration_object(board.cols, board.rows, board.square_m,
                                       calobject_warp=inputs.get("calobject_warp"))
    pred = mrcal.project(mrcal.transform_point_rt(inputs["rt_ref_frame"][:, None, None, :], pts),
                         lensmodel, inputs["intrinsics"][0])
    err = np.linalg.norm(pred - obs[..., :2], axis=-1)
    inl = obs[..., 2] > 0
    e = err[inl]
    return {"lensmodel": lensmodel, "intrinsics": inputs["intrinsics"][0], "rms_px": float(np.sqrt(np.mean(e * e))),
            "median_px": float(np.median(e)), "max_px": float(e.max()), "outliers": int((~inl).sum()),
            "seconds": seconds, "optimization_inputs": inputs}


def projection_difference(model, reference, q):
    """(N,) px between two models at pixels q (N, 2): the reference's rays through q,
    projected by `model` (exact path). No rotation between the two is fitted:
    this is the difference a user of either model in the same camera frame sees."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 2)
    return np.linalg.norm(model.world2cam(reference.cam2world(q), exact=True) - q, axis=1)
