"""SLAM core: Jacobians, filters, angle wrapping, augmentation, association, tentative landmarks."""

import math

import numpy as np
import pytest

from calibkit.errors import CalibkitError
from calibkit.slam import association, ekf, observe, ukf
from calibkit.slam.filter import Slam, SlamConfig
from calibkit.slam.motion import wrap

TS, B = 0.2093, 0.4


def central_diff(f, x, h=1e-6):
    x = np.asarray(x, float)
    cols = []
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * h))
    return np.stack(cols, axis=-1)


# central differences with h = 1e-6 on O(1) functions: truncation ~h^2 = 1e-12, rounding ~1e-16/h = 1e-10
JAC_ATOL = 1e-7


@pytest.mark.parametrize("motion", ["tricycle", "diff_drive"])
def test_motion_jacobians_match_central_differences(motion):
    from calibkit.slam.motion import MODELS
    p, u = np.array([1.0, 2.0, 0.7]), np.array([0.3, 0.25])
    geom = B if motion == "tricycle" else 0.0
    f, F, G = (np.asarray(a) for a in ekf.motion_jacobians(motion)(p, u, TS, geom))
    np.testing.assert_allclose(F, central_diff(lambda q: MODELS[motion](q, u, TS, geom), p), atol=JAC_ATOL)
    np.testing.assert_allclose(G, central_diff(lambda v: MODELS[motion](p, v, TS, geom), u), atol=JAC_ATOL)


@pytest.mark.parametrize("obs", ["range_bearing", "point"])
def test_observation_jacobians_match_central_differences(obs):
    h, g, _ = observe.MODELS[obs]
    p, lm = np.array([1.0, 2.0, 0.7]), np.array([4.0, -1.0])
    zh, Hp, Hl = (np.asarray(a)[0] for a in observe.jacobians(obs)(p, lm[None]))
    np.testing.assert_allclose(Hp, central_diff(lambda q: h(q, lm), p), atol=JAC_ATOL)
    np.testing.assert_allclose(Hl, central_diff(lambda q: h(p, q), lm), atol=JAC_ATOL)
    l2, Gp, Gz = (np.asarray(a) for a in observe.inverse_jacobians(obs)(p, zh))
    np.testing.assert_allclose(l2, lm, atol=1e-12)  # the inverse inverts
    np.testing.assert_allclose(Gp, central_diff(lambda q: g(q, zh), p), atol=JAC_ATOL)
    np.testing.assert_allclose(Gz, central_diff(lambda q: g(p, q), zh), atol=JAC_ATOL)


def test_point_to_range_bearing_propagates_covariance():
    xy, cov = np.array([2.0, 1.0]), np.array([[0.01, 0.002], [0.002, 0.02]])
    z, R = observe.point_to_range_bearing(xy, cov)
    np.testing.assert_allclose(z, [math.hypot(2, 1), math.atan2(1, 2)])
    J = central_diff(lambda q: np.array([np.hypot(q[0], q[1]), np.arctan2(q[1], q[0])]), xy)
    np.testing.assert_allclose(R, J @ cov @ J.T, rtol=1e-6)


def _state_with_landmarks(filt, obs, sigma_h):
    x = np.array([1.0, 2.0, 0.3])
    P = np.diag([0.02 ** 2, 0.02 ** 2, sigma_h ** 2])
    R = np.diag([0.01 ** 2, 0.01 ** 2]) if obs == "point" else np.diag([0.01 ** 2, 0.002 ** 2])
    for lm in ([4.0, 3.0], [0.0, 6.0]):
        z = np.asarray(observe.MODELS[obs][0](x, np.array(lm)))
        x, P = filt.augment(x, P, z, R, obs)
    return x, P, R


