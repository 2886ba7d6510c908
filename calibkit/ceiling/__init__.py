"""The ceiling seen by an upward-looking fisheye: the laser's height (laser.py) and
the ceiling corners (corners.py).

Names are imported lazily so that importing the package stays cheap."""

_API = {name: ("calibkit.ceiling.laser", name)
        for name in ("LaserRig", "DotResult", "Candidate", "find_dot", "triangulate", "laser_curve", "height_sigma",
                     "calibrate_rig", "load_rig", "save_rig", "cmd_laser", "cmd_laser_calibrate")}
_API.update({name: ("calibkit.ceiling.corners", name)
             for name in ("Corner", "Line", "CeilingResult", "find_ceiling", "draw_debug", "cmd_ceiling")})


def __getattr__(name):
    if name in _API:
        import importlib
        mod, attr = _API[name]
        return getattr(importlib.import_module(mod), attr)
    raise AttributeError(f"module 'calibkit.ceiling' has no attribute {name!r}")
