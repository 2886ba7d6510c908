"""find_ceiling's outputs, dumped at one commit and compared with another's, to the bit.

`dump OUT.pkl` runs find_ceiling on ../shared/rooms/laser-b's 14 photos (their true heights, and
again with sigma_height_m 0.01 and RANSAC seed 7), on 12 own 1280x720 renders and on the 640x480
default (40) and harder (25) rooms of benchmarks/bench_ceiling.py (seed 0), and pickles each
result's to_dict() (corners, their covariances and sigmas, lines, room, camera, reason; not
seconds). `compare A.pkl B.pkl` says which results differ and by how much (floats), and fails on
any other difference. Run the dump with the tree to test first on sys.path, e.g.

    cd OLD_TREE && PYTHONPATH=. python /path/to/ceiling_same_outputs.py dump /tmp/old.pkl
    cd NEW_TREE && PYTHONPATH=. python benchmarks/ceiling_same_outputs.py dump /tmp/new.pkl
    python benchmarks/ceiling_same_outputs.py compare /tmp/old.pkl /tmp/new.pkl
"""

import glob
import json
import math
import os
import pickle
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

LASER_B = Path(__file__).resolve().parents[2] / "shared" / "rooms" / "laser-b"


def dump(out_path):
    import cv2
    sys.path.insert(0, os.path.join(os.getcwd(), "benchmarks"))
    import bench_ceiling as B
    from calibkit.ceiling.corners import find_ceiling
    from calibkit.lens.files import load_model
    out = {}

    def rec(key, img, model, h, **kw):
        d = find_ceiling(img, model, h, **kw).to_dict()
        d.pop("seconds")
        out[key] = d

    root = Path(os.environ.get("LASER_B", LASER_B))
    m = load_model(root / "calib_results.txt")
    heights = {s["image"]: s["height_m"] for s in json.loads((root / "truth.json").read_text())["scenes"]}
    for f in sorted(glob.glob(str(root / "laser_*"))):
        name = Path(f).name
        img = cv2.imread(f)
        rec(("laserb", name), img, m, heights[name])
        rec(("laserb-s", name), img, m, heights[name], sigma_height_m=0.01, rng=7)
    m720, rooms = B.rooms_at(12, 0)
    for i, (img, t) in enumerate(rooms):
        rec(("own720", i), img, m720, t["ceiling_height_m"])
    m640 = B.upward_fisheye_model()
    for name, make, n in (("default", B.default_scene, 40), ("harder", B.stress_scene, 25)):
        for i, (img, t) in enumerate(B.render(m640, make, 0, n)):
            rec((name, i), img, m640, t["ceiling_height_m"])
    with open(out_path, "wb") as fh:
        pickle.dump(out, fh)
    print(f"{len(out)} results, {sum(bool(v['corners']) for v in out.values())} with corners -> {out_path}")


def _diff(x, y, path, worst):
    """The largest float difference of x and y (nested), raising on any other difference."""
    if isinstance(x, dict):
        assert x.keys() == y.keys(), path
        for k in x:
            _diff(x[k], y[k], path + (k,), worst)
    elif isinstance(x, (list, tuple)):
        assert len(x) == len(y), path
        for i, (u, v) in enumerate(zip(x, y)):
            _diff(u, v, path + (i,), worst)
    elif isinstance(x, float) and isinstance(y, float):
        if x != y and not (math.isnan(x) and math.isnan(y)) and abs(x - y) > worst[0]:
            worst[:] = [abs(x - y), path]
    else:
        assert x == y, (path, x, y)


def compare(a_path, b_path):
    with open(a_path, "rb") as fa, open(b_path, "rb") as fb:
        a, b = pickle.load(fa), pickle.load(fb)
    assert a.keys() == b.keys(), "not the same set of results"
    differ = 0
    for k in a:
        worst = [0.0, None]
        _diff(a[k], b[k], (k,), worst)
        if worst[1] is not None:
            differ += 1
            print(f"differs: {k}: largest float difference {worst[0]:.3g} at {worst[1]}")
    print(f"{len(a)} results compared: {len(a) - differ} equal to the bit, {differ} differ in floats")
    return 1 if differ else 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "dump":
        dump(sys.argv[2])
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        sys.exit(compare(sys.argv[2], sys.argv[3]))
    else:
        sys.exit(__doc__)
