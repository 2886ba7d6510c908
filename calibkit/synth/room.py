"""Synthetic rooms seen by an upward-looking fisheye: colour photos of a box-shaped
room (ceiling, walls, floor where visible, ceiling lamps, door and window frames,
furniture, a red laser dot) rendered through any calibkit model, with the ground truth.

Frames (pixels and the camera frame as everywhere in calibkit: pixels x = column,
y = row, 0-based, integer = pixel centre; camera x right, y down, z forward):

- **World frame W**: origin at a corner of the room on the FLOOR; x along the room's
  width (0 .. width_m), y along its length (0 .. length_m), z up (floor z = 0, ceiling
  z = height_m). Right-handed. The walls are named by the plane they lie in:
  ``"x0"`` (x = 0), ``"x1"`` (x = width_m), ``"y0"`` (y = 0), ``"y1"`` (y = length_m).
  A position along a wall is its horizontal world coordinate: y for the x walls, x
  for the y walls.
- **Robot**: stands at (x_m, y_m) on the floor; its forward direction is the world
  direction yaw: (cos yaw, sin yaw, 0), yaw counter-clockwise from world +x seen from
  above (towards +y).
- **Camera frame C** (a :class:`CameraPose`): centre at (x_m, y_m, z_m) in W (z_m the
  camera's height above the floor); it looks straight UP: camera z (the optical axis)
  = world +z, camera x = the robot's forward direction, and so, right-handed,
  camera y = z cross x = the robot's LEFT. R_WC = Rz(yaw) R(tilt_rvec): the yaw is a
  plain rotation about the vertical; tilt_rvec (default 0) tilts the camera in its
  own frame. Pose T_WC: p_W = R_WC p_C + t_WC, t_WC = (x_m, y_m, z_m). In the image
  the robot's forward is to the right (+column) and its left is down (+row): seen
  from below, the ceiling appears mirrored compared with a plan seen from above.
- **Laser** (a :class:`Laser`): starts at the camera-frame point (baseline_m, 0, 0)
  (or ``offset_m``), direction camera +z tilted by tilt_deg about camera y:
  (sin tilt, 0, cos tilt), so a positive tilt leans towards camera +x (away from the
  camera for a positive baseline). Its dot is where the beam meets the ceiling
  plane z_W = height_m. With a level camera and no tilt the dot is at
  (baseline_m, 0, h) in C, h = height_m - z_m: the ceiling height above the camera
  centre, so h = baseline / tan(theta_dot).

Units: metres and radians inside; degrees only in ``tilt_deg``, ``fov_deg`` and the
printed ``yaw_deg`` beside ``yaw_rad`` in the truth.

Rendering: every pixel averages supersample^2 rays (model.cam2world, the cached
sub-pixel rays of :mod:`calibkit.synth.session`), each traced to the nearest of the
room's six planes and the furniture boxes, shaded in linear radiance (BGR): albedo
times (ambient per surface kind + direct light of the lamps and windows, Lambertian
point sources) plus emission (lamp panels, windows, red lamp rims). Then the laser dot
and red glints as small image-space Gaussian blobs, exposure, vignetting (gain
1 - vignetting (theta / theta_max)^2), bloom (blurred excess over saturation: lamps,
windows and the laser dot glow), a Gaussian optical blur, x 255, Gaussian noise,
rounding and clipping to uint8. Radiance 1.0 is grey level 255 at exposure 1.
"""

import json
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from ..errors import CalibkitError
from ..lens.files import CONVENTIONS, model_to_dict, save_model
from ..lens.model import CameraModel, image_rho, make_model
from .. import atomic
from .session import OUTSIDE_LENS, _subsample_rays

WALLS = ("x0", "x1", "y0", "y1")
TRUTH_FORMAT = "calibkit-synthetic-room-truth"
TRUTH_VERSION = 1
FRAMES_DOC = ("world: origin at a floor corner, x along width_m, y along length_m, z up (floor 0, ceiling height_m); "
              "camera looks up: camera z = world +z, camera x = robot forward (world direction yaw, "
              "counter-clockwise from world +x), camera y = robot left; T_world_cam: p_W = R p_C + t; "
              "laser from camera (baseline_m, 0, 0) along (sin tilt, 0, cos tilt) in the camera frame")

# ---- the 170-degree upward fisheye ---------------------------------------------------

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
    rho_c = image_rho(np.array([1.0, 0.0, 0.0, 0.0, *centre, 1.0, 0.0, 0.0]), 4, size)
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
        params = (*_fit_upward_polynomial(size, fov_deg, centre), *centre, 1.0, 0.0, 0.0)
    return make_model("ocam4", params, size,
                      provenance={"source": "calibkit.synth.upward_fisheye_model",
                                  "note": f"synthetic truth: equidistant {fov_deg:g} deg across the image diagonal, "
                                          "fitted by ocam4, 5 significant digits"})


# ---- the scene --------------------------------------------------------------------------

@dataclass(frozen=True)
class Lamp:
    """A rectangular lamp panel flush with the ceiling: centre (x_m, y_m) in the world,
    width_m along world x, length_m along world y. brightness: the panel's radiance
    (1.0 saturates at exposure 1). red_rim: its 3 cm rim glows red (a red glint)."""
    x_m: float
    y_m: float
    width_m: float = 0.6
    length_m: float = 0.6
    brightness: float = 4.0
    red_rim: bool = False


@dataclass(frozen=True)
class Frame:
    """A door frame on a wall: a darker band centred at position_m (along the wall),
    width_m wide (opening; the trim adds trim_m each side), from bottom_m up to top_m
    (None: up to the ceiling line, touching the ceiling-wall edge)."""
    wall: str
    position_m: float
    width_m: float = 0.9
    top_m: float | None = None
    bottom_m: float = 0.0
    trim_m: float = 0.07


@dataclass(frozen=True)
class Window:
    """A bright window (glass radiance ``brightness``, saturating, with bloom) in a frame
    like :class:`Frame`: from sill_m to top_m (None: up to the ceiling line)."""
    wall: str
    position_m: float
    width_m: float = 1.4
    sill_m: float = 0.9
    top_m: float | None = None
    brightness: float = 3.0
    trim_m: float = 0.07


@dataclass(frozen=True)
class Box:
    """A piece of furniture: an axis-aligned solid box [x0, x1] x [y0, y1] x [z0, z1] m
    in the world (z0 > 0 for a wall-hung cabinet), albedo bgr."""
    x0_m: float
    y0_m: float
    x1_m: float
    y1_m: float
    z0_m: float
    z1_m: float
    bgr: tuple = (0.16, 0.22, 0.30)


def _coerce(items, cls):
    return tuple(it if isinstance(it, cls) else cls(*it) for it in items)


