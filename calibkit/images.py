"""Reading an image file for the commands: any depth and channels, or one clear error."""

from pathlib import Path

import cv2
import numpy as np

from .errors import CalibkitError


def read_image(path) -> np.ndarray:
    """The image at `path` as OpenCV decodes it (IMREAD_UNCHANGED), or CalibkitError."""
    path = Path(path)
    if not path.is_file():
        raise CalibkitError(f"{path}: no such image")
    data = np.fromfile(path, dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise CalibkitError(f"{path}: not an image OpenCV can read")
    return image