def test_ekf_and_ukf_agree_when_nearly_linear():
    # heading sigma 1e-3 rad and 2 cm: second-order terms are ~1e-6 of the first-order ones
    out = []
    for filt in (ekf, ukf):
        x, P, R = _state_with_landmarks(filt, "point", 1e-3)
        x, P = filt.predict(x, P, [0.3, 0.2], np.diag([1e-4 ** 2, 1e-4 ** 2]), "tricycle", TS, B)
        z = np.array([[3.0, 0.8], [-1.5, 4.2]])
        x, P, nis, dof = filt.update(x, P, z, np.array([R, R]), [0, 1], "point")
        out.append((x, P, nis))
    (xe, Pe, ne), (xu, Pu, nu) = out
    np.testing.assert_allclose(xu, xe, atol=1e-5)
    np.testing.assert_allclose(Pu, Pe, rtol=1e-3, atol=1e-10)
    assert nu == pytest.approx(ne, rel=1e-3)


@pytest.mark.parametrize("filt", [ekf, ukf])
def test_bearing_innovation_wraps_across_pi(filt):
    # the robot faces +x; the landmark is behind it just below the -x axis: predicted bearing
    # ~ +pi - 0.005, measured -pi + 0.005: the innovation is 0.01 rad, not -2 pi + 0.01
    x = np.array([0.0, 0.0, 0.0])
    P = np.diag([1e-4, 1e-4, 1e-4])
    R = np.diag([0.01 ** 2, 0.01 ** 2])
    lm = np.array([-5.0, 5.0 * math.tan(0.005)])
    x, P = filt.augment(x, P, np.asarray(observe.range_bearing(x, lm)), R, "range_bearing")
    z = np.array([[5.0 / math.cos(0.005), -math.pi + 0.005]])
    x2, P2, nis, dof = filt.update(x, P, z, R[None], [0], "range_bearing")
    assert dof == 2
    assert nis < 2.0  # 0.01 rad against a bearing sigma of ~0.014 rad; unwrapped it would be ~1e5
    assert np.all(np.abs(x2 - x) < 0.05)


def test_ukf_mean_of_heading_across_pi_is_circular():
    x = np.array([0.0, 0.0, math.pi - 0.01])
    P = np.diag([1e-4, 1e-4, 0.1 ** 2])
    x2, P2 = ukf.predict(x, P, [0.0, 0.0], np.diag([1e-6, 1e-6]), "tricycle", TS, B)
    assert abs(float(wrap(x2[2] - (math.pi - 0.01)))) < 1e-3  # an arithmetic mean would give ~0
    assert P2[2, 2] == pytest.approx(0.1 ** 2, rel=0.05)  # not ~pi^2


@pytest.mark.parametrize("filt", [ekf, ukf])
def test_augmentation_cross_covariance_and_positive_definite(filt):
    x, P, R = _state_with_landmarks(filt, "range_bearing", 0.05)
    assert x.shape == (7,) and P.shape == (7, 7)
    assert np.abs(P[3:5, :3]).max() > 1e-4  # the landmark inherits the pose's uncertainty
    assert np.abs(P[5:7, 3:5]).max() > 1e-5  # and so two landmarks seen from one pose are correlated
    np.testing.assert_allclose(P, P.T, atol=1e-15)
    assert np.linalg.eigvalsh(P).min() > 0


def test_jcbb_finds_the_pairing_nearest_neighbour_gets_wrong():
    # two landmarks 0.4 m apart; the robot is 0.4 m off in y with sigma_y = 0.3 m: each measurement
    # is individually nearest to the wrong landmark, but only the right pairing is JOINTLY a common shift
    x = np.array([0.0, 0.0, 0.0, 3.0, 0.0, 3.0, 0.4])
    P = np.diag([1e-6, 0.3 ** 2, 1e-8, 1e-6, 1e-6, 1e-6, 1e-6])
    R = np.array([np.eye(2) * 0.01 ** 2] * 2)
    z = np.array([[3.0, 0.4], [3.0, 0.8]])  # truth: measurement 0 is landmark 0, 1 is landmark 1
    nu, M, d2 = association.innovations(x, P, z, R, "point")
    assert np.all(d2 <= association.GATE_99_2DOF)  # every pair is individually compatible
    assert list(association.nearest_neighbour(d2)) == [1, 0]
    assert list(association.jcbb(nu, M, R, d2)) == [0, 1]


