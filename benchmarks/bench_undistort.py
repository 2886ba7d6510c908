"""Undistortion speed against the 2017 thesis's 1.25 s per image (load the model + undistort),
and the remap-table build time.

For a 1032x778 photo of the bundled synthetic session (its true model), to
perspective 120 deg 1032x778, equirectangular 190 deg 1032x778 and cylindrical
190 deg 1032x778:

- table build, cold: the first build in the process (includes jax loading or
  compiling world2cam for the chunk shape) and each later build;
- warm table load: from the disk cache (memory cache cleared) and from memory;
- per-image remap (cv2.remap, bilinear) of a grey and a colour image;
- per image with a warm table: load the model file + table from disk + remap,
  and the same plus reading the PNG and writing the result; ratio = 1.25 s / that.

Run: .venv/bin/python benchmarks/bench_undistort.py
"""

import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
THESIS_SECONDS_PER_IMAGE = 1.25  # the thesis's implementation: load the model and undistort one image
IMAGE = ROOT / "sessions" / "synth-fisheye" / "images" / "view_00.png"


def timed(f, n):
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return min(ts), statistics.median(ts)


def ms(s):
    return f"{s * 1e3:.2f} ms"


def main():
    with tempfile.TemporaryDirectory(prefix="calibkit-bench-remap-") as d:
        run(Path(d))


def run(cache):
    from calibkit import undistort as U
    from calibkit.lens.files import load_model, save_model
    from calibkit.synth import default_true_model

    model_path = save_model(default_true_model(), cache / "model.json")
    model = load_model(model_path)
    img = cv2.imread(str(IMAGE), cv2.IMREAD_UNCHANGED)
    assert img.shape[::-1] == tuple(model.image_size), img.shape
    colour = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    geoms = [U.OutputGeometry("perspective", (1032, 778), 120.0),
             U.OutputGeometry("equirectangular", (1032, 778), 190.0),
             U.OutputGeometry("cylindrical", (1032, 778), 190.0)]
    print(f"image {IMAGE.relative_to(ROOT)} {img.shape[1]}x{img.shape[0]}, model fast-path error "
          f"{model.fast_error_px:.1e} px; {cv2.getNumThreads()} OpenCV threads")
    print(f"the 2017 thesis: {THESIS_SECONDS_PER_IMAGE:.2f} s per image (load model + undistort)")
    worst = 0.0
    for k, g in enumerate(geoms):
        U.clear_memory_cache()
        t = time.perf_counter()
        mx, my = U.cached_remap_table(model, g, cache)  # cold: builds and writes the cache file
        build = time.perf_counter() - t
        t = time.perf_counter()
        U.remap_table(model, g)
        rebuild = time.perf_counter() - t

        def disk_load():
            U.clear_memory_cache()
            U.cached_remap_table(model, g, cache)
        disk, disk_med = timed(disk_load, 20)
        mem, _ = timed(lambda: U.cached_remap_table(model, g, cache), 200)
        remap = lambda im: cv2.remap(im, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)  # noqa: E731
        grey, grey_med = timed(lambda: remap(img), 50)
        bgr, bgr_med = timed(lambda: remap(colour), 50)

        def warm_image():  # what the thesis's implementation did per image: load the model, undistort
            U.clear_memory_cache()
            m = load_model(model_path)
            U.undistort(img, m, g, cache_dir=cache)
        warm, warm_med = timed(warm_image, 20)
        out = cache / f"out_{g.kind}.png"

        def file_to_file():
            U.clear_memory_cache()
            m = load_model(model_path)
            im = cv2.imread(str(IMAGE), cv2.IMREAD_UNCHANGED)
            cv2.imwrite(str(out), U.undistort(im, m, g, cache_dir=cache))
        f2f, f2f_med = timed(file_to_file, 10)
        worst = max(worst, warm_med)
        black = float(np.mean(mx == -1)) * 100
        print(f"\n{g.describe()} ({black:.1f} % of the output outside the lens's field of view)")
        print(f"  table build: {'cold (first in process, jax compile) ' if k == 0 else ''}{ms(build)} "
              f"incl. writing the cache; rebuild {ms(rebuild)}")
        print(f"  warm table load: from disk {ms(disk)} (median {ms(disk_med)}), from memory {mem * 1e6:.0f} us")
        print(f"  remap per image: grey {ms(grey)} (median {ms(grey_med)}), colour {ms(bgr)} (median {ms(bgr_med)})")
        print(f"  per image, warm table (load model + table from disk + remap): {ms(warm)} (median {ms(warm_med)})"
              f" = {THESIS_SECONDS_PER_IMAGE / warm_med:.0f}x faster than the thesis's")
        print(f"  file to file (+ PNG read and write): median {ms(f2f_med)}"
              f" = {THESIS_SECONDS_PER_IMAGE / f2f_med:.0f}x faster")
        print(f"  remap alone: {THESIS_SECONDS_PER_IMAGE / grey_med:.0f}x faster")
    print(f"\nworst per-image median (load model + warm table + remap): {ms(worst)} = "
          f"{THESIS_SECONDS_PER_IMAGE / worst:.0f}x faster than the thesis's {THESIS_SECONDS_PER_IMAGE} s "
          f"(target >= 100x: {'met' if THESIS_SECONDS_PER_IMAGE / worst >= 100 else 'NOT met'})")


if __name__ == "__main__":
    main()
