"""Shading of a synthetic room in linear radiance (BGR float32; 1.0 is grey level 255
at exposure 1): albedo times (ambient per surface kind + the direct light of the lamps
and windows, Lambertian point sources) plus emission (lamp panels, windows, red lamp
rims); and the image-space blobs of the laser dot and of red glints.

Rays come from :func:`calibkit.synth.scene.trace` (world frame, metres).
"""

import math

import numpy as np

from .scene import BOX0, CEILING, FLOOR, WALL0, WALLS, trace, wall_frame, window_centre_normal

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
        c, nw = window_centre_normal(room, win)
        top = room.height_m if win.top_m is None else win.top_m
        _lambert(E, *c, nw, p, n, 0.15 * win.brightness * win.width_m * (top - win.sill_m))
    return E


class _Surfaces:
    """Per sample (N of them): albedo (N, 3), emission (N, 3), normal (three (N,)
    columns) and ambient light (N,), float32, filled in by surface kind."""

    def __init__(self, n):
        self.albedo = np.empty((n, 3), np.float32)
        self.emit = np.zeros((n, 3), np.float32)
        self.normal = tuple(np.zeros(n, np.float32) for _ in range(3))
        self.amb = np.empty(n, np.float32)


def _ceiling(room, S, m, p):
    """The ceiling samples m: lamps, their rims, a soft halo of bounced light around each lamp."""
    S.albedo[m] = room.ceiling_bgr
    S.normal[2][m] = -1.0
    S.amb[m] = AMBIENT["ceiling"]
    if not len(m):
        return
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
    S.amb[m] += halo
    S.emit[m] = em
    lit = m[em[:, 2] > 0]
    S.albedo[lit] = 0.0  # lamp and rim areas: emission only


def _openings(room, wall, u, z, alb, em):
    """Door frames and windows on one wall: its samples at position u along it and height z
    get trim, door or glass albedo (alb (M, 3)) and the windows' emission (em (M, 3)), in place."""
    H = room.height_m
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


def _walls(room, S, sid, p):
    """The wall samples, with their door and window frames."""
    for k, wall in enumerate(WALLS):
        m = np.flatnonzero(sid == WALL0 + k)
        if not len(m):
            continue
        nw, ax = wall_frame(room, wall)
        for j in range(3):
            S.normal[j][m] = nw[j]
        S.amb[m] = AMBIENT["wall"]
        alb = np.tile(np.asarray(room.wall_bgr[k], np.float32), (len(m), 1))
        em = np.zeros((len(m), 3), np.float32)
        _openings(room, wall, p[ax][m], p[2][m], alb, em)
        S.albedo[m] = alb
        S.emit[m] = em


def _furniture(room, S, sid, box_axis, d):
    """The furniture samples: the normal of the entry face, against the ray."""
    for k, b in enumerate(room.furniture):
        m = np.flatnonzero(sid == BOX0 + k)
        if not len(m):
            continue
        ax = box_axis[m]
        for j in range(3):
            S.normal[j][m[ax == j]] = -np.sign(d[j][m[ax == j]])
        up = S.normal[2][m]
        S.albedo[m] = b.bgr
        S.amb[m] = np.where(ax == 2, np.where(up > 0, AMBIENT["box_top"], AMBIENT["box_bottom"]),
                            AMBIENT["box_side"])


def shade(room, o, d):
    """Radiance (N, 3) BGR float32 of rays o + t d: o (3,) the camera centre (world, m),
    d the three (N,) float32 columns of the unit world directions."""
    _, sid, box_axis, p = trace(room, o, d)
    S = _Surfaces(len(d[0]))
    _ceiling(room, S, np.flatnonzero(sid == CEILING), p)
    m = np.flatnonzero(sid == FLOOR)
    S.albedo[m] = room.floor_bgr
    S.normal[2][m] = 1.0
    S.amb[m] = AMBIENT["floor"]
    _walls(room, S, sid, p)
    _furniture(room, S, sid, box_axis, d)
    E = S.amb + _direct_light(room, p, S.normal)
    rad = S.albedo * E[:, None]
    rad += S.emit
    return rad


def blob(img, centre, sigma, peak_bgr, radius_sigmas=5.0):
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
