"""calibkit laser IMAGE --model M: the ceiling height from the laser dot; laser calibrate: the rig."""

from .common import metres


def register(sub):
    from .batch import EXIT_RULE, add_batch_args
    la = sub.add_parser("laser", help="ceiling height from the laser dot (or: laser calibrate SHOTS ...)",
                        description="calibkit laser IMAGE... --model M [--baseline 0.22]: ceiling height from the "
                        "laser dot; IMAGE may be several paths, globs or folders (one row or JSON line per image; "
                        f"{EXIT_RULE}).  calibkit laser calibrate (SHOTS.csv | IMAGE=HEIGHT ...) --model M "
                        "--baseline 0.22 -o RIG.json: fit the laser's direction from shots at known heights.")
    la.add_argument("args", nargs="+", metavar="IMAGE... | calibrate SHOTS")
    la.add_argument("--model", required=True)
    la.add_argument("--baseline", type=metres, default=0.22, metavar="LENGTH",
                    help="the laser's offset from the camera centre along +x, 22cm or 0.22 (metres; default 0.22)")
    la.add_argument("--tilt", type=float, default=None, metavar="DEG", help="the laser's known tilt (default 0)")
    la.add_argument("--rig", metavar="RIG.json", help="a rig from `calibkit laser calibrate` (replaces --tilt)")
    la.add_argument("--band", type=float, metavar="PX", help="search this far either side of the laser's curve")
    la.add_argument("--off", metavar="IMAGE", help="the laser-off photo of the same pose (one IMAGE): differenced, "
                    "whatever both photos hold (glints, lamps) cancels")
    la.add_argument("--fit", default="direction", choices=["direction", "tilt", "line"], help="(calibrate)")
    la.add_argument("-o", "--output", metavar="RIG.json", help="(calibrate) where to write the rig")
    la.add_argument("--json", action="store_true", help="one JSON object (several images: one JSON line each)")
    add_batch_args(la, "auto")
    la.set_defaults(run=run)


def run(a):
    from ..errors import CalibkitError
    from .common import check_output
    if a.rig and a.tilt is not None:
        raise CalibkitError(f"--tilt {a.tilt:g} with --rig {a.rig}: the rig holds the laser's direction; give one")
    a.tilt = 0.0 if a.tilt is None else a.tilt
    if a.args[0] == "calibrate":
        import os
        if a.scheduler is not None:
            raise CalibkitError("--scheduler runs a batch of images; laser calibrate fits one rig here")
        from ..laser.rigfit import read_shots
        if not a.output or len(a.args) < 2:
            raise CalibkitError("laser calibrate needs shots (SHOTS.csv or IMAGE=HEIGHT ...) and -o RIG.json")
        shots = a.args[1] if len(a.args) == 2 and "=" not in a.args[1] else a.args[1:]
        pairs, seen = read_shots(shots), {}
        for img, _ in pairs:  # the same photo twice would count its dot twice in the fit
            key = os.path.realpath(img)
            if key in seen:
                raise CalibkitError(f"shot {img}: the same image as shot {seen[key]}; each shot counts once")
            seen[key] = img
        inputs = [a.model, a.rig] + ([shots] if isinstance(shots, str) else []) + [img for img, _ in pairs]
        check_output(a.output, inputs=inputs)
        return run_calibrate(pairs, a.model, a.baseline, a.output, fit=a.fit, as_json=a.json)
    from .batch import is_batch, scheduled
    if is_batch(a.args) or scheduled(a):
        if a.off:
            raise CalibkitError("laser --off takes one IMAGE (the laser-on photo of the same pose), without "
                                "--scheduler")
        return run_batch_heights(a)
    return run_height(a.args[0], a.model, a.baseline, a.tilt, as_json=a.json, rig_path=a.rig, band_px=a.band,
                      off_path=a.off)


def run_height(image_path, model_path, baseline_m=0.22, tilt_deg=0.0, as_json=False, rig_path=None,
               band_px=None, off_path=None) -> int:
    """`calibkit laser IMAGE --model M [--baseline 0.22] [--tilt DEG] [--rig RIG.json] [--json]`.

    Prints the height, its 1-sigma uncertainty, the dot pixel and the confidence (or one
    JSON object: ok, reason, height_m, sigma_m, dot_px, confidence, sigma_px,
    sigma_parts, miss_m, image, model, rig, candidates, seconds, notes). Returns 0 when
    a dot is found, 1 when there is no credible dot (ok false and the reason; no height);
    bad input raises CalibkitError (exit 2).
    """
    from ..laser.find import height_from_files
    from .common import print_json
    r, doc = height_from_files(image_path, model_path, baseline_m, tilt_deg, rig_path=rig_path, band_px=band_px,
                               off_path=off_path)
    if as_json:
        print_json(doc)
        return 0 if r.ok else 1
    if not r.ok:
        print(f"{image_path}: no laser dot: {r.reason}")
        return 1
    p = r.sigma_parts
    model_part = "no stdev in the model" if p["model_m"] is None else f"model {100 * p['model_m']:.1f} cm"
    print(f"{image_path}: ceiling {r.height_m:.3f} m +- {r.sigma_m:.3f} m (1 sigma) above the camera; "
          f"dot ({r.dot_px[0]:.2f}, {r.dot_px[1]:.2f}) px +- {r.sigma_px:.2f} px; confidence {r.confidence:.2f}")
    print(f"  sigma: pixel {100 * p['pixel_m']:.1f} cm, {model_part}, rig {100 * p['rig_m']:.1f} cm; "
          f"the ray misses the beam by {1000 * r.miss_m:.1f} mm; {1000 * r.seconds:.0f} ms")
    return 0


