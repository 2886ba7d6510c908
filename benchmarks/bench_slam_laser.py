"""`calibkit slam run` per laser appearance class, and on a sequence with a moving white glint.

1. Per appearance class (calibkit.synth.appearance.CLASSES, and 'default', the renderer's default development): a short
   sequence (calibkit.synth.sequence.render_sequence: the thesis's room and circle, the table over one photo,
   --steps steps, a photo every --every, seeded), run as a user runs it, `calibkit slam run SEQ --json`, and
   again with the true ceiling height given, `--height H` (H from truth.json). Printed: photos used / taken,
   the ceiling height the laser gave, the position RMSE against the truth, and the RMSE with --height.
2. The moving glint: the default class with a white glint on the ceiling on the dot's image row, 6-30 px from
   it, on alternating sides, moving from photo to photo (render_sequence's glint_row_px); `slam run` on it, and
   multi-image `calibkit laser` on its photos: per photo whether the dot was found at the truth (within 1 px),
   and whether the glint was ever taken.

Run: .venv/bin/python benchmarks/bench_slam_laser.py [--steps 150] [--every 15] [--seed 3] [--classes a,b]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as calibkit's CLI runs (calibkit/cli.py), before numpy loads

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
EXE = ROOT / ".venv" / "bin" / "calibkit"


def slam_run(seq, height=None):
    """`calibkit slam run SEQ --json [--height H]`: its JSON document (None when it printed none) and exit code."""
    cmd = [str(EXE), "slam", "run", str(seq), "--json", *([] if height is None else ["--height", f"{height:.6f}"])]
    p = subprocess.run(cmd, capture_output=True, text=True)
    try:
        return json.loads(p.stdout), p.returncode
    except json.JSONDecodeError:
        return None, p.returncode


def rmse_cm(doc):
    er = (doc or {}).get("errors") or {}
    return None if er.get("position_rmse_m") is None else 100 * er["position_rmse_m"]


def fmt(v, spec):
    return "-" if v is None else format(v, spec)


def glint_offsets(n, rng):
    """n offsets (px) along the dot's row: 6-30 px from it, alternating sides, each photo's drawn anew."""
    return [float(s * rng.uniform(6.0, 30.0)) for s in np.resize([1.0, -1.0], n)]


def main():
    from calibkit.synth.appearance import CLASSES
    from calibkit.synth.sequence import render_sequence
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=150, help="control steps per sequence (default 150: one lap)")
    ap.add_argument("--every", type=int, default=15, help="a photo every this many steps (default 15)")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--classes", default=",".join(["default", *CLASSES]))
    a = ap.parse_args()
    t0 = time.perf_counter()
    n_photos = len(range(0, a.steps, a.every))
    print(f"slam run per appearance class: {a.steps} steps, {n_photos} photos (a photo every {a.every}), the table "
          f"over one photo, seed {a.seed}")
    print(f"{'class':16s} {'photos used':>11s} {'laser H m':>9s} {'true H':>6s} {'RMSE cm':>7s} "
          f"{'odo cm':>6s} {'RMSE --height cm':>16s}")
    with tempfile.TemporaryDirectory() as tmp:
        for cls in a.classes.split(","):
            seq = Path(tmp) / cls
            render_sequence(seq, seed=a.seed, steps=a.steps, photo_every=a.every, progress=False,
                            appearance=None if cls == "default" else cls)
            H = json.loads((seq / "truth.json").read_text())["ceiling_height_above_camera_m"]
            doc, _ = slam_run(seq)
            doc_h, _ = slam_run(seq, H)
            used = "-" if doc is None else f"{doc['photos_used']}/{doc['photos_total']}"
            odo = ((doc or {}).get("errors") or {}).get("odometry_position_rmse_m")
            print(f"{cls:16s} {used:>11s} {fmt((doc or {}).get('ceiling_height_m'), '9.3f')} {H:6.3f} "
                  f"{fmt(rmse_cm(doc), '7.1f')} {fmt(None if odo is None else 100 * odo, '6.1f')} "
                  f"{fmt(rmse_cm(doc_h), '16.1f')}", flush=True)
        # the moving white glint
        seq = Path(tmp) / "glint"
        offs = glint_offsets(n_photos, np.random.default_rng(a.seed))
        render_sequence(seq, seed=a.seed, steps=a.steps, photo_every=a.every, progress=False, glint_row_px=offs)
        truth = json.loads((seq / "truth.json").read_text())
        H = truth["ceiling_height_above_camera_m"]
        doc, _ = slam_run(seq)
        imgs = [seq / r["image"] for r in truth["photos"]]
        p = subprocess.run([str(EXE), "laser", *map(str, imgs), "--model", str(seq / "model.json"), "--json"],
                           capture_output=True, text=True)
        by_image = {Path(d["image"]).name: d for d in map(json.loads, filter(str.strip, p.stdout.splitlines()))}
        docs = [by_image.get(Path(i).name, {}) for i in imgs]
        found = taken = refused = 0
        for rec, r in zip(truth["photos"], docs):
            if not r.get("ok"):
                refused += 1
                continue
            dot = np.array(r["dot_px"])
            if rec["laser_hit"]["surface"] == "ceiling" and np.hypot(*(dot - rec["laser"]["dot_px"])) <= 1.0:
                found += 1
            elif any(np.hypot(*(dot - g["px"])) <= 3.0 for g in rec["glints"]):
                taken += 1
        on_ceiling = sum(r["laser_hit"]["surface"] == "ceiling" for r in truth["photos"])
        print(f"moving white glint (6-30 px along the dot's row, alternating sides; offsets "
              f"{', '.join(f'{o:+.0f}' for o in offs)} px):")
        print(f"  multi-image laser: dot found at the truth in {found}/{on_ceiling} photos whose dot is on the ceiling "
              f"({len(docs)} photos), a glint taken in {taken}, refused {refused}")
        print(f"  slam run: {'-' if doc is None else doc['photos_used']}/{n_photos} photos used, ceiling "
              f"{fmt((doc or {}).get('ceiling_height_m'), '.3f')} m (true {H:.3f}), position RMSE "
              f"{fmt(rmse_cm(doc), '.1f')} cm")
    print(f"total {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
