"""Laser height on rendered rooms: is the dot found where it is visible, never a wrong
dot, how far the height is from the truth, and how honest the predicted sigma is.

1. Rooms: N (default 40) random rooms (calibkit.synth.room.random_scene, seeded) seen by
   the 170-degree upward fisheye, the ceiling 2.2-3.2 m above the camera, 1-4 lamps
   each, red glints (red lamp rims, red spots) in two of three, a bright window in every
   other one, the laser (0.22 m baseline, no tilt) off in every eighth; exposure,
   noise and vignetting random as in the bundled set. Counted: truth-visible dots
   (on the ceiling, in the image, not on a lamp, not occluded), and of those the
   discernible ones: the renderer's truth compares the image with and without the dot
   (same noise) and calls it discernible when it changes some channel by 5 noise sigmas
   or more (not: in a lamp's glow that saturates every channel round it; nothing to see
   by the pixels alone, whatever the detector). A found dot is correct if the truth is visible and it
   is within 1 px of the true dot; anything else found is a WRONG dot.
2. Impostors: the laser off and a red glint exactly where the dot would be (must be
   refused), and the laser on with a glint 8-25 cm from it along the curve (found or
   refused, never wrong).
3. Tilt: a laser tilted 0.5 degree: the height an untilted rig gives at 2.7 m, and
   after `calibrate_rig` from shots at 2.2, 2.7 and 3.2 m, at 5 other heights.

Per-image time is find_dot's own CPU time (time.process_time; the image in memory; the
first call, which loads jax's compiled programs, is reported apart).

4. 1280x720 (the per-photo goal's size): default rooms and impostors through the same lens
   fitted to 1280x720 (calibkit.lens.presets.upward_fisheye_model), the same table row.

5. Shared photo sets (--shared, default ../shared/rooms: laser-b and laser-real from a second renderer and
   real dots, skipped when absent): per class found (height within 3 cm) / dots, wrong, the worst |error| in cm
   and in sigmas, beside the thesis's annex-D rule; and the wall time of `calibkit laser` per 1280x720 photo,
   alone in a new process and per photo in a batch (--only-shared: just this part).

Each of parts 1-4 runs per appearance class (calibkit.synth.appearance: white-core, red, dim,
jpeg, motion-blur, awb, clip-low, small-red, small-red-jpeg; 'default' is the renderer's default development), and
the table prints found / discernible / wrong, the height error and the impostors per
class.

Run: .venv/bin/python benchmarks/bench_laser.py [--n ROOMS_PER_CLASS] [--seed S] [--classes a,b] [--n720 N]
     [--shared DIR] [--only-shared]
"""

import argparse
import math
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as calibkit's CLI runs (calibkit/cli.py), before numpy loads

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def red_saturated(img, dot_px):
    """Fraction of the ring 5..9 px around the true dot whose red channel is saturated."""
    x, y = dot_px
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    rr = np.hypot(xx - x, yy - y)
    ring = (rr >= 5) & (rr <= 9)
    return float((img[:, :, 2][ring] >= 250).mean())


def render(model, rng, room, pose, laser, glints, cls=None):
    """One render; cls : an appearance class (calibkit.synth.appearance.CLASSES), drawn
    from rng after the scene, or None (the renderer's default development)."""
    from calibkit.synth.appearance import draw_appearance
    from calibkit.synth.room import render_room
    app = None if cls is None else draw_appearance(cls, rng)
    return render_room(model, room, pose, laser=laser, glints=glints, exposure=float(rng.uniform(0.75, 1.3)),
                       noise_sigma=float(rng.uniform(1.0, 2.5)), vignetting=float(rng.uniform(0.2, 0.45)), rng=rng,
                       appearance=app)


def judge(r, tr):
    """'correct', 'wrong', 'refused' (and the px error when correct)."""
    L = tr["laser"]
    if not r.ok:
        return "refused", None
    if not L["visible"] or L["dot_px"] is None:
        return "wrong", None
    err = float(np.hypot(*(np.array(r.dot_px) - L["dot_px"])))
    return ("correct", err) if err <= 1.0 else ("wrong", err)


