"""The SLAM loop object: a filter (EKF or UKF), data association and tentative
landmarks, and a per-step log for metrics and plots.

Tentative landmarks live IN the filter state, added at first sight by the filter's
augment (full cross-covariance), so the first sighting's information is kept when they
are confirmed. They are association candidates like confirmed ones (JCBB over both); a
tentative becomes confirmed (part of the map) after ``confirm_after`` compatible
re-observations from later photos, and one without a compatible re-observation for
``drop_after`` photos is removed from the state (deleting its rows and columns is the
exact Gaussian marginalisation). Augmenting a landmark adds no information about the
rest of the state and an unobserved component does not change the others' update, so a
false ceilmark seen once leaves the pose and the map exactly as if it had never been
seen: it never enters the map (the confirmed landmarks) nor changes it.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import CalibkitError
from . import association, ekf, observe, ukf
from .motion import MODELS as MOTIONS

FILTERS = {"ekf": ekf, "ukf": ukf}


@dataclass(frozen=True)
class SlamConfig:
    """filter 'ekf' | 'ukf'; motion 'tricycle' (u = v_mps, steer_rad) | 'diff_drive'
    (u = v_mps, omega_radps); ts_s step, s; wheelbase_m (tricycle); sigma_v_mps,
    sigma_steer_rad the odometry's 1-sigma control noise (steer is omega for diff_drive);
    pose_sigma optional additive (x_m, y_m, heading_rad) noise per step; observation
    'range_bearing' | 'point'; gate chi-square for one 2-dof measurement (9.21 = 99%);
    new_gate: an unpaired measurement starts a tentative landmark only if its squared
    Mahalanobis distance to every landmark exceeds this (23.0 = 99.999%); between the gates
    it is ambiguous and dropped (else a 1 % miss of a known corner would start a duplicate);
    association 'jcbb' | 'nn'; confirm_after supports from later photos to confirm a
    tentative landmark; drop_after photos without support before a tentative is dropped."""
    filter: str = "ekf"
    motion: str = "tricycle"
    ts_s: float = 0.2093
    wheelbase_m: float = 0.4
    sigma_v_mps: float = 0.03
    sigma_steer_rad: float = math.radians(10.0)
    pose_sigma: tuple | None = None
    observation: str = "range_bearing"
    gate: float = association.GATE_99_2DOF
    new_gate: float = association.GATE_NEW_2DOF
    association: str = "jcbb"
    confirm_after: int = 2
    drop_after: int = 3

    def __post_init__(self):
        for k, allowed in (("filter", FILTERS), ("motion", MOTIONS), ("observation", observe.MODELS),
                           ("association", ("jcbb", "nn"))):
            if getattr(self, k) not in allowed:
                raise CalibkitError(f"slam {k} = {getattr(self, k)!r}: expected one of {', '.join(allowed)}")
        for k in ("ts_s", "wheelbase_m", "sigma_v_mps", "sigma_steer_rad", "gate", "new_gate"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise CalibkitError(f"slam {k} = {v!r}: must be a finite number > 0")
        if self.new_gate < self.gate:
            raise CalibkitError(f"slam new_gate = {self.new_gate:g} must be >= gate = {self.gate:g}")
        if self.confirm_after < 1 or self.drop_after < 1:
            raise CalibkitError("slam confirm_after and drop_after must be >= 1 photo")

    @property
    def Qu(self) -> np.ndarray:
        return np.diag([self.sigma_v_mps ** 2, self.sigma_steer_rad ** 2])

    @property
    def Qx(self):
        return None if self.pose_sigma is None else np.diag(np.square(np.asarray(self.pose_sigma, float)))


@dataclass
class Tentative:
    """A landmark not yet confirmed: id, xy (2,) world m, cov (2, 2), first_photo, last_photo
    (the last photo that saw it), supports (compatible re-observations so far)."""
    id: int
    xy: np.ndarray
    cov: np.ndarray
    first_photo: int
    last_photo: int
    supports: int = 0


@dataclass
class UpdateReport:
    """associations: [(measurement index, landmark id)] with confirmed landmarks;
    supported: [(measurement index, tentative id)] re-observations of tentatives; nis, dof:
    the joint update of both (nan, 0 when nothing was associated); new_tentative:
    [(measurement index, tentative id)]; confirmed: ids of tentatives confirmed now (a
    confirmed landmark keeps its id); rejected: ids of tentatives dropped now."""
    photo: int
    associations: list = field(default_factory=list)
    nis: float = float("nan")
    dof: int = 0
    new_tentative: list = field(default_factory=list)
    supported: list = field(default_factory=list)
    confirmed: list = field(default_factory=list)
    rejected: list = field(default_factory=list)
    ambiguous: list = field(default_factory=list)


class Slam:
    """Slam(config, pose0 (3,) world (x_m, y_m, heading_rad), P0 (3, 3)); .predict(u (2,), dt_s=None);
    .update([(xy_m (2,) robot frame, cov_m2 (2, 2)), ...]) -> UpdateReport."""

    def __init__(self, config: SlamConfig, pose0, P0):
        self.config = config
        self._f = FILTERS[config.filter]
        self.x = np.asarray(pose0, float).reshape(3).copy()
        self.P = np.asarray(P0, float).reshape(3, 3).copy()
        if not np.all(np.isfinite(self.x)) or not np.all(np.isfinite(self.P)):
            raise CalibkitError("slam: initial pose and covariance must be finite")
        self.slot_ids = []   # landmark id per state slot (confirmed and tentative)
        self._tent = {}      # id -> Tentative (xy/cov there are stale; read them from the state)
        self._next_id = 0
        self.step = 0
        self.photo = 0
        self.log = []
        self._log(float("nan"), 0)

    # ---- views ----
    @property
    def pose(self):
        return self.x[:3].copy()

    @property
    def pose_cov(self):
        return self.P[:3, :3].copy()

    def _slots(self, confirmed):
        return [s for s, i in enumerate(self.slot_ids) if (i not in self._tent) == confirmed]

    def _block(self, slots):
        c = ekf.landmark_cols(slots)[3:]
        return self.x[c].reshape(-1, 2), self.P[np.ix_(c, c)]

    @property
    def ids(self):
        """Confirmed landmark ids in state order."""
        return [self.slot_ids[s] for s in self._slots(True)]

    @property
    def landmarks(self):
        """Confirmed landmarks: {'ids' (L,), 'xy' (L, 2) world m, 'cov' (L, 2, 2) m^2}."""
        sl = self._slots(True)
        xy, P = self._block(sl)
        cov = np.array([P[2 * a:2 * a + 2, 2 * a:2 * a + 2] for a in range(len(sl))]).reshape(-1, 2, 2)
        return {"ids": [self.slot_ids[s] for s in sl], "xy": xy.copy(), "cov": cov}

    @property
    def tentative(self):
        """Tentative landmarks (copies, with xy and cov from the state)."""
        out = []
        for s in self._slots(False):
            t = self._tent[self.slot_ids[s]]
            xy, P = self._block([s])
            out.append(Tentative(t.id, xy[0].copy(), P.copy(), t.first_photo, t.last_photo, t.supports))
        return out

    def map_det(self):
        """det of the confirmed landmarks' covariance block (nan without any)."""
        sl = self._slots(True)
        return float(np.linalg.det(self._block(sl)[1])) if sl else float("nan")

    def _log(self, nis, dof):
        self.log.append({"step": self.step, "pose": self.pose, "pose_cov": self.pose_cov, "map_det": self.map_det(),
                         "n_landmarks": len(self._slots(True)), "nis": nis, "dof": dof})

    # ---- the loop ----
    def predict(self, u, dt_s=None):
        """One motion step with the controls u (2,) over dt_s seconds (None: config.ts_s)."""
        c = self.config
        geom = c.wheelbase_m if c.motion == "tricycle" else 0.0
        dt = c.ts_s if dt_s is None else float(dt_s)
        if not (math.isfinite(dt) and dt > 0):
            raise CalibkitError(f"slam predict: dt_s = {dt_s!r} must be a finite number > 0")
        self.x, self.P = self._f.predict(self.x, self.P, np.asarray(u, float), c.Qu, c.motion, dt, geom, c.Qx)
        self.step += 1
        self._log(float("nan"), 0)

    def _measurement(self, xy, cov):
        xy, cov = np.asarray(xy, float).reshape(2), np.asarray(cov, float).reshape(2, 2)
        if not (np.all(np.isfinite(xy)) and np.all(np.isfinite(cov))):
            raise CalibkitError("slam: a ceilmark measurement with a non-finite position or covariance")
        if self.config.observation == "range_bearing":
            return observe.point_to_range_bearing(xy, cov)
        return xy, cov

    def update(self, observations) -> UpdateReport:
        c = self.config
        self.photo += 1
        rep = UpdateReport(photo=self.photo)
        meas = [self._measurement(xy, cov) for xy, cov in observations]
        m = len(meas)
        pairing = -np.ones(m, int)
        d2 = np.full((m, 0), np.inf)
        if m and self.slot_ids:
            z = np.array([a for a, _ in meas])
            R = np.array([b for _, b in meas])
            nu, M, d2 = association.innovations(self.x, self.P, z, R, c.observation)
            pairing = (association.jcbb(nu, M, R, d2, c.gate) if c.association == "jcbb"
                       else association.nearest_neighbour(d2, c.gate))
            ii = np.nonzero(pairing >= 0)[0]
            if len(ii):
                self.x, self.P, rep.nis, rep.dof = self._f.update(self.x, self.P, z[ii], R[ii], pairing[ii],
                                                                  c.observation)
                for i in ii:
                    lid = self.slot_ids[pairing[i]]
                    t = self._tent.get(lid)
                    if t is None:
                        rep.associations.append((int(i), lid))
                        continue
                    rep.supported.append((int(i), lid))
                    t.supports += 1
                    t.last_photo = self.photo
                    if t.supports >= c.confirm_after:
                        del self._tent[lid]
                        rep.confirmed.append(lid)
        for i in np.nonzero(pairing < 0)[0]:
            if d2.shape[1] and d2[i].min() <= c.new_gate:
                rep.ambiguous.append(int(i))
                continue
            z, R = meas[i]
            self.x, self.P = self._f.augment(self.x, self.P, z, R, c.observation)
            t = Tentative(self._next_id, None, None, self.photo, self.photo)
            self._next_id += 1
            self._tent[t.id] = t
            self.slot_ids.append(t.id)
            rep.new_tentative.append((int(i), t.id))
        drop = [s for s in self._slots(False) if self.photo - self._tent[self.slot_ids[s]].last_photo >= c.drop_after]
        if drop:
            keep = np.setdiff1d(np.arange(len(self.x)), ekf.landmark_cols(drop)[3:])
            self.x, self.P = self.x[keep], self.P[np.ix_(keep, keep)]
            for s in drop:
                rep.rejected.append(self._tent.pop(self.slot_ids[s]).id)
            self.slot_ids = [i for s, i in enumerate(self.slot_ids) if s not in set(drop)]
        e = self.log[-1]
        e.update(pose=self.pose, pose_cov=self.pose_cov, map_det=self.map_det(), n_landmarks=len(self._slots(True)),
                 nis=rep.nis, dof=rep.dof)
        return rep

    def log_arrays(self):
        """The per-step log as arrays: step (N,), pose (N, 3), pose_cov (N, 3, 3), map_det (N,),
        n_landmarks (N,), nis (N,) (nan where no update), dof (N,)."""
        return {k: np.array([e[k] for e in self.log]) for k in self.log[0]}
