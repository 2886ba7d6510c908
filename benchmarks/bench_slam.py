"""SLAM benchmark: time of one predict and one observation update against the map size
(4, 40, 400 landmarks), EKF and UKF, against a peer in the same run (a plain-numpy dense
EKF update with the hand-written range-bearing Jacobian, H P H^T over all n columns);
then the default experiment (15 runs x 2 filters x 4 cases), its table and its time.

Run: .venv/bin/python benchmarks/bench_slam.py [--quick]
"""

import math
import sys
import time

import numpy as np

from calibkit.slam import ekf, experiment, observe, ukf

USABLE_MS = 100.0  # an update slower than this is no longer usable at a photo every ~2 s with other work


def state_with(L, rng):
    x = np.concatenate([[2.0, 5.0, 0.3], rng.uniform([0, 0], [4, 10], (L, 2)).ravel()])
    A = rng.standard_normal((len(x), len(x))) * 0.01
    P = A @ A.T + np.eye(len(x)) * 1e-4
    return x, P


def dense_update_numpy(x, P, z, R, slot):
    """The peer: a textbook dense EKF update, hand-written Jacobian, H (2, n) over all columns."""
    n = len(x)
    lx, ly = x[3 + 2 * slot], x[4 + 2 * slot]
    dx, dy = lx - x[0], ly - x[1]
    q = dx * dx + dy * dy
    r = math.sqrt(q)
    H = np.zeros((2, n))
    H[0, [0, 1, 3 + 2 * slot, 4 + 2 * slot]] = [-dx / r, -dy / r, dx / r, dy / r]
    H[1, [0, 1, 2, 3 + 2 * slot, 4 + 2 * slot]] = [dy / q, -dx / q, -1.0, -dy / q, dx / q]
    zh = np.array([r, math.atan2(dy, dx) - x[2]])
    nu = z - zh
    nu[1] = (nu[1] + math.pi) % (2 * math.pi) - math.pi
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    return x + K @ nu, (np.eye(n) - K @ H) @ P


def timeit(fn, reps):
    fn()  # compile / warm
    t = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t) / reps * 1e3


def bench_sizes(sizes=(4, 40, 400)):
    rng = np.random.default_rng(0)
    R = np.diag([0.02 ** 2, 0.005 ** 2])
    Qu = np.diag([0.03 ** 2, math.radians(10) ** 2])
    print(f"{'landmarks':>9} {'n':>5} | {'EKF pred ms':>11} {'EKF upd ms':>10} {'UKF pred ms':>11} {'UKF upd ms':>10} "
          f"| {'dense numpy ms':>14} {'dense/EKF':>9}")
    rows = []
    for L in sizes:
        x, P = state_with(L, rng)
        z = np.asarray(observe.range_bearing(x[:3], x[3:5])) + [0.01, 0.002]
        reps = 200 if L < 100 else 10
        e_p = timeit(lambda: ekf.predict(x, P, [0.3, 0.26], Qu, "tricycle", 0.2093, 0.4), reps)
        e_u = timeit(lambda: ekf.update(x, P, z[None], R[None], [0], "range_bearing"), reps)
        u_p = timeit(lambda: ukf.predict(x, P, [0.3, 0.26], Qu, "tricycle", 0.2093, 0.4), reps)
        u_u = timeit(lambda: ukf.update(x, P, z[None], R[None], [0], "range_bearing"), reps)
        d_u = timeit(lambda: dense_update_numpy(x, P, z, R, 0), max(3, reps // 4))
        x1, P1, _, _ = ekf.update(x, P, z[None], R[None], [0], "range_bearing")
        x2, P2 = dense_update_numpy(x, P, z, R, 0)
        assert np.allclose(x1, x2, atol=1e-9) and np.allclose(P1, P2, atol=1e-9), "peer disagrees"
        rows.append((L, e_p + e_u, u_p + u_u))
        print(f"{L:>9} {len(x):>5} | {e_p:11.3f} {e_u:10.3f} {u_p:11.3f} {u_u:10.3f} | {d_u:14.3f} {d_u / e_u:9.1f}")
    # where the full-covariance EKF stops being usable: O(n^2) per step from the largest size measured
    L, t, _ = rows[-1]
    n = 3 + 2 * L
    n_lim = n * math.sqrt(USABLE_MS / t)
    print(f"EKF predict+update is O(n^2) (columns touched only); from {t:.1f} ms at n = {n} the {USABLE_MS:.0f} ms "
          f"budget is reached near n ~ {n_lim:.0f} (~{(n_lim - 3) / 2:.0f} landmarks); the dense textbook update "
          f"is O(n^3) and reaches it far earlier.")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    bench_sizes()
    runs = 3 if "--quick" in argv else 15
    t = time.perf_counter()
    cases, settings = experiment.run_experiment(runs=runs, progress=False)
    settings["elapsed_s"] = time.perf_counter() - t
    print()
    print(experiment.format_table(cases, settings))
    print(f"default experiment ({runs} runs x 2 filters x 4 cases): {settings['elapsed_s']:.1f} s")


if __name__ == "__main__":
    main()