def rooms(model, n, seed, cls=None):
    from calibkit.laser.find import LaserRig, find_dot
    from calibkit.synth.room import Laser, random_scene
    rig = LaserRig(0.22)
    rows, times = [], []
    first = None
    for k, sq in enumerate(np.random.SeedSequence(seed).spawn(n)):
        rng = np.random.default_rng(sq)
        glints, window, on = k % 3 != 2, k % 2 == 0, k % 8 != 7
        room, pose, g = random_scene(rng, heights=(2.2, 3.2), bright_window=window, glints=glints)
        img, tr = render(model, rng, room, pose, Laser(on=on), g, cls)
        t = time.process_time()  # CPU: the steady figure on a shared machine
        r = find_dot(img, model, rig)
        dt = time.process_time() - t
        if first is None:
            first = dt
        else:
            times.append(dt)
        L = tr["laser"]
        verdict, err = judge(r, tr)
        rows.append({"k": k, "on": on, "visible": L["visible"], "discernible": L["discernible"],
                     "contrast": L["contrast_bgr"], "on_lamp": L["on_lamp"],
                     "red_sat": red_saturated(img, L["dot_px"]) if L["visible"] else None, "verdict": verdict, "px_err": err,
                     "H": tr["ceiling_height_m"], "r": r, "glints": glints, "window": window})
    return rows, times, first


def impostors(model, n, seed, cls=None):
    from calibkit.laser.find import LaserRig, find_dot
    from calibkit.synth.room import Lamp, Laser, random_scene
    out = {"off": [], "near": [], "glow_off": [], "glow_on": []}
    for k, sq in enumerate(np.random.SeedSequence(seed).spawn(4 * n)):
        rng = np.random.default_rng(sq)
        room, pose, g = random_scene(rng, heights=(2.2, 3.2), glints=True)
        H = room.height_m - pose.z_m
        R, t0 = pose.R_world_cam, pose.t_world_cam
        dot_w = R @ np.array([0.22, 0.0, H]) + t0
        fwd = R @ np.array([1.0, 0.0, 0.0])
        if k < n:  # laser off, a red glint where the dot would be
            g = (*g, (*(dot_w + rng.uniform(-0.01, 0.01) * fwd), float(rng.uniform(0.5, 3.0))))
            img, tr = render(model, rng, room, pose, Laser(on=False), g, cls)
            out["off"].append(judge(find_dot(img, model, LaserRig(0.22)), tr)[0])
        elif k < 2 * n:  # laser on, a glint 8-25 cm from the dot along the curve
            a = float(rng.uniform(0.08, 0.25)) * (1 if rng.random() < 0.5 else -1)
            g = (*g, (*(dot_w + a * fwd), float(rng.uniform(0.5, 3.0))))
            img, tr = render(model, rng, room, pose, Laser(on=True), g, cls)
            out["near"].append(judge(find_dot(img, model, LaserRig(0.22)), tr)[0])
        else:  # a bright lamp 0.4-0.5 m from the dot (its glow saturates the red there) and a
            # glint on the curve: where the dot would be with the laser off, 5-20 cm off with it on
            ang = float(rng.uniform(0, 2 * math.pi))
            dl = float(rng.uniform(0.4, 0.5))
            lamp = Lamp(float(dot_w[0] + dl * math.cos(ang)), float(dot_w[1] + dl * math.sin(ang)), 0.6, 0.6,
                        float(rng.uniform(5.0, 8.0)))
            room = replace(room, lamps=(*room.lamps, lamp))
            on = k >= 3 * n
            a = float(rng.uniform(0.05, 0.2)) * (1 if rng.random() < 0.5 else -1) if on else 0.0
            g = (*g, (*(dot_w + a * fwd), float(rng.uniform(0.5, 3.0))))
            img, tr = render(model, rng, room, pose, Laser(on=on), g, cls)
            out["glow_on" if on else "glow_off"].append(judge(find_dot(img, model, LaserRig(0.22)), tr)[0])
    return out


