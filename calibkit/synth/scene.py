"""The geometry of a synthetic room: a box-shaped room (ceiling, walls, floor), its
ceiling lamps, door and window frames and furniture boxes, the upward camera's pose,
the laser pointer, and rays traced to their first hit; random rooms.

Frames (as in :mod:`calibkit.synth.room`, whose docstring has them in full): world W
with its origin at a floor corner, x along the width (0 .. width_m), y along the length
(0 .. length_m), z up (floor 0, ceiling height_m); walls named by their plane, ``"x0"``
(x = 0), ``"x1"`` (x = width_m), ``"y0"``, ``"y1"``; a position along a wall is its
horizontal world coordinate. The camera looks up: camera z = world +z, camera x = the
robot's forward (world direction yaw), camera y = its left. Metres and radians;
albedos BGR, linear (1 = white).
"""

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import CalibkitError
from ..jsonable import jsonable

WALLS = ("x0", "x1", "y0", "y1")
CEILING, FLOOR, WALL0 = 0, 1, 2  # surface ids of traced rays: walls 2..5 in WALLS order, boxes 6..
BOX0 = 6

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
        return jsonable(d)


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
        return jsonable({"x_m": self.x_m, "y_m": self.y_m, "z_m": self.z_m, "yaw_rad": self.yaw_rad,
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


# ---- geometry -----------------------------------------------------------------------------

def box_entry(o, inv, box):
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


def occluded(room, o_world, pts_world):
    """(N,) bool: a furniture box cuts the segment from o_world to each point."""
    pts = np.asarray(pts_world, float).reshape(-1, 3)
    o = np.asarray(o_world, float)
    d = pts - o
    occ = np.zeros(len(pts), bool)
    with np.errstate(divide="ignore"):
        inv = tuple(1.0 / d[:, k] for k in range(3))
    for b in room.furniture:
        t, _ = box_entry(o, inv, b)
        occ |= t < 1.0 - 1e-9
    return occ


def inside_box(b, p, margin=0.0):
    """The point p (3,) is in the box b grown by margin (m)."""
    return (b.x0_m - margin <= p[0] <= b.x1_m + margin and b.y0_m - margin <= p[1] <= b.y1_m + margin
            and b.z0_m - margin <= p[2] <= b.z1_m + margin)



def wall_frame(room, wall):
    """Inward normal (3,) of a wall and the index of the world axis running along it."""
    return {"x0": (np.array([1.0, 0, 0]), 1), "x1": (np.array([-1.0, 0, 0]), 1),
            "y0": (np.array([0, 1.0, 0]), 0), "y1": (np.array([0, -1.0, 0]), 0)}[wall]


def wall_point(room, wall, u, z):
    """(3,) the world point at position u along the wall, height z above the floor."""
    x = {"x0": 0.0, "x1": room.width_m}.get(wall)
    y = {"y0": 0.0, "y1": room.length_m}.get(wall)
    return np.array([x, u, z]) if x is not None else np.array([u, y, z])


def window_centre_normal(room, win):
    """The window's centre (1 cm into the room) and inward normal, world (3,) each."""
    top = room.height_m if win.top_m is None else win.top_m
    n, _ = wall_frame(room, win.wall)
    return wall_point(room, win.wall, win.position_m, 0.5 * (win.sill_m + top)) + 0.01 * n, n



def trace(room, o, d):
    """The first hit of rays o + t d in the room: o (3,) the camera centre, d the three
    (N,) float32 columns of the unit world directions. Returns (t (N,) float32 distance,
    sid (N,) int16 surface id (CEILING, FLOOR, WALL0 + wall index, BOX0 + box index),
    box_axis (N,) int8 axis of the entry face where a box is hit, p the three (N,)
    float32 columns of the hit points)."""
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
        tb, ax = box_entry(o, inv, b)
        near = tb < t
        t = np.where(near, tb, t)
        sid[near] = BOX0 + k
        box_axis[near] = ax[near]
    p = tuple((np.float32(o[k]) + t * d[k]).astype(np.float32) for k in range(3))
    return t, sid, box_axis, p


def beam_furniture_hit(room, o_w, d_w):
    """Where a single beam (origin o_w, direction d_w, world (3,) each) first enters a
    furniture box before it reaches the ceiling plane: (distance along d_w, box index),
    or None when it reaches the ceiling first (or the room has no furniture)."""
    if not room.furniture:
        return None
    with np.errstate(divide="ignore"):
        inv = tuple(np.array([1.0 / d_w[k]]) for k in range(3))
    s, k = min((float(box_entry(o_w, inv, b)[0][0]), k) for k, b in enumerate(room.furniture))
    if not s < (room.height_m - o_w[2]) / d_w[2]:
        return None
    return s, k


# ---- random rooms -----------------------------------------------------------------------------

WALL_PALETTE = ((0.70, 0.76, 0.80), (0.62, 0.70, 0.74), (0.74, 0.74, 0.72), (0.60, 0.66, 0.62),
                (0.78, 0.72, 0.64), (0.55, 0.60, 0.66), (0.66, 0.70, 0.78))
FURNITURE_PALETTE = ((0.16, 0.22, 0.30), (0.10, 0.12, 0.14), (0.30, 0.32, 0.34), (0.12, 0.20, 0.30),
                     (0.45, 0.46, 0.47))
LAMP_SHAPES_M = ((0.6, 0.6), (0.3, 1.2), (1.2, 0.3), (0.4, 0.4), (0.6, 1.2))


class _WallSlots:
    """The intervals already taken along each wall of a W x L room, so that openings and
    furniture placed at random do not overlap (0.1 m apart, 0.2 m from the corners)."""

    def __init__(self, rng, W, L):
        self.rng, self.W, self.L = rng, W, L
        self.used = {w: [] for w in WALLS}

    def place(self, wall, width, tries=20):
        """The centre (position along the wall) of a free slot of this width, or None."""
        wl = self.W if wall in ("y0", "y1") else self.L
        for _ in range(tries):
            if wl < width + 0.4:
                return None
            c = float(self.rng.uniform(0.2 + width / 2, wl - 0.2 - width / 2))
            if all(abs(c - c2) > (width + w2) / 2 + 0.1 for c2, w2 in self.used[wall]):
                self.used[wall].append((c, width))
                return c
        return None


def _random_lamps(rng, W, L, glints):
    lamps = []
    for _ in range(int(rng.integers(1, 5))):
        lw, ll = LAMP_SHAPES_M[int(rng.integers(5))]
        x = float(rng.uniform(0.4 + lw / 2, W - 0.4 - lw / 2)) if W > lw + 0.8 else W / 2
        y = float(rng.uniform(0.4 + ll / 2, L - 0.4 - ll / 2)) if L > ll + 0.8 else L / 2
        lamps.append(Lamp(x, y, lw, ll, float(rng.uniform(3.0, 6.0)), bool(glints and rng.random() < 0.5)))
    return lamps


def _random_window(rng, slots, H):
    wall = WALLS[int(rng.integers(4))]
    ww = float(rng.uniform(1.0, 2.0))
    c = slots.place(wall, ww + 0.2)
    if c is None:
        return []
    top = None if rng.random() < 0.5 else float(H - rng.uniform(0.15, 0.4))
    return [Window(wall, c, ww, float(rng.uniform(0.8, 1.0)), top, float(rng.uniform(2.5, 5.0)))]


def _random_frames(rng, slots):
    frames = []
    for _ in range(int(rng.integers(0, 3))):
        wall = WALLS[int(rng.integers(4))]
        fw = float(rng.uniform(0.8, 1.0))
        c = slots.place(wall, fw + 0.2)
        if c is not None:
            top = None if rng.random() < 0.7 else float(rng.uniform(2.0, 2.1))
            frames.append(Frame(wall, c, fw, top))
    return frames


def _random_furniture(rng, slots, W, L, H):
    furniture = []
    for _ in range(int(rng.integers(0, 4))):
        wall = WALLS[int(rng.integers(4))]
        wl = W if wall in ("y0", "y1") else L
        length = float(rng.uniform(0.6, min(2.0, 0.6 * wl)))
        c = slots.place(wall, length)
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
    return furniture


def _random_camera(rng, W, L, zc, furniture, m):
    """A level pose at least m from the walls and not within m of a box's footprint, any yaw."""
    for _ in range(1000):
        x, y = float(rng.uniform(m, W - m)), float(rng.uniform(m, L - m))
        if all(not (b.x0_m - m < x < b.x1_m + m and b.y0_m - m < y < b.y1_m + m) for b in furniture):  # not under one
            break
    else:
        raise CalibkitError("no free spot for the camera in the random room")
    return CameraPose(x, y, zc, float(rng.uniform(0.0, 2 * np.pi)))


def _random_glints(rng, room):
    W, L, H = room.width_m, room.length_m, room.height_m
    g = []
    for _ in range(int(rng.integers(1, 4))):
        if rng.random() < 0.6:
            p = (float(rng.uniform(0.3, W - 0.3)), float(rng.uniform(0.3, L - 0.3)), H)
        else:
            wall = WALLS[int(rng.integers(4))]
            u = float(rng.uniform(0.3, room.wall_length(wall) - 0.3))
            p = tuple(float(v) for v in wall_point(room, wall, u, H - rng.uniform(0.1, 0.8)))
        g.append((*p, float(rng.uniform(0.5, 3.0))))
    return g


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
    lamps = _random_lamps(rng, W, L, glints)
    slots = _WallSlots(rng, W, L)
    windows = _random_window(rng, slots, H) if bright_window else []
    frames = _random_frames(rng, slots)
    furniture = _random_furniture(rng, slots, W, L, H)
    wall_bgr = tuple(tuple(float(v) * float(rng.uniform(0.92, 1.05))
                           for v in WALL_PALETTE[int(rng.integers(len(WALL_PALETTE)))]) for _ in range(4))
    room = Room(W, L, H, tuple(lamps), tuple(frames), tuple(windows), tuple(furniture), wall_bgr=wall_bgr)
    pose = _random_camera(rng, W, L, zc, furniture, camera_margin_m)
    g = _random_glints(rng, room) if glints else []
    return room, pose, tuple(g)
