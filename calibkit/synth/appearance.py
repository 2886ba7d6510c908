"""Camera appearance: the pipeline a real camera applies between the scene's linear
radiance and the 8-bit file, and the named appearance classes the laser benchmark
draws from.

:func:`develop_appearance` is the opt-in alternative to
:func:`calibkit.synth.sensor.develop` (``appearance=None`` everywhere keeps today's
path, byte for byte). Its steps, on linear radiance (H, W, 3) float32 BGR:

1. exposure (x the appearance's ``exposure_gain``), a short **motion blur** (a line
   kernel of ``motion_px`` px at ``motion_angle_deg``, cv2.filter2D), the optical
   Gaussian blur, vignetting;
2. the **sensor**: each channel x its spectral response ``sensitivity_bgr``, the glow
   of saturated areas (bloom, as today), then the per-channel **saturation** at
   ``raw_white`` (a raw channel clips on its own: a red laser clips R long before G);
3. **white balance** gains (``wb_bgr``; the neutral gains are 1 / sensitivity, and an
   auto white balance off them tints the whole ceiling);
4. the **colour-correction matrix** ``ccm`` (3 x 3, BGR -> BGR, rows summing to 1,
   negative off-diagonals: a saturated red pulls G and B down), clipped to 0..1;
5. **gamma** (out = v ** (1 / gamma)), x 255, read noise (grey levels), rounding;
6. **JPEG** at ``jpeg_quality`` with 4:2:0 chroma (cv2.IMWRITE_JPEG_SAMPLING_FACTOR),
   decoded back.

Appearance classes (:data:`CLASSES`; :func:`draw_appearance` draws one, seeded):
``white-core`` (today's look: a saturated white core with a red halo), ``red`` (a
purer red beam, a strong CCM: the dot is red and its G and B fall below the ceiling
round it), ``dim`` (a weak beam on a dark or grey ceiling), ``jpeg`` (quality 70-95,
4:2:0), ``motion-blur`` (1.5-4 px), ``awb`` (white balance off neutral by up to
+-25% in R and B: the whole ceiling tinted), ``clip-low`` (a white core in a red halo
from a camera whose white is 240-248), ``small-red`` (an unsaturated red dot of sigma
0.7-1.6 px, no halo), ``small-red-jpeg`` (the same through JPEG 4:2:0 at quality 70-92:
its redness smeared over 2 x 2 chroma blocks).
"""

import math
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np

from ..errors import CalibkitError

__all__ = ["Appearance", "CLASSES", "draw_appearance", "develop_appearance"]

_IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


@dataclass(frozen=True)
class Appearance:
    """One camera's pipeline (see the module's docstring). BGR order throughout.
    laser_power multiplies the beam's power; laser_core_bgr / laser_halo_bgr (None:
    the renderer's LASER_CORE / LASER_HALO) are the dot's colour per unit power as the
    sensor's channels see it before their responses; laser_sigma_px its (core, halo)
    sigmas; white_level the grey level a clipped channel is written as."""
    name: str = "custom"
    exposure_gain: float = 1.0
    sensitivity_bgr: tuple = (1.0, 1.0, 1.0)
    raw_white: float = 1.0
    wb_bgr: tuple | None = None  # None: neutral (1 / sensitivity_bgr)
    ccm: tuple = _IDENTITY
    gamma: float = 1.0
    jpeg_quality: int | None = None
    motion_px: float = 0.0
    motion_angle_deg: float = 0.0
    laser_power: float = 1.0
    laser_core_bgr: tuple | None = None
    laser_halo_bgr: tuple | None = None
    laser_sigma_px: tuple | None = None  # (core, halo) sigmas of the dot, px; None: the renderer's LASER_SIGMA_PX
    white_level: float = 255.0  # the grey level the file's white maps to (cameras that clip at 240-248)
    params: dict = field(default_factory=dict, compare=False)  # what was drawn, for the truth

    def to_dict(self) -> dict:
        d = asdict(self)
        d["class"] = d.pop("name")
        d["drawn"] = d.pop("params")
        return d


