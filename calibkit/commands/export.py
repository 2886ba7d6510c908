"""calibkit export MODEL --to T -o FILE: a model for another tool."""

from .common import check_output, print_json


def register(sub):
    e = sub.add_parser("export", help="write a model for another tool")
    e.add_argument("model")
    e.add_argument("--to", required=True, choices=["calibkit", "ocamcalib", "mrcal", "opencv-fisheye"])
    e.add_argument("-o", "--output", required=True, metavar="FILE")
    e.add_argument("--fov", type=float, metavar="DEG", help="the field of view the export must hold over")
    e.add_argument("--json", action="store_true")
    e.set_defaults(run=run)


def run(a):
    """One line (or one JSON object) with the target, its lens model, the region and the fit
    error. CalibkitError (bad model file, refused export) propagates for the CLI to print."""
    import time
    from ..export import export_model
    from ..lens.files import load_model
    check_output(a.output, inputs=(a.model,))
    t0 = time.perf_counter()
    model = load_model(a.model)
    fit = export_model(model, a.to, a.output, fov_deg=a.fov, source=a.model)
    seconds = time.perf_counter() - t0
    if a.json:
        print_json({**fit.to_dict(), "path": str(a.output), "source": str(a.model),
                    "source_fov_deg": model.fov_deg, "seconds": seconds})
    else:
        print(f"{fit.summary()} -> {a.output}  ({seconds:.1f} s)")
    return 0
