"""Ceiling corners on rendered rooms (calibkit.ceiling.corners.find_ceiling).

Seeded rooms from calibkit.synth.room.random_scene, rendered through the 170-degree upward
fisheye as calibkit.synth.room.render_room_set does (3-6 m x 4-10 m, ceiling 2.2-3.2 m above
the camera, any position and yaw, 1-4 lamps, door frames mostly up to the ceiling,
furniture along the walls hiding parts of the edges, a bright window in every fourth, red
glints in every third, exposure 0.75-1.3, noise 1-2.5 grey levels, vignetting 0.2-0.45),
then a harder set (wall-hung cabinets flush with the ceiling along 30-60% of a wall,
windows up to the ceiling on two walls, small and large rooms, exposures 0.5-1.6).

Prints, per set: corners found of those in view, wrong corners (farther from every true
corner than 4 of their own sigmas, and farther than 5 cm), the corner error (cm, mean and
worst) and its ratio to the reported sigma, the room's width and length error (cm) where
all four walls are seen, and the time per image against the 2017 thesis's MATLAB's 2.2 s (at 640x480 and
in a batch at 1280x720, wall and CPU). Then the error
budget on the default set: the line fit alone (the true height and lens), the height
measured by the laser (calibkit.laser.find; its part of a corner's error is
|xy| / H * dH), and the lens model from a calibration (calibkit.solve on noisy corner
observations of the same lens). Last, the robustness cases of `calibkit ceiling` with their
exit codes.

    .venv/bin/python benchmarks/bench_ceiling.py [--n 40] [--stress 24] [--seed 0] [--n720 12]

--speed prints only the speed at 1280x720 against the goal (<= 50 ms per extra photo in a
batch), on ../shared/rooms/laser-b's 14 photos and on 12 own renders: find_ceiling warm and
in-process (median per photo, min-max over --runs passes), then `calibkit ceiling DIR --model M
--height H` in a new process (2 workers, --pool auto: forked processes) on the photos copied
under new names to N and 2N (--batch, default 28), the runs interleaved: the steady cost of one
more photo is (wall(2N) - wall(N)) / N, min-max over the runs (start-up does not enter it).

    .venv/bin/python benchmarks/bench_ceiling.py --speed [--runs 3] [--batch 28]
"""

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as calibkit's CLI runs (calibkit/cli.py), before numpy loads

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calibkit.boards import Board  # noqa: E402
from calibkit.calibration.pipeline import solve  # noqa: E402
from calibkit.ceiling.corners import ceiling_from_files, find_ceiling  # noqa: E402
from calibkit.errors import CalibkitError  # noqa: E402
from calibkit.lens.files import save_model  # noqa: E402
from calibkit.synth import noisy_corners  # noqa: E402
from calibkit.synth.room import (Box, CameraPose, Lamp, Room, Window, random_scene, render_room,  # noqa: E402
                                 upward_fisheye_model)

THESIS_CORNER_DIM_CM = 8.0  # the 2017 thesis's implementation: its mean room-dimension error
THESIS_SECONDS = 2.2        # and its time per image
K = 4.0


def default_scene(seed, k):
    rng = np.random.default_rng([seed, k])
    room, pose, glints = random_scene(rng, bright_window=k % 4 == 2, glints=k % 3 == 1)
    return room, pose, glints, rng, dict(exposure=float(rng.uniform(0.75, 1.3)),
                                         noise_sigma=float(rng.uniform(1.0, 2.5)),
                                         vignetting=float(rng.uniform(0.2, 0.45)))