def _ccm(rng, strength):
    """A colour-correction matrix (BGR -> BGR) with rows summing to 1 and negative
    off-diagonals; ``strength`` ~ how much of R the G and B rows subtract."""
    a = strength * rng.uniform(0.85, 1.15, size=3)
    # rows: B' = ..., G' = ..., R' = ... (columns B, G, R)
    return ((1 + a[0] + 0.3 * a[0], -0.3 * a[0], -a[0]),
            (-0.25 * a[1], 1 + a[1] + 0.25 * a[1], -a[1]),
            (-0.2 * a[2], -0.3 * a[2], 1 + 0.5 * a[2]))


def _round(v):
    return tuple(round(float(x), 4) for x in v)


def draw_appearance(name, rng) -> Appearance:
    """One appearance of the class ``name`` (see :data:`CLASSES`), drawn from rng."""
    if name not in CLASSES:
        raise CalibkitError(f"appearance class {name!r}: one of {', '.join(CLASSES)}")
    return CLASSES[name](rng)


def _white_core(rng):
    p = float(rng.uniform(0.8, 1.3))
    return Appearance("white-core", laser_power=p, params={"laser_power": p})


def _red(rng):
    sens = (float(rng.uniform(0.55, 0.75)), 1.0, float(rng.uniform(0.45, 0.6)))
    strength = float(rng.uniform(0.3, 0.5))
    p = float(rng.uniform(0.3, 0.8))
    g = float(rng.uniform(0.8, 1.1))
    gamma = float(rng.uniform(2.0, 2.4))
    core = (0.04, 0.08, 14.0)  # a 650 nm beam: little green and blue on a Bayer sensor
    halo = (0.003, 0.006, 0.7)
    return Appearance("red", exposure_gain=g, sensitivity_bgr=sens, ccm=_ccm(rng, strength), gamma=gamma,
                      laser_power=p, laser_core_bgr=core, laser_halo_bgr=halo,
                      params={"sensitivity_bgr": _round(sens), "ccm_strength": strength, "laser_power": p,
                              "exposure_gain": g, "gamma": gamma})


def _dim(rng):
    g = float(rng.uniform(0.25, 0.6))  # a dark or grey ceiling
    p = float(rng.uniform(0.04, 0.12))
    return Appearance("dim", exposure_gain=g, laser_power=p, params={"exposure_gain": g, "laser_power": p})


def _jpeg(rng):
    q = int(rng.integers(70, 96))
    gamma = float(rng.uniform(1.0, 2.2))
    g = float(rng.uniform(0.7, 1.0))
    return Appearance("jpeg", jpeg_quality=q, gamma=gamma, exposure_gain=g,
                      params={"jpeg_quality": q, "chroma": "4:2:0", "gamma": gamma, "exposure_gain": g})


def _motion(rng):
    L = float(rng.uniform(1.5, 4.0))
    ang = float(rng.uniform(0.0, 180.0))
    return Appearance("motion-blur", motion_px=L, motion_angle_deg=ang, params={"motion_px": L, "angle_deg": ang})


def _awb(rng):
    tint = (float(rng.uniform(0.75, 1.25)), 1.0, float(rng.uniform(0.75, 1.25)))
    return Appearance("awb", wb_bgr=tint, params={"wb_bgr": _round(tint)})


def _clip_low(rng):
    # a white core inside a red halo from a camera whose white is 240-248 (a limited output range, or white
    # balance after the clip): the core's plateau sits below 250; the halo sigma 2.5-4 px as real halos scaled
    wl = float(rng.uniform(240.0, 248.0))
    p = float(rng.uniform(2.0, 4.0))  # 2-4 x white-core's: G and B clip too over the wider core (white, not red)
    sig = (float(rng.uniform(1.0, 1.6)), float(rng.uniform(2.5, 4.0)))
    return Appearance("clip-low", laser_power=p, laser_sigma_px=sig, white_level=wl,
                      params={"white_level": wl, "laser_power": p, "laser_sigma_px": _round(sig)})


def _small_red(rng, jpeg=False):
    # a small unsaturated red dot (sigma 0.7-1.6 px, no halo): R rises by 0.25-0.6 of the ceiling's albedo,
    # G and B hardly (a 650 nm beam through a Bayer sensor's green and blue filters: a few per cent)
    sig = float(rng.uniform(0.7, 1.6))
    p = float(rng.uniform(0.25, 0.6))  # the blob's peak, per the ceiling's albedo
    q = int(rng.integers(70, 93)) if jpeg else None
    name = "small-red-jpeg" if jpeg else "small-red"
    return Appearance(name, laser_power=p, laser_core_bgr=(0.03, 0.05, 1.0), laser_halo_bgr=(0.0, 0.0, 0.0),
                      laser_sigma_px=(sig, sig), jpeg_quality=q,
                      params={"laser_sigma_px": round(sig, 4), "laser_power": p,
                              **({"jpeg_quality": q, "chroma": "4:2:0"} if jpeg else {})})


