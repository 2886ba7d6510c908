"""calibkit ceiling IMAGE --model M: ceiling corners, the room's size, the camera in the room."""

from .common import metres


def register(sub):
    from .batch import EXIT_RULE, add_batch_args
    ce = sub.add_parser("ceiling", help="ceiling corners (ceilmarks) from an upward-looking fisheye image",
                        description="calibkit ceiling IMAGE... --model M (--height H | --baseline B): the ceiling's "
                        "corners; IMAGE may be several paths, globs or folders (one row or JSON line per image; "
                        f"{EXIT_RULE}).")
    ce.add_argument("images", nargs="+", metavar="IMAGE")
    ce.add_argument("--model", required=True)
    hb = ce.add_mutually_exclusive_group(required=True)
    hb.add_argument("--height", type=metres, metavar="LENGTH", help="ceiling height above the camera, 2.6m or 2.6 (metres)")
    hb.add_argument("--baseline", type=metres, metavar="LENGTH", help="measure the height with the laser dot")
    ce.add_argument("--sigma-height", type=metres, default=0.0, metavar="LENGTH", help="1-sigma of --height")
    ce.add_argument("--debug-image", metavar="OUT.png", help="one image only: also draw what was found")
    ce.add_argument("--json", action="store_true", help="one JSON object (several images: one JSON line each)")
    add_batch_args(ce, "auto")
    ce.set_defaults(run=run)


def _setup(model_path, height_m, baseline_m, sigma_height_m):
    """The batch's set-up, made before the workers fork (they inherit it): the model, the
    ceiling stage's modules and the model's per-pixel ray maps (0.3-0.4 s at 1280x720)."""
    from ..ceiling import corners  # noqa: F401
    from ..ceiling.edges import geometry
    from ..lens.files import load_model
    model = load_model(model_path)
    geometry(model)
    return {"model": model, "model_path": model_path, "height_m": height_m,
            "baseline_m": baseline_m, "sigma_height_m": sigma_height_m}


def _work(st, path):
    from ..ceiling.corners import ceiling_from_files
    res, doc = ceiling_from_files(path, st["model_path"], height_m=st["height_m"], baseline_m=st["baseline_m"],
                                  sigma_height_m=st["sigma_height_m"], model=st["model"])
    return ("ok" if res.corners else "none"), doc


def _header(w):
    return f"{'image':{w}s}  corners  walls  height m  room (w x l) m       ms"


def _row(status, d, seconds, w):
    walls = sum(1 for ln in d["lines"] if ln.get("wall"))
    if status != "ok" and not walls:
        return f"{d['image']:{w}s}  nothing found: {d['reason']}"
    room = f"{d['room']['width_m']:.3f} x {d['room']['length_m']:.3f}" if d["room"] else "-"
    h = "-" if d["height_m"] is None else f"{d['height_m']:.3f}"
    note = f"  {d['reason']}" if d["reason"] else ""
    return f"{d['image']:{w}s}  {len(d['corners']):7d}  {walls:5d}  {h:>8s}  {room:>15s}  {1000 * seconds:7.0f}{note}"


def run_batch_ceiling(a) -> int:
    """`calibkit ceiling IMAGE... --model M ...`: one table row (or JSON line, run's object) per
    image in input order; see calibkit.commands.batch."""
    from ..errors import CalibkitError
    from .batch import batch_runner, expand_images, run_batch
    if a.debug_image is not None:
        raise CalibkitError("--debug-image takes one image (without --scheduler): run it on the image to look at")
    paths = expand_images(a.images)
    with batch_runner(a) as runner:
        return run_batch(paths, _work, _setup, (a.model, a.height, a.baseline, a.sigma_height), row=_row,
                         header=_header, as_json=a.json, runner=runner, quiet=a.quiet, desc="ceiling")


def run(a):
    """`calibkit ceiling IMAGE --model M (--height H | --baseline B) [--json] [--debug-image OUT]`.

    Prints the corners (camera frame, metres), the walls, the room and the camera's place
    in it, or one JSON object (--json). Returns 0 when corners were found, 1 when honestly
    none (the output says why: no ceiling, no walls, one wall, no laser dot; the JSON
    then has empty corners and the reason); bad input raises CalibkitError (exit 2).
    """
    import math
    from pathlib import Path
    from ..ceiling.corners import ceiling_from_files
    from .common import check_output, print_json
    from .batch import is_batch, scheduled
    if is_batch(a.images) or scheduled(a):
        return run_batch_ceiling(a)
    a.image = a.images[0]
    check_output(a.debug_image, inputs=(a.image, a.model), flag="--debug-image")
    res, doc = ceiling_from_files(a.image, a.model, height_m=a.height, baseline_m=a.baseline,
                                  sigma_height_m=a.sigma_height, debug_image=a.debug_image)
    code = 0 if res.corners else 1
    if a.json:
        print_json(doc)
        return code
    name = Path(a.image).name
    if not (res.corners or any(ln.wall for ln in res.lines)):
        print(f"{name}: nothing found: {res.reason}")
        return code
    sig = f", +- {100 * res.sigma_height_m:.1f} cm" if res.sigma_height_m else ""
    print(f"{name}: {len(res.corners)} corner(s), {sum(ln.wall for ln in res.lines)} wall(s); ceiling "
          f"{res.height_m:.3f} m above the camera ({doc['height_source']}{sig}); {1000 * doc['seconds']:.0f} ms")
    if res.corners:
        print("corner  pixel (x, y)        x m      y m      z m   sigma cm")
        for i, c in enumerate(res.corners):
            px = "outside the image  " if c.pixel is None else f"({c.pixel[0]:6.1f}, {c.pixel[1]:6.1f})   "
            print(f"{i:6d}  {px}{c.xyz_m[0]:7.3f}  {c.xyz_m[1]:7.3f}  {c.xyz_m[2]:7.3f}  {100 * c.sigma_m:8.2f}"
                  + ("  extrapolated" if c.extrapolated else ""))
    print("wall  direction deg  distance m  sigma cm  points  rms px")
    for i, ln in enumerate(res.lines):
        if ln.wall:
            print(f"{i:4d}  {math.degrees(ln.direction_rad):13.1f}  {ln.distance_m:10.3f}  "
                  f"{100 * ln.sigma_distance_m:8.2f}  {ln.inliers:6d}  {ln.rms_px:6.2f}")
    if res.room:
        r = res.room
        print(f"room    {r['width_m']:.3f} x {r['length_m']:.3f} m (+- {100 * r['sigma_width_m']:.1f}, "
              f"{100 * r['sigma_length_m']:.1f} cm), area {r['area_m2']:.2f} m2 (+- {r['sigma_area_m2']:.2f})")
    if res.camera_in_room:
        c = res.camera_in_room
        print(f"camera  at ({c['x_m']:.3f}, {c['y_m']:.3f}) m, yaw {c['yaw_deg']:.2f} deg in corner {c['corner']}'s "
              f"frame (x along one wall into the room, y along the other, z up)")
    if res.reason:
        print(f"note    {res.reason}")
    return code