@dataclass(frozen=True)
class Room:
    """A box-shaped room in the world frame (module docstring): floor z = 0, ceiling
    z = height_m, walls x = 0, x = width_m, y = 0, y = length_m.

    lamps, frames, windows, furniture: tuples of Lamp, Frame, Window, Box (or plain
    tuples of their fields: ``lamps=((2.0, 3.0, 0.6, 0.6),)`` is a 0.6 m lamp centred
    at (2, 3)). Albedos are BGR, linear (1 = white).
    """
    width_m: float
    length_m: float
    height_m: float
    lamps: tuple = ()
    frames: tuple = ()
    windows: tuple = ()
    furniture: tuple = ()
    ceiling_bgr: tuple = (0.91, 0.94, 0.95)
    wall_bgr: tuple = ((0.70, 0.76, 0.80),) * 4  # walls x0, x1, y0, y1
    floor_bgr: tuple = (0.22, 0.30, 0.38)

    def __post_init__(self):
        object.__setattr__(self, "lamps", _coerce(self.lamps, Lamp))
        object.__setattr__(self, "frames", _coerce(self.frames, Frame))
        object.__setattr__(self, "windows", _coerce(self.windows, Window))
        object.__setattr__(self, "furniture", _coerce(self.furniture, Box))
        if len(self.wall_bgr) == 3 and not hasattr(self.wall_bgr[0], "__len__"):
            object.__setattr__(self, "wall_bgr", (tuple(self.wall_bgr),) * 4)
        if not (self.width_m > 0 and self.length_m > 0 and self.height_m > 0):
            raise CalibkitError(f"room {self.width_m:g} x {self.length_m:g} x {self.height_m:g} m: sizes must be > 0")
        for f in (*self.frames, *self.windows):
            if f.wall not in WALLS:
                raise CalibkitError(f"wall {f.wall!r} unknown (walls: {', '.join(WALLS)})")
        if len(self.wall_bgr) != 4:
            raise CalibkitError("wall_bgr: one BGR albedo per wall x0, x1, y0, y1")

    def wall_length(self, wall) -> float:
        return self.length_m if wall in ("x0", "x1") else self.width_m

    def corners_world(self) -> np.ndarray:
        """(4, 3) the ceiling corners: (0, 0), (W, 0), (W, L), (0, L) at z = height_m."""
        W, L, H = self.width_m, self.length_m, self.height_m
        return np.array([[0.0, 0.0, H], [W, 0.0, H], [W, L, H], [0.0, L, H]])

    @classmethod
    def from_dict(cls, d) -> "Room":
        """The inverse of :meth:`to_dict` (the ``scene`` of a room-set truth record)."""
        return cls(d["width_m"], d["length_m"], d["height_m"],
                   lamps=tuple(Lamp(**x) for x in d.get("lamps", ())),
                   frames=tuple(Frame(**x) for x in d.get("frames", ())),
                   windows=tuple(Window(**x) for x in d.get("windows", ())),
                   furniture=tuple(Box(**{**x, "bgr": tuple(x.get("bgr", Box.bgr))}) for x in d.get("furniture", ())),
                   ceiling_bgr=tuple(d.get("ceiling_bgr", cls.ceiling_bgr)),
                   wall_bgr=tuple(tuple(c) for c in d.get("wall_bgr", cls.wall_bgr)),
                   floor_bgr=tuple(d.get("floor_bgr", cls.floor_bgr)))

    def to_dict(self) -> dict:
        """Every field, JSON-ready; Room.from_dict(room.to_dict()) == room."""
        d = {"width_m": self.width_m, "length_m": self.length_m, "height_m": self.height_m}
        for k in ("lamps", "frames", "windows", "furniture"):
            d[k] = [asdict(x) for x in getattr(self, k)]
        d.update(ceiling_bgr=list(self.ceiling_bgr), wall_bgr=[list(c) for c in self.wall_bgr],
                 floor_bgr=list(self.floor_bgr))
        return _jsonable(d)


@dataclass(frozen=True)
class CameraPose:
    """The upward camera's pose in the room (module docstring): centre (x_m, y_m, z_m)
    in the world (z_m: height above the floor), yaw_rad of the robot's forward (= camera
    x) from world +x, counter-clockwise seen from above; tilt_rvec: an extra rotation of
    the camera in its own frame (axis * angle, rad), default level."""
    x_m: float
    y_m: float
    z_m: float = 0.3
    yaw_rad: float = 0.0
    tilt_rvec: tuple = (0.0, 0.0, 0.0)

    @property
    def R_world_cam(self) -> np.ndarray:
        rz = Rotation.from_rotvec([0.0, 0.0, self.yaw_rad])
        return (rz * Rotation.from_rotvec(np.asarray(self.tilt_rvec, float))).as_matrix()

    @property
    def t_world_cam(self) -> np.ndarray:
        return np.array([self.x_m, self.y_m, self.z_m], dtype=float)

    def world_to_cam(self, p_world) -> np.ndarray:
        return (np.asarray(p_world, float) - self.t_world_cam) @ self.R_world_cam

    def cam_to_world(self, p_cam) -> np.ndarray:
        return np.asarray(p_cam, float) @ self.R_world_cam.T + self.t_world_cam

    @classmethod
    def from_dict(cls, d) -> "CameraPose":
        """The pose from its truth record (``camera``)."""
        return cls(d["x_m"], d["y_m"], d["z_m"], d["yaw_rad"], tuple(d.get("tilt_rvec", (0.0, 0.0, 0.0))))

    def to_dict(self) -> dict:
        R = self.R_world_cam
        rv = Rotation.from_matrix(R).as_rotvec()
        return _jsonable({"x_m": self.x_m, "y_m": self.y_m, "z_m": self.z_m, "yaw_rad": self.yaw_rad,
                          "yaw_deg": math.degrees(self.yaw_rad), "tilt_rvec": list(self.tilt_rvec),
                          "T_world_cam": {"rvec": list(rv), "tvec": list(self.t_world_cam)},
                          "T_cam_world": {"rvec": list(-rv), "tvec": list(-R.T @ self.t_world_cam)}})


@dataclass(frozen=True)
class Laser:
    """The red laser pointer beside the camera: from the camera-frame point
    (baseline_m, 0, 0) (offset_m, when given, replaces it), pointing along camera +z
    tilted by tilt_deg about camera y. on=False renders no dot (the truth still says
    where it would be). power scales the dot's brightness."""
    baseline_m: float = 0.22
    tilt_deg: float = 0.0
    offset_m: tuple | None = None
    on: bool = True
    power: float = 1.0

    @property
    def origin_cam(self) -> np.ndarray:
        return np.array(self.offset_m if self.offset_m is not None else (self.baseline_m, 0.0, 0.0), float)

    @property
    def direction_cam(self) -> np.ndarray:
        t = math.radians(self.tilt_deg)
        return np.array([math.sin(t), 0.0, math.cos(t)])