def stress_scene(seed, k):
    import dataclasses
    rng = np.random.default_rng([seed, 1000 + k])
    mode = k % 5
    kw = {1: dict(size_w=(2.0, 3.0), size_l=(2.5, 4.0)), 2: dict(size_w=(6.0, 9.0), size_l=(8.0, 14.0))}.get(mode, {})
    room, pose, glints = random_scene(rng, bright_window=mode == 3, glints=mode == 4, **kw)
    W, L, H = room.width_m, room.length_m, room.height_m
    if mode == 0:  # cabinets flush with (or just under) the ceiling along much of a wall
        furn = list(room.furniture)
        for _ in range(2):
            wall = ["x0", "x1", "y0", "y1"][int(rng.integers(4))]
            wl = L if wall in ("x0", "x1") else W
            ln = float(rng.uniform(0.3, 0.6)) * wl
            c = float(rng.uniform(0.2 + ln / 2, wl - 0.2 - ln / 2))
            dep = float(rng.uniform(0.3, 0.6))
            a, b = c - ln / 2, c + ln / 2
            box = {"x0": (0.0, a, dep, b), "x1": (W - dep, a, W, b),
                   "y0": (a, 0.0, b, dep), "y1": (a, L - dep, b, L)}[wall]
            bx = Box(*box, H - 0.7, H - float(rng.choice([0.0, 0.0, 0.05, 0.15])), (0.3, 0.32, 0.34))
            if not (bx.x0_m - 0.3 < pose.x_m < bx.x1_m + 0.3 and bx.y0_m - 0.3 < pose.y_m < bx.y1_m + 0.3):
                furn.append(bx)
        room = dataclasses.replace(room, furniture=tuple(furn))
    if mode == 3:  # windows up to the ceiling on two walls
        wins = list(room.windows)
        for wall in ("x0", "y1"):
            wl = L if wall in ("x0", "x1") else W
            ww = float(rng.uniform(1.0, min(2.2, wl - 0.6)))
            wins.append(Window(wall, float(rng.uniform(0.3 + ww / 2, wl - 0.3 - ww / 2)), ww, 0.9, None,
                               float(rng.uniform(3, 6))))
        room = dataclasses.replace(room, windows=tuple(wins), frames=())
    exposure = float(rng.choice([0.5, 0.6, 1.45, 1.6])) if mode == 4 else float(rng.uniform(0.75, 1.3))
    return room, pose, glints, rng, dict(exposure=exposure, noise_sigma=float(rng.uniform(1.0, 2.5)),
                                         vignetting=float(rng.uniform(0.2, 0.45)))


def render(model, make, seed, n):
    out = []
    for k in range(n):
        room, pose, glints, rng, kw = make(seed, k)
        img, truth = render_room(model, room, pose, glints=glints, rng=rng, **kw)
        out.append((img, truth))
    return out


def evaluate(model, scenes, heights=None, sigmas=None):
    """Per-set statistics of find_ceiling against the truth."""
    rows = dict(found=0, visible=0, observed=0, corners=0, wrong=0, gross=0, err=[], z=[], dims=[], t=[], cpu=[],
                xy_over_h=[], per_corner=[])
    for i, (img, truth) in enumerate(scenes):
        H = truth["ceiling_height_m"] if heights is None else heights[i]
        if H is None:
            rows["per_corner"].append(None)
            continue
        sH = 0.0 if sigmas is None else sigmas[i]
        t0, c0 = time.perf_counter(), time.process_time()
        res = find_ceiling(img, model, H, sH)
        rows["t"].append(time.perf_counter() - t0)
        rows["cpu"].append(time.process_time() - c0)
        T = np.array([c["xyz_m"] for c in truth["corners"]])
        vis = [c["visible"] for c in truth["corners"]]
        rows["visible"] += sum(vis)
        pc = {}
        for c in res.corners:
            e = np.linalg.norm(T[:, :2] - np.array(c.xyz_m)[:2], axis=1)
            j = int(np.argmin(e))
            rows["corners"] += 1
            rows["err"].append(e[j])
            rows["z"].append(e[j] / c.sigma_m)
            rows["wrong"] += e[j] > K * c.sigma_m
            rows["gross"] += e[j] > 0.05
            rows["observed"] += vis[j] and not c.extrapolated
            rows["xy_over_h"].append(math.hypot(*T[j, :2]) / truth["ceiling_height_m"])
            pc[j] = e[j]
        rows["per_corner"].append(pc)
        if res.room:
            tw = sorted([truth["room"]["width_m"], truth["room"]["length_m"]])
            rows["dims"] += [res.room["width_m"] - tw[0], res.room["length_m"] - tw[1]]
    return rows


def cm(v):
    return 100.0 * v


