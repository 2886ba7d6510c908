"""`calibkit calibrate` in a new process, beside mrcal-calibrate-cameras and
OpenCV's fisheye calibration on the same corners (ratio = calibkit / peer).

1. `calibkit calibrate ocam-fisheye1`, corners cached (XDG_CACHE_HOME points at a
   temporary folder with the corner cache pre-filled), in a new process: cold
   (a fresh, empty jax cache, CALIBKIT_JAX_CACHE=<new temp dir>) and warm (the
   same command again); wall time and the child's user + sys CPU time;
2. the solve alone in this process (first call, then best of 3);
3. mrcal-calibrate-cameras (LENSMODEL_OPENCV8, its own seed, outlier rejection
   and board warp, as a user runs it) on the same corners written as corners.vnl,
   in a new process; cv2.fisheye.calibrate in this process, as calibkit's
   cross-check runs it (corners >= 88 degrees off-axis withheld: KB cannot take them);
4. a session of another shape (ocam-ladybug: 9 views of an 8x5 board) right
   after, first run vs warm run, with the same jax cache.

5. the consumers, each in a new process, cold (a fresh CALIBKIT_JAX_CACHE and a fresh
   XDG_CACHE_HOME: no compiled code, no remap table) and warm: `info`, `export --to
   calibkit`, and `undistort`, `laser`, `ceiling` on one image and on a batch of N (per
   image: the batch's wall / N, the marginal cost (batch - one image) / (N - 1), and the
   steady cost (batch of N - batch of N/2) / (N/2), which no start-up enters), with
   threads and with processes; on the bundled 640x480 rooms and on 1280x720 rooms rendered
   here once (the issue's goals are stated at 1280x720). Anchors: the 2017 thesis's MATLAB
   per image (ceiling 2.2 s, undistort 1.25 s), cv2.remap alone (and cv2's read + PNG
   write of the image), and the goals: ceiling <= 50 ms and laser <= 15 ms per 1280x720
   image in a batch, undistort <= 5 ms plus read and write, info <= 0.5 s.
   `--consumers` runs this part only.
6. a batch of ../shared/rooms/laser-b's photos (14, and copied to --n-dask 56) on the local
   pool and on `--scheduler local` (a Dask LocalCluster), new processes, ratio dask / local
   (benchmarks/bench_cli_dask.py). `--dask` runs this part only.

Figures only; the benchmark asserts nothing. Timings on a shared machine are
noisy: compare the rows of one run.

Run: .venv/bin/python benchmarks/bench_cli.py [--consumers | --dask] [--n 16] [--n-dask 56] [--runs 3]
"""

import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SESSIONS = ROOT.parent / "shared" / "sessions"
MAIN, OTHER = SESSIONS / "ocam-fisheye1", SESSIONS / "ocam-ladybug"
BIN = Path(sys.executable).parent


def timed(cmd, env, cwd):
    """Run cmd; (wall s, child user + sys CPU s, CompletedProcess)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    p = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, p


def calibkit_cmd(session, out):
    py = (f"import sys; sys.path.insert(0, {str(ROOT)!r}); sys.argv[0] = 'calibkit'; "
          "from calibkit.cli import main; sys.exit(main())")
    return [sys.executable, "-c", py, "calibrate", str(session), "--json", "-o", str(out)]


def prefill_corners(session, xdg):
    """Put the session's corner cache under xdg: copied from the user's cache, then
    completed by `calibkit detect` (which detects only what is missing)."""
    import calibkit
    from calibkit.detect.cache import cache_path
    s = calibkit.read_session(session)
    src = cache_path(s)
    old = os.environ.get("XDG_CACHE_HOME")
    os.environ["XDG_CACHE_HOME"] = str(xdg)
    dst = cache_path(s)
    os.environ.pop("XDG_CACHE_HOME")
    if old is not None:
        os.environ["XDG_CACHE_HOME"] = old
    dst.parent.mkdir(parents=True, exist_ok=True)
    if src.is_file() and src != dst:
        shutil.copy(src, dst)
    py = (f"import sys; sys.path.insert(0, {str(ROOT)!r}); from calibkit.cli import main; "
          f"sys.exit(main(['detect', {str(session)!r}, '--json']))")
    subprocess.run([sys.executable, "-c", py], env={**os.environ, "XDG_CACHE_HOME": str(xdg)},
                   capture_output=True, check=True)


def write_vnl(path, q, names):
    """mrcal's corners.vnl: `filename x y level`, one row per corner, '-' where missing."""
    rows = ["# filename x y level"]
    for name, view in zip(names, q):
        for x, y in view:
            rows.append(f"{name} - - -" if not np.isfinite(x) else f"{name} {x:.6f} {y:.6f} 0")
    path.write_text("\n".join(rows) + "\n")


def mrcal_anchor(tmp, q, names, board, size, focal):
    d = tmp / "mrcal"
    d.mkdir()
    write_vnl(d / "corners.vnl", q, names)
    cmd = [str(BIN / "mrcal-calibrate-cameras"), "--corners-cache", "corners.vnl", "--lensmodel",
           "LENSMODEL_OPENCV8", "--focal", f"{focal:.1f}", "--imagersize", str(size[0]), str(size[1]),
           "--object-spacing", str(board.square_m), "--object-width-n", str(board.cols),
           "--object-height-n", str(board.rows), "--outdir", str(d), "*"]
    wall, cpu, p = timed(cmd, dict(os.environ), d)
    rms = next((ln for ln in p.stdout.splitlines() + p.stderr.splitlines() if "RMS reprojection" in ln), "")
    return wall, cpu, p.returncode, rms.strip()


