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
sub-pixel rays of :mod:`calibkit.synth.sensor`), each traced to the nearest of the
room's six planes and the furniture boxes (:mod:`calibkit.synth.scene`), shaded in
linear radiance (BGR, :mod:`calibkit.synth.shading`): albedo times (ambient per surface
kind + direct light of the lamps and windows, Lambertian point sources) plus emission
(lamp panels, windows, red lamp rims). Then the laser dot and red glints as small
image-space Gaussian blobs, and the sensor's development (:func:`calibkit.synth.sensor.develop`):
exposure, vignetting (gain 1 - vignetting (theta / theta_max)^2), bloom (blurred excess
over saturation: lamps, windows and the laser dot glow), a Gaussian optical blur,
x 255, Gaussian noise, rounding and clipping to uint8. Radiance 1.0 is grey level 255
at exposure 1.

Here: the truth of a view (:func:`room_truth`), :func:`render_room` and the room-set
folder (:func:`render_room_set`). The scene's classes, the lens presets and
:func:`random_scene` are re-exported from their homes.
"""

import json
import math
import sys
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np

from .. import atomic
from ..errors import CalibkitError
from ..pool import progress as progress_bar
from ..jsonable import jsonable
from ..lens.files import CONVENTIONS, model_to_dict, save_model
from ..lens.model import CameraModel
from ..lens.trusted import in_image
from ..lens.presets import UPWARD_FOV_DEG, UPWARD_PARAMS, UPWARD_SIZE, is_upward_default, upward_fisheye_model
from .scene import (WALLS, Box, CameraPose, Frame, Lamp, Laser, Room, Window, beam_furniture_hit, inside_box,
                    occluded, random_scene, wall_point)
from .appearance import Appearance, develop_appearance, draw_appearance
from .sensor import OUTSIDE_LENS, develop, pixel_mean, ray_columns, sensor_noise
from .shading import GLINT_BGR, GLINT_SIGMA_PX, LASER_CORE, LASER_HALO, LASER_SIGMA_PX, RIM_M, blob, shade

__all__ = ["WALLS", "Box", "CameraPose", "Frame", "Lamp", "Laser", "Room", "Window", "random_scene",
           "UPWARD_FOV_DEG", "UPWARD_PARAMS", "UPWARD_SIZE", "upward_fisheye_model",
           "TRUTH_FORMAT", "TRUTH_VERSION", "FRAMES_DOC", "room_truth", "render_room", "render_room_set"]

TRUTH_FORMAT = "calibkit-synthetic-room-truth"
TRUTH_VERSION = 1
FRAMES_DOC = ("world: origin at a floor corner, x along width_m, y along length_m, z up (floor 0, ceiling height_m); "
              "camera looks up: camera z = world +z, camera x = robot forward (world direction yaw, "
              "counter-clockwise from world +x), camera y = robot left; T_world_cam: p_W = R p_C + t; "
              "laser from camera (baseline_m, 0, 0) along (sin tilt, 0, cos tilt) in the camera frame")


def _project(model, pts):
    """Exact world2cam of (N, 3) camera-frame points: px (N, 2) (NaN outside the field of view)."""
    return model.world2cam(np.asarray(pts, float).reshape(-1, 3), exact=True)


def _in_image(model, px):
    return in_image(px, model.image_size)



# ---- truth ------------------------------------------------------------------------------

def _furniture_hit(model, room, pose, o_w, d_w, laser):
    """Where the beam (origin o_w, direction d_w, world) meets furniture before the
    ceiling: {surface 'furniture', box index, dot_world_xyz_m, dot_xyz_m (camera frame),
    dot_px, height_above_camera_m, in_image, visible}; None when it reaches the ceiling."""
    first = beam_furniture_hit(room, o_w, d_w)
    if first is None:
        return None
    s, k = first
    t = pose.t_world_cam
    dot_w = o_w + s * d_w
    dot_c = pose.world_to_cam(dot_w)
    px = _project(model, dot_c)[0]
    in_img = bool(_in_image(model, px[None])[0])
    # nudged towards the camera, off the box's own face
    seen_blocked = bool(occluded(room, t, (dot_w + 1e-3 * (t - dot_w) / np.linalg.norm(t - dot_w))[None])[0])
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
    beam_blocked = bool(on_ceiling and occluded(room, o_w, dot_w[None])[0])
    seen_blocked = bool(on_ceiling and occluded(room, t, dot_w[None])[0])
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
        seen = _in_image(model, px) & ~occluded(room, pose.t_world_cam, pts_w)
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
    occ = occluded(room, pose.t_world_cam, Cw)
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
            tops_w = np.array([wall_point(room, f.wall, f.position_m + s * hw, top) for s in (-1, 1)])
            tpx = _project(model, pose.world_to_cam(tops_w))
            openings.append({"kind": kind, **asdict(f), "reaches_ceiling": f.top_m is None or f.top_m >= room.height_m,
                             "top_corners_world_xyz_m": tops_w, "top_corners_px": tpx})
    g_truth = []
    if len(glints):
        G = np.array([g[:3] for g in glints], float)
        gpx = _project(model, pose.world_to_cam(G))
        gocc = occluded(room, pose.t_world_cam, G)
        g_truth = [{"world_xyz_m": G[i], "gain": float(glints[i][3]) if len(glints[i]) > 3 else 1.0, "px": gpx[i],
                    "visible": bool(_in_image(model, gpx[i:i + 1])[0] and not gocc[i]),
                    **({"bgr": [float(v) for v in glints[i][4]]} if len(glints[i]) > 4 else {})}
                   for i in range(len(G))]
    return jsonable({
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
                vignetting=0.3, glints=(), rng, supersample=2, blur_px=0.6, bloom=1.0,
                appearance: Appearance | None = None):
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
    where visible; (x, y, z, gain, (b, g, r)): drawn in that colour (per unit gain,
    linear) instead, a white glint say. exposure multiplies the radiance; noise_sigma : Gaussian noise, grey
    levels; vignetting : gain 1 - vignetting (theta/theta_max)^2; bloom scales the glow
    of saturated areas; blur_px : optical blur sigma; rng : np.random.Generator.
    appearance : None (the renderer's default development, calibkit.synth.sensor.develop) or an
    :class:`calibkit.synth.appearance.Appearance`: the camera pipeline (sensor response
    and saturation, white balance, colour correction, gamma, JPEG, motion blur) and the
    beam's power and colour; then the truth also holds ``appearance`` (its class and
    drawn parameters) and the laser's ``contrast_red_excess`` (what the dot raises
    R - max(G, B) by), and ``discernible`` counts it too (a red dot may lower G and B
    more than it raises R).
    """
    s = int(supersample)
    if s < 1:
        raise CalibkitError(f"supersample = {supersample}: must be >= 1")
    laser = Laser() if laser is None else laser
    _check_camera(room, pose)
    w, h = model.image_size
    cols, lens, theta = ray_columns(model, s)
    Rm = pose.R_world_cam
    d = tuple((np.float32(Rm[k, 0]) * cols[0] + np.float32(Rm[k, 1]) * cols[1] + np.float32(Rm[k, 2]) * cols[2])
              for k in range(3))
    rad = shade(room, pose.t_world_cam, d)
    if lens is not None:
        rad[lens] = OUTSIDE_LENS / 255.0
    img = pixel_mean(rad, h, w, s)

    truth = room_truth(model, room, pose, laser, glints)
    dotless = _draw_spots(img, room, laser, truth, appearance)
    noise = sensor_noise(rng, noise_sigma, img.shape)
    if appearance is None:
        dev = dict(exposure=exposure, vignetting=vignetting, bloom=bloom, blur_px=blur_px, full_scale=255.0,
                   noise=noise)
        develop_ = develop
    else:
        dev = dict(app=appearance, exposure=exposure, vignetting=vignetting, bloom=bloom, blur_px=blur_px,
                   noise=noise)
        develop_ = develop_appearance
    out = develop_(img, theta, model.theta_max, **dev)
    lz = truth["laser"]
    lz["contrast_bgr"] = None
    red_excess = None
    if dotless is not None:
        # what the dot changes in the final 8-bit image (same noise): 0 where a lamp's
        # glow saturates every channel round it; the truth's "visible" stays geometric
        x0, y0 = np.rint(lz["dot_px"]).astype(int)
        r = int(math.ceil(2 * LASER_SIGMA_PX[1]))
        win = np.s_[max(y0 - r, 0):y0 + r + 1, max(x0 - r, 0):x0 + r + 1]
        a, b = out[win].astype(np.int16), develop_(dotless, theta, model.theta_max, **dev)[win].astype(np.int16)
        lz["contrast_bgr"] = [int(v) for v in (a - b).reshape(-1, 3).max(axis=0)]
        red_excess = int(((a[..., 2] - a[..., :2].max(-1)) - (b[..., 2] - b[..., :2].max(-1))).max())
    # discernible: visible, and the dot raises some channel by 5 noise sigmas (and 5 grey
    # levels) or more: what the pixels allow any detector to see (with an appearance, also
    # when it raises the red excess R - max(G, B) by as much)
    raised = None if lz["contrast_bgr"] is None else max(lz["contrast_bgr"])
    if appearance is not None:
        lz["contrast_red_excess"] = red_excess
        raised = None if raised is None else max(raised, red_excess)
    lz["discernible"] = bool(lz["visible"] and raised is not None and raised >= max(5.0 * noise_sigma, 5.0))
    truth["render"] = jsonable({"exposure": exposure, "noise_sigma": noise_sigma, "vignetting": vignetting,
                                "supersample": s, "blur_px": blur_px, "bloom": bloom})
    if appearance is not None:
        truth["appearance"] = jsonable(appearance.to_dict())
    return out, truth