def _jsonable(x):
    """Numpy scalars and arrays to plain lists/floats; NaN to None (JSON has no NaN)."""
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return None if not math.isfinite(float(x)) else float(x)
    return x


# ---- geometry -----------------------------------------------------------------------------

def _box_entry(o, inv, box):
    """Entry distance (N,) of rays o + t d into an axis-aligned box (inf on a miss) and
    the axis (N,) of the entry face. o : (3,) origin; inv : the three (N,) columns of 1 / d."""
    lo = (box.x0_m, box.y0_m, box.z0_m)
    hi = (box.x1_m, box.y1_m, box.z1_m)
    tn, tf = [], []
    with np.errstate(invalid="ignore", over="ignore"):
        for k in range(3):
            t1 = (float(lo[k]) - float(o[k])) * inv[k]  # Python floats: the columns' dtype is kept
            t2 = (float(hi[k]) - float(o[k])) * inv[k]
            tn.append(np.minimum(t1, t2))  # NaN (origin on a face plane, parallel ray) then misses
            tf.append(np.maximum(t1, t2))
        tmin = np.maximum(np.maximum(tn[0], tn[1]), tn[2])
        tmax = np.minimum(np.minimum(tf[0], tf[1]), tf[2])
        hit = (tmin <= tmax) & (tmin > 0)
    axis = np.where(tn[0] == tmin, 0, np.where(tn[1] == tmin, 1, 2)).astype(np.int8)
    return np.where(hit, tmin, np.inf), axis


def _occluded(room, o_world, pts_world):
    """(N,) bool: a furniture box cuts the segment from o_world to each point."""
    pts = np.asarray(pts_world, float).reshape(-1, 3)
    o = np.asarray(o_world, float)
    d = pts - o
    occ = np.zeros(len(pts), bool)
    with np.errstate(divide="ignore"):
        inv = tuple(1.0 / d[:, k] for k in range(3))
    for b in room.furniture:
        t, _ = _box_entry(o, inv, b)
        occ |= t < 1.0 - 1e-9
    return occ


def _inside_box(b, p, margin=0.0):
    return (b.x0_m - margin <= p[0] <= b.x1_m + margin and b.y0_m - margin <= p[1] <= b.y1_m + margin
            and b.z0_m - margin <= p[2] <= b.z1_m + margin)