def _photo(pose, lms, sigma=0.01):
    return [(np.asarray(observe.point(pose, np.asarray(l, float))), np.eye(2) * sigma ** 2) for l in lms]


LMS = [[0.0, 0.0], [4.0, 0.0], [4.0, 10.0], [0.0, 10.0]]


@pytest.mark.parametrize("kind", ["ekf", "ukf"])
def test_false_ceilmark_seen_once_is_rejected_and_changes_nothing(kind):
    cfg = SlamConfig(filter=kind, sigma_v_mps=0.01, sigma_steer_rad=0.02)
    pose0 = np.array([3.49, 5.0, math.pi / 2])
    runs = []
    for with_false in (False, True):
        s = Slam(cfg, pose0, np.eye(3) * 1e-8)
        reports = []
        for k in range(80):
            if k % 10 == 0:
                lms = LMS + ([[0.7, 0.7]] if with_false and k == 40 else [])
                reports.append(s.update(_photo(s.pose, lms)))
            s.predict([0.3, math.radians(15)])
        runs.append((s, reports))
    (s0, _), (s1, reps) = runs
    assert s1.landmarks["ids"] == s0.landmarks["ids"] and len(s1.landmarks["ids"]) == 4
    new = [t for r in reps for i, t in r.new_tentative if r.photo == 5]
    assert len(new) == 1 and new[0] in [t for r in reps for t in r.rejected]
    assert not s1.tentative
    # augment-then-marginalise of an unobserved landmark is exact: the filters are identical
    np.testing.assert_allclose(s1.x, s0.x, atol=1e-12)
    np.testing.assert_allclose(s1.P, s0.P, atol=1e-14)


def test_landmarks_are_confirmed_after_two_reobservations():
    s = Slam(SlamConfig(sigma_v_mps=0.01, sigma_steer_rad=0.02), [3.49, 5.0, math.pi / 2], np.eye(3) * 1e-8)
    r1 = s.update(_photo(s.pose, LMS))
    assert len(r1.new_tentative) == 4 and not s.landmarks["ids"] and len(s.tentative) == 4
    s.predict([0.3, 0.26])
    r2 = s.update(_photo(s.pose, LMS))
    assert len(r2.supported) == 4 and not r2.confirmed and math.isfinite(r2.nis) and r2.dof == 8
    s.predict([0.3, 0.26])
    r3 = s.update(_photo(s.pose, LMS))
    assert sorted(r3.confirmed) == [0, 1, 2, 3] and len(s.landmarks["ids"]) == 4 and not s.tentative


def test_map_determinant_does_not_increase_once_all_landmarks_are_in():
    rng = np.random.default_rng(3)
    s = Slam(SlamConfig(), [3.49, 5.0, math.pi / 2], np.eye(3) * 1e-8)
    for k in range(100):
        if k % 10 == 0:
            obs = [(xy + rng.normal(0, 0.03, 2), np.eye(2) * 0.03 ** 2) for xy, _ in _photo(s.pose, LMS)]
            s.update(obs)
        s.predict([0.3, math.radians(15)])
    log = s.log_arrays()
    full = np.nonzero(log["n_landmarks"] == 4)[0]
    assert len(full) > 50
    d = log["map_det"][full]
    assert np.all(d > 0)
    assert np.all(np.diff(d) <= 1e-9 * d[:-1])  # predict leaves the map block alone; updates shrink it
    assert d[-1] < 0.9 * d[0]


def test_config_is_validated():
    with pytest.raises(CalibkitError, match="filter"):
        SlamConfig(filter="pf")
    with pytest.raises(CalibkitError, match="sigma_v_mps"):
        SlamConfig(sigma_v_mps=-1)
