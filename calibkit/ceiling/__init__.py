"""The ceiling seen by an upward-looking fisheye: the ceiling-wall edges and the corners.

edges.py (edge pixels to rays; canny.py, cv2.Canny within the lens's field), region.py (the
ceiling region), greatcircle.py (great circles by RANSAC on rays), walls.py (which circles are
walls), roomfit.py (the right-angled fit, corners with covariances, room size, camera pose),
draw.py (the debug picture), corners.py (:func:`find_ceiling`). The ceiling's height comes from
the caller (a tape) or from the laser stage (calibkit.laser).

The public names below are imported lazily so that importing the package stays cheap.
"""

from ..lazy import lazy_api

_API = {
    "calibkit.ceiling.roomfit": ("Corner", "Line"),
    "calibkit.ceiling.greatcircle": ("GreatCircleModel",),
    "calibkit.ceiling.draw": ("draw_debug",),
    "calibkit.ceiling.corners": ("CeilingResult", "find_ceiling", "ceiling_from_files"),
}
__all__, __getattr__ = lazy_api(__name__, _API)