def _check_camera(room, pose):
    """CalibkitError unless the camera centre is inside the room and outside every box."""
    p0 = pose.t_world_cam
    if not (0 < p0[0] < room.width_m and 0 < p0[1] < room.length_m and 0 < p0[2] < room.height_m):
        raise CalibkitError(f"camera at ({p0[0]:g}, {p0[1]:g}, {p0[2]:g}) m is outside the "
                            f"{room.width_m:g} x {room.length_m:g} x {room.height_m:g} m room")
    for b in room.furniture:
        if inside_box(b, p0, 1e-6):
            raise CalibkitError(f"camera at ({p0[0]:g}, {p0[1]:g}, {p0[2]:g}) m is inside furniture {b}")


def _draw_spots(img, room, laser, truth, appearance=None):
    """Draw the laser dot (on the ceiling or on furniture) and the visible glints into the
    radiance img (H, W, 3), in place. Returns a copy of img without the ceiling dot (with
    the glints) when a ceiling dot was drawn, else None: the dot's contrast needs it."""
    lz = truth["laser"]
    dotless = None
    core, halo, power = LASER_CORE, LASER_HALO, laser.power
    sig = LASER_SIGMA_PX
    if appearance is not None:
        sig = appearance.laser_sigma_px or LASER_SIGMA_PX
        power *= appearance.laser_power
        if appearance.laser_core_bgr is not None:
            core = np.asarray(appearance.laser_core_bgr, np.float32)
        if appearance.laser_halo_bgr is not None:
            halo = np.asarray(appearance.laser_halo_bgr, np.float32)
    if laser.on and lz["on_ceiling"] and lz["in_image"] and not lz["occluded"]:
        dotless = img.copy()
        q = lz["dot_px"]
        k = power * float(np.mean(room.ceiling_bgr))
        blob(img, q, sig[0], k * core)
        blob(img, q, sig[1], k * halo)
    hit = lz["hit"]
    if hit["surface"] == "furniture" and hit["visible"]:  # the dot on a table top, say
        k = power * float(np.mean(room.furniture[hit["box"]].bgr))
        blob(img, hit["dot_px"], sig[0], k * core)
        blob(img, hit["dot_px"], sig[1], k * halo)
    for g in truth["glints"]:
        if g["visible"]:
            for im in (img, dotless) if dotless is not None else (img,):
                blob(im, g["px"], GLINT_SIGMA_PX, g["gain"] * np.asarray(g.get("bgr", GLINT_BGR), np.float32))
    return dotless


