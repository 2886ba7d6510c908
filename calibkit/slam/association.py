"""Data association for ceilmarks: individual compatibility, nearest neighbour, joint
compatibility branch and bound (JCBB, Neira & Tardos 2001), and the gate for tentative
landmarks. Pure functions on numpy arrays.

Inputs are the linearised innovation statistics of every measurement against every
confirmed landmark (:func:`innovations`): nu (m, L, 2) wrapped innovations, M (2L, 2L) =
H P H^T over all landmarks (the pose term makes landmarks' predictions correlated, which
is what joint compatibility uses), R (m, 2, 2). Both filters gate with these (the UKF's
own S enters only its update and NIS).
"""

import numpy as np
from scipy.stats import chi2

from . import observe
from .ekf import landmark_cols, observation_jacobian

GATE_99_2DOF = float(chi2.ppf(0.99, 2))  # 9.21
GATE_NEW_2DOF = float(chi2.ppf(0.99999, 2))  # 23.0: farther than this from every landmark = a new one


def innovations(x, P, z, R, obs):
    """Innovations of measurements z (m, 2) against all L landmarks of the state:
    (nu (m, L, 2), M (2L, 2L), d2 (m, L) individual squared Mahalanobis distances)."""
    L = (len(x) - 3) // 2
    slots = np.arange(L)
    h, Hc = observation_jacobian(x, slots, obs)
    cols = landmark_cols(slots)
    M = Hc @ P[np.ix_(cols, cols)] @ Hc.T
    nu = observe.residual(np.asarray(z)[:, None, :], h[None], observe.MODELS[obs][2])
    d2 = np.empty((len(z), L))
    for i in range(len(z)):
        for j in range(L):
            S = M[2 * j:2 * j + 2, 2 * j:2 * j + 2] + R[i]
            d2[i, j] = nu[i, j] @ np.linalg.solve(S, nu[i, j])
    return nu, M, d2


def nearest_neighbour(d2, gate=GATE_99_2DOF):
    """Greedy individual-compatibility pairing: (m,) landmark index per measurement or -1;
    the closest pairs (Mahalanobis) first, each landmark used at most once."""
    pairing = -np.ones(d2.shape[0], int)
    used = set()
    for flat in np.argsort(d2, axis=None):
        i, j = np.unravel_index(flat, d2.shape)
        if d2[i, j] > gate:
            break
        if pairing[i] < 0 and j not in used:
            pairing[i] = j
            used.add(j)
    return pairing


def joint_d2(pairing, nu, M, R):
    """Joint squared Mahalanobis distance of a pairing (m,) (-1 = unpaired) and its dof."""
    ii = [i for i, j in enumerate(pairing) if j >= 0]
    if not ii:
        return 0.0, 0
    jj = [pairing[i] for i in ii]
    mc = np.concatenate([[2 * j, 2 * j + 1] for j in jj])
    S = M[np.ix_(mc, mc)].copy()
    for a, i in enumerate(ii):
        S[2 * a:2 * a + 2, 2 * a:2 * a + 2] += R[i]
    v = np.concatenate([nu[i, j] for i, j in zip(ii, jj)])
    return float(v @ np.linalg.solve(S, v)), 2 * len(ii)


def jcbb(nu, M, R, d2, gate=GATE_99_2DOF):
    """Joint compatibility branch and bound: the pairing (m,) (landmark index or -1) with
    the most pairs whose joint innovation passes chi2.ppf(p, 2k), p = chi2.cdf(gate, 2)
    (0.99), ties broken by the smallest joint distance; each landmark used at most once.

    Candidates are the pairs with d2 <= chi2.ppf(p, 2m): a pair's own distance never
    exceeds the joint distance of a pairing holding it, so this prunes nothing jointly
    compatible. (Pruning at the 2-dof gate would: a common heading error of 3.5 sigma
    puts every measurement outside 9.21 while the joint test of all of them passes.)"""
    m = d2.shape[0]
    prob = float(chi2.cdf(gate, 2))
    pre = float(chi2.ppf(prob, 2 * m))
    cands = [[j for j in np.argsort(d2[i]) if d2[i, j] <= pre] for i in range(m)]
    best = {"n": 0, "d2": np.inf, "pairing": -np.ones(m, int)}

    def rec(i, pairing, n):
        if i == m:
            dd = joint_d2(pairing, nu, M, R)[0]
            if n > best["n"] or (n == best["n"] and dd < best["d2"]):
                best.update(n=n, d2=dd, pairing=np.array(pairing))
            return
        for j in cands[i]:
            if j in pairing:
                continue
            pairing[i] = j
            dd, dof = joint_d2(pairing, nu, M, R)
            if dd <= chi2.ppf(prob, dof):
                rec(i + 1, pairing, n + 1)
            pairing[i] = -1
        if n + (m - i - 1) >= best["n"]:  # the branch that leaves measurement i unpaired can still tie
            rec(i + 1, pairing, n)

    rec(0, [-1] * m, 0)
    return best["pairing"]
