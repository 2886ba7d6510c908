"""Part 5 of bench_cli.py: info, export, undistort, laser and ceiling in a new process, cold and
warm, one image and a batch, beside the anchors and goals (see bench_cli.py's docstring)."""

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
ROOMS = ROOT / "sessions" / "rooms"
THESIS = {"ceiling": 2.2, "undistort": 1.25}  # the 2017 thesis's MATLAB, s per image
GOAL = {"ceiling": "<= 50 ms/img (1280x720, batch)", "laser": "<= 15 ms/img (1280x720, batch)",
        "undistort": "<= 5 ms + read/write", "info": "<= 0.5 s", "export": "<= 0.5 s"}


def ck(*args):
    py = (f"import sys; sys.path.insert(0, {str(ROOT)!r}); sys.argv[0] = 'calibkit'; "
          "from calibkit.cli import main; sys.exit(main())")
    return [sys.executable, "-c", py, *map(str, args)]


def fresh_env(tmp, tag):
    """A fresh jax cache and XDG cache: nothing compiled, no remap table."""
    d = Path(tempfile.mkdtemp(prefix=f"{tag}_", dir=tmp))
    return {**os.environ, "CALIBKIT_JAX_CACHE": str(d / "jax"), "XDG_CACHE_HOME": str(d / "xdg")}


def rooms_1280(tmp, n):
    """n rooms rendered at 1280x720 through the bundled lens scaled by 1.5 (960x720) and
    re-centred in a 1280-wide image: the 170-degree circle fits the height, as on a 16:9 sensor."""
    import numpy as np
    from calibkit.lens import load_model, make_model, scale_model
    from calibkit.synth.room import render_room_set
    m = scale_model(load_model(ROOMS / "model.json"), 1.5, image_size=(1280, 720))
    p = np.array(m.params, float)
    p[m.order] += 160.0
    m = make_model(m.lensmodel, p, (1280, 720))
    t = time.perf_counter()
    out = render_room_set(tmp / "rooms1280", m, n=n, seed=1, progress=False)
    print(f"rendered {n} rooms at 1280x720 in {time.perf_counter() - t:.1f} s")
    return out


def batch_folder(src, tmp, n, tag):
    """n images in a folder: the room set's, copied round-robin under new names."""
    imgs = sorted((src / "images").glob("*.png"))
    d = tmp / f"batch_{tag}"
    d.mkdir()
    for k in range(n):
        shutil.copy(imgs[k % len(imgs)], d / f"img_{k:03d}.png")
    return d


def remap_anchor(room):
    """(cv2.remap s, cv2 read + PNG write s) best of 10, in process, for the room set's size."""
    import cv2
    from calibkit.lens import load_model
    from calibkit.undistort import cached_remap_table, geometry
    m = load_model(room / "model.json")
    mx, my = cached_remap_table(m, geometry("perspective", None, None, m))
    img_path = sorted((room / "images").glob("*.png"))[0]
    img = cv2.imread(str(img_path))
    best_r, best_io = 1e9, 1e9
    for _ in range(10):
        t = time.perf_counter()
        out = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        best_r = min(best_r, time.perf_counter() - t)
        t = time.perf_counter()
        cv2.imread(str(img_path))
        cv2.imencode(".png", out)
        best_io = min(best_io, time.perf_counter() - t)
    return best_r, best_io


def read_anchor(room):
    """The room set's PNGs read by OpenCV (imdecode) and by calibkit.images.read_image
    (imagecodecs for 8-bit RGB), best of 5 over the set, ms per image, in this process."""
    import cv2
    import numpy as np
    from calibkit.images import read_image
    paths = sorted((room / "images").glob("*.png"))
    best = {}
    for name, f in (("cv2.imdecode", lambda p: cv2.imdecode(np.fromfile(p, np.uint8), cv2.IMREAD_UNCHANGED)),
                    ("read_image", read_image)):
        for _ in range(5):
            t = time.perf_counter()
            for p in paths:
                f(p)
            best[name] = min(best.get(name, 1e9), (time.perf_counter() - t) / len(paths))
    print(f"reading a {room.name} PNG: cv2.imdecode {1000 * best['cv2.imdecode']:.1f} ms, calibkit's read_image "
          f"{1000 * best['read_image']:.1f} ms (ratio {best['read_image'] / best['cv2.imdecode']:.2f})")


