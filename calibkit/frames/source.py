"""Reading frames: a video file through cv2.VideoCapture, or a folder of image files
(a recorder's frames, sorted in natural order), sampled every so many seconds or frames."""

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..atomic import MAX_IMAGE_BYTES, read_user_bytes
from ..session_folder import IMAGE_SUFFIXES, session_images
from ..images import decode_gray
from ..errors import CalibkitError

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg", ".wmv")


@dataclass(frozen=True)
class Every:
    """A sampling step: `value` seconds (unit "s") or frames (unit "f")."""
    value: float
    unit: str

    def text(self) -> str:
        return f"{self.value:g}s" if self.unit == "s" else f"{int(self.value)}f"


MAX_EVERY_S = 86400.0     # the longest --every step: a day of video
MAX_EVERY_FRAMES = 10 ** 7  # a day at 115 fps


def parse_every(text) -> Every:
    """'0.25s', '0.25' (seconds), '250ms' or '5f' (every 5th frame) -> Every; CalibkitError otherwise."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(s|ms|f)?\s*", str(text))
    if not m:
        raise CalibkitError(f"--every {text!r}: give seconds (0.25s, 250ms) or frames (5f)")
    v, unit = float(m.group(1)), m.group(2) or "s"
    if unit == "ms":
        v, unit = v / 1000.0, "s"
    if unit == "f" and (v != int(v) or v < 1):
        raise CalibkitError(f"--every {text!r}: a frame step is a whole number >= 1")
    if v <= 0:
        raise CalibkitError(f"--every {text!r}: the step must be > 0")
    if v > (MAX_EVERY_FRAMES if unit == "f" else MAX_EVERY_S):
        raise CalibkitError(f"--every {text!r}: a step of at most {MAX_EVERY_S:g} s (a day) or "
                            f"{MAX_EVERY_FRAMES:g} frames")
    return Every(v, unit)


@dataclass(frozen=True)
class Frame:
    name: str            # frame_000123 (video) or the file's name (folder)
    index: int           # frame number in the video / position in the folder, 0-based
    time_s: float | None  # from the video's frame rate; None for a folder
    gray: np.ndarray     # (H, W) uint8


def is_video(path) -> bool:
    return Path(path).is_file() and Path(path).suffix.lower() in VIDEO_SUFFIXES


def frame_source(path, every: Every):
    """(frames: iterator of Frame, expected count or None, fps or None) for a video file or a
    folder of image files (a session folder's images/ when it has one). A folder has no timestamps: only a frame step ("5f") applies to it.
    Raises CalibkitError for a path that is neither, a video that cannot be opened or is empty."""
    p = Path(path)
    if p.is_dir():
        folder, files = session_images(p)  # a session folder's images, or the frames
        if not files:
            raise CalibkitError(f"{folder}: no image files ({', '.join(IMAGE_SUFFIXES)})")
        if every.unit == "s":
            raise CalibkitError(f"--every {every.text()}: a folder of frames has no timestamps; "
                                "give a frame step such as 1f or 5f")
        step = int(every.value)
        picked = files[::step]
        return _folder_frames(picked, step), len(picked), None
    if not p.exists():
        raise CalibkitError(f"{p}: no such video file or folder")
    if not is_video(p):
        raise CalibkitError(f"{p}: not a video ({', '.join(VIDEO_SUFFIXES)}) nor a folder of frames")
    cap = cv2.VideoCapture(str(p))
    if not cap.isOpened():
        raise CalibkitError(f"{p}: OpenCV cannot open this video")
    fps = float(cap.get(cv2.CAP_PROP_FPS))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    if every.unit == "s":
        if not (fps > 0):
            cap.release()
            raise CalibkitError(f"{p}: the video states no frame rate; give a frame step (--every 5f)")
        step = max(1, int(round(every.value * fps)))
    else:
        step = int(every.value)
    return _video_frames(cap, step, fps if fps > 0 else None, p), (-(-n // step) if n > 0 else None), \
        (fps if fps > 0 else None)


def _folder_frames(files, step):
    for k, f in enumerate(files):
        # the detector's decoder and its policy: the sensor's pixel grid (EXIF orientation
        # ignored, as the session path does), a truncated JPEG refused
        img, why = decode_gray(read_user_bytes(f, "image", MAX_IMAGE_BYTES))
        if img is None:
            raise CalibkitError(f"{f}: not an image OpenCV can read ({why})")
        yield Frame(f.stem, k * step, None, img)


def _video_frames(cap, step, fps, path):
    i, got = 0, 0
    try:
        while True:
            if i % step == 0:
                ok, img = cap.read()
                if not ok:
                    break
                gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
                got += 1
                yield Frame(f"frame_{i:06d}", i, None if fps is None else i / fps, gray)
            elif not cap.grab():  # skipped frames are grabbed, not decoded into images
                break
            i += 1
    finally:
        cap.release()
    if got == 0:
        raise CalibkitError(f"{path}: no frame could be decoded")
