"""From a video (or a folder of frames) to a session folder of the chosen frames.

The folder is an ordinary session (images/*.png, session.toml with the board) that
`calibration.session.calibrate`, the report and the cross-check read as any other,
plus frames.json: every sampled frame's decision (chosen, or rejected and why) and
what it was measured with. The chosen frames' corners seed the session's corner cache,
so the calibration does not detect them again.
"""

import hashlib
import json
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from .. import atomic
from ..boards import Board, board_toml
from ..detect import detect_image
from ..errors import CalibkitError
from ..pool import progress as progress_bar
from ..jsonable import dumps
from .select import BLUR_FACTOR, COVERAGE_GRID, DUPLICATE_FRACTION, MAX_FRAMES, SHARP_QUANTILE, select_frames
from .sharpness import edge_measures
from .source import frame_source

FRAMES_FILE = "frames.json"
FRAMES_FORMAT = "calibkit-frames"


def scan_frames(source, board: Board, every, *, progress=True):
    """[{frame, index, time_s, corners | None, edge_width_px, no_board_reason, png}] for every
    sampled frame (png: the frame's PNG bytes, kept only where a board was found), image size,
    fps. Detection by detect.detect_image; the edge width by frames.sharpness.edge_measures, with
    the median contrast of the video's boards."""
    frames, total, fps = frame_source(source, every)
    out, size = [], None
    bar = progress_bar(frames, total=total, desc=f"frames {Path(source).name}", unit="frame", file=sys.stderr,
               disable=not progress)
    for f in bar:
        fsize = (int(f.gray.shape[1]), int(f.gray.shape[0]))
        size = size or fsize
        if fsize != size:
            raise CalibkitError(f"{source}: {f.name} is {fsize[0]}x{fsize[1]}, the first frame {size[0]}x{size[1]}")
        r = detect_image(f.name + ".png", board, image=f.gray, partial=False)  # frames are chosen among whole boards
        rec = {"frame": f.name, "index": f.index, "time_s": f.time_s, "corners": None, "edge_width_px": None,
               "no_board_reason": r.reason, "png": None, "result": None}
        if r.status == "found":
            ok, buf = cv2.imencode(".png", f.gray)
            if not ok:
                raise CalibkitError(f"OpenCV could not encode {f.name} as PNG")
            spread, contrast = edge_measures(f.gray, r.corners, board)
            rec.update(corners=r.corners, spread=spread, contrast=contrast, png=buf.tobytes(), result=r)
        out.append(rec)
    if not out:
        raise CalibkitError(f"{source}: no frames read")
    # one contrast for the whole video (frames.sharpness): most frames are sharp, so the median is a sharp one's
    c = [r["contrast"] for r in out if r["corners"] is not None and np.isfinite(r["contrast"])]
    ref = float(np.median(c)) if c else float("nan")
    for r in out:
        if r["corners"] is not None:
            r["edge_width_px"] = ref * r["spread"]
    return out, size, fps


def frames_session(source, board: Board, out_dir, *, every, max_frames=MAX_FRAMES, progress=True,
                   overwrite=False, command=None):
    """Scan `source` (video file or folder of frames), choose frames (frames.select), write
    out_dir as a session of the chosen frames; returns (out_dir Path, [FrameDecision]).

    out_dir is built in a temporary sibling and renamed into place (atomic.building_dir); an
    existing non-empty out_dir is replaced only when overwrite=True or it holds a frames.json
    (an earlier run's output). Raises CalibkitError when no frame shows the board."""
    from ..detect.cache import corners_doc, to_entry
    out = Path(out_dir)
    overwrite = overwrite or (out / FRAMES_FILE).is_file()
    atomic.check_dir_target(out, overwrite)
    recs, size, fps = scan_frames(source, board, every, progress=progress)
    decisions = select_frames(recs, size, max_frames=max_frames)
    chosen = [(r, d) for r, d in zip(recs, decisions) if d.status == "chosen"]
    if not chosen:
        found = sum(r["corners"] is not None for r in recs)
        raise CalibkitError(f"{source}: no usable frame: {found} of {len(recs)} sampled frame(s) show the "
                            f"{board.spec()} board" + (", all blurred" if found else ""))
    doc = {"format": FRAMES_FORMAT, "version": 1, "source": str(Path(source).resolve()), "every": every.text(),
           "fps": fps, "image_size": list(size), "board": board.spec(), "command": command,
           "settings": {"blur_factor": BLUR_FACTOR, "sharp_quantile": SHARP_QUANTILE,
                        "duplicate_fraction": DUPLICATE_FRACTION, "coverage_grid": list(COVERAGE_GRID),
                        "max_frames": int(max_frames)},
           "counts": {s: sum(d.status == s for d in decisions)
                      for s in ("chosen", "blurred", "duplicate", "no_board", "not_needed")},
           "frames": [d.to_dict() for d in decisions]}
    with atomic.building_dir(out, overwrite) as tmp:
        (tmp / "images").mkdir()
        entries = []
        for r, d in chosen:
            name = r["frame"] + ".png"
            (tmp / "images" / name).write_bytes(r["png"])
            entries.append(to_entry(replace(r["result"], image=name), hashlib.sha256(r["png"]).hexdigest()))
        (tmp / "session.toml").write_text(
            f"# Frames chosen by calibkit from {Path(source).name}; every decision in {FRAMES_FILE}.\n\n"
            f"[camera]\nname = {json.dumps(Path(source).stem)}\n\n" + board_toml(board))
        (tmp / FRAMES_FILE).write_text(dumps(doc, indent=1) + "\n")
        # the corner cache as detect_session writes it (detect.cache: SESSION/.calibkit/corners.json)
        (tmp / ".calibkit").mkdir()
        (tmp / ".calibkit" / "corners.json").write_text(
            json.dumps(corners_doc(board, entries), indent=2))
    return out, decisions


def read_frame_decisions(session_path):
    """frames.json of a session made by frames_session, or None when there is none (or it is damaged)."""
    p = Path(session_path) / FRAMES_FILE
    try:
        doc = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) and doc.get("format") == FRAMES_FORMAT else None
