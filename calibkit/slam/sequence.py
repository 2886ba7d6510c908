"""Image sequences for SLAM: a folder of odometry, photos and (optionally) the truth.

A sequence folder::

    SEQ/
      sequence.toml      the robot, the camera (and where the truth is)
      odometry.csv       step,t_s,v_mps,steer_rad,image      one row per control step
      images/0010.png    the photos (any name; the image column gives the path)
      model.json         the lens model ([camera] model, optional)
      truth.csv          step,x_m,y_m,heading_rad            ([truth] poses, optional)
      truth.json         the room and its ceiling corners    ([truth] room, optional)

``sequence.toml``::

    [robot]
    model = "tricycle"          # calibkit.slam.motion.MODELS; the controls are (v_mps, steer_rad)
    wheelbase_m = 0.4           # > 0
    ts_s = 0.2093               # optional: the nominal control period, s (> 0); see "Periods"
    sigma_v_mps = 0.01          # 1-sigma error of one step's odometry v against the true v
    sigma_steer_rad = 0.0262    # 1-sigma error of one step's odometry steer against the true steer
    max_speed_mps = 2.0         # optional: |v_mps| above this is refused (default 2.0)
    max_steer_rad = 1.5707963   # optional: |steer_rad| above this is refused (default pi/2, itself refused)
    max_dt_s = 1.0              # optional: a t_s step longer than this is refused (default 1.0)
    [camera]
    baseline_m = 0.22           # the laser's distance from the optical axis, along camera +x
    yaw_offset_rad = 0.0        # optional: camera x's angle from the robot's forward, CCW from above
    model = "model.json"        # optional: the lens model file, relative to the folder
    [truth]                     # optional
    poses = "truth.csv"
    room = "truth.json"         # optional

Conventions:

- **Steps**: odometry.csv has N rows, steps 0..N-1 consecutive. Row k's image (if any)
  is taken at pose k; row k's control (v_mps, steer_rad) moves the robot from pose k
  to pose k+1 (over step k's period, below). So truth.csv has the N+1 poses of steps
  0..N. t_s is the time of pose k (finite, strictly increasing).
- **Periods**: step k's period is t_s[k+1] - t_s[k], the recorder's own clock, irregular
  periods used as they are (the motion model integrates each step with its own dt); the
  last step, which has no next row, takes ts_s when given, else the previous step's
  period. ``[robot] ts_s`` is optional; when it is given and a period differs from it by
  more than TS_TOLERANCE (10 %), t_s is used and :attr:`Sequence.warnings` says so
  (how many periods, the worst row); the run reports the warning, it does not refuse.
- **Physical limits**: a row with |v_mps| > max_speed_mps, |steer_rad| > max_steer_rad
  (or >= pi/2, where the tricycle's tan is infinite), or a period > max_dt_s is refused
  (a recorder's glitch would otherwise throw the map kilometres away).
- **Images**: an image cell is a path relative to the folder; an absolute path, or one
  that resolves (after symlinks) outside the folder, is refused.
- **Robot frame**: x forward, y left, z up; a pose is (x_m, y_m, heading_rad) in the
  SLAM world frame (x, y on the floor, heading counter-clockwise from world +x seen
  from above), as :mod:`calibkit.slam.motion` has it. The camera centre is at the
  robot's reference point (the pose's x, y), looking straight up.
- **Camera frame** (calibkit's: x right, y down in the image, z along the optical
  axis, which points up): camera x is the robot's forward turned by yaw_offset_rad
  (counter-clockwise seen from above), camera y is 90 degrees to the left of camera x.
  A camera-frame point p_C maps to the robot frame as p_R[:2] = Rz(yaw_offset) p_C[:2].
- **Odometry noise**: sigma_v_mps and sigma_steer_rad describe the recorded controls'
  error against the controls that really moved the robot, per step, independent
  between steps (a synthetic sequence draws its odometry error with exactly these).
- **truth.json** (a synthetic sequence's; read as a plain dict): at least ``room`` (a
  :meth:`calibkit.synth.room.Room.to_dict`) and ``ceiling_corners_world_m`` (4, 3),
  the room's ceiling corners in the world frame (x, y on the floor, z up from the floor).

:func:`read_sequence` validates everything: a missing file, a missing column, a
value that is not a finite number, steps that are not 0..N-1, t_s not increasing, a
control or period beyond the [robot] limits, an image listed but absent or outside the
folder, an unknown robot model, a wheelbase or period that is not positive: one
:class:`calibkit.errors.CalibkitError` line naming the file and the row.
"""

import csv
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import os_reason, read_user_json, read_user_text
from ..session_folder import read_toml, toml_table
from ..errors import CalibkitError

