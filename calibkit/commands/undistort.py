"""calibkit undistort IMAGE... --model M -o OUT: reproject fisheye images."""


def register(sub):
    from .batch import EXIT_RULE, add_batch_args
    u = sub.add_parser("undistort", help="reproject a fisheye image through the model",
                       description="calibkit undistort IMAGE... --model M -o OUT: reproject through the model. "
                       "IMAGE may be several paths, globs or folders; -o is then a folder (each output keeps its "
                       "input's file name) or a pattern with {stem} or {name} (out/{stem}.png); every output is "
                       f"checked before any work and none may be an input. {EXIT_RULE}.")
    u.add_argument("images", nargs="+", metavar="IMAGE")
    u.add_argument("--model", required=True)
    u.add_argument("--to", default="perspective", choices=["perspective", "cylindrical", "equirectangular"])
    u.add_argument("--fov", type=float, metavar="DEG", help="horizontal field of view of the output")
    u.add_argument("--size", metavar="WxH", help="output size (default: the input's)")
    u.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="the output image; several images: a folder or a pattern such as out/{stem}.png")
    u.add_argument("--json", action="store_true", help="one JSON object per image (image, output, geometry, seconds)")
    add_batch_args(u, "thread")
    u.set_defaults(run=run)


def _doc(image, out, geom, seconds):
    return {"image": str(image), "output": str(out), "to": geom.kind, "size": list(geom.size),
            "fov_deg": geom.fov_deg, "vfov_deg": geom.vfov_deg, "geometry": geom.describe(), "seconds": seconds}


def run(a):
    """One line: the output, its geometry and the input's name (or one JSON object)."""
    import time
    from pathlib import Path
    from ..undistort import undistort_file
    from .batch import is_batch, scheduled
    from .common import check_output, print_json  # --fov and --size: OutputGeometry checks them
    if is_batch(a.images) or scheduled(a):
        return run_batch_undistort(a)
    image = a.images[0]
    check_output(a.output, inputs=(image, a.model))
    t0 = time.perf_counter()
    geom = undistort_file(image, a.model, a.to, a.fov, a.size, a.output)
    if a.json:
        print_json(_doc(image, a.output, geom, time.perf_counter() - t0))
    else:
        print(f"{Path(a.output)}: {geom.describe()} from {Path(image).name}")
    return 0


def _setup(model_path, to, fov_deg, size, outputs):
    """The model read and the remap table built (or loaded from the cache) once."""
    from ..lens.files import load_model
    from ..undistort import cached_remap_table, geometry
    model = load_model(model_path)
    cached_remap_table(model, geometry(to, fov_deg, size, model))
    return {"model": model, "model_path": model_path, "to": to, "fov_deg": fov_deg, "size": size,
            "outputs": outputs}


def _work(st, path):
    import time
    from ..undistort import undistort_file
    t0 = time.perf_counter()
    out = st["outputs"][path]
    geom = undistort_file(path, st["model_path"], st["to"], st["fov_deg"], st["size"], out, model=st["model"])
    return "ok", _doc(path, out, geom, time.perf_counter() - t0)


def _header(w):
    return f"{'image':{w}s}  output  (ms)"


def _row(status, d, seconds, w):
    return f"{d['image']:{w}s}  -> {d['output']}  ({1000 * seconds:.0f} ms)"


def run_batch_undistort(a) -> int:
    """`calibkit undistort IMAGE... --model M -o DIR|PATTERN`: every output named and checked
    first (batch.name_outputs), then one row (or JSON line) per image in input order."""
    from pathlib import Path
    from ..errors import CalibkitError
    from .batch import batch_runner, expand_images, name_outputs, run_batch
    def writable(outs):
        import cv2
        for ext in sorted({Path(o).suffix.lower() for o in outs}):
            if not ext or not cv2.haveImageWriter(f"x{ext}"):
                raise CalibkitError(f"-o {a.output}: cannot write images of type {ext or '(no extension)'!r} "
                                    "(use .png, .jpg, .tif, .bmp)")

    paths = expand_images(a.images)
    with batch_runner(a) as runner:  # connected before name_outputs makes any folder
        outs = name_outputs(paths, a.output, inputs=[a.model], check=writable)
        return run_batch(paths, _work, _setup, (a.model, a.to, a.fov, a.size, dict(zip(paths, outs))), row=_row,
                         header=_header, as_json=a.json, runner=runner, quiet=a.quiet, desc="undistort")