# ---- the room-set folder ----------------------------------------------------------------------

def _room_set_recipe(out_dir, model, n, seed, lo, hi):
    """How to make this room set again, when no command was passed in."""
    if is_upward_default(model):
        return (f"python -c \"from calibkit.synth.room import render_room_set; "
                f"render_room_set('{out_dir}', n={n}, seed={seed}, heights=({lo!r}, {hi!r}), overwrite=True)\"")
    return f"calibkit synth room {out_dir} --model model.json --n {n} --seed {seed}"


def render_room_set(out_dir, model=None, *, n=12, seed=0, heights=(2.2, 3.2), progress=True,
                    overwrite=False, command=None, appearance=None) -> Path:
    """Render n random rooms (:func:`random_scene`) into out_dir; returns its path.

    Writes out_dir/images/room_NNN.png (BGR colour), out_dir/truth.json
    (format, version, conventions, frames, the model document, seed, and ``images``:
    one :func:`render_room` truth per image, plus its ``image`` name, ``effects`` and
    ``scene``, the whole Room (Room.from_dict; CameraPose.from_dict reads ``camera``))
    and out_dir/model.json (the model). model=None: upward_fisheye_model().
    heights : range of the ceiling above the camera, m. Every third image has red
    glints (red lamp rims, red spots), every fourth a bright window, every sixth the
    laser off; exposure 0.75-1.3, noise 1-2.5 grey levels, vignetting 0.2-0.45.
    command : the provenance written as truth.json's ``command`` (the command line that
    made it); None writes the Python call (or command) that makes the set again.
    appearance : None (the renderer's default development) or the name of an appearance class
    (calibkit.synth.appearance.CLASSES): each image draws its own camera appearance
    from it (recorded in its truth's ``appearance``).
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
    if appearance is not None:
        draw_appearance(appearance, np.random.default_rng(0))  # an unknown class fails before any work
    atomic.check_dir_target(out, overwrite)
    seqs = np.random.SeedSequence(seed).spawn(n)
    digits = max(3, len(str(n - 1)))
    with atomic.building_dir(out, overwrite) as tmp:
        (tmp / "images").mkdir()
        records = []
        for k in progress_bar(range(n), desc=f"render {out.name}", unit="image", disable=not progress, file=sys.stderr):
            rng = np.random.default_rng(seqs[k])
            effects = {"glints": k % 3 == 1, "bright_window": k % 4 == 2, "laser_on": k % 6 != 5}
            room, pose, glints = random_scene(rng, heights=(lo, hi), bright_window=effects["bright_window"],
                                              glints=effects["glints"])
            app = None if appearance is None else draw_appearance(appearance, rng)
            img, truth = render_room(model, room, pose, laser=Laser(on=effects["laser_on"]),
                                     exposure=float(rng.uniform(0.75, 1.3)), noise_sigma=float(rng.uniform(1.0, 2.5)),
                                     vignetting=float(rng.uniform(0.2, 0.45)), glints=glints, rng=rng,
                                     appearance=app)
            name = f"room_{k:0{digits}d}.png"
            ok, buf = cv2.imencode(".png", img)
            if not ok:
                raise CalibkitError(f"OpenCV could not encode {name}")
            (tmp / "images" / name).write_bytes(buf.tobytes())
            records.append({"image": name, "effects": effects, **truth, "scene": room.to_dict()})
        doc = {"format": TRUTH_FORMAT, "version": TRUTH_VERSION,
               "conventions": CONVENTIONS, "frames": FRAMES_DOC,
               "generator": "calibkit.synth.room.render_room_set",
               "command": command if command is not None else _room_set_recipe(out_dir, model, n, seed, lo, hi),
               "seed": int(seed), "n": int(n), "heights_m": [lo, hi],
               "model": model_to_dict(model), "images_dir": "images", "images": records}
        (tmp / "truth.json").write_text(json.dumps(doc, indent=1) + "\n")
        save_model(model, tmp / "model.json")
    return out
