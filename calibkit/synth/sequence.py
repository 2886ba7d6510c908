"""Synthetic SLAM sequences: a tricycle robot drives a lap in a box room, its odometry
is recorded with known noise and its upward fisheye takes a photo every few steps
(rendered by :func:`calibkit.synth.room.render_room`, with the laser dot), with the
ground truth. The folder format is :mod:`calibkit.slam.sequence`'s.

The default is the 2017 thesis's experiment (:mod:`calibkit.slam.scenario`): a 4 m x 10 m
room, the ceiling 3.0 m above the camera (the camera 0.3 m above the floor: the room is
3.3 m high); a tricycle with a 0.4 m wheelbase, steering 15 deg at 0.3 m/s, Ts = 0.2093 s:
150 steps make one lap (1.004 of one) of the circle of radius b / tan(15 deg) = 1.49 m
centred in the room, counter-clockwise from (W/2 + r, L/2) heading +y; a photo every 10
steps (15 photos).

Motion: the true controls are the commanded ones plus actuation noise (N(0,
actuation_sigma) per step: the robot does not do exactly what it is told), the true
poses are calibkit.slam.motion.tricycle of the true controls, and odometry.csv records
the true controls plus the odometry error N(0, (sigma_v_mps, sigma_steer_rad)) per step:
the sigmas written to sequence.toml are exactly those of the recorded controls'
error against the true ones. Both noises are seeded.

Scene: two ceiling lamps (off the laser dot's path), a door frame and a bright window
reaching the ceiling line, a tall shelf, a low cabinet and a wall-hung cabinet along
the walls (none hides a whole wall) and a table (0.85 m x 0.85 m, top 0.71-0.74 m above
the floor, four 4 cm legs) standing over the path so that exactly one photo, the
``table_photo``-th (default: the one of the second half of the lap with the most
room around it), is taken from under it. The table is centred midway between that
photo's camera and laser (true positions); that photo's camera and laser (0.22 m ahead) are at least 7 cm
inside its footprint, every other photo's camera and laser at least 7 cm outside it,
and the whole path keeps 7 cm from its legs (else CalibkitError).

The laser dot under the table: render_room draws the dot on the first surface the beam
meets (truth ``laser.hit``), here the table top, so that photo's laser sees a "ceiling"
about 0.41 m above the camera.

Truth: truth.csv (poses 0..N), truth.json (the room, its ceiling corners in the world
frame, the table, the commanded and true controls, per photo render_room's truth
record plus ``under_table`` and ``laser_hit``), model.json (the lens). The folder is
built in a temporary sibling and renamed into place.
"""

import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np

from .._jax import jax, jnp
from .. import atomic
from ..errors import CalibkitError
from ..pool import progress as progress_bar
from ..jsonable import jsonable
from ..lens.files import CONVENTIONS, save_model
from ..lens.presets import upward_fisheye_model
from ..slam import scenario as thesis
from ..slam.motion import tricycle
from ..slam.sequence import CameraConfig, RobotConfig, sequence_files
from .appearance import draw_appearance
from .room import FRAMES_DOC, render_room, room_truth
from .scene import Box, CameraPose, Frame, Lamp, Laser, Room, Window

TRUTH_FORMAT = "calibkit-synthetic-sequence-truth"
TRUTH_VERSION = 1
TABLE_SIZE_M = 0.85
TABLE_Z_M = (0.71, 0.74)  # underside, top (above the floor)
TABLE_LEG_M = 0.04
TABLE_BGR = (0.50, 0.58, 0.66)  # light wood (BGR, linear)
TABLE_CLEARANCE_M = 0.07  # photos off (and the one on) the footprint, the path off the legs, by this
# a lamp's specular glint on a glossy ceiling: broadband (the lamp's white), linear radiance per unit gain, its
# gain drawn so that it clips in every channel (the ceiling's white is ~0.6 of the raw white)
WHITE_GLINT_BGR = (1.0, 1.0, 1.0)
WHITE_GLINT_GAIN = (2.0, 4.0)


