"""calibkit synth session|room|sequence OUT: rendered data with ground truth."""

from .common import check_replace, command_line, length


def register(sub):
    s = sub.add_parser("synth", help="render synthetic data with ground truth")
    ss = s.add_subparsers(dest="what", required=True, metavar="WHAT")
    sp = ss.add_parser("session", help="a calibration session (checkerboard, ChArUco or AprilGrid) rendered "
                                       "through a known model")
    sp.add_argument("out", help="folder to create")
    sp.add_argument("--model", help="true model (default: calibkit's built-in 190-degree fisheye)")
    sp.add_argument("--views", type=int, default=15)
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--board", default=None, metavar="[KIND:]COLSxROWS",
                    help="the board, as every command takes it: checkerboard inner corners (default 9x6), "
                         "charuco:COLSxROWS squares (default 10x7), aprilgrid:COLSxROWS tags (default 6x4)")
    sp.add_argument("--kind", choices=("checkerboard", "charuco", "aprilgrid"), default=None,
                    help="the target kind alone, at its default size (the older spelling of --board KIND:...)")
    sp.add_argument("--square", type=length, default=None, metavar="LENGTH",
                    help="square side (aprilgrid: tag side), 40mm or 0.04 (metres); default 40mm (aprilgrid 45mm)")
    sp.add_argument("--marker", type=length, default=None, metavar="LENGTH",
                    help="charuco: marker side (default 0.75 x the square)")
    sp.add_argument("--dictionary", default=None,
                    help="charuco: ArUco dictionary (default 5x5_100); aprilgrid: AprilTag family (default 36h11)")
    sp.add_argument("--spacing", type=float, default=None, metavar="RATIO",
                    help="aprilgrid: gap between tags / tag side (default 0.3)")
    sp.add_argument("--cut", action="store_true",
                    help="boards reach beyond the image edge (their corners outside are null in truth.json)")
    sp.add_argument("--noise", type=float, default=2.0, help="Gaussian noise sigma, grey levels")
    sp.add_argument("--blur", type=float, default=0.7, help="Gaussian blur sigma, px")
    sp.add_argument("--overwrite", action="store_true")
    sp.set_defaults(run=run_session)
    sr = ss.add_parser("room", help="an upward-looking fisheye's views of rooms, with laser dot and truth")
    sr.add_argument("out", help="folder to create")
    sr.add_argument("--model", help="camera model (default: calibkit's 170-degree upward fisheye)")
    sr.add_argument("--n", type=int, default=12, help="number of images")
    sr.add_argument("--seed", type=int, default=0)
    sr.add_argument("--appearance", metavar="CLASS", default=None,
                    help="camera appearance class each image draws from: white-core, red, dim, jpeg, motion-blur, "
                         "awb, clip-low, small-red, small-red-jpeg (default: the renderer's default development)")
    sr.add_argument("--overwrite", action="store_true")
    sr.set_defaults(run=run_room)
    sq = ss.add_parser("sequence", help="a SLAM sequence: the 2017 thesis's circle in its 4 m x 10 m room, "
                                        "with a table")
    sq.add_argument("out", help="folder to create")
    sq.add_argument("--model", help="camera model (default: calibkit's 170-degree upward fisheye)")
    sq.add_argument("--seed", type=int, default=0)
    sq.add_argument("--steps", type=int, default=150)
    sq.add_argument("--photo-every", type=int, default=10)
    sq.add_argument("--no-table", action="store_true", help="no table on the path")
    sq.add_argument("--table-photo", type=int, metavar="K", help="put the table over photo K (0 = the first)")
    sq.add_argument("--appearance", metavar="CLASS", default=None,
                    help="camera appearance class each photo draws from (as synth room --appearance)")
    sq.add_argument("--overwrite", action="store_true")
    sq.set_defaults(run=run_sequence)


def _model(path):
    """The --model file, or None (the renderer's default lens)."""
    if not path:
        return None
    from ..lens.files import load_model
    return load_model(path)


SESSION_DEFAULTS = {"checkerboard": ("9x6", 0.04), "charuco": ("10x7", 0.04), "aprilgrid": ("6x4", 0.045)}


def run_session(a):
    from ..boards import make_board, parse_board_override, parse_board_spec
    from ..errors import CalibkitError
    from ..synth import default_true_model, render_session
    check_replace(a.out, a.overwrite)
    named, given = parse_board_override(a.board)  # a bare size is the --kind's (checkerboard by default)
    if named and a.kind and named != a.kind:
        raise CalibkitError(f"synth: --board {a.board} is a {named} board, --kind says {a.kind}: give one of them")
    a.kind = named or a.kind or "checkerboard"
    size, square = SESSION_DEFAULTS[a.kind]
    square = a.square if a.square is not None else square
    for flag, value, kinds in (("--marker", a.marker, ("charuco",)), ("--spacing", a.spacing, ("aprilgrid",)),
                               ("--dictionary", a.dictionary, ("charuco", "aprilgrid"))):
        if value is not None and a.kind not in kinds:
            raise CalibkitError(f"synth: {flag} is for {' or '.join(kinds)} boards, not {a.kind}")
    marker = (0.75 * square if a.marker is None else a.marker) if a.kind == "charuco" else None
    board = make_board(a.kind, given or parse_board_spec(size)[1], square, marker, a.dictionary, a.spacing,
                       where="synth")
    model = _model(a.model) if a.model else default_true_model()
    out = render_session(a.out, model, board=board, views=a.views, seed=a.seed,
                         noise_sigma=a.noise, blur_px=a.blur, overwrite=a.overwrite, cut=a.cut)
    print(f"wrote {out}")
    return 0


def run_room(a):
    """Render a room set (default model: the 170-degree upward fisheye)."""
    from ..synth.room import render_room_set
    check_replace(a.out, a.overwrite)
    path = render_room_set(a.out, _model(a.model), n=a.n, seed=a.seed, overwrite=a.overwrite,
                           command=command_line(), appearance=a.appearance)
    print(f"wrote {path} ({a.n} images)")
    return 0


def run_sequence(a):
    """Render a SLAM sequence (default: the 2017 thesis's experiment) and say what it holds."""
    import json
    from ..synth.sequence import render_sequence
    check_replace(a.out, a.overwrite)
    path = render_sequence(a.out, _model(a.model), seed=a.seed, steps=a.steps, photo_every=a.photo_every,
                           overwrite=a.overwrite, table=not a.no_table, table_photo=a.table_photo,
                           command=command_line(), appearance=a.appearance)
    doc = json.loads((path / "truth.json").read_text())
    tab = doc["table"]
    rm = doc["room"]
    under = f", photo {tab['photo']} (step {tab['step']}) under the table" if tab else ""
    print(f"wrote {path}")
    print(f"{a.steps} steps, {len(doc['photos'])} photos{under}; circle r = {doc['circle']['radius_m']:.2f} m in a "
          f"{rm['width_m']:g} x {rm['length_m']:g} x {rm['height_m']:g} m room, ceiling "
          f"{doc['ceiling_height_above_camera_m']:g} m above the camera")
    return 0