def row(label, cold, warm, per=None, anchor="", ratio=None, goal=""):
    def f(x):
        return "" if x is None else f"{x[0]:6.2f} ({x[1]:5.2f})"
    r = "" if ratio is None else f"{ratio:6.2f}"
    p = "" if per is None else per
    print(f"{label:38s} {f(cold):>15s} {f(warm):>15s} {p:>30s}  {anchor:>22s} {r:>6s}  {goal}")


def run(cmd, env, cwd):
    from bench_cli import timed
    wall, cpu, p = timed(cmd, env, cwd)
    if p.returncode not in (0, 1):
        print(f"  FAILED rc={p.returncode}: {' '.join(map(str, cmd[3:]))}: {p.stderr.strip()[-300:]}")
    return wall, cpu


def image_commands(room, tmp, n, label):
    """undistort, laser, ceiling on one image and a batch of n, both pools; returns the best
    pool's steady wall per image of each ({name: s})."""
    model = room / "model.json"
    img = sorted((room / "images").glob("*.png"))[0]
    folder = batch_folder(room, tmp, n, label)
    half = batch_folder(room, tmp, n // 2, f"{label}_half")
    r_s, io_s = remap_anchor(room)
    read_anchor(room)
    cmds = {"undistort": ["--to", "perspective"], "laser": ["--baseline", 0.22],
            "ceiling": ["--height", 2.7]}
    steadies = {}
    for name, extra in cmds.items():
        out1 = ["-o", tmp / f"u1_{label}.png"] if name == "undistort" else []
        env = fresh_env(tmp, f"{name}{label}")
        one = [name, img, "--model", model, *extra, *out1]
        cold = run(ck(*one), env, tmp)
        warm = run(ck(*one), env, tmp)
        per, full = {}, {}
        for pool in ("thread", "process"):
            outb = ["-o", tmp / f"ub_{label}_{pool}"] if name == "undistort" else []
            w, c = run(ck(name, folder, "--model", model, *extra, *outb, "--pool", pool, "--quiet"), env, tmp)
            per[pool] = (w / n, c / n, (w - warm[0]) / (n - 1), (c - warm[1]) / (n - 1))
            full[pool] = (w, c)
        best = min(per, key=lambda k: per[k][0])
        # the steady cost per image: two batches of the same pool differ only by their images
        outh = ["-o", tmp / f"uh_{label}"] if name == "undistort" else []
        wh, ch = run(ck(name, half, "--model", model, *extra, *outh, "--pool", best, "--quiet"), env, tmp)
        m = n - n // 2
        steady = ((full[best][0] - wh) / m, (full[best][1] - ch) / m)
        steadies[name] = steady[0]
        txt = " ".join(f"{k[0]} {1000 * v[0]:4.0f}/{1000 * v[2]:4.0f} (cpu {1000 * v[3]:4.0f})" for k, v in per.items())
        txt += f"; steady {1000 * steady[0]:4.0f} (cpu {1000 * steady[1]:4.0f})"
        if name == "undistort":
            anchor, ratio = f"remap {1000 * r_s:.1f} + io {1000 * io_s:.0f} ms", per[best][2] / (r_s + io_s)
        elif name in THESIS:
            anchor, ratio = f"thesis {THESIS[name]:.2f} s", per[best][2] / THESIS[name]
        else:
            anchor, ratio = "", None
        row(f"{name} {label} (batch of {n}: {best} best)", cold, warm, txt + " ms", anchor, ratio,
            f"{GOAL[name]}; load {os.getloadavg()[0]:.1f}")
        if name in THESIS:
            print(f"{'':38s} {'':>15s} {'':>15s} {'thesis ratio of a warm 1-image run:':>30s} "
                  f"{warm[0] / THESIS[name]:6.2f}")
    return steadies


def slam_photos(tmp, batch_steady):
    """`slam run` in a new process on rendered sequences of the thesis's lap (640x480, 15 and 30
    photos, no table: it finds no place among 30 photos), one photo worker against two: its photo passes per photo (photo_seconds; the
    steady cost: (30 photos - 15 photos) / 15), beside the batch commands' steady laser +
    ceiling per 640x480 image (slam reads each photo twice, once per pass)."""
    import json
    from calibkit.synth.sequence import render_sequence
    t = time.perf_counter()
    seqs = {k: render_sequence(tmp / f"seq{k}", seed=1, photo_every=150 // k, table=False, progress=False)
            for k in (15, 30)}
    print(f"rendered sequences of 15 and 30 photos in {time.perf_counter() - t:.1f} s")
    env = fresh_env(tmp, "slam")
    got = {}
    for workers in (1, 2):
        for k, seq in seqs.items():
            t = time.perf_counter()
            p = subprocess.run(ck("slam", "run", seq, "--json", "--workers", workers), env=env, cwd=tmp,
                               capture_output=True, text=True)
            wall = time.perf_counter() - t
            if p.returncode not in (0, 1):
                print(f"  FAILED slam run: {p.stderr.strip()[-300:]}")
                return
            got[workers, k] = (wall, json.loads(p.stdout)["photo_seconds"])
    for workers in (1, 2):
        w15, p15 = got[workers, 15]
        w30, p30 = got[workers, 30]
        print(f"slam run, {workers} photo worker(s): wall {w15:.2f} s (15 photos), {w30:.2f} s (30 photos); photo "
              f"passes {1000 * p15 / 15:.0f} ms per photo over 15, steady {1000 * (p30 - p15) / 15:.0f} ms per photo; "
              f"the batch's steady laser + ceiling {1000 * batch_steady:.0f} ms per image")


def consumers(n=16):
    print(f"\nconsumers, each in a new process; wall s (user+sys s); cold = fresh jax and XDG caches; "
          f"per image in a batch of {n}: t(hread)/p(rocess) wall/N / marginal (batch - 1 image)/(N-1), and the "
          f"marginal CPU; steady = (batch of {n} - batch of {n // 2}) / {n - n // 2}, the best pool's cost of one "
          f"more image, free of the start-up's noise; CPU = user + sys, ms; "
          f"ratio = best marginal / anchor; load average {os.getloadavg()[0]:.1f}")
    tmp = Path(tempfile.mkdtemp(prefix="bench_cli_consumers_"))
    try:
        print(f"{'command':38s} {'cold':>15s} {'warm':>15s} {'per image t wall/marg p wall/marg':>30s}  "
              f"{'anchor':>22s} {'ratio':>6s}  goal")
        model = ROOMS / "model.json"
        env = fresh_env(tmp, "info")
        row("info MODEL.json", run(ck("info", model), env, tmp), run(ck("info", model), env, tmp), goal=GOAL["info"])
        txt = tmp / "calib_results.txt"
        run(ck("export", model, "--to", "ocamcalib", "-o", txt), env, tmp)
        row("info calib_results.txt", run(ck("info", txt), env, tmp), run(ck("info", txt), env, tmp),
            goal=GOAL["info"])
        exp = ck("export", model, "--to", "calibkit", "-o", tmp / "e.json")
        row("export --to calibkit", run(exp, fresh_env(tmp, "exp"), tmp), run(exp, env, tmp), goal=GOAL["export"])
        small = image_commands(ROOMS, tmp, n, "640x480")
        image_commands(rooms_1280(tmp, 8), tmp, n, "1280x720")
        slam_photos(tmp, small["laser"] + small["ceiling"])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
