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
    from ..ceiling.corners import cmd_ceiling
    return cmd_ceiling(a.image, a.model, height_m=a.height, baseline_m=a.baseline, as_json=a.json,
                       debug_image=a.debug_image, sigma_height_m=a.sigma_height)