def _setup(model_path, rig_path, baseline_m, tilt_deg, band_px):
    """The batch's set-up, made before the workers fork (they inherit it, the laser stage's
    modules imported once): the model, the rig."""
    from ..laser import find  # noqa: F401
    from ..laser.rig import LaserRig, load_rig
    from ..lens.files import load_model
    rig = load_rig(rig_path) if rig_path else LaserRig(baseline_m, tilt_deg)
    return {"model": load_model(model_path), "rig": rig, "model_path": model_path, "band_px": band_px}


def _work(st, path):
    from ..laser.find import height_from_files
    r, doc = height_from_files(path, st["model_path"], band_px=st["band_px"], model=st["model"], rig=st["rig"])
    return ("ok" if r.ok else "none"), doc


def _header(w):
    return f"{'image':{w}s}  height m  +- m (1 sigma)  dot (x, y) px      confidence      ms"


def _row(status, d, seconds, w):
    if status != "ok":
        return f"{d['image']:{w}s}  no laser dot: {d['reason']}"
    x, y = d["dot_px"]
    return (f"{d['image']:{w}s}  {d['height_m']:8.3f}  {d['sigma_m']:14.3f}  ({x:7.2f}, {y:7.2f})  "
            f"{d['confidence']:10.2f}  {1000 * seconds:6.0f}")


def _together(results, setup):
    """The batch's photos of one level ceiling together (calibkit.laser.find.agreement): a dot
    no other photo confirms is reported as unconfirmed, no height; an ambiguous photo takes
    the spot the other photos see (found again near it, in this process, with setup(): the
    batch's set-up, made only when a photo needs it)."""
    from ..laser.find import agreement, height_from_files
    docs = [d if s in ("ok", "none") else None for s, d, _ in results]
    dots = [(d["dot_px"] if d and d["ok"] else None,
             [c["px"] for c in d["candidates"] if c["credible"]] if d else [],
             bool(d and (d["reason"] or "").startswith("ambiguous"))) for d in docs]
    out = list(results)
    for k, act in enumerate(agreement(dots)):
        if act is None or docs[k] is None:
            continue
        s, d, sec = results[k]
        if act[0] == "unconfirmed":
            d = {**d, "ok": False, "reason": act[1], "height_m": None, "sigma_m": None, "dot_px": None,
                 "confidence": 0.0, "sigma_px": None, "sigma_parts": None, "miss_m": None}
            out[k] = ("none", d, sec)
        else:
            st = setup()
            r, d2 = height_from_files(d["image"], st["model_path"], band_px=st["band_px"], model=st["model"],
                                      rig=st["rig"], near_px=act[1])
            if r.ok:
                d2["reason"] = f"of the spots on the curve, the one {act[2]} other photo(s) see"
                out[k] = ("ok", d2, sec)
    return out


def run_batch_heights(a) -> int:
    """`calibkit laser IMAGE... --model M`: every image's height, one table row (or JSON line,
    run_height's object) per image in input order, the photos' agreement used (:func:`_together`);
    see calibkit.commands.batch."""
    from .batch import batch_runner, expand_images, run_batch
    paths = expand_images(a.args)
    args = (a.model, a.rig, a.baseline, a.tilt, a.band)
    from functools import cache
    setup = cache(lambda: _setup(*args))
    with batch_runner(a) as runner:
        return run_batch(paths, _work, _setup, args, row=_row, header=_header, as_json=a.json, runner=runner,
                         quiet=a.quiet, desc="laser", together=lambda res: _together(res, setup))


def run_calibrate(shots, model_path, baseline_m, out_path, fit="direction", as_json=False) -> int:
    """`calibkit laser calibrate (SHOTS.csv | IMAGE=HEIGHT ...) --model M --baseline 0.22 -o RIG.json
    [--fit direction|tilt|line] [--json]`: fit the laser's direction and write the rig.
    Prints the tilts and the per-shot residuals (or one JSON object: rig, residuals,
    height_rms_m, rig_path). Returns 0; bad input or a shot without a credible dot
    raises CalibkitError (exit 2), nothing written."""
    from pathlib import Path
    from ..laser.rigfit import calibrate_from_files
    from .common import print_json
    doc = calibrate_from_files(shots, model_path, baseline_m, out_path, fit)
    if as_json:
        print_json(doc)
        return 0
    res, rig, rms = doc["residuals"], doc["rig"], doc["height_rms_m"]
    w = max(len(Path(r["image"]).name) for r in res)
    print(f"{'shot':{w}s}  height m  fitted m  residual cm  miss mm")
    for r in res:
        print(f"{Path(r['image']).name:{w}s}  {r['height_m']:8.3f}  {r['height_fit_m']:8.3f}  "
              f"{100 * r['residual_m']:11.2f}  {1000 * r['miss_m']:7.1f}")
    o = rig["origin_m"]
    print(f"laser: origin ({o[0]:.3f}, {o[1]:.3f}, {o[2]:.3f}) m, tilt {rig['tilt_deg']:.3f} +- "
          f"{rig['tilt_sigma_deg']:.3f} deg, side tilt {rig['side_tilt_deg']:.3f} +- {rig['side_tilt_sigma_deg']:.3f} "
          f"deg; height RMS {100 * rms:.2f} cm over {len(res)} shot(s)")
    print(f"rig    {doc['rig_path']}")
    return 0
