"""Independent models fitted to the very corners calibkit used, and compared
with calibkit's OCam model in projection space.

Peers (each a :class:`PeerFit`), all on ``cal.observed`` over ``cal.images``:

- ``opencv-fisheye`` (``opencv_fisheye``): ``cv2.fisheye.calibrate`` (Kannala-Brandt,
  k1..k4, skew fixed), seeded with calibkit's a0 and centre. Corners THETA_LIMIT_DEG or
  more off-axis (by calibkit's model) are withheld first: OpenCV's KB divides by z and
  cannot represent a ray at 90 deg or beyond. Views OpenCV then refuses
  (``CALIB_CHECK_COND`` names them; ``InitExtrinsics`` / ``ComputeJacobians`` asserts do
  not, and are traced) are dropped automatically, each reported with its reason.
- ``opencv-omnidir`` (``opencv_omnidir``): ``cv2.omnidir.calibrate`` (Mei: xi, k1 k2 p1 p2,
  skew fixed), where it converges; the views its initialisation refuses are reported.
- ``mrcal-opencv8`` (``mrcal_peers``): mrcal's ``LENSMODEL_OPENCV8`` (:func:`fit_mrcal`),
  seeded from calibkit's result (fx = fy = a0, centre, a radial rational fitted linearly
  to calibkit's rays, calibkit's poses), so it is the same run to run (mrcal's own random
  seed lands in a different minimum for some seeds: RMS 1.5 px instead of 0.37 on
  ocam-fisheye1). Corners THETA_LIMIT_DEG or more off-axis are withheld (a pinhole model).
- ``mrcal-splined``: ``LENSMODEL_SPLINED_STEREOGRAPHIC`` (order 3; knots and field of
  view from the lens, :func:`splined_lensmodel`), seeded from the simpler fit (its poses
  and board warp; a core and spline fitted linearly to its projection), core then locked
  as mrcal's tool does.

OpenCV cannot estimate a bowed board; by default it is given the board bowed as
calibkit estimated it (``board_warp="calibkit"``; mrcal estimates the same bow
independently). On a flat board its lens absorbs the bow: on ocam-fisheye1 a
0.2 mm bow moves the projection by ~0.45 px, more than the models differ.

Every figure is comparable with calibkit's: RMS of the per-corner *Euclidean*
error, px, over the fit's inliers (``rms_px``) and over every corner it was given,
its outliers included (``rms_all_px``). mrcal's own ``rms_reproj_error__pixels`` is
per coordinate (smaller by sqrt 2) and is never reported.

The projection difference, the covered region and the verdict threshold are in
``diff`` (:func:`projection_diff`, :func:`covered_region`, :func:`default_threshold`);
the whole run in ``run`` (:func:`run_crosscheck`, :func:`cross_validate`). In
:func:`run_crosscheck` A is calibkit's model: its rays, projected by the peer.
Printing and the report are the command's (``calibkit.commands.crosscheck``).
"""

from .diff import (GRID, THRESHOLD_FLOOR_PX, ProjectionDiff, covered_region, default_threshold, corner_to_corner_grid,
                   projection_diff, projection_diff_px)
from .mrcal_fit import fit_mrcal
from .mrcal_peers import calibkit_seed, fit_mrcal_opencv8, fit_mrcal_splined, mrcal_callables, splined_lensmodel
from .opencv_fisheye import fit_opencv_fisheye, kb_callables
from .opencv_omnidir import fit_opencv_omnidir, mei_callables
from .peer import (MIN_PEER_VIEWS, MIN_VIEW_FRACTION, ROUNDTRIP_TOL_PX, THETA_LIMIT_DEG, PeerFit, cv_error_text,
                   ocam_callables)
from .run import PEERS, SEED_RMS_RATIO, cross_validate, crosscheck_to_json, run_crosscheck

__all__ = [
    "GRID", "MIN_PEER_VIEWS", "MIN_VIEW_FRACTION", "PEERS", "ROUNDTRIP_TOL_PX", "SEED_RMS_RATIO", "THETA_LIMIT_DEG",
    "THRESHOLD_FLOOR_PX", "PeerFit", "ProjectionDiff", "calibkit_seed", "covered_region", "cross_validate",
    "crosscheck_to_json", "cv_error_text", "default_threshold", "fit_mrcal", "fit_mrcal_opencv8",
    "fit_mrcal_splined", "fit_opencv_fisheye", "fit_opencv_omnidir", "corner_to_corner_grid", "kb_callables",
    "mei_callables", "mrcal_callables", "ocam_callables", "projection_diff", "projection_diff_px",
    "run_crosscheck", "splined_lensmodel",
]
