"""The ceiling's height from a laser dot seen by the same upward-looking fisheye.

A different measurement from the ceiling corners (calibkit.ceiling), with its own rig, rig
fit and error budget: rig.py (the laser rig and its file), curve.py (where the dot can
appear), spots.py (candidates of every appearance: red-excess and brightness peaks, cores
clipped to white; the evidence for and against each), dot.py (what the stage returns),
centre.py (the sub-pixel centre and its sigma), triangulate.py (height and sigma from the dot's ray and the beam), find.py
(:func:`find_dot`, one photo; :func:`find_dots`, photos together), rigfit.py (the rig's
calibration from shots at known heights).

The public names below are imported lazily so that importing the package stays cheap.
"""

from ..lazy import lazy_api

_API = {
    "calibkit.laser.rig": ("LaserRig", "load_rig", "save_rig"),
    "calibkit.laser.dot": ("DotResult", "Candidate"),
    "calibkit.laser.triangulate": ("triangulate", "height_sigma"),
    "calibkit.laser.curve": ("laser_curve", "HEIGHTS_M"),
    "calibkit.laser.find": ("find_dot", "find_dots", "agreement", "result_doc", "height_from_files"),
    "calibkit.laser.rigfit": ("calibrate_rig", "read_shots", "calibrate_from_files"),
}
__all__, __getattr__ = lazy_api(__name__, _API)
