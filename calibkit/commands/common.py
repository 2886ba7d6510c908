"""What every command shares: stderr lines, JSON on stdout, the command line as provenance."""

import shlex
import sys


def eprint(*a):
    print(*a, file=sys.stderr, flush=True)


def print_json(doc):
    """One JSON object on stdout; NaN and infinity as null (JSON has neither)."""
    from ..jsonable import dumps
    print(dumps(doc), flush=True)


_ARGV = None  # the arguments cli.main was given; None: this process's command line


def set_argv(argv):
    global _ARGV
    _ARGV = None if argv is None else list(argv)


def command_line() -> str:
    """The command as the user typed it (or as cli.main was called), for provenance."""
    return shlex.join(["calibkit", *(sys.argv[1:] if _ARGV is None else _ARGV)])


def board_args(a):
    """--board as given ('[KIND:]COLSxROWS', checked here, before any work) or None, and --square
    in metres or None: what read_session and board_from_toml take as `board` and `square_m`."""
    from ..boards import parse_board_spec
    if a.board:
        parse_board_spec(a.board)
    return a.board or None, a.square


def add_board_args(sp, what="overrides session.toml"):
    """--board and --square in the one board grammar every command takes (`calibkit pattern`'s):
    the size in the kind's own units, a kind before it optional; a length with its unit."""
    sp.add_argument("--board", metavar="[KIND:]COLSxROWS",
                    help=f"the board's size, {what}: checkerboard inner corners (8x6), ChArUco squares "
                         "(charuco:11x8, as OpenCV counts them), AprilGrid tags (aprilgrid:6x4)")
    sp.add_argument("--square", type=length, metavar="LENGTH",
                    help=f"square edge (AprilGrid: tag edge), {what}: 30mm, 3cm, 0.03m or 0.03 (metres)")


def length(text) -> float:
    """argparse type: a board's length with its unit, or a bare number of metres (boards.parse_length)."""
    return _parsed_length(text, board=True)


def metres(text) -> float:
    """argparse type: a height, baseline or sigma with its unit ('2.6m', '22cm'), or a bare number
    of metres ('2.6'); its range is the command's (check_numbers)."""
    return _parsed_length(text, board=False)


def _parsed_length(text, board):
    import argparse
    from ..boards import parse_length
    from ..errors import CalibkitError
    try:
        return parse_length(text, board=board)
    except CalibkitError as e:
        if str(text).strip().lower().lstrip("+-") in ("nan", "inf", "infinity"):
            return float(text)  # check_numbers refuses it, naming the flag's range
        raise argparse.ArgumentTypeError(str(e)) from None


# ---- checks made before any work ------------------------------------------------------------

def _same_file(a, b) -> bool:
    import os
    try:
        if os.path.realpath(a) == os.path.realpath(b):
            return True
        return os.path.exists(a) and os.path.exists(b) and os.path.samefile(a, b)
    except OSError:
        return False


def _writable_dir(d) -> bool:
    """atomic.writable_dir (a name of this module's, so that a test can stand in for it)."""
    from ..atomic import writable_dir
    return writable_dir(d)