def report(name, r):
    err, z, dims, t = (np.array(r[k]) for k in ("err", "z", "dims", "t"))
    print(f"  {name}: {len(r['per_corner'])} images, corners in view {r['visible']}, found and observed "
          f"{r['observed']} ({100 * r['observed'] / max(r['visible'], 1):.0f}%), reported {r['corners']} "
          f"(extrapolated ones included)")
    print(f"    wrong corners: {r['wrong']} beyond {K:g} sigma, {r['gross']} beyond 5 cm")
    if len(err):
        print(f"    corner error: mean {cm(err.mean()):.2f} cm, median {cm(np.median(err)):.2f}, "
              f"worst {cm(err.max()):.2f}; error / sigma: RMS {np.sqrt(np.mean(z ** 2)):.2f}, worst {z.max():.2f}")
    if len(dims):
        print(f"    room width and length ({len(dims) // 2} rooms with 4 walls): error mean "
              f"{cm(np.abs(dims).mean()):.2f} cm, worst {cm(np.abs(dims).max()):.2f} "
              f"(the thesis: {THESIS_CORNER_DIM_CM:g} cm mean)")
    if len(t):
        print(f"    time per image: median {1000 * np.median(t):.0f} ms, worst {1000 * t.max():.0f} ms "
              f"(the thesis: {THESIS_SECONDS:g} s; {THESIS_SECONDS / np.median(t):.0f}x faster)")


def rooms_at(n, seed, size=(1280, 720)):
    """(model, scenes): n default rooms rendered at `size` through the same 170-degree
    (diagonal) fisheye fitted to that size."""
    from calibkit.lens.presets import upward_fisheye_model as fisheye
    model = fisheye(size)
    return model, render(model, default_scene, seed, n)


def batch_timing(model, scenes):
    """find_ceiling's time per image over a batch of rooms (rooms_at): in-process, warm (the
    first call, which builds the per-model maps and compiles, is left out). (wall s (n,), CPU s (n,))."""
    find_ceiling(scenes[0][0], model, 2.5)
    wall, cpu = [], []
    for img, truth in scenes:
        t0, c0 = time.perf_counter(), time.process_time()
        find_ceiling(img, model, truth["ceiling_height_m"])
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return np.array(wall), np.array(cpu)


def threaded_timing(model, scenes, workers=2):
    """The same rooms through find_ceiling on `workers` threads, as `calibkit ceiling A B ...`'s
    default pool runs them (warm): (wall s per image over the batch, CPU s per image)."""
    import concurrent.futures as cf
    n = len(scenes)
    find_ceiling(scenes[0][0], model, 2.5)
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # as the batch command's workers (calibkit.commands.batch)
    t0, c0 = time.perf_counter(), time.process_time()
    with cf.ThreadPoolExecutor(workers) as ex:
        list(ex.map(lambda sc: find_ceiling(sc[0], model, sc[1]["ceiling_height_m"]), scenes))
    out = (time.perf_counter() - t0) / n, (time.process_time() - c0) / n
    cv2.setNumThreads(threads)
    return out


def report_timing(name, wall, cpu):
    print(f"  {name}: {len(wall)} images, per image median {1000 * np.median(wall):.0f} ms, worst "
          f"{1000 * wall.max():.0f} ms wall; CPU median {1000 * np.median(cpu):.0f} ms, worst {1000 * cpu.max():.0f} "
          f"(the thesis: {THESIS_SECONDS:g} s; {THESIS_SECONDS / np.median(wall):.0f}x faster)")


def calibrated_models(truth_model, n, noise_px=0.2, views=15):
    """Models calibrated from noisy corner observations of the true lens (9x6, 40 mm)."""
    board = Board(9, 6, 0.04)
    out = []
    for seed in range(n):
        q, _ = noisy_corners(truth_model, board, views, noise_px, seed=100 + seed)
        cal = solve(q, [f"v{i}" for i in range(views)], board, truth_model.image_size)
        out.append(cal.model)
    return out


def robustness(model):
    print("robustness (calibkit ceiling IMAGE --model M --height 2.7; exit 0 corners, 1 nothing found, 2 bad input):")
    hall, _ = render_room(model, Room(30.0, 30.0, 3.0, lamps=(Lamp(15.0, 15.8), Lamp(14.0, 14.0, 1.2, 0.3))),
                          CameraPose(15.0, 15.0, 0.3, 0.4), rng=np.random.default_rng(0))
    one, _ = render_room(model, Room(30.0, 30.0, 3.0, lamps=(Lamp(2.0, 15.8),)), CameraPose(1.2, 15.0, 0.3, 0.0),
                         rng=np.random.default_rng(0))
    cases = {"black": np.zeros((480, 640, 3), np.uint8), "white": np.full((480, 640, 3), 255, np.uint8),
             "no ceiling edge (a 30 m hall)": hall, "one wall only": one,
             "320x240 (the model is 640x480)": np.zeros((240, 320, 3), np.uint8)}
    with tempfile.TemporaryDirectory() as d:
        mp = save_model(model, Path(d) / "model.json")
        for name, img in cases.items():
            p = Path(d) / "img.png"
            cv2.imwrite(str(p), img)
            try:
                res, doc = ceiling_from_files(p, mp, height_m=2.7)  # what `calibkit ceiling --json` prints
                code, msg = (0 if res.corners else 1), doc["reason"]
            except CalibkitError as e:
                code, msg = 2, f"calibkit: error: {e}"
            print(f"  {name:32s} exit {code}: {msg}")


