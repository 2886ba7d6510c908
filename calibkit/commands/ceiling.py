"""calibkit ceiling IMAGE --model M: ceiling corners, the room's size, the camera in the room."""


def register(sub):
    ce = sub.add_parser("ceiling", help="ceiling corners (ceilmarks) from an upward-looking fisheye image")
    ce.add_argument("image")
    ce.add_argument("--model", required=True)
    hb = ce.add_mutually_exclusive_group(required=True)
    hb.add_argument("--height", type=float, metavar="METRES", help="ceiling height above the camera")
    hb.add_argument("--baseline", type=float, metavar="METRES", help="measure the height with the laser dot")
    ce.add_argument("--sigma-height", type=float, default=0.0, metavar="METRES", help="1-sigma of --height")
    ce.add_argument("--debug-image", metavar="OUT.png")
    ce.add_argument("--json", action="store_true")
    ce.set_defaults(run=run)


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
    from .common import check_flag, check_output, print_json
    for flag, v in (("--height", a.height), ("--sigma-height", a.sigma_height), ("--baseline", a.baseline)):
        check_flag("ceiling", flag, v)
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
