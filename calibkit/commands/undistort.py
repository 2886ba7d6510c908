"""calibkit undistort IMAGE --model M -o OUT: reproject a fisheye image."""


def register(sub):
    u = sub.add_parser("undistort", help="reproject a fisheye image through the model")
    u.add_argument("image")
    u.add_argument("--model", required=True)
    u.add_argument("--to", default="perspective", choices=["perspective", "cylindrical", "equirectangular"])
    u.add_argument("--fov", type=float, metavar="DEG", help="horizontal field of view of the output")
    u.add_argument("--size", metavar="WxH", help="output size (default: the input's)")
    u.add_argument("-o", "--output", required=True, metavar="OUT")
    u.set_defaults(run=run)


def run(a):
    """One line: the output, its geometry and the input's name."""
    from pathlib import Path
    from ..undistort import undistort_file
    from .common import check_output  # --fov and --size: OutputGeometry checks them (README, Plausible ranges)
    check_output(a.output, inputs=(a.image, a.model))
    geom = undistort_file(a.image, a.model, a.to, a.fov, a.size, a.output)
    print(f"{Path(a.output)}: {geom.describe()} from {Path(a.image).name}")
    return 0