LASER_B = Path(__file__).resolve().parents[2] / "shared" / "rooms" / "laser-b"
GOAL_MS = 50.0  # per extra 1280x720 photo in a batch (issue 23)


def laser_b_photos():
    """(model, [(path, image, height_m)]) of ../shared/rooms/laser-b, or None when it is not there."""
    import json
    from calibkit.lens.files import load_model
    if not LASER_B.is_dir():
        return None
    heights = {sc["image"]: sc["height_m"] for sc in json.loads((LASER_B / "truth.json").read_text())["scenes"]}
    paths = sorted(p for p in LASER_B.iterdir() if p.suffix in (".png", ".jpg"))
    return load_model(LASER_B / "calib_results.txt"), [(p, cv2.imread(str(p)), heights[p.name]) for p in paths]


def inprocess_ms(model, items, runs):
    """find_ceiling warm, in-process (OpenCV's threads as they are): the median per photo of each
    of `runs` passes over items [(image, height_m)], ms."""
    find_ceiling(items[0][0], model, items[0][1])
    meds = []
    for _ in range(runs):
        ts = []
        for img, h in items:
            t0 = time.perf_counter()
            find_ceiling(img, model, h)
            ts.append(time.perf_counter() - t0)
        meds.append(1000 * float(np.median(ts)))
    return meds


def batch_extra_ms(folder_paths, model_path, height, tmp, runs, n):
    """`calibkit ceiling` in a new process on the photos copied round-robin to n and 2n (2
    workers, --pool auto), the runs interleaved: ([(wall(2n) - wall(n)) / n ms per run], [wall n s],
    [wall 2n s], the rows of the two batches' shared photos equal, [the same of the CPU, user + sys of
    the command and its workers, ms])."""
    import json
    import shutil
    from bench_cli import timed
    from bench_cli_consumers import ck
    dirs = {}
    for count in (n, 2 * n):
        d = Path(tmp) / f"batch_{count}"
        d.mkdir()
        for k in range(count):
            src = folder_paths[k % len(folder_paths)]
            shutil.copy(src, d / f"{k:03d}_{src.name}")
        dirs[count] = d
    env = {**os.environ, "XDG_CACHE_HOME": str(Path(tmp) / "xdg")}
    walls = {n: [], 2 * n: []}
    cpus = {n: [], 2 * n: []}
    rows = {}
    for _ in range(runs):
        for count, d in dirs.items():
            cmd = ck("ceiling", d, "--model", model_path, "--height", height, "--json", "--quiet", "--workers", 2)
            wall, cpu, p = timed(cmd, env, tmp)
            cpus[count].append(cpu)
            if p.returncode not in (0, 1):
                raise RuntimeError(f"calibkit ceiling failed (rc {p.returncode}): {p.stderr.strip()[-300:]}")
            walls[count].append(wall)
            rows[count] = {Path(r["image"]).name: {k: v for k, v in r.items() if k not in ("seconds", "image")}
                           for r in map(json.loads, p.stdout.splitlines()) if r}
    same = all(rows[2 * n][k] == v for k, v in rows[n].items())
    extra = [1000 * (b - a) / n for a, b in zip(walls[n], walls[2 * n])]
    return extra, walls[n], walls[2 * n], same, [1000 * (b - a) / n for a, b in zip(cpus[n], cpus[2 * n])]


def _mm(v, unit="ms", f=".0f"):
    return f"{min(v):{f}}-{max(v):{f}} {unit} (median {np.median(v):{f}})"