def _project(model, pts):
    """Exact world2cam of (N, 3) camera-frame points, padded to a multiple of 64 so that
    jax compiles few shapes. Returns px (N, 2) (NaN outside the field of view)."""
    pts = np.asarray(pts, float).reshape(-1, 3)
    n = len(pts)
    m = max(64, -(-n // 64) * 64)
    pad = np.concatenate([pts, np.tile([0.0, 0.0, 1.0], (m - n, 1))])
    return model.world2cam(pad, exact=True)[:n]


def _in_image(model, px):
    w, h = model.image_size
    with np.errstate(invalid="ignore"):
        return ((px[:, 0] >= -0.5) & (px[:, 0] <= w - 0.5) & (px[:, 1] >= -0.5) & (px[:, 1] <= h - 0.5))


# ---- shading ---------------------------------------------------------------------------

CEILING, FLOOR, WALL0 = 0, 1, 2  # surface ids: walls 2..5 in WALLS order, boxes 6..
AMBIENT = {"ceiling": 0.60, "wall": 0.36, "floor": 0.42, "box_side": 0.30, "box_bottom": 0.18, "box_top": 0.5}
LAMP_BGR = np.array([0.92, 0.97, 1.0], np.float32)  # warm white
SKY_BGR = np.array([1.0, 0.97, 0.92], np.float32)
RIM_RED_BGR = np.array([0.30, 0.38, 1.70], np.float32)  # a red-tinted rim: red saturates, green and blue do not
RIM_M = 0.03
TRIM_BGR = np.array([0.16, 0.20, 0.27], np.float32)  # dark wood
DOOR_BGR = np.array([0.24, 0.30, 0.36], np.float32)
WINDOW_TRIM_BGR = np.array([0.55, 0.56, 0.57], np.float32)
LASER_CORE = np.array([2.2, 3.5, 14.0], np.float32)  # BGR peak radiance: red saturates widest -> white core, red rim
LASER_HALO = np.array([0.05, 0.08, 0.7], np.float32)
LASER_SIGMA_PX = (1.1, 3.0)  # core, halo
GLINT_BGR = np.array([0.55, 0.7, 3.0], np.float32)
GLINT_SIGMA_PX = 0.8


def _lambert(E, sx, sy, sz, ns, p, n, power):
    """E += power cos_e cos_i / r^2 for a point source at s emitting about the unit normal
    ns, lighting points p with normals n (p, n: three (N,) columns each), in place."""
    sx, sy, sz = float(sx), float(sy), float(sz)  # Python floats keep the float32 columns float32
    ns = tuple(float(v) for v in ns)
    vx, vy, vz = sx - p[0], sy - p[1], sz - p[2]
    r2 = np.maximum(vx * vx + vy * vy + vz * vz, 1e-4)
    rinv = 1.0 / np.sqrt(r2)
    cos_e = np.maximum(-(ns[0] * vx + ns[1] * vy + ns[2] * vz) * rinv, 0.0)
    cos_i = np.maximum((n[0] * vx + n[1] * vy + n[2] * vz) * rinv, 0.0)
    E += float(power) * cos_e * cos_i / r2


def _direct_light(room, p, n):
    """Irradiance (N,) from the lamps (Lambertian panels emitting down) and windows
    (Lambertian, emitting into the room) at points p with normals n (three (N,) columns
    each); point sources at their centres."""
    E = np.zeros(len(p[0]), np.float32)
    for lamp in room.lamps:
        _lambert(E, lamp.x_m, lamp.y_m, room.height_m, (0.0, 0.0, -1.0), p, n,
                 lamp.brightness * lamp.width_m * lamp.length_m)
    for win in room.windows:
        c, nw = _window_centre_normal(room, win)
        top = room.height_m if win.top_m is None else win.top_m
        _lambert(E, *c, nw, p, n, 0.15 * win.brightness * win.width_m * (top - win.sill_m))
    return E


def _wall_frame(room, wall):
    """Inward normal (3,) of a wall and the index of the world axis running along it."""
    return {"x0": (np.array([1.0, 0, 0]), 1), "x1": (np.array([-1.0, 0, 0]), 1),
            "y0": (np.array([0, 1.0, 0]), 0), "y1": (np.array([0, -1.0, 0]), 0)}[wall]


def _wall_point(room, wall, u, z):
    x = {"x0": 0.0, "x1": room.width_m}.get(wall)
    y = {"y0": 0.0, "y1": room.length_m}.get(wall)
    return np.array([x, u, z]) if x is not None else np.array([u, y, z])


def _window_centre_normal(room, win):
    top = room.height_m if win.top_m is None else win.top_m
    n, _ = _wall_frame(room, win.wall)
    return _wall_point(room, win.wall, win.position_m, 0.5 * (win.sill_m + top)) + 0.01 * n, n


def _shade_samples(room, o, d):
    """Radiance (N, 3) BGR float32 of rays o + t d: o (3,) the camera centre, d the three
    (N,) float32 columns of the unit world directions."""
    W, L, H = room.width_m, room.length_m, room.height_m
    n_s = len(d[0])
    with np.errstate(divide="ignore"):
        inv = tuple(np.float32(1.0) / dk for dk in d)
    bounds = (W, L, H)
    tt = []
    with np.errstate(invalid="ignore", over="ignore"):
        for k in range(3):
            t = np.where(d[k] > 0, np.float32(bounds[k] - o[k]) * inv[k], np.float32(-o[k]) * inv[k])
            tt.append(np.where(t >= 0, t, np.float32(np.inf)))  # NaN and -inf: no exit through that pair
    t = np.minimum(np.minimum(tt[0], tt[1]), tt[2])
    sid = np.where(tt[2] == t, np.where(d[2] > 0, CEILING, FLOOR),
                   np.where(tt[0] == t, np.where(d[0] < 0, WALL0 + 0, WALL0 + 1),
                            np.where(d[1] < 0, WALL0 + 2, WALL0 + 3))).astype(np.int16)
    box_axis = np.zeros(n_s, np.int8)
    for k, b in enumerate(room.furniture):
        tb, ax = _box_entry(o, inv, b)
        near = tb < t
        t = np.where(near, tb, t)
        sid[near] = 6 + k
        box_axis[near] = ax[near]
    p = tuple((np.float32(o[k]) + t * d[k]).astype(np.float32) for k in range(3))

    albedo = np.empty((n_s, 3), np.float32)
    emit = np.zeros((n_s, 3), np.float32)
    normal = tuple(np.zeros(n_s, np.float32) for _ in range(3))
    amb = np.empty(n_s, np.float32)

    # ceiling: lamps, their rims, a soft halo of bounced light around each lamp
    m = np.flatnonzero(sid == CEILING)
    albedo[m] = room.ceiling_bgr
    normal[2][m] = -1.0
    amb[m] = AMBIENT["ceiling"]
    if len(m):
        cx, cy = p[0][m], p[1][m]
        halo = np.zeros(len(m), np.float32)
        em = np.zeros((len(m), 3), np.float32)
        for lamp in room.lamps:
            dx = np.abs(cx - np.float32(lamp.x_m)) - np.float32(0.5 * lamp.width_m)
            dy = np.abs(cy - np.float32(lamp.y_m)) - np.float32(0.5 * lamp.length_m)
            inside = (dx <= 0) & (dy <= 0)
            em[inside] = lamp.brightness * LAMP_BGR
            if lamp.red_rim:
                em[~inside & (dx <= RIM_M) & (dy <= RIM_M)] = RIM_RED_BGR
            dist2 = np.maximum(dx, 0) ** 2 + np.maximum(dy, 0) ** 2
            halo += np.float32(0.05 * lamp.brightness) * np.exp(dist2 * np.float32(-1 / (2 * 0.35 ** 2)))
        amb[m] += halo
        emit[m] = em
        lit = m[em[:, 2] > 0]
        albedo[lit] = 0.0  # lamp and rim areas: emission only

    # floor
    m = np.flatnonzero(sid == FLOOR)
    albedo[m] = room.floor_bgr
    normal[2][m] = 1.0
    amb[m] = AMBIENT["floor"]

    # walls, with door and window frames
    for k, wall in enumerate(WALLS):
        m = np.flatnonzero(sid == WALL0 + k)
        if not len(m):
            continue
        nw, ax = _wall_frame(room, wall)
        for j in range(3):
            normal[j][m] = nw[j]
        amb[m] = AMBIENT["wall"]
        u, z = p[ax][m], p[2][m]
        alb = np.tile(np.asarray(room.wall_bgr[k], np.float32), (len(m), 1))
        em = np.zeros((len(m), 3), np.float32)
        for f in room.frames:
            if f.wall != wall:
                continue
            top = H if f.top_m is None else f.top_m
            du = np.abs(u - f.position_m)
            band = (du <= 0.5 * f.width_m + f.trim_m) & (z >= f.bottom_m) & (z <= top + f.trim_m)
            opening = (du <= 0.5 * f.width_m) & (z < top)
            alb[band] = TRIM_BGR
            alb[band & opening] = DOOR_BGR
        for win in room.windows:
            if win.wall != wall:
                continue
            top = H if win.top_m is None else win.top_m
            du = np.abs(u - win.position_m)
            band = (du <= 0.5 * win.width_m + win.trim_m) & (z >= win.sill_m - win.trim_m) & (z <= top + win.trim_m)
            glass = (du <= 0.5 * win.width_m) & (z > win.sill_m) & (z < top)
            if win.width_m > 1.0:  # a mullion down the middle
                glass &= du > 0.025
            alb[band] = WINDOW_TRIM_BGR
            alb[glass] = 0.0
            em[glass] = win.brightness * SKY_BGR
        albedo[m] = alb
        emit[m] = em

    # furniture: the normal of the entry face, against the ray
    for k, b in enumerate(room.furniture):
        m = np.flatnonzero(sid == 6 + k)
        if not len(m):
            continue
        ax = box_axis[m]
        for j in range(3):
            normal[j][m[ax == j]] = -np.sign(d[j][m[ax == j]])
        up = normal[2][m]
        albedo[m] = b.bgr
        amb[m] = np.where(ax == 2, np.where(up > 0, AMBIENT["box_top"], AMBIENT["box_bottom"]), AMBIENT["box_side"])

    E = amb + _direct_light(room, p, normal)
    rad = albedo * E[:, None]
    rad += emit
    return rad


_room_ray_cache = {}


def _room_rays(model, s):
    """The session renderer's cached sub-pixel rays as three contiguous float32 columns
    (rays beyond the lens set to +z), the mask of those (None if none) and theta (H, W)."""
    key = (model.lensmodel, np.asarray(model.params).tobytes(), tuple(model.image_size), model.rho_max, s)
    if key not in _room_ray_cache:
        rays_j, theta = _subsample_rays(model, s)
        rays = np.asarray(rays_j)
        lens = ~np.isfinite(rays[:, 2])
        cols = [np.ascontiguousarray(np.where(lens, np.float32(v), rays[:, k])) for k, v in enumerate((0, 0, 1))]
        _room_ray_cache.clear()
        _room_ray_cache[key] = (tuple(cols), lens if lens.any() else None, theta)
    return _room_ray_cache[key]


def _blob(img, centre, sigma, peak_bgr, radius_sigmas=5.0):
    """Add a Gaussian blob (peak radiance peak_bgr, sigma px) centred at centre (x, y), in place."""
    h, w = img.shape[:2]
    r = int(math.ceil(radius_sigmas * sigma))
    cx, cy = centre
    x0, x1 = max(int(math.floor(cx)) - r, 0), min(int(math.ceil(cx)) + r + 1, w)
    y0, y1 = max(int(math.floor(cy)) - r, 0), min(int(math.ceil(cy)) + r + 1, h)
    if x0 >= x1 or y0 >= y1:
        return
    xs = np.arange(x0, x1, dtype=np.float32) - np.float32(cx)
    ys = np.arange(y0, y1, dtype=np.float32) - np.float32(cy)
    g = np.exp(-(ys[:, None] ** 2 + xs[None, :] ** 2) / np.float32(2 * sigma ** 2))
    img[y0:y1, x0:x1] += g[:, :, None] * np.asarray(peak_bgr, np.float32)


# ---- truth ------------------------------------------------------------------------------

def _furniture_hit(model, room, pose, o_w, d_w, laser):
    """Where the beam (origin o_w, direction d_w, world) meets furniture before the
    ceiling: {surface 'furniture', box index, dot_world_xyz_m, dot_xyz_m (camera frame),
    dot_px, height_above_camera_m, in_image, visible}; None when it reaches the ceiling."""
    if not room.furniture:
        return None
    with np.errstate(divide="ignore"):
        inv = tuple(np.array([1.0 / d_w[k]]) for k in range(3))
    s, k = min((float(_box_entry(o_w, inv, b)[0][0]), k) for k, b in enumerate(room.furniture))
    if not s < (room.height_m - o_w[2]) / d_w[2]:
        return None
    t = pose.t_world_cam
    dot_w = o_w + s * d_w
    dot_c = pose.world_to_cam(dot_w)
    px = _project(model, dot_c)[0]
    in_img = bool(_in_image(model, px[None])[0])
    # nudged towards the camera, off the box's own face
    seen_blocked = bool(_occluded(room, t, (dot_w + 1e-3 * (t - dot_w) / np.linalg.norm(t - dot_w))[None])[0])
    return {"surface": "furniture", "box": int(k), "dot_world_xyz_m": dot_w, "dot_xyz_m": dot_c,
            "dot_px": px if np.all(np.isfinite(px)) else None, "height_above_camera_m": float(dot_c[2]),
            "in_image": in_img, "visible": bool(laser.on and in_img and not seen_blocked)}


def _laser_truth(model, room, pose, laser):
    R, t = pose.R_world_cam, pose.t_world_cam
    o_w = R @ laser.origin_cam + t
    d_w = R @ laser.direction_cam
    ok = d_w[2] > 1e-9
    s = (room.height_m - o_w[2]) / d_w[2] if ok else np.nan
    dot_w = o_w + s * d_w
    dot_c = pose.world_to_cam(dot_w)
    px = _project(model, dot_c)[0] if ok else np.array([np.nan, np.nan])
    on_ceiling = bool(ok and 0 <= dot_w[0] <= room.width_m and 0 <= dot_w[1] <= room.length_m)
    on_lamp = on_ceiling and any(abs(dot_w[0] - lp.x_m) <= 0.5 * lp.width_m + RIM_M
                                 and abs(dot_w[1] - lp.y_m) <= 0.5 * lp.length_m + RIM_M for lp in room.lamps)
    in_img = bool(_in_image(model, px[None])[0])
    beam_blocked = bool(on_ceiling and _occluded(room, o_w, dot_w[None])[0])
    seen_blocked = bool(on_ceiling and _occluded(room, t, dot_w[None])[0])
    visible = bool(laser.on and on_ceiling and in_img and not on_lamp and not beam_blocked and not seen_blocked)
    hit = _furniture_hit(model, room, pose, o_w, d_w, laser) if ok else None
    if hit is None:
        hit = {"surface": "ceiling" if on_ceiling else "none", "dot_xyz_m": dot_c, "dot_px": px,
               "height_above_camera_m": float(dot_c[2]), "visible": visible}
    return {"hit": hit, "on": bool(laser.on), "baseline_m": float(np.linalg.norm(laser.origin_cam[:2])),
            "tilt_deg": float(laser.tilt_deg), "origin_xyz_m": laser.origin_cam, "direction": laser.direction_cam,
            "dot_xyz_m": dot_c, "dot_world_xyz_m": dot_w, "dot_px": px, "in_image": in_img,
            "on_ceiling": on_ceiling, "on_lamp": bool(on_lamp), "occluded": beam_blocked or seen_blocked,
            "visible": visible, "power": float(laser.power)}


def _edge_truth(model, room, pose, n_samples=64):
    """Per ceiling-wall edge: its ends, the great circle's normal (camera frame) and the
    fraction of samples that project inside the image unoccluded."""
    C = room.corners_world()
    ends = {"y0": (0, 1), "x1": (1, 2), "y1": (2, 3), "x0": (3, 0)}
    out = []
    u = (np.arange(n_samples) + 0.5) / n_samples
    for wall in WALLS:
        a, b = C[ends[wall][0]], C[ends[wall][1]]
        ca, cb = pose.world_to_cam(a), pose.world_to_cam(b)
        nrm = np.cross(ca, cb)
        nrm /= np.linalg.norm(nrm)
        pts_w = a + u[:, None] * (b - a)
        px = _project(model, pose.world_to_cam(pts_w))
        seen = _in_image(model, px) & ~_occluded(room, pose.t_world_cam, pts_w)
        out.append({"wall": wall, "corners": list(ends[wall]), "world_xyz_m": [a, b], "xyz_m": [ca, cb],
                    "great_circle_normal": nrm, "visible_fraction": float(seen.mean())})
    return out


def room_truth(model, room, pose, laser=None, glints=()) -> dict:
    """The ground truth of one view (see :func:`render_room`), without rendering."""
    laser = Laser() if laser is None else laser
    Cw = room.corners_world()
    Cc = pose.world_to_cam(Cw)
    px = _project(model, Cc)
    in_img = _in_image(model, px)
    occ = _occluded(room, pose.t_world_cam, Cw)
    corners = [{"index": i, "world_xyz_m": Cw[i], "xyz_m": Cc[i], "px": px[i] if np.all(np.isfinite(px[i])) else None,
                "in_image": bool(in_img[i]), "occluded": bool(occ[i]), "visible": bool(in_img[i] and not occ[i])}
               for i in range(4)]
    lamps = []
    if room.lamps:
        lc = np.array([[lp.x_m, lp.y_m, room.height_m] for lp in room.lamps])
        lpx = _project(model, pose.world_to_cam(lc))
        lamps = [{**asdict(lp), "centre_px": lpx[i], "in_image": bool(_in_image(model, lpx[i:i + 1])[0])}
                 for i, lp in enumerate(room.lamps)]
    openings = []
    for kind, items in (("frame", room.frames), ("window", room.windows)):
        for f in items:
            top = room.height_m if f.top_m is None else f.top_m
            hw = 0.5 * f.width_m + f.trim_m
            tops_w = np.array([_wall_point(room, f.wall, f.position_m + s * hw, top) for s in (-1, 1)])
            tpx = _project(model, pose.world_to_cam(tops_w))
            openings.append({"kind": kind, **asdict(f), "reaches_ceiling": f.top_m is None or f.top_m >= room.height_m,
                             "top_corners_world_xyz_m": tops_w, "top_corners_px": tpx})
    g_truth = []
    if len(glints):
        G = np.array([g[:3] for g in glints], float)
        gpx = _project(model, pose.world_to_cam(G))
        gocc = _occluded(room, pose.t_world_cam, G)
        g_truth = [{"world_xyz_m": G[i], "gain": float(glints[i][3]) if len(glints[i]) > 3 else 1.0, "px": gpx[i],
                    "visible": bool(_in_image(model, gpx[i:i + 1])[0] and not gocc[i])} for i in range(len(G))]
    return _jsonable({
        "ceiling_height_m": room.height_m - pose.z_m,
        "room": {"width_m": room.width_m, "length_m": room.length_m, "height_m": room.height_m},
        "camera": pose.to_dict(),
        "laser": _laser_truth(model, room, pose, laser),
        "corners": corners,
        "edges": _edge_truth(model, room, pose),
        "lamps": lamps,
        "openings": openings,
        "furniture": [asdict(b) for b in room.furniture],
        "glints": g_truth,
    })


# ---- rendering ----------------------------------------------------------------------------

def render_room(model: CameraModel, room: Room, pose: CameraPose, *, laser=None, exposure=1.0, noise_sigma=2.0,
                vignetting=0.3, glints=(), rng, supersample=2, blur_px=0.6, bloom=1.0):
    """Render what the upward camera at ``pose`` sees in ``room``: (image, truth).

    image : (H, W, 3) uint8, BGR (as cv2.imwrite expects). truth : a JSON-ready dict:
    ``ceiling_height_m`` (room height minus the camera's height: the ceiling above the
    camera centre), ``room`` (width_m, length_m, height_m), ``camera`` (the pose:
    x_m, y_m, z_m, yaw_rad, yaw_deg, tilt_rvec, T_world_cam and T_cam_world rvec/tvec),
    ``laser`` (on, baseline_m, tilt_deg, origin_xyz_m and direction (camera frame),
    dot_xyz_m (camera frame), dot_world_xyz_m, dot_px (exact world2cam of dot_xyz_m;
    None outside the field of view), in_image, on_ceiling, on_lamp, occluded, visible),
    ``corners`` (the 4 ceiling corners (0,0), (W,0), (W,L), (0,L), each index,
    world_xyz_m, xyz_m (camera frame), px (None outside the field of view), in_image
    (within the image's pixel area, -0.5 .. size - 0.5), occluded (by furniture),
    visible = in_image and not occluded), ``edges`` (per ceiling-wall edge: wall,
    corner indices, ends, great_circle_normal in the camera frame, visible_fraction),
    ``lamps`` (with centre_px), ``openings`` (door frames and windows, with the pixels
    of their top corners on the ceiling line), ``furniture``, ``glints``.

    laser : a :class:`Laser` (None: Laser(), 0.22 m, no tilt). glints : world points
    (x, y, z) or (x, y, z, gain): small red spots (reflections, indicator LEDs) drawn
    where visible. exposure multiplies the radiance; noise_sigma : Gaussian noise, grey
    levels; vignetting : gain 1 - vignetting (theta/theta_max)^2; bloom scales the glow
    of saturated areas; blur_px : optical blur sigma; rng : np.random.Generator.
    """
    s = int(supersample)
    if s < 1:
        raise CalibkitError(f"supersample = {supersample}: must be >= 1")
    laser = Laser() if laser is None else laser
    p0 = pose.t_world_cam
    if not (0 < p0[0] < room.width_m and 0 < p0[1] < room.length_m and 0 < p0[2] < room.height_m):
        raise CalibkitError(f"camera at ({p0[0]:g}, {p0[1]:g}, {p0[2]:g}) m is outside the "
                            f"{room.width_m:g} x {room.length_m:g} x {room.height_m:g} m room")
    for b in room.furniture:
        if _inside_box(b, p0, 1e-6):
            raise CalibkitError(f"camera at ({p0[0]:g}, {p0[1]:g}, {p0[2]:g}) m is inside furniture {b}")
    w, h = model.image_size
    cols, lens, theta = _room_rays(model, s)
    Rm = pose.R_world_cam
    d = tuple((np.float32(Rm[k, 0]) * cols[0] + np.float32(Rm[k, 1]) * cols[1] + np.float32(Rm[k, 2]) * cols[2])
              for k in range(3))
    rad = _shade_samples(room, p0, d)
    if lens is not None:
        rad[lens] = OUTSIDE_LENS / 255.0
    rad = rad.reshape(h, s, w, s, 3)
    img = np.zeros((h, w, 3), np.float32)
    for i in range(s):
        for j in range(s):
            img += rad[:, i, :, j]
    img *= np.float32(1.0 / (s * s))

    truth = room_truth(model, room, pose, laser, glints)
    lz = truth["laser"]
    dotless = None
    if laser.on and lz["on_ceiling"] and lz["in_image"] and not lz["occluded"]:
        dotless = img.copy()
        q = lz["dot_px"]
        k = laser.power * float(np.mean(room.ceiling_bgr))
        _blob(img, q, LASER_SIGMA_PX[0], k * LASER_CORE)
        _blob(img, q, LASER_SIGMA_PX[1], k * LASER_HALO)
    hit = lz["hit"]
    if hit["surface"] == "furniture" and hit["visible"]:  # the dot on a table top, say
        k = laser.power * float(np.mean(room.furniture[hit["box"]].bgr))
        _blob(img, hit["dot_px"], LASER_SIGMA_PX[0], k * LASER_CORE)
        _blob(img, hit["dot_px"], LASER_SIGMA_PX[1], k * LASER_HALO)
    for g in truth["glints"]:
        if g["visible"]:
            for im in (img, dotless) if dotless is not None else (img,):
                _blob(im, g["px"], GLINT_SIGMA_PX, g["gain"] * GLINT_BGR)
    noise = rng.normal(0.0, noise_sigma, img.shape).astype(np.float32) if noise_sigma > 0 else None
    dev = dict(model=model, theta=theta, exposure=exposure, vignetting=vignetting, bloom=bloom, blur_px=blur_px,
               noise=noise)
    out = _develop(img, **dev)
    lz["contrast_bgr"] = None
    if dotless is not None:
        # what the dot changes in the final 8-bit image (same noise): 0 where a lamp's
        # glow saturates every channel round it; the truth's "visible" stays geometric
        x0, y0 = np.rint(lz["dot_px"]).astype(int)
        r = int(math.ceil(2 * LASER_SIGMA_PX[1]))
        win = np.s_[max(y0 - r, 0):y0 + r + 1, max(x0 - r, 0):x0 + r + 1]
        diff = out[win].astype(np.int16) - _develop(dotless, **dev)[win].astype(np.int16)
        lz["contrast_bgr"] = [int(v) for v in diff.reshape(-1, 3).max(axis=0)]
    # discernible: visible, and the dot raises some channel by 5 noise sigmas (and 5 grey
    # levels) or more: what the pixels allow any detector to see
    lz["discernible"] = bool(lz["visible"] and lz["contrast_bgr"] is not None
                             and max(lz["contrast_bgr"]) >= max(5.0 * noise_sigma, 5.0))
    truth["render"] = _jsonable({"exposure": exposure, "noise_sigma": noise_sigma, "vignetting": vignetting,
                                 "supersample": s, "blur_px": blur_px, "bloom": bloom})
    return out, truth


def _develop(img, *, model, theta, exposure, vignetting, bloom, blur_px, noise):
    """Linear radiance (H, W, 3) float32 -> the 8-bit image: exposure, vignetting, bloom,
    optical blur, x 255, the given noise, rounding and clipping (img is not changed)."""
    img = img * np.float32(exposure)
    if vignetting:
        gain = 1.0 - vignetting * (theta / model.theta_max) ** 2
        img *= np.nan_to_num(gain, nan=1.0).astype(np.float32)[:, :, None]
    if bloom:
        over = np.maximum(img - 1.0, 0.0)
        if over.any():
            glow = 0.22 * cv2.GaussianBlur(over, (0, 0), 3.0) + 0.10 * cv2.GaussianBlur(over, (0, 0), 14.0)
            img += np.float32(bloom) * glow
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=float(blur_px), borderType=cv2.BORDER_REFLECT)
    img *= 255.0
    if noise is not None:
        img += noise
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


# ---- random scenes and the bundled set ------------------------------------------------------

WALL_PALETTE = ((0.70, 0.76, 0.80), (0.62, 0.70, 0.74), (0.74, 0.74, 0.72), (0.60, 0.66, 0.62),
                (0.78, 0.72, 0.64), (0.55, 0.60, 0.66), (0.66, 0.70, 0.78))
FURNITURE_PALETTE = ((0.16, 0.22, 0.30), (0.10, 0.12, 0.14), (0.30, 0.32, 0.34), (0.12, 0.20, 0.30),
                     (0.45, 0.46, 0.47))


def random_scene(rng, *, heights=(2.2, 3.2), size_w=(3.0, 6.0), size_l=(4.0, 10.0), bright_window=False,
                 glints=False, camera_margin_m=0.3):
    """A random room and camera pose (rng : np.random.Generator): the room width_m in
    size_w, length_m in size_l, the ceiling heights[0]..heights[1] above a camera
    0.15..0.5 m above the floor; 1-4 lamps, 0-2 door frames (most reaching the ceiling),
    0-3 pieces of furniture along the walls (each shorter than 60% of its wall, some
    tall or wall-hung, so part of a ceiling edge may hide), a bright window if asked;
    the camera anywhere at least camera_margin_m from the walls and furniture, any yaw.
    glints : lamps may get red rims and 1-3 red spots appear on the ceiling and walls.
    Returns (room, pose, glint_points)."""
    W = float(rng.uniform(*size_w))
    L = float(rng.uniform(*size_l))
    zc = float(rng.uniform(0.15, 0.5))
    H = zc + float(rng.uniform(*heights))
    lamps = []
    for _ in range(int(rng.integers(1, 5))):
        lw, ll = [(0.6, 0.6), (0.3, 1.2), (1.2, 0.3), (0.4, 0.4), (0.6, 1.2)][int(rng.integers(5))]
        x = float(rng.uniform(0.4 + lw / 2, W - 0.4 - lw / 2)) if W > lw + 0.8 else W / 2
        y = float(rng.uniform(0.4 + ll / 2, L - 0.4 - ll / 2)) if L > ll + 0.8 else L / 2
        lamps.append(Lamp(x, y, lw, ll, float(rng.uniform(3.0, 6.0)), bool(glints and rng.random() < 0.5)))
    used = {w: [] for w in WALLS}  # occupied intervals along each wall

    def place(wall, width, tries=20):
        wl = W if wall in ("y0", "y1") else L
        for _ in range(tries):
            if wl < width + 0.4:
                return None
            c = float(rng.uniform(0.2 + width / 2, wl - 0.2 - width / 2))
            if all(abs(c - c2) > (width + w2) / 2 + 0.1 for c2, w2 in used[wall]):
                used[wall].append((c, width))
                return c
        return None

    windows = []
    if bright_window:
        wall = WALLS[int(rng.integers(4))]
        ww = float(rng.uniform(1.0, 2.0))
        c = place(wall, ww + 0.2)
        if c is not None:
            top = None if rng.random() < 0.5 else float(H - rng.uniform(0.15, 0.4))
            windows.append(Window(wall, c, ww, float(rng.uniform(0.8, 1.0)), top, float(rng.uniform(2.5, 5.0))))
    frames = []
    for _ in range(int(rng.integers(0, 3))):
        wall = WALLS[int(rng.integers(4))]
        fw = float(rng.uniform(0.8, 1.0))
        c = place(wall, fw + 0.2)
        if c is not None:
            top = None if rng.random() < 0.7 else float(rng.uniform(2.0, 2.1))
            frames.append(Frame(wall, c, fw, top))
    furniture = []
    for _ in range(int(rng.integers(0, 4))):
        wall = WALLS[int(rng.integers(4))]
        wl = W if wall in ("y0", "y1") else L
        length = float(rng.uniform(0.6, min(2.0, 0.6 * wl)))
        c = place(wall, length)
        if c is None:
            continue
        depth = float(rng.uniform(0.3, 0.6))
        kind = rng.random()
        if kind < 0.4:
            z0, z1 = 0.0, float(rng.uniform(0.7, 1.0))  # low cabinet, table-high
        elif kind < 0.8:
            z0, z1 = 0.0, float(min(rng.uniform(1.8, 2.3), H - 0.05))  # tall shelf
        else:
            z0, z1 = float(rng.uniform(1.4, 1.6)), float(H - rng.uniform(0.0, 0.3))  # wall-hung cabinet
        a, b = c - length / 2, c + length / 2
        box = {"x0": (0.0, a, depth, b), "x1": (W - depth, a, W, b),
               "y0": (a, 0.0, b, depth), "y1": (a, L - depth, b, L)}[wall]
        bgr = FURNITURE_PALETTE[int(rng.integers(len(FURNITURE_PALETTE)))]
        furniture.append(Box(*box, z0, z1, bgr))
    wall_bgr = tuple(tuple(float(v) * float(rng.uniform(0.92, 1.05))
                           for v in WALL_PALETTE[int(rng.integers(len(WALL_PALETTE)))]) for _ in range(4))
    room = Room(W, L, H, tuple(lamps), tuple(frames), tuple(windows), tuple(furniture), wall_bgr=wall_bgr)
    m = camera_margin_m
    for _ in range(1000):
        x, y = float(rng.uniform(m, W - m)), float(rng.uniform(m, L - m))
        if all(not (b.x0_m - m < x < b.x1_m + m and b.y0_m - m < y < b.y1_m + m) for b in furniture):  # not under one
            break
    else:
        raise CalibkitError("no free spot for the camera in the random room")
    pose = CameraPose(x, y, zc, float(rng.uniform(0.0, 2 * np.pi)))
    g = []
    if glints:
        for _ in range(int(rng.integers(1, 4))):
            if rng.random() < 0.6:
                p = (float(rng.uniform(0.3, W - 0.3)), float(rng.uniform(0.3, L - 0.3)), H)
            else:
                wall = WALLS[int(rng.integers(4))]
                u = float(rng.uniform(0.3, room.wall_length(wall) - 0.3))
                p = tuple(float(v) for v in _wall_point(room, wall, u, H - rng.uniform(0.1, 0.8)))
            g.append((*p, float(rng.uniform(0.5, 3.0))))
    return room, pose, tuple(g)


def _is_upward_default(model):
    return (model.lensmodel == "ocam4" and tuple(model.image_size) == UPWARD_SIZE
            and np.array_equal(model.params, np.array(UPWARD_PARAMS)))


def render_room_set(out_dir, model=None, *, n=12, seed=0, heights=(2.2, 3.2), progress=True,
                    overwrite=False) -> Path:
    """Render n random rooms (:func:`random_scene`) into out_dir; returns its path.

    Writes out_dir/images/room_NNN.png (BGR colour), out_dir/truth.json
    (format, version, conventions, frames, the model document, seed, and ``images``:
    one :func:`render_room` truth per image, plus its ``image`` name, ``effects`` and
    ``scene``, the whole Room (Room.from_dict; CameraPose.from_dict reads ``camera``))
    and out_dir/model.json (the model). model=None: upward_fisheye_model().
    heights : range of the ceiling above the camera, m. Every third image has red
    glints (red lamp rims, red spots), every fourth a bright window, every sixth the
    laser off; exposure 0.75-1.3, noise 1-2.5 grey levels, vignetting 0.2-0.45.
    Built in a temporary sibling folder renamed into place at the end (an interrupted
    run leaves no out_dir); a non-empty out_dir is refused unless overwrite=True.
    Deterministic per seed (same machine and library versions).
    """
    out = Path(out_dir)
    model = upward_fisheye_model() if model is None else model
    if n < 1:
        raise CalibkitError(f"n = {n}: need at least 1 image")
    lo, hi = (float(v) for v in heights)
    if not 0 < lo <= hi:
        raise CalibkitError(f"heights = {heights}: need 0 < low <= high (m above the camera)")
    atomic.check_dir_target(out, overwrite)
    seqs = np.random.SeedSequence(seed).spawn(n)
    digits = max(3, len(str(n - 1)))
    with atomic.building_dir(out, overwrite) as tmp:
        (tmp / "images").mkdir()
        records = []
        for k in tqdm(range(n), desc=f"render {out.name}", unit="image", disable=not progress, file=sys.stderr):
            rng = np.random.default_rng(seqs[k])
            effects = {"glints": k % 3 == 1, "bright_window": k % 4 == 2, "laser_on": k % 6 != 5}
            room, pose, glints = random_scene(rng, heights=(lo, hi), bright_window=effects["bright_window"],
                                              glints=effects["glints"])
            img, truth = render_room(model, room, pose, laser=Laser(on=effects["laser_on"]),
                                     exposure=float(rng.uniform(0.75, 1.3)), noise_sigma=float(rng.uniform(1.0, 2.5)),
                                     vignetting=float(rng.uniform(0.2, 0.45)), glints=glints, rng=rng)
            name = f"room_{k:0{digits}d}.png"
            ok, buf = cv2.imencode(".png", img)
            if not ok:
                raise CalibkitError(f"OpenCV could not encode {name}")
            (tmp / "images" / name).write_bytes(buf.tobytes())
            records.append({"image": name, "effects": effects, **truth, "scene": room.to_dict()})
        if _is_upward_default(model):
            command = (f"python -c \"from calibkit.synth.room import render_room_set; "
                       f"render_room_set('{out_dir}', n={n}, seed={seed}, heights=({lo!r}, {hi!r}), overwrite=True)\"")
        else:
            command = f"calibkit synth room {out_dir} --model model.json --n {n} --seed {seed}"
        doc = {"format": TRUTH_FORMAT, "version": TRUTH_VERSION,
               "conventions": CONVENTIONS, "frames": FRAMES_DOC,
               "generator": "calibkit.synth.room.render_room_set", "command": command,
               "seed": int(seed), "n": int(n), "heights_m": [lo, hi],
               "model": model_to_dict(model), "images_dir": "images", "images": records}
        (tmp / "truth.json").write_text(json.dumps(doc, indent=1) + "\n")
        save_model(model, tmp / "model.json")
    return out


def cmd_synth_room(out, model_path=None, n=12, seed=0, overwrite=False) -> int:
    """`calibkit synth room OUT [--model M] [--n 12] [--seed 0] [--overwrite]`: render a
    room set (default model: the 170-degree upward fisheye). Raises CalibkitError on
    bad input (the CLI prints it); returns 0."""
    from ..lens.files import load_model
    model = load_model(model_path) if model_path else None
    path = render_room_set(out, model, n=n, seed=seed, overwrite=overwrite)
    print(f"wrote {path} ({n} images)")
    return 0
