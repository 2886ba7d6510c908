"""calibkit: fisheye camera calibration with Scaramuzza's OCam model.

Public API (one flat namespace, imported lazily so the CLI starts fast)::

    model = calibkit.load_model("model.json")        # or OCamCalib calib_results.txt
    rays = model.cam2world(px)                        # (N, 2) px -> (N, 3) unit rays
    px = model.world2cam(points)                      # (N, 3) -> (N, 2) px, NaN outside the FOV
    cal = calibkit.calibrate("sessions/synth-fisheye")  # -> Calibration (cal.model, cal.stats())
"""

from typing import TYPE_CHECKING

_API = {
    "load_model": ("calibkit.lens.files", "load_model"),
    "save_model": ("calibkit.lens.files", "save_model"),
    "save_ocamcalib": ("calibkit.lens.files", "save_ocamcalib"),
    "make_model": ("calibkit.lens.model", "make_model"),
    "CameraModel": ("calibkit.lens.model", "CameraModel"),
    "calibrate": ("calibkit.calibration.session", "calibrate"),
    "solve": ("calibkit.calibration.pipeline", "solve"),
    "Calibration": ("calibkit.calibration.pipeline", "Calibration"),
    "read_session": ("calibkit.session_folder", "read_session"),
    "Board": ("calibkit.boards", "Board"),
    "detect_session": ("calibkit.detect", "detect_session"),
    "CalibkitError": ("calibkit.errors", "CalibkitError"),
}

__all__ = list(_API)

if TYPE_CHECKING:  # what a type checker and an editor see; at run time each name is imported on first use
    from .boards import Board
    from .calibration.pipeline import Calibration, solve
    from .calibration.session import calibrate
    from .detect import detect_session
    from .errors import CalibkitError
    from .lens.files import load_model, save_model, save_ocamcalib
    from .lens.model import CameraModel, make_model
    from .session_folder import read_session


def __dir__():
    return sorted({*globals(), *__all__})


def __getattr__(name):
    if name in _API:
        import importlib
        mod, attr = _API[name]
        return getattr(importlib.import_module(mod), attr)
    raise AttributeError(f"module 'calibkit' has no attribute {name!r}")