def tilt(model, seed):
    from calibkit.laser import LaserRig, calibrate_rig, find_dot
    from calibkit.synth.room import CameraPose, Laser, Room, render_room
    rng = np.random.default_rng(seed)

    def shot(H):
        room = Room(5.0, 6.0, H + 0.3, lamps=((1.2, 1.5, 0.6, 0.6),))
        pose = CameraPose(2.4, 3.1, 0.3, float(rng.uniform(0, 2 * math.pi)))
        img, _ = render_room(model, room, pose, laser=Laser(tilt_deg=0.5), rng=rng)
        return img

    r27 = find_dot(shot(2.7), model, LaserRig(0.22))
    rig, res = calibrate_rig([(shot(H), H) for H in (2.2, 2.7, 3.2)], model, 0.22)
    errs = []
    for H in (2.3, 2.5, 2.7, 2.9, 3.1):
        r = find_dot(shot(H), model, rig)
        errs.append((H, r.height_m - H if r.ok else None, r.sigma_m))
    return r27, rig, res, errs


def annex_d(bgr):
    """The 2017 thesis's first finder (its annex D): red minus green above 30 at half scale, the hit nearest
    the image centre; (x, y) full-scale pixel or None."""
    import cv2
    r, g = bgr[..., 2].astype(int), bgr[..., 1].astype(int)
    m = cv2.resize(((r - g) > 30).astype(np.uint8), None, fx=0.5, fy=0.5, interpolation=cv2.INTER_NEAREST)
    ys, xs = np.nonzero(m)
    if len(xs) == 0:
        return None
    k = np.argmin((xs - m.shape[1] / 2) ** 2 + (ys - m.shape[0] / 2) ** 2)
    return 2.0 * xs[k], 2.0 * ys[k]


def photo_set(folder):
    """A folder of photos with a truth.json (laser_pixel, height_m, cls; laser_pixel null: laser off): per class,
    photos, dots, found (height within 3 cm), wrong (off by more, or any dot with the laser off), the worst
    |error| of the found ones in cm and in sigmas, and the annex-D rule's found (within 8 px) and wrong."""
    import json
    import cv2
    from calibkit.laser.find import LaserRig, find_dot
    from calibkit.lens import load_model
    truth = json.loads((folder / "truth.json").read_text())
    model = load_model(folder / "calib_results.txt")
    rig = LaserRig(float(truth.get("baseline_m", 0.22)))
    rows = {}
    for sc in truth["scenes"]:
        r = rows.setdefault(sc.get("cls", "-"), dict(photos=0, dots=0, found=0, wrong=0, cm=0.0, sig=0.0, d=0, dw=0))
        img = cv2.imread(str(folder / sc["image"]))
        res, dot, t = find_dot(img, model, rig), sc.get("laser_pixel"), annex_d(img)
        r["photos"] += 1
        if dot is None:
            r["wrong"] += res.ok
            r["dw"] += t is not None
            continue
        r["dots"] += 1
        if res.ok:
            e = res.height_m - sc["height_m"]
            if abs(e) > 0.03:
                r["wrong"] += 1
            else:
                r["found"] += 1
            r["cm"], r["sig"] = max(r["cm"], 100 * abs(e)), max(r["sig"], abs(e) / res.sigma_m)
        if t is not None:
            ok = math.hypot(t[0] - dot[0], t[1] - dot[1]) <= 8
            r["d"] += ok
            r["dw"] += not ok
    return rows


