"""calibkit export MODEL --to T -o FILE: a model for another tool."""


def register(sub):
    e = sub.add_parser("export", help="write a model for another tool")
    e.add_argument("model")
    e.add_argument("--to", required=True, choices=["calibkit", "ocamcalib", "mrcal", "opencv-fisheye"])
    e.add_argument("-o", "--output", required=True, metavar="FILE")
    e.add_argument("--fov", type=float, metavar="DEG", help="the field of view the export must hold over")
    e.add_argument("--json", action="store_true")
    e.set_defaults(run=run)


def run(a):
    from ..export import cmd_export
    return cmd_export(a.model, a.to, a.output, as_json=a.json, fov_deg=a.fov)
