"""The video path of `calibkit calibrate`: a video file (or a folder of frames with --every)
becomes a session of chosen frames (calibkit.frames), which calibrate then calibrates.
Not a command family of its own: calibrate.py registers the flags through `add_args`."""


def add_args(c):
    c.add_argument("--every", metavar="STEP",
                   help="with a video (default 0.25s) or a folder of frames (e.g. 5f): sample one frame every "
                        "STEP (0.25s, 250ms, 5f), then choose frames by sharpness, pose novelty and coverage")
    c.add_argument("--frames", metavar="DIR",
                   help="where the chosen frames go as a session folder (default ./<video name>.frames)")
    c.add_argument("--max-frames", type=int, default=None, metavar="N", help="choose at most N frames (default 30)")


def wanted(a) -> bool:
    """A video file, or a folder given with --every."""
    from pathlib import Path
    from ..frames.source import is_video
    return is_video(a.session) or (a.every is not None and Path(a.session).is_dir())


def prepare(a, command, progress):
    """Choose the frames of a.session into a session folder; returns (folder, frames.json document)."""
    from pathlib import Path
    import os
    from ..boards import board_from_toml
    from ..session_folder import read_toml, toml_table
    from ..errors import CalibkitError
    from ..frames import frames_session, parse_every, read_frame_decisions
    from ..frames.select import MAX_FRAMES
    from .common import board_args, check_output
    every = parse_every(a.every or "0.25s")
    if a.max_frames is not None and a.max_frames < 3:
        raise CalibkitError(f"--max-frames {a.max_frames}: a calibration needs at least 3 frames")
    src = Path(a.session)
    out = Path(a.frames or f"{src.resolve().stem if src.is_file() else src.resolve().name}.frames")
    check_output(out, inputs=[src], kind="dir", flag="--frames")
    size, square = board_args(a)
    toml = src / "session.toml" if src.is_dir() else None
    meta = {}
    if toml is not None and os.path.lexists(toml):
        meta = toml_table(read_toml(toml, "session.toml"), "board", str(toml))
    board = board_from_toml(meta, str(src), size, square)
    folder, _ = frames_session(src, board, out, every=every, max_frames=a.max_frames or MAX_FRAMES,
                               progress=progress, command=command)
    return folder, read_frame_decisions(folder)


def summary_lines(doc) -> list:
    """The frames table: chosen frames and why, then the rejections counted by kind (first few named)."""
    c = doc["counts"]
    lines = [f"frames  {sum(c.values())} sampled every {doc['every']} from {doc['source']}: {c['chosen']} chosen, "
             f"{c['blurred']} blurred, {c['duplicate']} duplicate pose, {c['no_board']} without a board"
             + (f", {c['not_needed']} not needed" if c["not_needed"] else "")]
    for f in doc["frames"]:
        if f["status"] == "chosen":
            t = "" if f["time_s"] is None else f" t={f['time_s']:6.2f}s"
            lines.append(f"  chosen   {f['frame']}{t}  {f['reason']}")
    for status in ("blurred", "duplicate"):
        for f in [f for f in doc["frames"] if f["status"] == status]:
            t = "" if f["time_s"] is None else f" t={f['time_s']:6.2f}s"
            lines.append(f"  rejected {f['frame']}{t}  {f['reason']}")
    return lines