CLASSES = {"white-core": _white_core, "red": _red, "dim": _dim, "jpeg": _jpeg, "motion-blur": _motion,
           "awb": _awb, "clip-low": _clip_low, "small-red": _small_red,
           "small-red-jpeg": lambda rng: _small_red(rng, jpeg=True)}


def motion_kernel(length_px, angle_deg):
    """A normalised line kernel (k, k) float32: a straight motion of length_px px at angle_deg
    (0 = along +x), anti-aliased by drawing the line at 8x and averaging down."""
    k = 2 * int(math.ceil(0.5 * length_px)) + 1
    s = 8
    big = np.zeros((k * s, k * s), np.float32)
    c = 0.5 * (k * s - 1)
    dx, dy = 0.5 * length_px * s * math.cos(math.radians(angle_deg)), 0.5 * length_px * s * math.sin(
        math.radians(angle_deg))
    cv2.line(big, (int(round(c - dx)), int(round(c - dy))), (int(round(c + dx)), int(round(c + dy))), 1.0,
             thickness=s, lineType=cv2.LINE_AA)
    ker = cv2.resize(big, (k, k), interpolation=cv2.INTER_AREA)
    return ker / ker.sum()


def jpeg_roundtrip(img, quality):
    """img (H, W, 3) uint8 through JPEG at quality with 4:2:0 chroma and back."""
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
    if hasattr(cv2, "IMWRITE_JPEG_SAMPLING_FACTOR"):
        params += [cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420]
    ok, buf = cv2.imencode(".jpg", img, params)
    if not ok:
        raise CalibkitError("OpenCV could not encode a JPEG")
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


def develop_appearance(light, theta, theta_max, app: Appearance, *, exposure=1.0, vignetting=0.0, bloom=0.0,
                       blur_px=0.0, noise=None):
    """Linear radiance (H, W, 3) float32 BGR -> the 8-bit BGR image through ``app``'s
    pipeline (light is not changed). Radiance 1.0 is the raw white at exposure 1;
    noise : grey levels (H, W, 3) or None, added after gamma. Deterministic."""
    img = light * np.float32(exposure * app.exposure_gain)
    if app.motion_px > 0:
        img = cv2.filter2D(img, -1, motion_kernel(app.motion_px, app.motion_angle_deg), borderType=cv2.BORDER_REFLECT)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=float(blur_px), borderType=cv2.BORDER_REFLECT)
    if vignetting:
        gain = np.nan_to_num(1.0 - vignetting * (theta / theta_max) ** 2, nan=1.0).astype(np.float32)
        img *= gain[:, :, None]
    sens = np.asarray(app.sensitivity_bgr, np.float32)
    img *= sens
    if bloom:
        over = np.maximum(img - app.raw_white, 0.0)
        if over.any():
            img += np.float32(bloom) * (0.22 * cv2.GaussianBlur(over, (0, 0), 3.0)
                                        + 0.10 * cv2.GaussianBlur(over, (0, 0), 14.0))
    img = np.minimum(img, np.float32(app.raw_white)) / np.float32(app.raw_white)
    wb = 1.0 / sens if app.wb_bgr is None else np.asarray(app.wb_bgr, np.float32) / sens
    img *= wb.astype(np.float32)
    M = np.asarray(app.ccm, np.float32)
    if not np.array_equal(M, np.eye(3, dtype=np.float32)):
        img = cv2.transform(img, M)
    img = np.clip(img, 0.0, 1.0)
    if app.gamma != 1.0:
        img = img ** np.float32(1.0 / app.gamma)
    img *= np.float32(app.white_level)
    if noise is not None:
        img += noise
    # the file's white is the camera's clip: noise cannot rise above it (255: as without white_level)
    out = np.clip(np.rint(img), 0, round(app.white_level)).astype(np.uint8)
    if app.jpeg_quality is not None:
        out = jpeg_roundtrip(out, app.jpeg_quality)
    return out
