"""Core benchmarks, each beside a peer measured in the same run (ratio = calibkit / peer).

1. calibrate time on ../shared/sessions/ocam-fisheye1 with cached corners, cold
   (first solve in the process: jax loads or compiles its programs) and warm,
   against mrcal's LENSMODEL_OPENCV8 fit on the same corners; then the solve's stages
   beside the code they replaced (CPU seconds, best of 5): the centre search (grid +
   vectorised pattern search) against the grid + Nelder-Mead search on the same cost,
   one centre at a time; lens.ocam_np.exact_rho (bracketed Newton) against the bisection
   (ocam_np._bisect_rho) on a solve's 720 corners and on make_model's 20001-point grid;
   and make_model;
2. world2cam (fast and exact) and cam2world throughput on 1M points against
   OpenCV's cv2.fisheye.projectPoints / undistortPoints on the same points.

Run: .venv/bin/python benchmarks/bench_core.py  (or `make bench`)
"""

import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SESSION = ROOT.parent / "shared" / "sessions" / "ocam-fisheye1"


def best_of(f, n=5):
    times = []
    for _ in range(n):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return min(times), statistics.median(times)


def bench_calibrate():
    import calibkit
    from calibkit.calibration.session import usable_views
    from calibkit.crosscheck import fit_mrcal
    s = calibkit.read_session(SESSION)
    calibkit.detect_session(s, progress=False)  # fill the corner cache
    t = time.perf_counter()
    res = calibkit.detect_session(s, progress=False)
    t_cache = time.perf_counter() - t
    q, names, _, size = usable_views(res, s.board)
    t = time.perf_counter()
    cal = calibkit.solve(q, names, s.board, size)
    cold = time.perf_counter() - t
    warm_best, warm_med = best_of(lambda: calibkit.solve(q, names, s.board, size), 3)
    st = cal.stats()
    a0 = float(cal.model.params[0])
    mr = [fit_mrcal(q, s.board, size, focal_px=a0, seed=k) for k in range(3)]
    mr_best = min(r["seconds"] for r in mr)
    print(f"corners from cache: {t_cache * 1000:.0f} ms for {len(res)} images")
    print(f"calibkit ocam4 calibrate: cold {cold:.2f} s, warm best {warm_best:.2f} s (median {warm_med:.2f});"
          f" RMS {st['rms_px']:.3f} px, {st['outliers']} outliers, {len(cal.images)} images")
    print(f"mrcal LENSMODEL_OPENCV8 (seeded from calibkit's a0): best {mr_best:.2f} s of 3 seeds;"
          f" RMS {min(r['rms_px'] for r in mr):.3f} px (Euclidean, same definition)")
    print(f"ratio calibkit warm / mrcal = {warm_best / mr_best:.2f}; calibkit cold / mrcal = {cold / mr_best:.2f}")
    bench_stages(q, s.board, size, cal)


def cpu_best(f, n=5):
    times = []
    for _ in range(n):
        t = time.process_time()
        f()
        times.append(time.process_time() - t)
    return min(times)


def nelder_mead_center(P, q, image_size, order, span=0.2, grid=5):
    """The centre search calibkit used before the pattern search: the same grid, then
    Nelder-Mead (xatol 0.5 px) one centre at a time, on the same cost."""
    from calibkit.calibration.center import _costs, start_grid
    from tests.nelder_mead import nelder_mead
    centers = start_grid(image_size, span, grid)
    cost = _costs(P, q, centers, order)[0]
    best = centers[int(np.argmin(cost))]
    step = 2 * span * np.asarray(image_size, float) / (grid - 1)  # the grid's spacing
    simplex = np.array([best, best + [step[0], 0], best + [0, step[1]]])
    x = nelder_mead(lambda c: _costs(P, q, c[None], order)[0][0], simplex, xatol=0.5, fatol=1e-9, maxiter=200)
    return x, _costs(P, q, x[None], order)[0][0]