def opencv_anchor(cal, board):
    """cv2.fisheye.calibrate as calibkit's cross-check runs it (crosscheck.opencv_fisheye:
    corners >= 88 deg off-axis withheld, seeded from calibkit): (seconds, views, RMS text).
    The best of 2: the first also pays jax's import for calibkit's cam2world of the corners."""
    from calibkit.crosscheck.opencv_fisheye import fit_opencv_fisheye
    fits = [fit_opencv_fisheye(cal, board) for _ in range(2)]
    fit = fits[-1]
    why = f"RMS {fit.rms_px:.3f} px" if fit.ok else f"failed: {fit.reason}"
    return min(f.seconds for f in fits), len(fit.images_used), why


def run_pair(session, env, tmp, label):
    rows = []
    for kind in ("first", "warm"):
        wall, cpu, p = timed(calibkit_cmd(session, tmp / f"{label}-{kind}.json"), env, tmp)
        if p.returncode:
            print(f"  {label} {kind}: FAILED rc={p.returncode}: {p.stderr.strip()[-300:]}")
            return None
        doc = json.loads(p.stdout)
        rows.append((wall, cpu, doc))
        print(f"  {label:14s} {kind:5s} run: wall {wall:5.2f} s, user+sys {cpu:5.2f} s; fit {doc['seconds']:.2f} s,"
              f" RMS {doc['rms_px']:.4f} px, {doc['iterations']} LM iterations")
    return rows


def main():
    import argparse
    ap = argparse.ArgumentParser()
    ap.add_argument("--consumers", action="store_true", help="the consumer commands only (part 5)")
    ap.add_argument("--dask", action="store_true", help="the local pool against --scheduler local only (part 6)")
    ap.add_argument("--n", type=int, default=16, help="images in a batch")
    ap.add_argument("--n-dask", type=int, default=56, help="photos in part 6's larger batch")
    ap.add_argument("--runs", type=int, default=3, help="runs of each batch in part 6 (the median)")
    a = ap.parse_args()
    from bench_cli_dask import dask_vs_local
    if a.dask:
        dask_vs_local(a.runs, a.n_dask)
        return
    if not a.consumers:
        calibrate_part()
    from bench_cli_consumers import consumers
    consumers(a.n)
    if not a.consumers:
        dask_vs_local(a.runs, a.n_dask)


def calibrate_part():
    import calibkit
    from calibkit.calibration.session import usable_views
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}; wall and CPU seconds")
    if os.environ.get("PYTHONDONTWRITEBYTECODE") and not (ROOT / "calibkit" / "__pycache__").is_dir():
        # an installed package has its bytecode; a checkout under this variable compiles
        # every calibkit module in every new process (about 50 ms of CPU for calibrate)
        print("note: PYTHONDONTWRITEBYTECODE is set and calibkit/ has no __pycache__: each calibkit process compiles"
              " its modules; `python -m compileall -q calibkit` once gives an installed package's start-up")
    tmp = Path(tempfile.mkdtemp(prefix="bench_cli_"))
    try:
        xdg = tmp / "xdg"
        for s in (MAIN, OTHER):
            prefill_corners(s, xdg)
        env = {**os.environ, "XDG_CACHE_HOME": str(xdg), "CALIBKIT_JAX_CACHE": str(tmp / "jax")}
        print(f"calibkit calibrate, new process, corners cached (fresh jax cache {tmp / 'jax'}):")
        main_rows = run_pair(MAIN, env, tmp, MAIN.name)
        other_rows = run_pair(OTHER, env, tmp, OTHER.name)

        os.environ["XDG_CACHE_HOME"] = str(xdg)
        os.environ["CALIBKIT_JAX_CACHE"] = str(tmp / "jax")
        s = calibkit.read_session(MAIN)
        q, names, _, size = usable_views(calibkit.detect_session(s, progress=False), s.board)
        t = time.perf_counter()
        cal = calibkit.solve(q, names, s.board, size)
        first = time.perf_counter() - t
        warm = []
        for _ in range(3):
            t = time.perf_counter()
            calibkit.solve(q, names, s.board, size)
            warm.append(time.perf_counter() - t)
        print(f"in-process solve on {MAIN.name}: first {first:.3f} s, warm best {min(warm):.3f} s;"
              f" jax imported: {'jax' in sys.modules}")

        mr_wall, mr_cpu, mr_rc, mr_rms = mrcal_anchor(tmp, q, names, s.board, size, float(cal.model.params[0]))
        print(f"mrcal-calibrate-cameras LENSMODEL_OPENCV8, new process: wall {mr_wall:.2f} s, user+sys"
              f" {mr_cpu:.2f} s (rc {mr_rc}; {mr_rms or 'no RMS line'})")
        cv_t, cv_n, cv_why = opencv_anchor(cal, s.board)
        print(f"cv2.fisheye.calibrate (KB4, as the cross-check runs it) in process: {cv_t:.3f} s on {cv_n} views"
              f" ({cv_why})")
        if main_rows:
            (cw, cc, _), (ww, wc, _) = main_rows
            print(f"ratio calibkit/mrcal-calibrate-cameras wall: cold {cw / mr_wall:.2f}, warm {ww / mr_wall:.2f};"
                  f" user+sys: cold {cc / max(mr_cpu, 1e-9):.2f}, warm {wc / max(mr_cpu, 1e-9):.2f}")
            print(f"ratio calibkit in-process warm solve / cv2.fisheye.calibrate: {min(warm) / cv_t:.2f}")
        if other_rows:
            (fw, fc, _), (ow, oc, _) = other_rows
            print(f"new shape ({OTHER.name}) first - warm run: wall {fw - ow:+.2f} s, user+sys {fc - oc:+.2f} s")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