ODOMETRY_COLUMNS = ("step", "t_s", "v_mps", "steer_rad", "image")
TRUTH_COLUMNS = ("step", "x_m", "y_m", "heading_rad")
ROBOT_MODELS = ("tricycle",)  # the models whose controls are (v_mps, steer_rad)
MAX_SPEED_MPS = 2.0             # [robot] max_speed_mps default: a fast indoor robot
MAX_STEER_RAD = 0.5 * math.pi   # [robot] max_steer_rad default (pi/2 itself is always refused)
MAX_DT_S = 1.0                  # [robot] max_dt_s default: the longest step between two rows
TS_TOLERANCE = 0.10             # a t_s period this far (relative) from ts_s gives a warning


@dataclass(frozen=True)
class RobotConfig:
    """[robot] of sequence.toml (module docstring)."""
    model: str
    wheelbase_m: float
    ts_s: float | None
    sigma_v_mps: float
    sigma_steer_rad: float
    max_speed_mps: float = MAX_SPEED_MPS
    max_steer_rad: float = MAX_STEER_RAD
    max_dt_s: float = MAX_DT_S

    @property
    def control_cov(self) -> np.ndarray:
        """(2, 2) covariance of one step's odometry controls (v, steer)."""
        return np.diag([self.sigma_v_mps ** 2, self.sigma_steer_rad ** 2])


@dataclass(frozen=True)
class CameraConfig:
    """[camera] of sequence.toml: the laser's baseline, camera x's yaw from the robot's
    forward, the lens model file (absolute path, or None)."""
    baseline_m: float
    yaw_offset_rad: float = 0.0
    model_path: Path | None = None

    def rig(self):
        """The nominal laser rig (calibkit.laser.find.LaserRig) of this camera."""
        from ..laser.rig import LaserRig
        return LaserRig(baseline_m=self.baseline_m)

    def load_model(self):
        if self.model_path is None:
            raise CalibkitError("sequence.toml: [camera] names no model file")
        from ..lens.files import load_model
        return load_model(self.model_path)


@dataclass(frozen=True, eq=False)
class Sequence:
    """A sequence read by :func:`read_sequence` (conventions in the module docstring).

    step, t_s, v_mps, steer_rad : (N,) arrays of odometry.csv; dt_s : (N,) each step's
    period (module docstring, "Periods"); images : N absolute paths, None where no photo
    was taken; robot, camera : the configuration; truth_poses : (N+1, 3) (x_m, y_m,
    heading_rad) of poses 0..N, or None; truth_room : the truth.json dict, or None;
    warnings : one-line notes on the input that did not refuse it (e.g. ts_s against t_s).
    """
    path: Path
    step: np.ndarray
    t_s: np.ndarray
    v_mps: np.ndarray
    steer_rad: np.ndarray
    images: tuple
    robot: RobotConfig
    camera: CameraConfig
    truth_poses: np.ndarray | None = None
    truth_room: dict | None = field(default=None, repr=False)
    dt_s: np.ndarray | None = None
    warnings: tuple = ()

    def __post_init__(self):
        if self.dt_s is None:
            object.__setattr__(self, "dt_s", step_periods(self.t_s, self.robot.ts_s))

    @property
    def n_steps(self) -> int:
        return len(self.step)

    @property
    def controls(self) -> np.ndarray:
        """(N, 2) the odometry controls (v_mps, steer_rad) of steps 0..N-1."""
        return np.stack([self.v_mps, self.steer_rad], axis=1)

    @property
    def photo_steps(self) -> np.ndarray:
        """The steps with a photo."""
        return np.array([k for k, p in enumerate(self.images) if p is not None], dtype=int)


# ---- reading ------------------------------------------------------------------------

def _number(text, where, name, *, integer=False):
    s = (text or "").strip()
    try:
        v = int(s) if integer else float(s)
    except ValueError:
        kind = "an integer" if integer else "a number"
        raise CalibkitError(f"{where}: {name} {s!r} is not {kind}") from None
    if not integer and not math.isfinite(v):
        raise CalibkitError(f"{where}: {name} {s!r} is not finite")
    return v