def check_output(path, *, inputs=(), kind="file", flag="-o"):
    """Refuse, before any work, an output `path` (kind "file" or "dir") that cannot be written:
    a file target that is an existing folder (a dir target that is an existing file), a parent
    folder that does not exist or is not writable, or the same file as one of `inputs`.
    Raises CalibkitError naming the flag and the path; returns the path."""
    import os
    from ..errors import CalibkitError
    if path is None:
        return path
    import stat
    from ..atomic import file_kind, os_reason
    p = os.fspath(path)
    if not p:
        raise CalibkitError(f"{flag}: an empty path")
    check_output_name(p, flag)
    if kind == "file" and p.endswith(("/", os.sep)):  # `-o newdir/` means a folder, not a file named newdir
        raise CalibkitError(f"{flag} {p}: names a folder (it ends in /); give a file name")
    try:
        st = os.stat(p)  # through symlinks: what a write would replace or write into
    except FileNotFoundError:
        st = None  # a new file (or a dangling symlink, which the atomic rename replaces)
    except OSError as e:
        raise CalibkitError(f"{flag} {p}: {os_reason(e)}") from None
    if kind == "file" and st is not None and stat.S_ISDIR(st.st_mode):
        raise CalibkitError(f"{flag} {p}: is an existing folder, not a file name")
    if kind == "file" and st is not None and not stat.S_ISREG(st.st_mode):
        # the atomic rename would replace a device, a pipe or a socket (or the symlink to one,
        # as /dev/stdout is) with a regular file
        raise CalibkitError(f"{flag} {p}: is {file_kind(st.st_mode)}, not a regular file; write to a file")
    if kind == "dir" and st is not None and not stat.S_ISDIR(st.st_mode):
        raise CalibkitError(f"{flag} {p}: exists and is not a folder")
    for src in inputs:
        if src is not None and _same_file(p, src):
            raise CalibkitError(f"{flag} {p}: is the input {src}; write the output elsewhere")
        if src is not None and kind == "dir" and _inside(src, p):
            # a folder output is replaced as a whole: it must not hold what the command reads
            raise CalibkitError(f"{flag} {p}: holds the input {src}, which writing it would delete; "
                                "write the output elsewhere")
    parent = os.path.dirname(os.path.abspath(p))
    if kind == "dir" and os.path.isdir(p):
        if not _writable_dir(p):
            raise CalibkitError(f"{flag} {p}: the folder is not writable")
        parent = os.path.dirname(os.path.abspath(p.rstrip("/") or p))
    if not os.path.isdir(parent):
        if kind == "dir":  # folders are created with their parents: the nearest existing one must be writable
            probe = parent
            while probe and not os.path.exists(probe):
                probe = os.path.dirname(probe)
            if os.path.isdir(probe) and _writable_dir(probe):
                return path
        raise CalibkitError(f"{flag} {p}: the folder {parent} does not exist")
    if not _writable_dir(parent):
        raise CalibkitError(f"{flag} {p}: the folder {parent} is not writable")
    return path


def _inside(src, folder) -> bool:
    """True when `src` lies inside `folder` (after symlinks)."""
    import os
    a, d = os.path.realpath(src), os.path.realpath(folder)
    return a != d and os.path.commonpath([a, d]) == d


NAME_MAX = 255  # the longest file name (one path component) Linux's file systems take, bytes


def check_output_name(p, flag="-o"):
    """Refuse an output path with a component longer than NAME_MAX bytes or a NUL (CalibkitError)."""
    import os
    from ..errors import CalibkitError
    if "\0" in p:
        raise CalibkitError(f"{flag} {p!r}: a path with a NUL character")
    for part in p.split(os.sep):
        if len(os.fsencode(part)) > NAME_MAX:
            raise CalibkitError(f"{flag} {p[:80]}...: a file name of {len(os.fsencode(part))} bytes, longer than "
                                f"the {NAME_MAX} a file system takes")


def check_replace(out, overwrite, mark=None, flag="--overwrite"):
    """Refuse, before any work, a non-empty folder `out` that the command would replace without
    `overwrite` (unless it holds `mark`, an earlier output's own file), naming the flag that would."""
    import os
    from ..errors import CalibkitError
    if (out is not None and os.path.isdir(out) and os.listdir(out) and not overwrite
            and not (mark and os.path.exists(os.path.join(out, mark)))):
        raise CalibkitError(f"{out}: folder exists and is not empty ({flag} replaces it)")


def session_inputs(session) -> list:
    """Every file a command reads from a session folder: its session.toml and its images
    (session_folder.session_images). Outputs are checked against all of them (check_output)."""
    from pathlib import Path
    path = Path(session)
    if not path.is_dir():
        return [path]
    from ..session_folder import session_images
    try:
        return [path / "session.toml", *session_images(path)[1]]
    except OSError:
        return [path / "session.toml"]


def check_range(value, flag, lo=None, hi=None, *, lo_open=False, hi_open=False, unit="", override=None):
    """Refuse a value outside its plausible range (see README, "Plausible ranges") with one line
    naming the flag and the range. NaN and infinities never pass. `override`: (the environment
    variable or flag that lifts the upper limit, whether it is set); the hard limits stay.
    Returns the value (None passes through)."""
    import math
    from ..errors import CalibkitError
    if value is None:
        return value
    v = float(value)
    env, lifted = override if override else (None, False)
    lo_ok = lo is None or (v > lo if lo_open else v >= lo)
    hi_ok = lifted or hi is None or (v < hi if hi_open else v <= hi)
    if math.isfinite(v) and lo_ok and hi_ok:
        return value
    left = "" if lo is None else f"{lo:g} {'<' if lo_open else '<='} "
    right = "" if hi is None or lifted else f" {'<' if hi_open else '<='} {hi:g}"
    rng = f"{left}{flag.lstrip('-')}{right}{(' ' + unit) if unit else ''}"
    more = f" ({env} lifts the upper limit)" if env and math.isfinite(v) and lo_ok else ""
    raise CalibkitError(f"{flag} {value:g}: outside the plausible range {rng}{more}")


