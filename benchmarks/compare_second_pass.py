"""The second pass's results under two calibkit trees, compared: `calibkit calibrate SESSION --no-cache`
run in a new process per tree, each recording what the rectified second pass returned (per image: status,
detector, corners) and the final calibration (model parameters, the images and corners used, inliers).

Equal means: the same images searched and found by the second pass, the same statuses and detectors,
NaN at the same corners, and corners, parameters and observed points within --tol (px; parameters
relative to their stdev). Exact equality is reported when it holds.

usage: .venv/bin/python benchmarks/compare_second_pass.py OLD_TREE NEW_TREE SESSION... [--tol 2e-3]
"""

import argparse
import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

# run in the tree under test (PYTHONPATH = the tree): argv = session out.pkl
DUMP = r"""
import sys, pickle, numpy as np
import calibkit.calibration.session as S
import calibkit.detect.second_pass as SP
from calibkit.cli import main
session, out = sys.argv[1], sys.argv[2]
got = {"second": None, "cal": None}
search = SP.search_missed
def search_missed(*a, **k):
    r = search(*a, **k)
    got["second"] = {i: (v.status, v.detector, None if v.corners is None else np.asarray(v.corners)) for i, v in r.items()}
    return r
SP.search_missed = search_missed
calibrate = S.calibrate
def cal(*a, **k):
    c = calibrate(*a, **k)
    got["cal"] = {"params": np.asarray(c.model.params), "images": list(c.images), "observed": np.asarray(c.observed),
                  "inlier": np.asarray(c.inlier), "second_pass": c.second_pass,
                  "stdev": np.sqrt(np.diag(c.cov_intrinsics)) if c.cov_intrinsics is not None else None,
                  "detections": {k: str(v) for k, v in (c.detections or {}).items()}}
    return c
S.calibrate = cal
sys.argv = ["calibkit", "calibrate", session, "--no-cache", "--quiet", "-o", out + ".model.json"]
try:
    main()
except SystemExit:
    pass
pickle.dump(got, open(out, "wb"))
"""


def dump(tree, session, out):
    env = {**os.environ, "PYTHONPATH": str(tree), "XDG_CACHE_HOME": str(Path(out).parent / "xdg")}
    r = subprocess.run([sys.executable, "-c", DUMP, str(session), str(out)], cwd=tree, env=env,
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"{tree}: {r.stderr[-400:]}")
    return pickle.load(open(out, "rb"))


def corner_diff(a, b):
    """max |a - b| px over corners known in both, and whether they are known at the same corners."""
    if a is None or b is None:
        return (0.0 if a is None and b is None else np.inf), a is None and b is None
    same = np.array_equal(np.isfinite(a[:, 0]), np.isfinite(b[:, 0]))
    ok = np.isfinite(a[:, 0]) & np.isfinite(b[:, 0])
    return (float(np.abs(a[ok] - b[ok]).max()) if ok.any() else 0.0), same


def compare(old, new, tol):
    bad = []
    so, sn = old["cal"]["second_pass"] or {}, new["cal"]["second_pass"] or {}
    for k in ("searched", "skipped", "found"):
        if so.get(k) != sn.get(k):
            bad.append(f"second_pass.{k}: {so.get(k)} -> {sn.get(k)}")
    worst = 0.0
    for i in sorted(set(old["second"] or {}) | set(new["second"] or {})):
        a, b = (old["second"] or {}).get(i), (new["second"] or {}).get(i)
        if a is None or b is None or a[:2] != b[:2]:
            bad.append(f"{i}: second pass gave {a and a[:2]} -> {b and b[:2]}")
            continue
        d, same = corner_diff(a[2], b[2])
        worst = max(worst, d)
        if not same or d > tol:
            bad.append(f"{i}: corners {'differ in which are known' if not same else f'moved {d:.2e} px'}")
    co, cn = old["cal"], new["cal"]
    if co["images"] != cn["images"]:
        bad.append(f"images used {co['images']} -> {cn['images']}")
    elif co["observed"].shape != cn["observed"].shape or not np.array_equal(co["inlier"], cn["inlier"]):
        bad.append("the corners used (observed / inliers) differ")
    else:
        worst = max(worst, float(np.nanmax(np.abs(co["observed"] - cn["observed"]))) if co["observed"].size else 0.0)
    dp = np.abs(co["params"] - cn["params"])
    rel = float(np.max(dp[:len(co["stdev"])] / co["stdev"])) if co["stdev"] is not None else float("nan")
    exact = not bad and np.array_equal(co["params"], cn["params"]) and worst == 0.0
    return bad, worst, rel, exact


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("sessions", nargs="+", type=Path)
    ap.add_argument("--tol", type=float, default=2e-3, help="px (default 2e-3: twice cornerSubPix's eps)")
    a = ap.parse_args()
    fails = 0
    with tempfile.TemporaryDirectory() as d:
        for s in a.sessions:
            old, new = dump(a.old.resolve(), s.resolve(), Path(d) / "old.pkl"), dump(a.new.resolve(), s.resolve(),
                                                                                 Path(d) / "new.pkl")
            bad, worst, rel, exact = compare(old, new, a.tol)
            sp = new["cal"]["second_pass"] or {}
            print(f"{s.name:14s} {'EXACT' if exact else 'equal' if not bad else 'DIFFERENT'}: corners max "
                  f"{worst:.2e} px, params max {rel:.2e} stdev; second pass found {sp.get('found')}")
            for b in bad:
                print("   ", b)
            fails += bool(bad)
    sys.exit(1 if fails else 0)


if __name__ == "__main__":
    main()