def _read_csv(path, columns):
    """The rows of a CSV file as (line number, dict) after checking its header."""
    import io
    if not os.path.lexists(path):
        raise CalibkitError(f"{path}: file not found")
    text = read_user_text(path, "CSV file")  # a regular file of sane size; a BOM is dropped
    try:
        with io.StringIO(text, newline="") as f:
            reader = csv.DictReader(f)
            header = reader.fieldnames
            if not header:
                raise CalibkitError(f"{path}: empty file (need the header {','.join(columns)})")
            header = [h.strip() for h in header]
            reader.fieldnames = header
            missing = [c for c in columns if c not in header]
            if missing:
                raise CalibkitError(f"{path} row 1: missing column{'s' if len(missing) > 1 else ''} "
                                    f"{', '.join(missing)} (header: {','.join(header)}; need {','.join(columns)})")
            rows = []
            for row in reader:
                if None in row or any(row.get(c) is None for c in columns):
                    raise CalibkitError(f"{path} row {reader.line_num}: expected {len(header)} fields")
                rows.append((reader.line_num, row))
    except csv.Error as e:
        raise CalibkitError(f"{path}: not a CSV file ({e})") from None
    if not rows:
        raise CalibkitError(f"{path}: no rows after the header")
    return rows


def _check_steps(path, lines, steps, n_expected=None):
    for i, (line, k) in enumerate(zip(lines, steps)):
        if k != i:
            raise CalibkitError(f"{path} row {line}: step {k}, expected {i} (steps must run 0, 1, 2, ... "
                                "without gaps)")
    if n_expected is not None and len(steps) != n_expected:
        raise CalibkitError(f"{path}: {len(steps)} poses, expected {n_expected} (steps 0..{n_expected - 1}: "
                            "one more than the odometry's rows)")


