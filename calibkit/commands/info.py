"""calibkit info MODEL: print a model file (calibkit JSON or OCamCalib calib_results.txt)."""


from .common import print_json


def register(sub):
    i = sub.add_parser("info", help="print a model file")
    i.add_argument("model")
    i.add_argument("--json", action="store_true")
    i.set_defaults(run=run)


def fov_fields(m) -> dict:
    """The headline field-of-view figures of a model for --json, trusted first (None: unknown)."""
    r = m.trusted
    return {"trusted_fov_deg": None if r is None else r.fov_deg,
            "trusted_cone_deg": None if r is None else r.cone_deg,
            "trusted_blind_theta_deg": None if r is None else r.blind_theta_deg,
            "extrapolated_fov_deg": m.fov_deg,
            "observed_fov_deg": m.provenance.get("observed_fov_deg")}


def fov_line(m) -> str:
    """The field of view as info and calibrate print it: trusted first, the extrapolated limit beside."""
    r = m.trusted
    extra = f"extrapolated to {m.fov_deg:.1f} deg (the polynomial's limit inside the image)"
    if r is None:
        return ("  field of view: trusted unknown (the file has no trusted region: made before calibkit stored one, "
                f"or imported); {extra}")
    if r.fov_deg == 0:
        return (f"  field of view: no direction trusted (the model's error or uncertainty exceeds "
                f"{r.threshold_px:g} px everywhere; see the warnings); {extra}")
    cone = (f"trusted in every direction within {r.cone_deg:.1f} deg" if r.cone_deg > 0
            else f"trusted from {r.blind_theta_deg:.1f} deg off axis outward (blind centre)" if r.blind_theta_deg > 0
            else "no cone trusted in every direction (a direction without corners)")
    return f"  field of view: trusted {r.fov_deg:.1f} deg ({cone}); {extra}"


def run(a):
    from ..lens import field, layout
    from ..lens.files import load_model, model_to_dict
    m = load_model(a.model)
    if a.json:
        print_json({**fov_fields(m), **model_to_dict(m)})
        return 0
    sd = m.stdev if m.stdev is not None else [float("nan")] * len(m.params)
    print(f"{m.lensmodel}  image {m.image_size[0]}x{m.image_size[1]}  fast-path error {m.fast_error_px:.2g} px")
    print(fov_line(m))
    # a sensor field's coefficients are summed up in a line, not listed (zip stops at the OCam part)
    for name, v, s in zip(layout.params_info(m.order), layout.ocam_part(m.params, m.order), sd):
        print(f"  {name:3s} {v: .9g}" + ("" if s != s else f"  +- {s:.3g}"))
    if m.field_shape is not None:
        print(f"  {field.describe(layout.field_block(m.params, m.order), m.image_size)}")
    cx, cy = (float(v) for v in m.center)
    print(f"  centre  calibkit (x, y) = ({cx:.6f}, {cy:.6f}), 0-based, integer = pixel centre")
    print(f"          calib_results.txt (row, column) = ({cy:.6f}, {cx:.6f}), 0-based (C convention)")
    print(f"          OCamCalib MATLAB ocam_model.xc = {cy + 1:.6f}, .yc = {cx + 1:.6f}, 1-based")
    if "centre_convention" in m.provenance:
        print(f"          this file's centre: {m.provenance['centre_convention']}")
    for k in ("date", "command", "rms_px", "images_used", "outliers"):
        if k in m.provenance:
            print(f"  {k}: {m.provenance[k]}")
    return 0
