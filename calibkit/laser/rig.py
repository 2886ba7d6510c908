"""The laser rig: where the laser pointer beside the camera is and where it points, and
its file (JSON, ``calibkit-laser-rig`` version 1).

Camera frame as everywhere in calibkit: x right, y down, z forward, and here the
optical axis points up at the ceiling; metres, degrees only in the ``*_deg`` fields.
The beam starts at ``origin`` ((baseline_m, 0, 0) unless ``offset_m`` is given) and
runs along ``direction`` = normalise((tan tilt, tan side_tilt, 1)): ``tilt_deg`` leans
it towards camera +x (about camera y; for no side tilt the direction is (sin tilt, 0,
cos tilt), as :class:`calibkit.synth.room.Laser` has it), ``side_tilt_deg`` towards
camera +y. A calibrated rig (:func:`calibkit.laser.rigfit.calibrate_rig`) also
carries the 1-sigma uncertainty of its direction and what the calibration measured.
"""

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import atomic
from ..errors import CalibkitError

RIG_FORMAT = "calibkit-laser-rig"
RIG_VERSION = 1


@dataclass(frozen=True)
class LaserRig:
    """Where the laser is and where it points, in the camera frame (module docstring).

    baseline_m : the origin's distance along camera +x (used when offset_m is None).
    tilt_deg : lean towards camera +x (about camera y); side_tilt_deg : towards +y.
    offset_m : the beam's origin (x, y, z), m, replacing (baseline_m, 0, 0).
    tilt_sigma_deg, side_tilt_sigma_deg : 1-sigma uncertainty of a calibrated direction
    (0 for a nominal rig). calibration : what :func:`calibrate_rig` measured (or None).
    """
    baseline_m: float = 0.22
    tilt_deg: float = 0.0
    side_tilt_deg: float = 0.0
    offset_m: tuple | None = None
    tilt_sigma_deg: float = 0.0
    side_tilt_sigma_deg: float = 0.0
    calibration: dict | None = field(default=None, compare=False, hash=False)

    def __post_init__(self):
        if self.offset_m is not None:
            off = tuple(float(v) for v in self.offset_m)
            if len(off) != 3 or not all(math.isfinite(v) for v in off):
                raise CalibkitError(f"laser offset {self.offset_m}: need three finite numbers (x, y, z), m")
            object.__setattr__(self, "offset_m", off)
        vals = {"baseline_m": self.baseline_m, "tilt_deg": self.tilt_deg, "side_tilt_deg": self.side_tilt_deg,
                "tilt_sigma_deg": self.tilt_sigma_deg, "side_tilt_sigma_deg": self.side_tilt_sigma_deg}
        for k, v in vals.items():
            try:
                fv = float(v)
            except (TypeError, ValueError):
                fv = float("nan")
            if isinstance(v, (bool, str)) or not math.isfinite(fv):
                raise CalibkitError(f"laser {k} = {v!r}: must be a finite number")
            object.__setattr__(self, k, fv)
        if abs(self.tilt_deg) >= 30 or abs(self.side_tilt_deg) >= 30:
            raise CalibkitError(f"laser tilt {self.tilt_deg:g}, {self.side_tilt_deg:g} deg: "
                                "more than 30 degrees off the optical axis is not a height laser")
        if self.tilt_sigma_deg < 0 or self.side_tilt_sigma_deg < 0:
            raise CalibkitError("laser tilt sigmas must be >= 0")
        o = self.origin
        if math.hypot(o[0], o[1]) < 0.005:
            raise CalibkitError(f"laser origin ({o[0]:g}, {o[1]:g}, {o[2]:g}) m: it must be at least 5 mm beside "
                                "the optical axis (the baseline gives the height)")

    @property
    def origin(self) -> np.ndarray:
        return np.array(self.offset_m if self.offset_m is not None else (self.baseline_m, 0.0, 0.0), float)

    @property
    def direction(self) -> np.ndarray:
        d = np.array([math.tan(math.radians(self.tilt_deg)), math.tan(math.radians(self.side_tilt_deg)), 1.0])
        return d / np.linalg.norm(d)

    @property
    def baseline(self) -> float:
        """The origin's distance from the optical axis, m."""
        o = self.origin
        return float(math.hypot(o[0], o[1]))

    def to_dict(self) -> dict:
        return {"format": RIG_FORMAT, "version": RIG_VERSION,
                "frame": "camera: x right, y down, z along the optical axis (up); metres; degrees in *_deg",
                "baseline_m": self.baseline_m, "tilt_deg": self.tilt_deg, "side_tilt_deg": self.side_tilt_deg,
                "offset_m": None if self.offset_m is None else list(self.offset_m),
                "tilt_sigma_deg": self.tilt_sigma_deg, "side_tilt_sigma_deg": self.side_tilt_sigma_deg,
                "origin_m": [float(v) for v in self.origin], "direction": [float(v) for v in self.direction],
                "calibration": self.calibration}

    @classmethod
    def from_dict(cls, d, where="rig") -> "LaserRig":
        if not isinstance(d, dict) or d.get("format") != RIG_FORMAT:
            raise CalibkitError(f"{where}: not a calibkit laser rig file (format is not {RIG_FORMAT!r})")
        if d.get("version") != RIG_VERSION:
            raise CalibkitError(f"{where}: laser rig version {d.get('version')!r} unknown (this calibkit reads "
                                f"version {RIG_VERSION})")
        try:
            return cls(d["baseline_m"], d.get("tilt_deg", 0.0), d.get("side_tilt_deg", 0.0), d.get("offset_m"),
                       d.get("tilt_sigma_deg", 0.0), d.get("side_tilt_sigma_deg", 0.0), d.get("calibration"))
        except KeyError as e:
            raise CalibkitError(f"{where}: missing field {e.args[0]!r}") from None
        except CalibkitError as e:
            raise CalibkitError(f"{where}: {e}") from None


def save_rig(rig: LaserRig, path) -> Path:
    """Write the rig as JSON, atomically."""
    return atomic.write_json(path, rig.to_dict())


def load_rig(path) -> LaserRig:
    """A rig written by :func:`save_rig`; CalibkitError when missing or not a rig file."""
    path = Path(path)
    return LaserRig.from_dict(atomic.read_user_json(path, "laser rig file"), str(path))