def implausible_allowed() -> bool:
    """CALIBKIT_ALLOW_IMPLAUSIBLE=1 lifts the upper plausibility limits (a hall, a long rig)."""
    import os
    return os.environ.get("CALIBKIT_ALLOW_IMPLAUSIBLE", "") not in ("", "0")


# The plausible ranges of numeric flags: flag -> (low, high, unit, low excluded, high excluded).
# The low limits are physical (a height, a baseline, a band must be > 0) and always hold; the high
# limits are plausibility and CALIBKIT_ALLOW_IMPLAUSIBLE=1 lifts them. README "Plausible ranges".
RANGES = {
    "ceiling --height": (0.1, 20.0, "m", False, False),
    "ceiling --sigma-height": (0.0, 2.0, "m", False, False),
    "ceiling --baseline": (0.0, 2.0, "m", True, False),
    "laser --baseline": (0.0, 2.0, "m", True, False),
    "slam run --height": (0.1, 20.0, "m", False, False),
    "slam run --sigma-height": (0.0, 2.0, "m", True, False),  # a zero sigma is never right: a tape is +-5 mm
    "laser --band": (1.0, 500.0, "px", False, False),  # narrower than a pixel is no strip to search
    "laser --tilt": (-45.0, 45.0, "deg", False, False),
    "export --fov": (0.0, 360.0, "deg", True, False),
    "slam experiment --runs": (1, 1000, "", False, False),
    "synth --noise": (0.0, 50.0, "grey levels", False, False),
    "synth --blur": (0.0, 10.0, "px", False, False),
    "synth --views": (3, 500, "", False, False),
    "synth --n": (1, 10000, "", False, False),
    "synth --steps": (1, 100000, "", False, False),
    "synth --photo-every": (1, 100000, "", False, False),
    "synth --table-photo": (0, 100000, "", False, False),
    "synth --square": (0.0, 10.0, "m", True, True),
    "synth --marker": (0.0, 10.0, "m", True, True),
    "synth --spacing": (0.0, 2.0, "", True, True),
    "detect --square": (0.0, 10.0, "m", True, True),
    "calibrate --square": (0.0, 10.0, "m", True, True),
    "calibrate --max-frames": (3, 10000, "", False, False),
    "capture-plan --next": (0, 100, "", False, False),
    "--workers": (1, 256, "", False, False),
    "--seed": (0, None, "", False, False),  # numpy's generators take a seed >= 0
}
# limits of geometry or of the libraries, never lifted
HARD_HIGH = {"export --fov", "laser --tilt", "synth --square", "synth --marker", "synth --spacing",
             "detect --square", "calibrate --square", "--seed"}


def check_numbers(a, command):
    """Every numeric flag of the parsed arguments `a` of `command` ("synth session", "laser", ...)
    against its plausible range in RANGES, before any work: the one check of every int and float
    flag (argparse's int/float parse them; NaN and infinity never pass). A key without a command
    ("--seed") holds for every command with that flag."""
    for key in RANGES:
        cmd, _, flag = key.rpartition(" ")
        value = getattr(a, flag.lstrip("-").replace("-", "_"), None)
        if value is None or isinstance(value, (bool, str, list)):
            continue
        if not cmd or command == cmd or command.startswith(cmd + " "):
            check_flag(cmd, flag, value)


def check_flag(command, flag, value):
    """check_range with the range RANGES[f"{command} {flag}"]."""
    key = f"{command} {flag}".strip()
    lo, hi, unit, lo_open, hi_open = RANGES[key]
    override = None if key in HARD_HIGH else ("CALIBKIT_ALLOW_IMPLAUSIBLE=1", implausible_allowed())
    return check_range(value, flag, lo, hi, lo_open=lo_open, hi_open=hi_open, unit=unit, override=override)


def recalibrate_with_warning(model, session, *, progress, log, command):
    """calibration.session.recalibrate_model_session with its note, if any, printed as a warning."""
    from ..calibration.session import recalibrate_model_session as again
    cal, board, note = again(model, session, progress=progress, log=log, command=command)
    if note:
        eprint(f"calibkit: warning: {note}")
    return cal, board
