"""What the laser stage returns (:class:`DotResult`, its :class:`Candidate` spots), the
image check (:func:`as_bgr8`) and the image's noise level (:func:`noise_sigma`). The
candidates themselves and the evidence for and against each are in calibkit.laser.spots.

Images are (H, W, 3) uint8 BGR; pixels (x = column, y = row), 0-based.
"""

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import CalibkitError
from ..errorstats import MAD_NORMAL, robust_sigma


@dataclass
class Candidate:
    """One blob near the laser's curve, as measured: px (full-image pixels; the sub-pixel
    centroid when it could be measured), dist_px from the curve, the height its ray
    gives (None if it does not meet the beam), score, credible, reject (why not
    credible; '' if credible) and the features (see measure)."""
    px: list
    dist_px: float
    height_m: float | None
    score: float
    credible: bool
    reject: str
    features: dict = field(default_factory=dict)


@dataclass
class DotResult:
    """What :func:`calibkit.laser.find.find_dot` found. ok False: no credible dot
    (reason says why), and dot_px, height_m, sigma_m are None: never a made-up height."""
    ok: bool
    reason: str
    dot_px: list | None = None
    height_m: float | None = None
    sigma_m: float | None = None
    confidence: float = 0.0
    sigma_px: float | None = None
    sigma_parts: dict | None = None
    miss_m: float | None = None
    candidates: list = field(default_factory=list)
    seconds: float = 0.0

    def to_dict(self) -> dict:
        d = asdict(self)
        d["candidates"] = [asdict(c) if not isinstance(c, dict) else c for c in self.candidates]
        return d


def as_bgr8(image, model):
    """Check an image against the model and return it as (H, W, 3) uint8 BGR."""
    if not isinstance(image, np.ndarray):
        raise CalibkitError(f"the image must be a numpy array, not {type(image).__name__}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        raise CalibkitError("a grey-level image: the laser dot is found by its red colour, it needs a colour image")
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise CalibkitError(f"image of shape {image.shape}: need (H, W, 3) BGR")
    w, h = model.image_size
    if image.shape[:2] != (h, w):
        raise CalibkitError(f"the image is {image.shape[1]}x{image.shape[0]} px but the model is for {w}x{h}: "
                            "use the model calibrated for this camera and resolution")
    image = image[:, :, :3]
    if image.dtype == np.uint16:
        image = (image.astype(np.float32) / 257.0 + 0.5).astype(np.uint8)
    elif image.dtype != np.uint8:
        raise CalibkitError(f"image of type {image.dtype}: need 8- or 16-bit")
    return image


def noise_sigma(ch, sat_mask):
    """Robust noise level of one channel: the normal-scaled MAD of horizontal neighbour
    differences / sqrt 2, over unsaturated pixel pairs (at least 0.5 grey levels)."""
    dx = np.diff(ch, axis=1)
    ok = ~(sat_mask[:, 1:] | sat_mask[:, :-1])
    v = dx[ok]
    if v.size < 50:
        return 2.0
    if v.min() >= -255 and v.max() <= 255 and np.array_equal(v, np.rint(v)):  # an 8-bit image's steps
        med = _median_of_ints(v.astype(np.int64) + 255) - 255.0
        mad = _median_of_ints(np.rint(2.0 * np.abs(v - med)).astype(np.int64)) / 2.0
        return max(mad / MAD_NORMAL / math.sqrt(2), 0.5)  # = robust_sigma(v), by counting
    return max(robust_sigma(v) / math.sqrt(2), 0.5)


def _median_of_ints(k):
    """np.median of the non-negative integers k, from their counts (no sort)."""
    cum = np.cumsum(np.bincount(k))
    n = int(cum[-1])
    at = np.searchsorted(cum, [(n - 1) // 2, n // 2], side="right")
    return float(at[0]) if n % 2 else (float(at[0]) + float(at[1])) / 2.0


