"""Part 6 of bench_cli.py: a batch of ../shared/rooms/laser-b's photos, `calibkit laser DIR`, on
the local pool (--workers 2, --pool auto: two forked processes) and on `--scheduler local` (a
Dask LocalCluster of 2 worker processes started for the run), each in a new process, the runs
interleaved; wall and the child's user + sys CPU (the cluster's workers included), median of
the runs, and the ratio dask / local. Two batches: the 14 photos, and the photos copied under
new names to N (default 56), where the cluster's start-up (spawned workers, each importing
distributed and calibkit and making its set-up) weighs less; the steady cost of one more photo
from the two (no start-up enters it). The rows of both are checked equal (seconds aside).

Run: .venv/bin/python benchmarks/bench_cli.py --dask [--runs 3] [--n 56]
"""

import json
import os
import shutil
import statistics
import tempfile
from pathlib import Path

from bench_cli import timed
from bench_cli_consumers import ck

ROOT = Path(__file__).resolve().parents[1]
LASER_B = ROOT.parent / "shared" / "rooms" / "laser-b"


def _rows(stdout):
    return [{k: v for k, v in json.loads(ln).items() if k not in ("seconds", "redone")}
            for ln in stdout.splitlines() if ln.strip()]


def dask_vs_local(runs=3, n=56):
    try:
        import distributed  # noqa: F401
    except ImportError:
        print("dask: the dask extra is not installed (pip install calibkit[dask]): skipped")
        return
    if not LASER_B.is_dir():
        print(f"dask: {LASER_B} not found: skipped")
        return
    photos = sorted(p for p in LASER_B.iterdir() if p.suffix in (".png", ".jpg"))
    model = LASER_B / "calib_results.txt"
    tmp = Path(tempfile.mkdtemp(prefix="bench_dask_"))
    try:
        big = tmp / f"laser_b_x{n}"
        big.mkdir()
        for k in range(n):
            src = photos[k % len(photos)]
            shutil.copy(src, big / f"{k:03d}_{src.name}")
        env = {**os.environ, "XDG_CACHE_HOME": str(tmp / "xdg")}
        print(f"laser batch, new process each, median of {runs} interleaved runs (wall s / user+sys CPU s); "
              f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores:")
        walls = {}
        for folder, count in ((LASER_B, len(photos)), (big, n)):
            base = ck("laser", folder, "--model", model, "--json", "--quiet", "--workers", 2)
            got = {"local": [], "dask": []}
            rows = {}
            for _ in range(runs):
                for kind, extra in (("local", []), ("dask", ["--scheduler", "local"])):
                    wall, cpu, p = timed(base + extra, env, tmp)
                    if p.returncode not in (0, 1):
                        print(f"  {kind}: FAILED rc={p.returncode}: {p.stderr.strip()[-300:]}")
                        return
                    got[kind].append((wall, cpu))
                    rows[kind] = _rows(p.stdout)
            same = "same rows" if rows["local"] == rows["dask"] else "ROWS DIFFER"
            med = {k: (statistics.median(w for w, _ in v), statistics.median(c for _, c in v)) for k, v in got.items()}
            (lw, lc), (dw, dc) = med["local"], med["dask"]
            print(f"  {count:3d} photos: local pool {lw:5.2f} / {lc:5.2f}, --scheduler local {dw:5.2f} / {dc:5.2f}; "
                  f"ratio dask/local wall {dw / lw:.2f}, CPU {dc / lc:.2f}; per photo {1000 * lw / count:.0f} vs "
                  f"{1000 * dw / count:.0f} ms wall ({same})")
            walls[count] = (lw, dw)
        (l1, d1), (l2, d2) = walls[len(photos)], walls[n]
        k = n - len(photos)
        print(f"  steady cost of one more photo ((batch of {n} - batch of {len(photos)}) / {k}): local pool "
              f"{1000 * (l2 - l1) / k:.0f} ms, --scheduler local {1000 * (d2 - d1) / k:.0f} ms wall; the cluster's "
              f"start-up and close, the rest of the dask run's excess: about {(d1 - l1) - len(photos) * ((d2 - d1) - (l2 - l1)) / k:.1f} s")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    import argparse
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--n", type=int, default=56)
    a = ap.parse_args()
    dask_vs_local(a.runs, a.n)