def _toml_number(tab, key, where, *, default=None, positive=False, nonneg=False):
    if key not in tab:
        if default is not None:
            return float(default)
        raise CalibkitError(f"{where}: missing {key}")
    v = tab[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise CalibkitError(f"{where}: {key} = {v!r} must be a finite number")
    if positive and not v > 0:
        raise CalibkitError(f"{where}: {key} = {v!r} must be > 0")
    if nonneg and not v >= 0:
        raise CalibkitError(f"{where}: {key} = {v!r} must be >= 0")
    return float(v)


def _file_in(folder, tab, key, where):
    v = tab.get(key)
    if v is None:
        return None
    if not isinstance(v, str) or not v:
        raise CalibkitError(f"{where}: {key} = {v!r} must be a file name")
    p = folder / v
    if not p.is_file():
        raise CalibkitError(f"{where}: {key} = {v!r}: {p} not found")
    return p


def read_config(folder):
    """(RobotConfig, CameraConfig, truth table or None) from folder/sequence.toml."""
    folder = Path(folder)
    path = folder / "sequence.toml"
    if not path.is_file():
        raise CalibkitError(f"{path}: file not found (a sequence folder needs sequence.toml)")
    doc = read_toml(path, "sequence.toml")
    rt = toml_table(doc, "robot", path, True)
    w = f"{path} [robot]"
    model = rt.get("model")
    if model not in ROBOT_MODELS:
        raise CalibkitError(f"{w}: model {model!r} unknown (known: {', '.join(ROBOT_MODELS)})")
    max_steer = _toml_number(rt, "max_steer_rad", w, default=MAX_STEER_RAD, positive=True)
    if max_steer > MAX_STEER_RAD:
        raise CalibkitError(f"{w}: max_steer_rad = {max_steer!r} must be <= pi/2")
    robot = RobotConfig(model, _toml_number(rt, "wheelbase_m", w, positive=True),
                        _toml_number(rt, "ts_s", w, positive=True) if "ts_s" in rt else None,
                        _toml_number(rt, "sigma_v_mps", w, nonneg=True),
                        _toml_number(rt, "sigma_steer_rad", w, nonneg=True),
                        _toml_number(rt, "max_speed_mps", w, default=MAX_SPEED_MPS, positive=True), max_steer,
                        _toml_number(rt, "max_dt_s", w, default=MAX_DT_S, positive=True))
    ct = toml_table(doc, "camera", path, True)
    w = f"{path} [camera]"
    baseline = _toml_number(ct, "baseline_m", w, positive=True)
    yaw = _toml_number(ct, "yaw_offset_rad", w, default=0.0)
    camera = CameraConfig(baseline, yaw, _file_in(folder, ct, "model", w))
    truth = toml_table(doc, "truth", path) or None
    return robot, camera, truth


def read_sequence(path) -> Sequence:
    """Read and validate a sequence folder (module docstring). Raises CalibkitError
    naming the file and row of the first problem."""
    folder = Path(path)
    if not folder.is_dir():
        raise CalibkitError(f"{folder}: not a folder (a sequence is a folder with sequence.toml and odometry.csv)")
    robot, camera, truth = read_config(folder)

    odo = folder / "odometry.csv"
    lines, steps, t, v, a, images = _read_odometry(folder, odo, robot)
    n = len(steps)
    dt = step_periods(t, robot.ts_s)
    warnings = _period_warnings(odo, lines, dt, robot.ts_s)

    poses = room = None
    if truth is not None:
        where = f"{folder / 'sequence.toml'} [truth]"
        pp = _file_in(folder, truth, "poses", where)
        if pp is None:
            raise CalibkitError(f"{where}: missing poses (the truth poses file, e.g. \"truth.csv\")")
        trows = _read_csv(pp, TRUTH_COLUMNS)
        tl, ts, P = [], [], []
        for line, row in trows:
            w = f"{pp} row {line}"
            tl.append(line)
            ts.append(_number(row["step"], w, "step", integer=True))
            P.append([_number(row[c], w, c) for c in TRUTH_COLUMNS[1:]])
        _check_steps(pp, tl, ts, n + 1)
        poses = np.array(P, float)
        rp = _file_in(folder, truth, "room", where)
        if rp is not None:
            room = _read_room(rp)
    return Sequence(folder, np.array(steps, int), np.array(t, float), np.array(v, float), np.array(a, float),
                    tuple(images), robot, camera, poses, room, dt, tuple(warnings))


def _image_in(folder, name, where):
    """The image cell's file, confined to the sequence folder (after symlinks)."""
    if Path(name).is_absolute():
        raise CalibkitError(f"{where}: image {name!r} is an absolute path (it must be relative to the "
                            "sequence folder)")
    p = folder / name
    try:
        real, root = p.resolve(), folder.resolve()
    except (OSError, RuntimeError) as e:  # RuntimeError: Python 3.12's resolve() on a symlink loop
        why = os_reason(e) if isinstance(e, OSError) else "a symlink loop"
        raise CalibkitError(f"{where}: image {name!r}: {why} ({p})") from None
    if not real.is_relative_to(root):
        raise CalibkitError(f"{where}: image {name!r} resolves to {real}, outside the sequence folder {root}")
    if not p.is_file():
        raise CalibkitError(f"{where}: image {name!r} not found ({p})")
    return p


def _check_limits(where, robot, v, a, t, t_prev):
    """A row's control and time against the physical limits of [robot] (module docstring)."""
    lim = "([robot] of sequence.toml)"
    if abs(v) > robot.max_speed_mps:
        raise CalibkitError(f"{where}: v_mps {v:g} beyond max_speed_mps = {robot.max_speed_mps:g} m/s {lim}")
    if abs(a) >= 0.5 * math.pi:
        raise CalibkitError(f"{where}: steer_rad {a:g} is not within (-pi/2, pi/2)")
    if abs(a) > robot.max_steer_rad:
        raise CalibkitError(f"{where}: steer_rad {a:g} beyond max_steer_rad = {robot.max_steer_rad:g} rad {lim}")
    if t_prev is not None:
        if not t > t_prev:
            raise CalibkitError(f"{where}: t_s {t:g} is not after the previous row's {t_prev:g} "
                                "(t_s must increase)")
        if t - t_prev > robot.max_dt_s:
            raise CalibkitError(f"{where}: t_s {t:g} is {t - t_prev:g} s after the previous row's, beyond "
                                f"max_dt_s = {robot.max_dt_s:g} s {lim}")


def _read_odometry(folder, odo, robot):
    """odometry.csv's rows checked (module docstring): (lines, steps, t, v, steer, images)."""
    rows = _read_csv(odo, ODOMETRY_COLUMNS)
    lines, steps, t, v, a, images = [], [], [], [], [], []
    seen = {}
    for line, row in rows:
        where = f"{odo} row {line}"
        lines.append(line)
        steps.append(_number(row["step"], where, "step", integer=True))
        t.append(_number(row["t_s"], where, "t_s"))
        v.append(_number(row["v_mps"], where, "v_mps"))
        a.append(_number(row["steer_rad"], where, "steer_rad"))
        _check_limits(where, robot, v[-1], a[-1], t[-1], t[-2] if len(t) > 1 else None)
        name = row["image"].strip()
        images.append(_image_in(folder, name, where) if name else None)
        if name:  # one photo is taken at one step: a second row naming it is a copy-paste slip
            key = os.path.normpath(name)
            if key in seen:
                raise CalibkitError(f"{where}: image {name!r} is the photo of row {seen[key]} too (each photo "
                                    "is taken at one step)")
            seen[key] = line
    _check_steps(odo, lines, steps)
    if len(t) == 1 and robot.ts_s is None:
        raise CalibkitError(f"{odo}: one row and no [robot] ts_s in sequence.toml: the step's period is unknown")
    return lines, steps, t, v, a, images


def step_periods(t_s, ts_s=None) -> np.ndarray:
    """(N,) each step's period from the times t_s (N,) of poses 0..N-1: t_s[k+1] - t_s[k];
    the last step's is ts_s, or (None) the previous step's (module docstring, "Periods")."""
    t = np.asarray(t_s, float)
    d = np.diff(t)
    last = ts_s if ts_s is not None else (d[-1] if len(d) else float("nan"))
    return np.append(d, float(last))


def _period_warnings(odo, lines, dt, ts_s):
    """A warning when t_s's periods disagree with the nominal ts_s beyond TS_TOLERANCE."""
    if ts_s is None or len(dt) < 2:
        return []
    rel = np.abs(dt[:-1] - ts_s) / ts_s
    bad = np.nonzero(rel > TS_TOLERANCE)[0]
    if not len(bad):
        return []
    k = int(bad[np.argmax(rel[bad])])
    return [f"{odo}: {len(bad)} of {len(dt) - 1} periods from t_s differ from [robot] ts_s = {ts_s:g} s by more "
            f"than {100 * TS_TOLERANCE:g} % (worst: {dt[k]:g} s before row {lines[k + 1]}); t_s used"]


def _read_room(path):
    doc = read_user_json(path, "room file")  # a regular file of sane size, plain JSON numbers
    if not isinstance(doc, dict):
        raise CalibkitError(f"{path}: expected a JSON object")
    for key in ("room", "ceiling_corners_world_m"):
        if key not in doc:
            raise CalibkitError(f"{path}: missing {key!r}")
    c = doc["ceiling_corners_world_m"]
    try:
        arr = np.array(c, float)
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if arr.shape != (4, 3) or not np.all(np.isfinite(arr)):
        raise CalibkitError(f"{path}: ceiling_corners_world_m must be 4 corners of 3 finite numbers")
    return doc


# ---- writing --------------------------------------------------------------------------

def _fmt(x) -> str:
    return repr(float(x))


def sequence_files(controls, t_s, images, robot: RobotConfig, camera: CameraConfig, truth_poses=None,
                   truth_room_name=None, model_name=None) -> dict:
    """The text of sequence.toml, odometry.csv (and truth.csv when truth_poses is
    given) as {file name: text}: what a writer puts in a sequence folder.
    controls : (N, 2) (v_mps, steer_rad); t_s : (N,); images : N relative paths or
    None; truth_poses : (N+1, 3)."""
    controls = np.asarray(controls, float)
    n = len(controls)
    lines = [",".join(ODOMETRY_COLUMNS)]
    for k in range(n):
        lines.append(f"{k},{_fmt(t_s[k])},{_fmt(controls[k, 0])},{_fmt(controls[k, 1])},{images[k] or ''}")
    out = {"odometry.csv": "\n".join(lines) + "\n"}
    toml = ["# calibkit SLAM sequence (calibkit.slam.sequence): row k of odometry.csv is taken at",
            "# pose k and its control moves the robot from pose k to pose k+1; truth.csv: poses 0..N",
            "[robot]", f'model = "{robot.model}"', f"wheelbase_m = {_fmt(robot.wheelbase_m)}",
            *([] if robot.ts_s is None else [f"ts_s = {_fmt(robot.ts_s)}"]),
            f"sigma_v_mps = {_fmt(robot.sigma_v_mps)}      # odometry v error per step, 1 sigma",
            f"sigma_steer_rad = {_fmt(robot.sigma_steer_rad)}  # odometry steer error per step, 1 sigma",
            "", "[camera]  # looks up; camera x = robot forward turned by yaw_offset_rad, camera y = its left",
            f"baseline_m = {_fmt(camera.baseline_m)}", f"yaw_offset_rad = {_fmt(camera.yaw_offset_rad)}"]
    if model_name:
        toml.append(f'model = "{model_name}"')
    if truth_poses is not None:
        P = np.asarray(truth_poses, float)
        if P.shape != (n + 1, 3):
            raise CalibkitError(f"truth poses {P.shape}: need ({n + 1}, 3) for {n} steps")
        tl = [",".join(TRUTH_COLUMNS)] + [f"{k},{_fmt(P[k, 0])},{_fmt(P[k, 1])},{_fmt(P[k, 2])}"
                                           for k in range(n + 1)]
        out["truth.csv"] = "\n".join(tl) + "\n"
        toml += ["", "[truth]", 'poses = "truth.csv"']
        if truth_room_name:
            toml.append(f'room = "{truth_room_name}"')
    out["sequence.toml"] = "\n".join(toml) + "\n"
    return out
