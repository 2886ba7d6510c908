"""calibkit's built-in true lenses: exact ocam4 models used as ground truth by the
renderers, the SLAM experiment and the demo. Pure lens data (pixels x = column,
y = row, 0-based; the camera looks along +z).

- :func:`default_true_model`: a 1032x778 equisolid fisheye, 190 deg across its width
  (the checkerboard sessions' truth).
- :func:`upward_fisheye_model`: a 640x480 equidistant (f-theta) fisheye, 170 deg across
  its diagonal (the upward ceiling camera of rooms and SLAM sequences).
"""

import math

import numpy as np

from ..errors import CalibkitError
from . import layout
from .model import CameraModel, image_rho, make_model

# ---- the 190-degree checkerboard fisheye ------------------------------------------------

# An exact ocam4 model: a0, a2, a3, a4 are the linear least-squares fit of
# g(rho) = rho / tan(theta(rho)) to the equisolid mapping rho = 2 f sin(theta / 2),
# f = 350 px, over rho in [0, 653.3] px (out to the farthest image corner), rounded to 5
# significant digits. f = 350 rather than 330 puts the left and right image edges at
# 96.7 and 93.4 deg off-axis: a 190 deg horizontal field of view (f = 330 gives ~209).
DEFAULT_SIZE = (1032, 778)
DEFAULT_PARAMS = (3.6241e+02, -3.2496e-03, 1.0595e-05, -1.4081e-08,  # a0, a2, a3, a4
                  521.3, 384.6,                                       # cx, cy
                  1.0006, 0.0004, 0.0004)                             # c, d, e


def default_true_model() -> CameraModel:
    """The fixed ocam4 truth: a 1032x778 fisheye with a 190 deg horizontal field of
    view (about 268 deg across the diagonal), centre (521.3, 384.6) px, affine
    c = 1.0006, d = e = 0.0004 (calibkit's symmetric gauge)."""
    return make_model("ocam4", DEFAULT_PARAMS, DEFAULT_SIZE,
                      provenance={"source": "calibkit.synth.default_true_model",
                                  "note": "synthetic truth: equisolid f=350 px fitted by ocam4, 5 significant digits"})


def is_default_true_model(model) -> bool:
    """model is :func:`default_true_model` (same numbers)."""
    return (model.lensmodel == "ocam4" and tuple(model.image_size) == DEFAULT_SIZE
            and np.array_equal(model.params, np.array(DEFAULT_PARAMS)))


# ---- the 170-degree upward fisheye ----------------------------------------------------

# An exact ocam4 model: a0, a2, a3, a4 are the least-squares fit of g(rho) = rho / tan(theta)
# to the equidistant mapping theta = rho / f over rho in [0, rho_c] (rho_c = 403.34 px, the
# farthest image corner from the centre), with theta(rho_c) = 85 deg held (a heavily weighted
# row), fitted in rho / rho_c and rounded to 5 significant digits (_fit_upward_polynomial).
# f = rho_c / 85 deg = 271.9 px. The fit follows f-theta within 0.02 deg.
UPWARD_SIZE = (640, 480)
UPWARD_FOV_DEG = 170.0
UPWARD_PARAMS = (2.7200e+02, -1.2873e-03, 5.2907e-07, -2.3425e-09,  # a0, a2, a3, a4
                 322.4, 237.8,                                        # cx, cy
                 1.0, 0.0, 0.0)                                       # c, d, e (square pixels)


def _upward_centre(size):
    """The distortion centre: a few pixels off the image centre, rounded to 0.1 px."""
    w, h = size
    return round((w - 1) / 2 + 0.0045 * w, 1), round((h - 1) / 2 - 0.0035 * h, 1)


def _fit_upward_polynomial(size, fov_deg, centre):
    """(a0, a2, a3, a4) of the equidistant fit described at UPWARD_PARAMS, 5 significant digits."""
    rho_c = image_rho(layout.pack((1.0, 0.0, 0.0, 0.0), centre, (1.0, 0.0, 0.0)), 4, size)
    f = rho_c / (0.5 * math.radians(fov_deg))
    rho = np.linspace(0.0, rho_c, 2001)[1:]
    g = rho / np.tan(rho / f)
    u = rho / rho_c
    A = np.stack([np.ones_like(u), u ** 2, u ** 3, u ** 4], axis=1)
    wgt = np.ones(len(u))
    wgt[-1] = 1e3  # theta(rho_c) = fov / 2
    a, *_ = np.linalg.lstsq(A * wgt[:, None], g * wgt, rcond=None)
    a = a / rho_c ** np.array([0, 2, 3, 4])
    return tuple(float(f"{v:.5g}") for v in a)


def upward_fisheye_model(size=UPWARD_SIZE, fov_deg=UPWARD_FOV_DEG) -> CameraModel:
    """An exact ocam4 model of an upward-looking equidistant (f-theta) fisheye.

    fov_deg is the full field of view across the image DIAGONAL: the model's own
    ``fov_deg`` (twice the off-axis angle of the farthest image corner from the
    distortion centre), so ``upward_fisheye_model().fov_deg`` is 170 (to 0.003 deg;
    the default 640x480 lens then sees about 135 deg across its width and 101 deg
    across its height). Square pixels (c = 1, d = e = 0); the distortion centre is a
    few pixels off the image centre ((322.4, 237.8) at 640x480). The default is
    hard-coded (UPWARD_PARAMS); other sizes or fields of view are fitted the same way.
    """
    size = (int(size[0]), int(size[1]))
    fov_deg = float(fov_deg)
    if not 20.0 <= fov_deg <= 300.0:
        raise CalibkitError(f"fov_deg = {fov_deg:g}: an equidistant fisheye needs 20..300 degrees")
    if size == UPWARD_SIZE and fov_deg == UPWARD_FOV_DEG:
        params = UPWARD_PARAMS
    else:
        centre = _upward_centre(size)
        params = layout.pack(_fit_upward_polynomial(size, fov_deg, centre), centre, (1.0, 0.0, 0.0))
    return make_model("ocam4", params, size,
                      provenance={"source": "calibkit.synth.upward_fisheye_model",
                                  "note": f"synthetic truth: equidistant {fov_deg:g} deg across the image diagonal, "
                                          "fitted by ocam4, 5 significant digits"})


def is_upward_default(model) -> bool:
    """model is ``upward_fisheye_model()`` at its default size and field of view (same numbers)."""
    return (model.lensmodel == "ocam4" and tuple(model.image_size) == UPWARD_SIZE
            and np.array_equal(model.params, np.array(UPWARD_PARAMS)))