def speed(runs=3, n=28, seed=0):
    """The --speed section (see the docstring)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    print(f"ceiling speed at 1280x720 (goal: <= {GOAL_MS:g} ms per extra photo in a batch); load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    sets = []
    lb = laser_b_photos()
    if lb is None:
        print(f"  {LASER_B} not found: laser-b skipped")
    else:
        sets.append(("laser-b", lb[0], [(img, h) for _, img, h in lb[1]], [p for p, _, _ in lb[1]],
                     LASER_B / "calib_results.txt", 2.6))
    m720, rooms = rooms_at(12, seed)
    tmp = tempfile.mkdtemp(prefix="bench_ceiling_speed_")
    try:
        own = Path(tmp) / "own"
        own.mkdir()
        paths = []
        for k, (img, _) in enumerate(rooms):
            paths.append(own / f"room_{k:02d}.png")
            cv2.imwrite(str(paths[-1]), img)
        sets.append(("own renders", m720, [(img, t["ceiling_height_m"]) for img, t in rooms], paths,
                     save_model(m720, own / "model.json"), 2.7))
        for name, model, items, files, model_path, height in sets:
            ms = inprocess_ms(model, items, runs)
            print(f"  {name}: find_ceiling warm in-process {_mm(ms)} per photo over {runs} passes of {len(items)}")
            sub = Path(tmp) / name.replace(" ", "_")
            sub.mkdir()
            extra, w1, w2, same, cpu = batch_extra_ms(files, model_path, height, sub, runs, n)
            print(f"    batch (`calibkit ceiling DIR --height {height}`, 2 forked workers): {n} photos "
                  f"{_mm(w1, 's', '.2f')}, {2 * n} photos {_mm(w2, 's', '.2f')}; one more photo {_mm(extra)}, "
                  f"{np.median(extra) / GOAL_MS:.2f} of the goal ({'rows equal' if same else 'ROWS DIFFER'})")
            print(f"    its CPU (user + sys, all processes): {_mm(cpu)} per extra photo, i.e. {np.median(cpu) / 2:.0f} "
                  f"ms wall on 2 free cores, {np.median(cpu) / 2 / GOAL_MS:.2f} of the goal (wall above is "
                  f"{'loaded' if os.getloadavg()[0] > 2.5 else 'as measured'}: load average {os.getloadavg()[0]:.1f})")
    finally:
        import shutil
        shutil.rmtree(tmp, ignore_errors=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=40, help="default rooms")
    ap.add_argument("--stress", type=int, default=25, help="harder rooms")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n720", type=int, default=12, help="rooms rendered at 1280x720 for the batch timing")
    ap.add_argument("--calibrations", type=int, default=2, help="calibrated models for the model's share")
    ap.add_argument("--speed", action="store_true", help="only the speed at 1280x720 against the goal")
    ap.add_argument("--runs", type=int, default=3, help="--speed: passes and batch runs")
    ap.add_argument("--batch", type=int, default=28, help="--speed: N of the batches of N and 2N photos")
    a = ap.parse_args(argv)
    if a.speed:
        speed(a.runs, a.batch, a.seed)
        return
    model = upward_fisheye_model()
    t0 = time.perf_counter()
    base = render(model, default_scene, a.seed, a.n)
    hard = render(model, stress_scene, a.seed, a.stress)
    print(f"rendered {a.n} + {a.stress} rooms in {time.perf_counter() - t0:.1f} s "
          f"(640x480, 170 deg upward fisheye, seed {a.seed})")
    find_ceiling(base[0][0], model, 2.5)  # warm up: jax compiles, per-model maps
    print("corners with the true ceiling height (the tape measure's case):")
    r0 = evaluate(model, base)
    report("default rooms", r0)
    if a.stress:
        report("harder rooms", evaluate(model, hard))

    if a.n720:
        print("time per image in a batch (in-process, warm; CPU = time.process_time, all threads):")
        report_timing("640x480, the default rooms", np.array(r0["t"]), np.array(r0["cpu"]))
        m720, rooms720 = rooms_at(a.n720, a.seed)
        report_timing("1280x720, default rooms", *batch_timing(m720, rooms720))
        w2, c2 = threaded_timing(m720, rooms720)
        print(f"  1280x720 on 2 threads (the batch command's pool): {1000 * w2:.0f} ms wall per image "
              f"over the batch, CPU {1000 * c2:.0f} ms per image (the goal: <= 50 ms wall on 2 cores); "
              f"load average {os.getloadavg()[0]:.1f}")
        print("corners at 1280x720 (the goal's size; the same rooms, true height):")
        report("1280x720 default rooms", evaluate(m720, rooms720))
    print("error budget on the default rooms (corner error, cm):")
    e0 = np.array(r0["err"])
    print(f"  line fit (true height, true lens):       mean {cm(e0.mean()):.2f}, worst {cm(e0.max()):.2f}")
    # the height by the laser
    try:
        from calibkit.laser.find import LaserRig, find_dot
    except ImportError:
        find_dot = None
    if find_dot is not None:
        Hs, sHs, dH = [], [], []
        for img, truth in base:
            dot = find_dot(img, model, LaserRig(baseline_m=0.22))
            Hs.append(dot.height_m if dot.ok else None)
            sHs.append(dot.sigma_m if dot.ok else None)
            if dot.ok:
                dH.append(dot.height_m - truth["ceiling_height_m"])
        dH = np.array(dH)
        rl = evaluate(model, base, Hs, sHs)
        el = np.array(rl["err"])
        # the height's own part: |xy| / H * dH for each corner found with the laser's height
        part = []
        for (img, truth), H, pc in zip(base, Hs, rl["per_corner"]):
            if H is None or pc is None:
                continue
            for j in pc:
                part.append(math.hypot(*truth["corners"][j]["xyz_m"][:2]) / truth["ceiling_height_m"]
                            * abs(H - truth["ceiling_height_m"]))
        part = np.array(part)
        dims = np.abs(rl["dims"])
        print(f"  height by the laser ({len(dH)} of {len(base)} images with the dot): height error mean "
              f"{cm(np.abs(dH).mean()):.2f} cm, worst {cm(np.abs(dH).max()):.2f}; its part of a corner's error "
              f"|xy|/H dH: mean {cm(part.mean()):.2f}, worst {cm(part.max()):.2f}")
        print(f"  with the laser's height (line fit + height): mean {cm(el.mean()):.2f}, worst {cm(el.max()):.2f};"
              f" wrong beyond {K:g} sigma (sigma includes the height's): {rl['wrong']}; room dims mean "
              f"{cm(dims.mean()):.2f} cm, worst {cm(dims.max()):.2f}")
    else:
        print("  height by the laser: calibkit.laser.find is not available")
    # the lens model from a calibration
    t1 = time.perf_counter()
    models = calibrated_models(model, a.calibrations)
    w, h = model.image_size
    yy, xx = np.mgrid[0:h:8, 0:w:8]
    grid = np.stack([xx.ravel(), yy.ravel()], axis=1).astype(float)
    rt = model.cam2world(grid)
    inner = np.degrees(np.arccos(np.clip(rt[:, 2], -1, 1))) < 70.0
    f_px = model.rho_max / model.theta_max
    em, dm = [], []
    for i, cm_ in enumerate(models):
        rm = evaluate(cm_, base)
        em += rm["err"]
        dm += list(np.abs(rm["dims"]))
        rc = cm_.cam2world(grid)
        ang = np.arccos(np.clip(np.sum(rt * rc, axis=1), -1, 1))[inner] * f_px
        axis = math.degrees(math.acos(min(1.0, cm_.cam2world(model.center[None])[0, 2])))
        sd = cm_.stdev
        dc, sc = np.linalg.norm(cm_.center - model.center), math.hypot(sd[cm_.order], sd[cm_.order + 1])
        print(f"  lens from calibration {i + 1} (15 noisy views, 0.2 px): centre off by {dc:.2f} px (its sigma "
              f"{sc:.2f}), the true axis {axis:.2f} deg off its z; rays within 70 deg of the axis off by RMS "
              f"{np.sqrt(np.mean(ang ** 2)):.2f} px, worst {ang.max():.2f}:")
        print(f"    corners mean {cm(np.mean(rm['err'])):.2f}, worst {cm(np.max(rm['err'])):.2f}, error / sigma RMS "
              f"{np.sqrt(np.mean(np.square(rm['z']))):.2f} (sigma includes the centre's), {rm['wrong']} of "
              f"{rm['corners']} beyond {K:g} sigma; room dims mean {cm(np.mean(np.abs(rm['dims']))):.2f}")
    em, dm = np.array(em), np.array(dm)
    if len(em):
        print(f"  lens from a calibration, all ({time.perf_counter() - t1:.0f} s): corners mean {cm(em.mean()):.2f}, "
              f"worst {cm(em.max()):.2f}; room dims mean {cm(dm.mean()):.2f} cm, worst {cm(dm.max()):.2f}")
    print("  (a calibration's error moves the rays of a region together: a centre off by 1 px tilts the\n"
          "   optical axis by ~0.2 deg, which moves a corner 3 m away by ~1-2 cm; the corners' sigmas include\n"
          "   the centre's sigma from model.stdev, not the polynomial's)")
    robustness(model)


if __name__ == "__main__":
    main()