def shared_part(root):
    """The shared photo sets under root (laser-b, laser-real; skipped when absent), and the wall time of
    `calibkit laser` per 1280x720 photo: one photo in a new process, and per photo of a batch."""
    import subprocess
    sets = [root / n for n in ("laser-b", "laser-real") if (root / n / "truth.json").exists()]
    if not sets:
        print(f"shared photo sets: none under {root} (skipped)")
        return
    print("shared photo sets (found: height within 3 cm; wrong: off by more, or a dot with the laser off; worst over "
          "every reported dot, in cm and in its own sigmas; annex D: within 8 px)")
    print(f"{'set/class':34s} {'photos':>6s} {'dots':>4s} {'found':>5s} {'wrong':>5s} {'worst cm':>8s} "
          f"{'sigmas':>6s} | {'annex D found':>13s} {'wrong':>5s}")
    for folder in sets:
        for cls, r in sorted(photo_set(folder).items()):
            print(f"{folder.name + '/' + cls:34s} {r['photos']:6d} {r['dots']:4d} {r['found']:5d} {r['wrong']:5d} "
                  f"{r['cm']:8.2f} {r['sig']:6.2f} | {r['d']:13d} {r['dw']:5d}")
    exe = ROOT / ".venv" / "bin" / "calibkit"
    folder = sets[0]
    imgs = sorted(str(p) for p in folder.iterdir() if p.suffix in (".png", ".jpg"))
    model = str(folder / "calib_results.txt")
    t = time.perf_counter()
    subprocess.run([str(exe), "laser", imgs[0], "--model", model], capture_output=True)
    single = time.perf_counter() - t
    t = time.perf_counter()
    subprocess.run([str(exe), "laser", *imgs, "--model", model], capture_output=True)
    batch = (time.perf_counter() - t) / len(imgs)
    print(f"wall time per 1280x720 photo ({folder.name}): {single:.2f} s alone (a new `calibkit laser` process), "
          f"{batch:.3f} s per photo in a batch of {len(imgs)} (one process, its default pool; load average "
          f"{os.getloadavg()[0]:.1f})")


def class_summary(cls, rows, times, imp):
    """One table line of an appearance class, and the lines of its misses and wrong dots."""
    seeable = [r for r in rows if r["discernible"]]
    correct = [r for r in rows if r["verdict"] == "correct"]
    wrong = [r for r in rows if r["verdict"] == "wrong"]
    n_found = sum(r["verdict"] == "correct" for r in seeable)
    if correct:
        e = 100 * np.array([r["r"].height_m - r["H"] for r in correct])
        z = np.array([(r["r"].height_m - r["H"]) / r["r"].sigma_m for r in correct])
        herr = (f"{e.mean():+6.2f} {np.sqrt((e ** 2).mean()):5.2f} {np.abs(e).max():5.2f}  "
                f"{np.sqrt((z ** 2).mean()):4.2f} {np.abs(z).max():5.2f}")
    else:
        herr = f"{'-':>6} {'-':>5} {'-':>5}  {'-':>4} {'-':>5}"
    imp_s = " ".join(f"{v.count('refused') + v.count('correct')}/{len(v)}" for v in imp.values())
    imp_w = sum(v.count("wrong") for v in imp.values())
    ms = 1e3 * statistics.median(times) if times else float("nan")
    line = (f"{cls:12s} {len(rows):4d} {sum(r['visible'] for r in rows):4d} {len(seeable):5d} {n_found:5d} "
            f"{len(wrong):5d}  {herr}  {imp_s:>19s} {imp_w:5d} {ms:6.0f}")
    notes = []
    for r in rows:
        if r["discernible"] and r["verdict"] != "correct":
            notes.append(f"    {cls}: missed room {r['k']} (contrast BGR {r['contrast']}): {r['r'].reason[:150]}")
        if r["verdict"] == "wrong":
            notes.append(f"    {cls}: WRONG room {r['k']}: {r['r'].dot_px} visible={r['visible']} px err={r['px_err']}")
    for kind, v in imp.items():
        if v.count("wrong"):
            notes.append(f"    {cls}: WRONG impostor(s) '{kind}': {v.count('wrong')}")
    return line, notes, len(wrong) + imp_w


