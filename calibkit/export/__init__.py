"""Exports of a calibkit model to other libraries' files, each with its fit error stated.

- ``calibkit``: the versioned JSON (exact).
- ``ocamcalib``: OCamCalib's ``calib_results.txt``; the direct polynomial is exact, the
  stated error is that of the inverse polynomial (``invpol``) OCamCalib's world2cam uses.
- ``mrcal``: a ``.cameramodel`` with the better of a splined-stereographic and an
  ``LENSMODEL_OPENCV8`` fit of calibkit's projection, over the model's valid field of view.
- ``opencv-fisheye``: a ``cv2.FileStorage`` YAML (K 3x3, D 4x1, image size) of a
  Kannala-Brandt fit over the largest field of view it represents to the tolerance.

The **region** of an export is every pixel inside the image whose ray is at most
``fov_deg / 2`` off the optical axis (the model's valid region when ``fov_deg`` is the
model's field of view). The **fit error** is the Euclidean distance, px, between the
target's projection of calibkit's ray through a pixel and that pixel, measured on a
dense grid (a third of the fit grid's step, offset from it) plus the region's boundary,
using the target library's own code on the numbers exactly as written to the file.
An export whose worst error over its region exceeds the tolerance (0.1 px) is refused:
CalibkitError says the achieved error and the largest region that would pass, and
nothing is written. Targets do not rotate the camera frame: OCam's affine d, e (a
stretch that is not along the image axes) stays in the error of models that cannot
represent it (OpenCV's and mrcal's OPENCV8 K have no such term).

Modules: ``fit`` (ExportFit, error figures, the region search), ``sampling`` (calibkit's
projection over a region), ``mrcal_model``, ``opencv_fisheye``, ``ocamcalib``, ``writer``
(export_model).
"""

from .fit import MIN_FOV_DEG, TOL_PX, ExportFit
from .mrcal_model import DEFAULT_CANDIDATES, SPLINED, fit_mrcal_model
from .opencv_fisheye import KB_LENSMODEL, fit_opencv_fisheye, opencv_fisheye_text, read_opencv_fisheye
from .writer import TARGETS, export_model, export_text

__all__ = ["DEFAULT_CANDIDATES", "KB_LENSMODEL", "MIN_FOV_DEG", "SPLINED", "TARGETS", "TOL_PX", "ExportFit",
           "export_model", "export_text", "fit_mrcal_model", "fit_opencv_fisheye", "opencv_fisheye_text",
           "read_opencv_fisheye"]
