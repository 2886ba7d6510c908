"""The ceiling seen by an upward-looking fisheye: the laser's height and the ceiling corners.

Laser height: rig.py (the laser rig and its file), curve.py (where the dot can appear),
dot.py (blob candidates and their gates), centre.py (the sub-pixel centre and its
sigma), whitecore.py (the dot in a red-saturated glow), triangulate.py (height and
sigma from the dot's ray and the beam), laser.py (:func:`find_dot`), rigfit.py (the
rig's calibration from shots at known heights).

Ceiling corners: edges.py (edge pixels to rays), region.py (the ceiling region),
greatcircle.py (great circles by RANSAC on rays), walls.py (which circles are walls),
roomfit.py (the right-angled fit, corners with covariances, room size, camera pose),
draw.py (the debug picture), corners.py (:func:`find_ceiling`).

The public names below are imported lazily so that importing the package stays cheap.
"""

_API = {
    "calibkit.ceiling.rig": ("LaserRig", "load_rig", "save_rig"),
    "calibkit.ceiling.dot": ("DotResult", "Candidate"),
    "calibkit.ceiling.triangulate": ("triangulate", "height_sigma"),
    "calibkit.ceiling.curve": ("laser_curve", "HEIGHTS_M"),
    "calibkit.ceiling.laser": ("find_dot", "result_doc", "height_from_files"),
    "calibkit.ceiling.rigfit": ("calibrate_rig", "read_shots", "calibrate_from_files"),
    "calibkit.ceiling.roomfit": ("Corner", "Line"),
    "calibkit.ceiling.greatcircle": ("GreatCircleModel",),
    "calibkit.ceiling.draw": ("draw_debug",),
    "calibkit.ceiling.corners": ("CeilingResult", "find_ceiling", "ceiling_from_files"),
}
_WHERE = {name: mod for mod, names in _API.items() for name in names}
__all__ = sorted(_WHERE)


def __getattr__(name):
    if name in _WHERE:
        import importlib
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'calibkit.ceiling' has no attribute {name!r}")