def _table_boxes(cx, cy):
    s, (z0, z1), leg = 0.5 * TABLE_SIZE_M, TABLE_Z_M, TABLE_LEG_M
    top = Box(cx - s, cy - s, cx + s, cy + s, z0, z1, TABLE_BGR)
    legs = tuple(Box(x0, y0, x0 + leg, y0 + leg, 0.0, z0, TABLE_BGR)
                 for x0 in (cx - s + 0.02, cx + s - 0.02 - leg) for y0 in (cy - s + 0.02, cy + s - 0.02 - leg))
    return top, legs


def thesis_room(width_m=thesis.ROOM_M[0], length_m=thesis.ROOM_M[1],
                height_m=thesis.CAMERA_Z_M + thesis.CEILING_ABOVE_CAMERA_M) -> Room:
    """The sequence's room without the table (module docstring): the 2017 thesis's 4 m x 10 m
    room (3.3 m high) with lamps, a door, a window and furniture, scaled to its size."""
    W, L, H = float(width_m), float(length_m), float(height_m)
    lamps = (Lamp(0.5 * W, 0.5 * L, 0.6, 0.6, 4.0), Lamp(0.5 * W, 0.84 * L, 0.3, 1.2, 4.5))
    frames = (Frame("y0", 0.3 * W, 0.9),)  # the door, up to the ceiling line
    windows = (Window("x1", 0.72 * L, 1.4, 0.9, None, 3.0),)
    furniture = (Box(W - 0.4, 0.05 * L, W, 0.05 * L + 1.5, 0.0, min(2.0, H - 0.3), (0.16, 0.22, 0.30)),  # shelf
                 Box(0.25 * W, L - 0.5, 0.25 * W + 1.4, L, 0.0, 0.9, (0.30, 0.32, 0.34)),  # low cabinet
                 Box(0.0, 0.75 * L, 0.35, 0.75 * L + 1.5, 1.5, H - 0.2, (0.45, 0.46, 0.47)))  # wall-hung cabinet
    wall_bgr = ((0.70, 0.76, 0.80), (0.62, 0.70, 0.74), (0.74, 0.74, 0.72), (0.66, 0.70, 0.78))
    return Room(W, L, H, lamps, frames, windows, furniture, wall_bgr=wall_bgr)


def _drive(start, u_true, ts_s, wheelbase_m):
    """(N+1, 3) poses of calibkit.slam.motion.tricycle driven by u_true (N, 2)."""

    def step(p, u):
        q = tricycle(p, u, ts_s, wheelbase_m)
        return q, q
    _, P = jax.lax.scan(step, jnp.asarray(start, jnp.float64), jnp.asarray(u_true, jnp.float64))
    return np.concatenate([np.asarray(start, float)[None], np.asarray(P, float)])


def _footprint_distance(p, box):
    """How far the point p (x, y) is outside the box's footprint (negative: inside), m."""
    return max(box.x0_m - p[0], p[0] - box.x1_m, box.y0_m - p[1], p[1] - box.y1_m)