def bench_stages(q, board, size, cal):
    from calibkit.boards import board_points
    from calibkit.calibration.center import find_center
    from calibkit.lens import ocam_np
    from calibkit.lens.model import make_model
    P = board_points(board)
    m = cal.model
    t_ps = cpu_best(lambda: find_center(P, q, size, m.order))
    t_nm = cpu_best(lambda: nelder_mead_center(P, q, size, m.order))
    (x_ps, _, c_ps), (x_nm, c_nm) = find_center(P, q, size, m.order), nelder_mead_center(P, q, size, m.order)
    print(f"centre search: pattern search {t_ps * 1000:.0f} ms CPU, Nelder-Mead {t_nm * 1000:.0f} ms CPU, ratio "
          f"{t_ps / t_nm:.2f}; centres ({x_ps[0]:.2f}, {x_ps[1]:.2f}) vs ({x_nm[0]:.2f}, {x_nm[1]:.2f}) px,"
          f" cost {c_ps * 1e3:.4f} vs {c_nm * 1e3:.4f} mrad")
    th = np.linspace(0.0, m.theta_max, 20001)
    th_c = np.random.default_rng(0).uniform(0.0, m.theta_max, q.shape[0] * q.shape[1])
    for label, t in (("a solve's corners", th_c), ("make_model's grid", th)):
        t_new = cpu_best(lambda: ocam_np.exact_rho(m.params, m.order, t, m.rho_max))
        t_old = cpu_best(lambda: ocam_np._bisect_rho(m.params, m.order, t, m.rho_max))
        diff = np.max(np.abs(ocam_np.exact_rho(m.params, m.order, t, m.rho_max)
                             - ocam_np._bisect_rho(m.params, m.order, t, m.rho_max)))
        print(f"exact_rho on {label} ({t.size}): Newton {t_new * 1000:.2f} ms CPU, bisection {t_old * 1000:.2f} ms,"
              f" ratio {t_new / t_old:.2f}; largest difference {diff:.1e} px")
    t_mm = cpu_best(lambda: make_model(m.lensmodel, m.params, m.image_size))
    print(f"make_model (valid region, fast inverse and its error): {t_mm * 1000:.1f} ms CPU")


def bench_projection(n=1_000_000):
    import cv2
    from calibkit.lens import load_model
    from calibkit.synth import default_true_model
    m = default_true_model()
    rng = np.random.default_rng(0)
    # directions within 85 degrees: both models can represent them
    th = np.arccos(rng.uniform(np.cos(np.radians(85)), 1.0, n))
    ph = rng.uniform(0, 2 * np.pi, n)
    p = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], 1)
    px = m.world2cam(p)
    K = np.array([[m.params[0], 0, m.center[0]], [0, m.params[0], m.center[1]], [0, 0, 1.0]])
    D = np.array([0.01, -0.002, 0.0005, -0.0001])
    z = np.zeros((3, 1))
    p_cv = p.reshape(1, -1, 3)
    px_cv = px.reshape(1, -1, 2)
    rows = [
        ("world2cam fast", lambda: m.world2cam(p)),
        ("world2cam exact", lambda: m.world2cam(p, exact=True)),
        ("cam2world", lambda: m.cam2world(px)),
        ("cv2.fisheye.projectPoints", lambda: cv2.fisheye.projectPoints(p_cv, z, z, K, D)),
        ("cv2.fisheye.undistortPoints", lambda: cv2.fisheye.undistortPoints(px_cv, K, D)),
    ]
    t = {}
    for name, f in rows:
        f()  # compile / warm up
        t[name] = best_of(f, 5)[0]
        print(f"{name:28s} {n / t[name] / 1e6:7.1f} M points/s  ({t[name] * 1000:.0f} ms for {n:,})")
    print(f"ratio world2cam fast / cv2.fisheye.projectPoints time = "
          f"{t['world2cam fast'] / t['cv2.fisheye.projectPoints']:.2f}")
    print(f"ratio cam2world / cv2.fisheye.undistortPoints time = "
          f"{t['cam2world'] / t['cv2.fisheye.undistortPoints']:.2f}")


if __name__ == "__main__":
    import os
    print(f"machine: {os.cpu_count()} cores; numbers are wall-clock seconds")
    if SESSION.is_dir():
        bench_calibrate()
    else:
        print(f"{SESSION} not found: calibrate benchmark skipped")
    bench_projection()