def main():
    from calibkit.synth.appearance import CLASSES
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("n_legacy", nargs="?", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, default=15, help="rooms per appearance class (default 15)")
    ap.add_argument("--seed", type=int, default=2027)
    ap.add_argument("--classes", default=",".join(["default", *CLASSES]),
                    help="comma-separated appearance classes; 'default' is the renderer's default development (no appearance)")
    ap.add_argument("--no-tilt", action="store_true", help="skip the tilt calibration part")
    ap.add_argument("--n720", type=int, default=15, help="default rooms at 1280x720 (0: none)")
    ap.add_argument("--shared", default=str(ROOT.parent / "shared" / "rooms"),
                    help="folder holding the shared photo sets laser-b and laser-real (skipped when absent)")
    ap.add_argument("--only-shared", action="store_true", help="only the shared photo sets and the wall times")
    a = ap.parse_args()
    n = a.n_legacy if a.n_legacy is not None else a.n
    if a.only_shared:
        shared_part(Path(a.shared))
        return 0
    from calibkit.synth.room import upward_fisheye_model
    model = upward_fisheye_model()
    t0 = time.perf_counter()
    n_imp = max(4, n // 4)
    print(f"laser height per appearance class: {n} rendered rooms per class (seed {a.seed}), ceiling 2.2-3.2 m, "
          f"1-4 lamps, glints in 2 of 3, a bright window in every other, laser off in every 8th; impostors "
          f"{n_imp} of each kind per class")
    print("  found: of the discernible dots (visible, and the dot raises some channel, or the red excess "
          "R - max(G, B), by >= 5 noise sigmas); wrong: a dot reported where there is none or > 1 px off")
    print("  impostors refused-or-correct / n: off = laser off, glint where the dot would be; near = glint 8-25 cm "
          "along the curve; glow_off / glow_on = the same beside a bright lamp")
    print(f"{'class':12s} {'n':>4s} {'vis':>4s} {'disc':>5s} {'found':>5s} {'wrong':>5s}  {'H err cm: mean RMS worst':>24s}"
          f"  {'e/s':>4s} {'|e/s|':>5s}  {'imp off near gOff gOn':>19s} {'wrong':>5s} {'ms/im':>6s}")
    notes, n_wrong, first = [], 0, None
    for cls in a.classes.split(","):
        c = None if cls == "default" else cls
        rows, times, f1 = rooms(model, n, a.seed, c)
        first = f1 if first is None else first
        imp = impostors(model, n_imp, a.seed + 1, c)
        line, nt, w = class_summary(cls, rows, times, imp)
        print(line, flush=True)
        notes += nt
        n_wrong += w
    if a.n720:
        from calibkit.lens.presets import upward_fisheye_model as fisheye
        m720 = fisheye((1280, 720))
        rows, times, _ = rooms(m720, a.n720, a.seed)
        line, nt, w = class_summary("1280x720", rows, times, impostors(m720, max(2, a.n720 // 4), a.seed + 1))
        print(line, flush=True)
        notes += nt
        n_wrong += w
    print("  (H err over the correctly found dots; e/s: RMS of error / predicted sigma, |e/s|: its largest; ms/im: median "
          f"find_dot CPU time, the first call ({1e3 * first:.0f} ms, loads jax's compiled programs) apart; "
          f"load average {os.getloadavg()[0]:.1f})")
    for line in notes:
        print(line)
    if not a.no_tilt:
        r27, rig, res, errs = tilt(model, a.seed + 2)
        print(f"tilt 0.5 deg: an untilted rig reads {r27.height_m:.3f} m at 2.700 m (bias "
              f"{100 * (r27.height_m - 2.7):+.1f} cm; linearised (H^2/b) tilt = "
              f"{100 * 2.7 ** 2 / 0.22 * math.radians(0.5):.1f} cm)")
        print(f"  calibrated from 2.2/2.7/3.2 m: tilt {rig.tilt_deg:.4f} +- {rig.tilt_sigma_deg:.4f} deg, side tilt "
              f"{rig.side_tilt_deg:+.4f} +- {rig.side_tilt_sigma_deg:.4f} deg; then at "
              + ", ".join(f"{H:.1f} m {100 * e:+.2f} cm (sigma {100 * s:.2f})" if e is not None else f"{H:.1f} m refused"
                          for H, e, s in errs))
    shared_part(Path(a.shared))
    print(f"total {time.perf_counter() - t0:.0f} s")
    return 1 if n_wrong else 0


if __name__ == "__main__":
    sys.exit(main())