def _place_table(poses, photo_steps, room, table_photo, laser_xy):
    """(table top, legs, photo index, clearance m) for the table over photo table_photo
    (None: the photo of the second half with the most clearance). laser_xy : (N+1, 2)
    where the laser's beam starts at each pose (world x, y)."""
    n = len(photo_steps)
    if n < 2:
        raise CalibkitError(f"{n} photo(s): a table over exactly one photo needs at least 2")

    def place(j):
        k = photo_steps[j]
        c = 0.5 * (poses[k, :2] + laser_xy[k])  # midway between the camera and the laser
        top, legs = _table_boxes(*c)
        # the other photos: neither the camera nor the laser under the table; this one: both under it
        others = [min(_footprint_distance(poses[photo_steps[i], :2], top),
                      _footprint_distance(laser_xy[photo_steps[i]], top)) for i in range(n) if i != j]
        others += [-_footprint_distance(poses[photo_steps[j], :2], top),
                   -_footprint_distance(laser_xy[photo_steps[j]], top)]
        legs_d = min(min(_footprint_distance(p, leg) for leg in legs) for p in poses[:, :2])
        inside_room = (top.x0_m > 0.05 and top.y0_m > 0.05 and top.x1_m < room.width_m - 0.05
                       and top.y1_m < room.length_m - 0.05)
        clear = min(min(others), legs_d) if inside_room else -math.inf
        return top, legs, clear

    cands = [table_photo] if table_photo is not None else list(range(max(1, n // 2), n))
    for j in cands:
        if not 0 <= j < n:
            raise CalibkitError(f"table_photo = {j}: there are {n} photos (0..{n - 1})")
    best = max(cands, key=lambda j: place(j)[2])
    top, legs, clear = place(best)
    if clear < TABLE_CLEARANCE_M:
        raise CalibkitError(f"no place for the table over photo {best}: another photo or the path comes within "
                            f"{clear:.3f} m of its footprint or legs (need {TABLE_CLEARANCE_M} m)")
    return top, legs, best, clear


def _lap(width_m, length_m, wheelbase_m, steer_deg, v_mps, ts_s, steps, sigma_v_mps, sigma_steer_rad,
         actuation_sigma, s_motion, s_odo):
    """The circle about the room's centre and its drive: (centre (cx, cy), radius, commanded,
    true and odometry controls (N, 2) each, true poses (N+1, 3))."""
    steer = math.radians(steer_deg)
    radius = wheelbase_m / math.tan(abs(steer))
    cx, cy = 0.5 * width_m, 0.5 * length_m
    if not (radius + 0.3 < min(cx, cy)):
        raise CalibkitError(f"the circle of radius {radius:.2f} m does not fit the {width_m:g} x {length_m:g} m room")
    side = 1.0 if steer > 0 else -1.0  # counter-clockwise for a left turn
    start = np.array([cx + radius, cy, side * 0.5 * math.pi])
    if side < 0:
        start[0] = cx - radius
    u_cmd = np.tile([v_mps, steer], (steps, 1))
    u_true = u_cmd + np.random.default_rng(s_motion).normal(0.0, 1.0, (steps, 2)) * np.asarray(actuation_sigma)
    u_odo = u_true + np.random.default_rng(s_odo).normal(0.0, 1.0, (steps, 2)) * np.array([sigma_v_mps,
                                                                                           sigma_steer_rad])
    return (cx, cy), radius, u_cmd, u_true, u_odo, _drive(start, u_true, ts_s, wheelbase_m)


def _with_table(room, poses, photo_steps, table_photo, yaw_offset_rad, baseline_m, camera_z_m):
    """The room with the table over one photo added to its furniture, and the table's truth record."""
    yaw = poses[:, 2] + yaw_offset_rad
    laser_xy = poses[:, :2] + baseline_m * np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    top, legs, j, clear = _place_table(poses, photo_steps, room, table_photo, laser_xy)
    room = Room(room.width_m, room.length_m, room.height_m, room.lamps, room.frames, room.windows,
                (*room.furniture, top, *legs), room.ceiling_bgr, room.wall_bgr, room.floor_bgr)
    info = {"photo": int(j), "step": int(photo_steps[j]), "top": jsonable(top), "legs": [jsonable(b) for b in legs],
            "furniture_indices": list(range(len(room.furniture) - 1 - len(legs), len(room.furniture))),
            "underside_above_camera_m": TABLE_Z_M[0] - camera_z_m, "clearance_m": float(clear)}
    return room, info


def _row_glint(model, room, pose, laser, offset_px, gain):
    """A white glint (x, y, z, gain, bgr) on the ceiling at the pixel offset_px along the laser dot's image row
    (x + offset_px, the dot's y) of this pose."""
    q = np.asarray(room_truth(model, room, pose, laser)["laser"]["dot_px"], float) + np.array([offset_px, 0.0])
    ray = np.asarray(model.cam2world(q[None]), float).reshape(-1, 3)[0]
    if not (np.all(np.isfinite(ray)) and ray[2] > 0):
        raise CalibkitError(f"glint_row_px {offset_px:g}: the pixel ({q[0]:.1f}, {q[1]:.1f}) sees no ceiling")
    p_cam = ray * ((room.height_m - pose.z_m) / ray[2])  # a level camera: the ceiling is z = H in its frame
    return (*pose.cam_to_world(p_cam[None])[0], gain, WHITE_GLINT_BGR)


def _render_photos(tmp, model, room, poses, photo_steps, s_photos, laser, camera_z_m, yaw_offset_rad, table_info,
                   steps, progress, desc, appearance=None, glint_row_px=None):
    """Render and write the photos into tmp/images; returns (the N image names, None where no
    photo, and the per-photo truth records)."""
    digits = max(4, len(str(steps - 1)))
    images = [None] * steps
    records = []
    prng = [np.random.default_rng(s) for s in s_photos.spawn(len(photo_steps))]
    for i, k in enumerate(progress_bar(photo_steps, desc=desc, unit="photo", disable=not progress, file=sys.stderr)):
        rng = prng[i]
        x, y, h = poses[k]
        pose = CameraPose(float(x), float(y), camera_z_m, float(h + yaw_offset_rad))
        render = {"exposure": float(rng.uniform(0.85, 1.2)), "noise_sigma": float(rng.uniform(1.0, 2.0)),
                  "vignetting": float(rng.uniform(0.2, 0.4))}
        if appearance is not None:  # drawn after the default draws: without it the photos are as before
            render["appearance"] = draw_appearance(appearance, rng)
        if glint_row_px is not None:  # drawn last, as the appearance: without it the photos are as before
            render["glints"] = (_row_glint(model, room, pose, laser, float(glint_row_px[i]),
                                           float(rng.uniform(*WHITE_GLINT_GAIN))),)
        img, truth = render_room(model, room, pose, laser=laser, rng=rng, **render)
        name = f"images/{k:0{digits}d}.png"
        ok, buf = cv2.imencode(".png", img)
        if not ok:
            raise CalibkitError(f"OpenCV could not encode {name}")
        (tmp / name).write_bytes(buf.tobytes())
        images[k] = name
        hit = truth["laser"]["hit"]
        under = bool(table_info is not None and _footprint_distance((x, y), room.furniture[
            table_info["furniture_indices"][0]]) < 0)
        records.append({"photo": i, "step": int(k), "image": name, "under_table": under, "laser_hit": hit, **truth})
    if table_info is not None:
        unders = [r["photo"] for r in records if r["under_table"]]
        if unders != [table_info["photo"]]:
            raise CalibkitError(f"photos {unders} are under the table, expected exactly [{table_info['photo']}]")
    return images, records


def _check_args(steps, photo_every, camera_z_m, ceiling_m, steer_deg, ts_s, wheelbase_m, sigmas):
    if steps < 1 or photo_every < 1:
        raise CalibkitError(f"steps = {steps}, photo_every = {photo_every}: both must be >= 1")
    if not (0 < camera_z_m and ceiling_m > 0.5 and 0 < abs(steer_deg) < 60 and ts_s > 0 and wheelbase_m > 0):
        raise CalibkitError("render_sequence: need camera_z_m > 0, ceiling_m > 0.5, 0 < |steer_deg| < 60, "
                            "ts_s > 0, wheelbase_m > 0")
    if min(sigmas) < 0:
        raise CalibkitError("render_sequence: noise sigmas must be >= 0")


def render_sequence(out_dir, model=None, *, seed=0, steps=thesis.STEPS, photo_every=thesis.PHOTO_EVERY,
                    progress=True, overwrite=False, width_m=thesis.ROOM_M[0], length_m=thesis.ROOM_M[1],
                    ceiling_m=thesis.CEILING_ABOVE_CAMERA_M, camera_z_m=thesis.CAMERA_Z_M,
                    wheelbase_m=thesis.WHEELBASE_M, steer_deg=thesis.STEER_DEG, v_mps=thesis.V_MPS,
                    ts_s=thesis.TS_S, sigma_v_mps=0.01, sigma_steer_rad=math.radians(1.5),
                    actuation_sigma=(0.005, math.radians(0.5)), baseline_m=thesis.LASER_BASELINE_M,
                    yaw_offset_rad=0.0, table=True, table_photo=None, command=None, appearance=None,
                    glint_row_px=None) -> Path:
    """Render a SLAM sequence folder (module docstring; format: calibkit.slam.sequence)
    into out_dir and return its path. model=None: upward_fisheye_model().

    steps : control steps N (poses 0..N); photo_every : a photo at steps 0, photo_every,
    ... (< N); ceiling_m : the ceiling above the camera, camera_z_m : the camera above the
    floor; steer_deg, v_mps : the commanded (constant) controls; sigma_v_mps,
    sigma_steer_rad : the odometry error (written to sequence.toml); actuation_sigma :
    (v, steer) noise of the true controls against the commanded; yaw_offset_rad : camera
    x from the robot's forward; table : place the table over one photo (table_photo:
    its index, None: chosen). command : the provenance written as truth.json's
    ``command`` (None: the Python call). appearance : None (the renderer's default development) or an
    appearance class (calibkit.synth.appearance.CLASSES) each photo draws its camera from.
    glint_row_px : None, or one offset (px) per photo: a white glint (WHITE_GLINT_BGR, its gain drawn
    from WHITE_GLINT_GAIN) on the ceiling at that offset along the laser dot's image row (recorded
    in the photo's truth ``glints``). Deterministic per seed. A non-empty out_dir is
    refused unless overwrite=True.
    """
    out = Path(out_dir)
    model = upward_fisheye_model() if model is None else model
    steps, photo_every = int(steps), int(photo_every)
    _check_args(steps, photo_every, camera_z_m, ceiling_m, steer_deg, ts_s, wheelbase_m,
                (sigma_v_mps, sigma_steer_rad, *actuation_sigma))
    atomic.check_dir_target(out, overwrite)
    room = thesis_room(width_m, length_m, camera_z_m + ceiling_m)
    s_motion, s_odo, s_photos = np.random.SeedSequence(seed).spawn(3)
    (cx, cy), radius, u_cmd, u_true, u_odo, poses = _lap(width_m, length_m, wheelbase_m, steer_deg, v_mps, ts_s,
                                                         steps, sigma_v_mps, sigma_steer_rad, actuation_sigma,
                                                         s_motion, s_odo)
    photo_steps = list(range(0, steps, photo_every))
    table_info = None
    if table:
        room, table_info = _with_table(room, poses, photo_steps, table_photo, yaw_offset_rad, baseline_m, camera_z_m)
    if command is None:
        command = (f"calibkit.synth.sequence.render_sequence({str(out_dir)!r}, seed={seed}, steps={steps}, "
                   f"photo_every={photo_every})")

    if appearance is not None:
        draw_appearance(appearance, np.random.default_rng(0))  # an unknown class fails before any work
    if glint_row_px is not None and len(glint_row_px) != len(photo_steps):
        raise CalibkitError(f"glint_row_px: {len(glint_row_px)} offsets for {len(photo_steps)} photos")
    with atomic.building_dir(out, overwrite) as tmp:
        (tmp / "images").mkdir()
        images, records = _render_photos(tmp, model, room, poses, photo_steps, s_photos, Laser(baseline_m=baseline_m),
                                         camera_z_m, yaw_offset_rad, table_info, steps, progress, f"render {out.name}",
                                         appearance, glint_row_px)
        robot = RobotConfig("tricycle", float(wheelbase_m), float(ts_s), float(sigma_v_mps), float(sigma_steer_rad))
        camera = CameraConfig(float(baseline_m), float(yaw_offset_rad))
        t_s = np.arange(steps) * ts_s
        for name, text in sequence_files(u_odo, t_s, images, robot, camera, poses, "truth.json",
                                         "model.json").items():
            (tmp / name).write_text(text)
        doc = {"format": TRUTH_FORMAT, "version": TRUTH_VERSION, "conventions": CONVENTIONS,
               "frames": FRAMES_DOC + "; robot pose (x_m, y_m, heading_rad) in the same world frame, the camera "
                                      "centre at (x_m, y_m, camera_z_m), camera yaw = heading + yaw_offset_rad",
               "generator": "calibkit.synth.sequence.render_sequence", "command": command,
               "seed": int(seed), "steps": steps, "photo_every": photo_every,
               "camera_z_m": float(camera_z_m), "ceiling_height_above_camera_m": float(ceiling_m),
               "yaw_offset_rad": float(yaw_offset_rad), "circle": {"centre_m": [cx, cy], "radius_m": radius},
               "room": room.to_dict(), "ceiling_corners_world_m": room.corners_world().tolist(),
               "table": table_info,
               "controls": {"commanded": u_cmd.tolist(), "true": u_true.tolist(),
                            "actuation_sigma": list(actuation_sigma),
                            "odometry_sigma": [float(sigma_v_mps), float(sigma_steer_rad)]},
               "photos": records}
        (tmp / "truth.json").write_text(json.dumps(jsonable(doc), indent=1) + "\n")
        save_model(model, tmp / "model.json")
    return out
