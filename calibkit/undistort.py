"""Undistortion and reprojection of fisheye images through precomputed remap tables.

An *output geometry* says which ray of the camera frame (x right, y down, z
forward) every output pixel looks along. The *remap table* of a model and a
geometry is, per output pixel, the input pixel that sees that ray
(``model.world2cam``, the fast path: its error against the exact inverse is
measured per model, < 0.01 px by contract); ``cv2.remap`` then samples the
photo there (bilinear by default). Output pixels whose ray is outside the
lens's field of view map to -1, which ``cv2.remap`` with ``BORDER_CONSTANT``
paints black: nothing outside comes back as a plausible wrong pixel. Rays inside
the field of view that land outside the image rectangle are black too (the
border), blended over the last half pixel at the image edge by the interpolation.

Output pixels follow calibkit's convention (x = column, y = row, 0-based,
integer = pixel centre). The field of view spans the output image edge to edge:
the left edge of pixel 0 (x = -0.5) is at -fov/2 and the right edge of pixel
w - 1 (x = w - 0.5) at +fov/2; the optical axis (z) is at the centre
(cx, cy) = ((w - 1) / 2, (h - 1) / 2). Pixels are square at the centre.

- perspective: a pinhole, f = (w / 2) / tan(fov / 2) px; pixel (x, y) sees
  ((x - cx) / f, (y - cy) / f, 1). Straight lines stay straight. fov < 180 deg.
- cylindrical: azimuth (about the camera's y axis) linear in x, height
  tan-linear in y: f = w / fov px per radian; azimuth = (x - cx) / f and the ray
  is (sin azimuth, (y - cy) / f, cos azimuth). Vertical lines stay straight.
  fov <= 360 deg.
- equirectangular: longitude and latitude linear, centred on the optical axis
  (z forward), x right, y down: f = w / fov px per radian; lon = (x - cx) / f,
  lat = (y - cy) / f, ray (cos lat sin lon, sin lat, cos lat cos lon).
  fov <= 360 deg, and the derived vertical fov (h / f) <= 180 deg.

Tables are cached per model and geometry, in memory and on disk in
``$XDG_CACHE_HOME/calibkit/remap/<key>.npz`` (``~/.cache`` without
XDG_CACHE_HOME), written atomically; the key hashes the model's lens, parameters,
image size, field of view and fast inverse (as ``model_to_dict`` writes them)
with the geometry, so a recalibrated model never reuses an old table. Each entry
carries the SHA-256 of its tables: an entry that fails to load or to verify (a
truncated or damaged file) is deleted and rebuilt, never an error. The folder is
capped at ``CALIBKIT_REMAP_CACHE_MB`` megabytes (default 1024; 0 disables the disk
cache): after a write, the least recently used entries (by modification time, which
a hit refreshes) are deleted until the folder fits; a table larger than the cap is
not stored.
"""

import hashlib
import io
import json
import math
import os
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from . import atomic
from .errors import CalibkitError
from .images import read_image
from .lens.model import MAX_IMAGE_SIDE, image_size_problem

KINDS = ("perspective", "cylindrical", "equirectangular")
DEFAULT_FOV_DEG = {"perspective": 120.0, "cylindrical": 180.0, "equirectangular": 180.0}
TABLE_VERSION = 2  # bump when the table's meaning changes: old cache files are then not found
_CHUNK = 1 << 18  # points per world2cam call: bounds the memory of one call (jax pads each internally)
_MEMORY_ENTRIES = 8  # tables kept in memory (6.4 MB each at 1032x778)
DEFAULT_DISK_CAP_MB = 1024
MAX_DISK_CAP_MB = 1e9  # a petabyte: a larger CALIBKIT_REMAP_CACHE_MB is taken as this

INTERPOLATIONS = {"nearest": cv2.INTER_NEAREST, "linear": cv2.INTER_LINEAR, "cubic": cv2.INTER_CUBIC,
                  "lanczos": cv2.INTER_LANCZOS4}


@dataclass(frozen=True)
class OutputGeometry:
    """The projection of an output image: ``kind`` (one of KINDS), ``size`` (w, h) px,
    ``fov_deg`` the horizontal full field of view, degrees (edge to edge).

    Derived: ``focal_px`` (perspective: the pinhole focal length; cylindrical and
    equirectangular: pixels per radian), ``center`` (cx, cy), ``vfov_deg``.
    Invalid values raise CalibkitError.
    """

    kind: str
    size: tuple
    fov_deg: float

    def __post_init__(self):
        if self.kind not in KINDS:
            raise CalibkitError(f"projection {self.kind!r} unknown: use one of {', '.join(KINDS)}")
        why = image_size_problem(self.size)
        if why is None and self.size[0] * self.size[1] > 100_000_000:
            why = "more than 100 Mpx"
        if why:
            raise CalibkitError(f"output size {self.size!r} is not WxH positive integer pixels, each side at most "
                                f"{MAX_IMAGE_SIDE} and at most 100 Mpx: {why}")
        w, h = (int(v) for v in self.size)
        object.__setattr__(self, "size", (w, h))
        try:
            fov = float(self.fov_deg)
        except (TypeError, ValueError):
            raise CalibkitError(f"field of view {self.fov_deg!r} is not a number of degrees") from None
        object.__setattr__(self, "fov_deg", fov)
        limit = 180.0 if self.kind == "perspective" else 360.0
        if not (0.0 < fov < limit if self.kind == "perspective" else 0.0 < fov <= limit):
            raise CalibkitError(f"{self.kind} field of view {fov:g} deg is out of range: "
                                f"{'0 < fov < 180' if self.kind == 'perspective' else '0 < fov <= 360'} deg")
        if self.kind == "equirectangular" and self.vfov_deg > 180.0 + 1e-9:
            raise CalibkitError(f"equirectangular {w}x{h} at {fov:g} deg across has a vertical field of view of "
                                f"{self.vfov_deg:.1f} deg > 180: make it at most {math.floor(w * 180.0 / fov)} px "
                                f"tall at {fov:g} deg")

    @property
    def center(self) -> tuple:
        w, h = self.size
        return ((w - 1) / 2.0, (h - 1) / 2.0)

    @property
    def focal_px(self) -> float:
        w, _ = self.size
        half = math.radians(self.fov_deg) / 2.0
        return (w / 2.0) / math.tan(half) if self.kind == "perspective" else w / math.radians(self.fov_deg)

    @property
    def vfov_deg(self) -> float:
        _, h = self.size
        f = self.focal_px
        if self.kind == "equirectangular":
            return math.degrees(h / f)
        return math.degrees(2.0 * math.atan((h / 2.0) / f))

    @property
    def camera_matrix(self) -> np.ndarray:
        """Perspective only: the 3x3 pinhole matrix K of the output image (OpenCV's)."""
        if self.kind != "perspective":
            raise CalibkitError(f"a {self.kind} image has no pinhole camera matrix")
        f, (cx, cy) = self.focal_px, self.center
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])

    def describe(self) -> str:
        w, h = self.size
        return f"{self.kind} {w}x{h}, {self.fov_deg:g} x {self.vfov_deg:.1f} deg"


def geometry(kind, fov_deg=None, size=None, model=None) -> OutputGeometry:
    """An OutputGeometry with defaults: fov from DEFAULT_FOV_DEG, size the model's image size;
    `size` may be (w, h) or 'WxH'."""
    if kind not in KINDS:
        raise CalibkitError(f"projection {kind!r} unknown: use one of {', '.join(KINDS)}")
    if size is None:
        if model is None:
            raise CalibkitError("no output size: give --size WxH")
        size = tuple(model.image_size)
    elif isinstance(size, str):
        size = parse_size(size)
    return OutputGeometry(kind, tuple(size), DEFAULT_FOV_DEG[kind] if fov_deg is None else float(fov_deg))


def parse_size(text: str) -> tuple:
    """'1032x778' -> (1032, 778), width x height."""
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise CalibkitError(f"size {text!r} is not WxH, e.g. 1032x778") from None
    if w < 1 or h < 1:
        raise CalibkitError(f"size {text!r}: width and height must be positive")
    return w, h


def _grid(geom: OutputGeometry):
    w, h = geom.size
    cx, cy = geom.center
    f = geom.focal_px
    u = (np.arange(w, dtype=np.float64) - cx) / f
    v = (np.arange(h, dtype=np.float64) - cy) / f
    return np.meshgrid(u, v)  # (h, w) each


def output_rays(geom: OutputGeometry) -> np.ndarray:
    """(h, w, 3) unit rays in the camera frame, one per output pixel (see the module docstring)."""
    u, v = _grid(geom)
    if geom.kind == "perspective":
        r = np.stack([u, v, np.ones_like(u)], axis=-1)
    elif geom.kind == "cylindrical":
        r = np.stack([np.sin(u), v, np.cos(u)], axis=-1)
    else:
        cl = np.cos(v)
        r = np.stack([cl * np.sin(u), np.sin(v), cl * np.cos(u)], axis=-1)
    return r / np.linalg.norm(r, axis=-1, keepdims=True)


def output_pixels(geom: OutputGeometry, points) -> np.ndarray:
    """The inverse of output_rays: (N, 3) points in the camera frame -> (N, 2) output pixels
    (x, y); NaN where the geometry does not see the point (perspective: z <= 0;
    equirectangular and cylindrical: beyond +-fov/2 in azimuth, or on the y axis)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    x, y, z = p.T
    f, (cx, cy) = geom.focal_px, geom.center
    half = math.radians(geom.fov_deg) / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        if geom.kind == "perspective":
            u, v = x / z, y / z
            bad = ~(z > 0)
        else:
            lon = np.arctan2(x, z)
            hor = np.hypot(x, z)
            u = lon
            v = y / hor if geom.kind == "cylindrical" else np.arctan2(y, hor)
            bad = ~(hor > 0) | (np.abs(lon) > half * (1 + 1e-12))
    q = np.stack([cx + f * u, cy + f * v], axis=1)
    q[bad] = np.nan
    return q


# ---- tables ---------------------------------------------------------------------

def remap_table(model, geom: OutputGeometry):
    """(map_x, map_y), float32 (h, w) each, for cv2.remap: the input pixel each output pixel
    samples; -1 in both where the output ray is outside the lens's field of view."""
    rays = output_rays(geom).reshape(-1, 3)
    n = rays.shape[0]
    out = np.empty((n, 2), dtype=np.float64)
    for i in range(0, n, _CHUNK):
        q, ok, _ = model.world2cam_checked(rays[i:i + _CHUNK], trusted=False)
        out[i:i + _CHUNK] = np.where(ok[:, None] & np.all(np.isfinite(q), axis=1, keepdims=True), q, -1.0)
    w, h = geom.size
    mx = np.ascontiguousarray(out[:, 0].reshape(h, w), dtype=np.float32)
    my = np.ascontiguousarray(out[:, 1].reshape(h, w), dtype=np.float32)
    return mx, my


def _key_doc(model, geom: OutputGeometry) -> dict:
    from .lens.files import model_to_dict
    d = model_to_dict(model)
    lens = {k: d[k] for k in ("lensmodel", "params", "image_size", "field_of_view")}
    lens["inverse"] = d["inverse"]["coefficients"]
    return {"table_version": TABLE_VERSION, "lens": lens,
            "geometry": {"kind": geom.kind, "size": list(geom.size), "fov_deg": repr(geom.fov_deg)}}


def table_key(model, geom: OutputGeometry) -> str:
    """The cache key of (model, geometry): a hash of what the table depends on."""
    doc = json.dumps(_key_doc(model, geom), sort_keys=True)
    return hashlib.sha256(doc.encode()).hexdigest()[:32]


def default_cache_dir() -> Path:
    from .xdg import cache_dir
    return cache_dir("remap")


_memory: "OrderedDict[str, tuple]" = OrderedDict()
CACHE_STATS = {"memory_hits": 0, "disk_hits": 0, "builds": 0, "disk_writes": 0}


def clear_memory_cache():
    _memory.clear()


def disk_cap_bytes() -> int:
    """The remap cache folder's size cap, bytes (CALIBKIT_REMAP_CACHE_MB, default 1024; 0: no disk cache)."""
    try:
        mb = float(os.environ.get("CALIBKIT_REMAP_CACHE_MB", DEFAULT_DISK_CAP_MB))
    except ValueError:
        mb = DEFAULT_DISK_CAP_MB
    if not math.isfinite(mb):
        mb = DEFAULT_DISK_CAP_MB
    return int(min(max(mb, 0.0), MAX_DISK_CAP_MB) * 1e6)  # beyond a petabyte: no cap at all, in effect


def _digest(mx, my) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mx).data)
    h.update(np.ascontiguousarray(my).data)
    return h.hexdigest()


def _read_table(path: Path, key: str, geom: OutputGeometry):
    """The table in `path`, or None when it is missing, or not this key's; a file that does not
    load or whose checksum fails is deleted (it is rebuilt), whatever the failure."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key:
                return None
            mx, my, digest = z["map_x"], z["map_y"], str(z["sha256"])
        w, h = geom.size
        ok = (mx.shape == (h, w) and my.shape == (h, w) and mx.dtype == np.float32 and my.dtype == np.float32
              and digest == _digest(mx, my))
    except Exception:  # noqa: BLE001 - a damaged cache entry (zip, npy or checksum) is rebuilt, not fatal
        ok = False
    if not ok:
        try:
            path.unlink()
        except OSError:
            pass
        return None
    try:
        os.utime(path)  # least recently *used*: a hit counts
    except OSError:
        pass
    return mx, my


def _evict(folder: Path, cap: int, keep: Path) -> None:
    """Delete the least recently used entries of `folder` until it holds at most `cap` bytes."""
    entries = []
    for p in folder.glob("*.npz"):
        try:
            st = p.stat()
        except OSError:
            continue
        entries.append((st.st_mtime, st.st_size, p))
    total = sum(e[1] for e in entries)
    for _, size, p in sorted(entries, key=lambda e: e[0]):
        if total <= cap:
            break
        if p == keep:
            continue
        try:
            p.unlink()
            total -= size
        except OSError:
            pass


def _write_table(path: Path, key: str, mx, my) -> bool:
    cap = disk_cap_bytes()
    if mx.nbytes + my.nbytes > cap:
        return False  # larger than the whole cache (or the disk cache is off): not stored
    buf = io.BytesIO()
    np.savez(buf, key=np.array(key), sha256=np.array(_digest(mx, my)), map_x=mx, map_y=my)  # uncompressed
    try:
        atomic.write_bytes(path, buf.getvalue())
        _evict(path.parent, cap, keep=path)
    except OSError:
        return False  # a read-only cache costs a rebuild next time, not an error
    return True


def cached_remap_table(model, geom: OutputGeometry, cache_dir=None):
    """remap_table through the caches: memory first, then ``cache_dir/<key>.npz``
    (default ``$XDG_CACHE_HOME/calibkit/remap``), else built and written to both.
    CACHE_STATS counts memory hits, disk hits and builds. The arrays returned are
    read-only (they are shared with the memory cache)."""
    key = table_key(model, geom)
    if key in _memory:
        _memory.move_to_end(key)
        CACHE_STATS["memory_hits"] += 1
        return _memory[key]
    path = Path(cache_dir if cache_dir is not None else default_cache_dir()) / f"{key}.npz"
    table = _read_table(path, key, geom)
    if table is not None:
        CACHE_STATS["disk_hits"] += 1
    else:
        table = remap_table(model, geom)
        CACHE_STATS["builds"] += 1
        if _write_table(path, key, *table):
            CACHE_STATS["disk_writes"] += 1
    for a in table:
        a.flags.writeable = False
    _memory[key] = table
    while len(_memory) > _MEMORY_ENTRIES:
        _memory.popitem(last=False)
    return table


def undistort(image, model, geom: OutputGeometry, interpolation=cv2.INTER_LINEAR, cache_dir=None) -> np.ndarray:
    """Reproject a photo taken through `model` into `geom`: (h, w[, channels]) of the image's dtype.
    The image must have the model's image size. Black outside the lens's field of view."""
    image = np.asarray(image)
    if image.ndim not in (2, 3) or image.size == 0:
        raise CalibkitError(f"image of shape {image.shape} is not an (H, W) or (H, W, C) picture")
    h, w = image.shape[:2]
    if (w, h) != tuple(model.image_size):
        mw, mh = model.image_size
        raise CalibkitError(f"image is {w}x{h} px but the model was calibrated at {mw}x{mh}: "
                            "undistort images from that camera at full resolution")
    mx, my = cached_remap_table(model, geom, cache_dir)
    return cv2.remap(image, mx, my, interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


# What each output format holds (OpenCV's encoders): sample types, and whether it keeps an alpha channel.
_FORMATS = {".png": ({"uint8", "uint16"}, True), ".tif": ({"uint8", "uint16", "float32"}, True),
            ".tiff": ({"uint8", "uint16", "float32"}, True), ".jpg": ({"uint8"}, False),
            ".jpeg": ({"uint8"}, False), ".jpe": ({"uint8"}, False), ".bmp": ({"uint8"}, True),
            ".webp": ({"uint8"}, True), ".ppm": ({"uint8", "uint16"}, False), ".pgm": ({"uint8", "uint16"}, False),
            ".exr": ({"float32"}, True)}
_WHICH = {"uint8": ".png, .jpg or .tif", "uint16": ".png or .tif for 16-bit", "float32": ".tif for float32"}


def check_format(image, ext, out_path) -> None:
    """Refuse an output format that cannot hold the image's sample type and channels, saying
    which would: undistort writes the input's depth, never a silently converted one."""
    kinds, alpha = _FORMATS.get(ext, ({"uint8"}, False))
    dt = str(image.dtype)
    if dt not in kinds:
        which = _WHICH.get(dt, "none of OpenCV's formats (convert the image to 8-bit, 16-bit or float32)")
        raise CalibkitError(f"{out_path}: a {ext} file cannot hold this {dt} image: use {which}")
    if image.ndim == 3 and image.shape[2] == 4 and not alpha:
        raise CalibkitError(f"{out_path}: a {ext} file has no alpha channel for this 4-channel image: use .png or .tif")


def undistort_file(image_path, model_path, to, fov_deg, size, out_path, interpolation="linear",
                   cache_dir=None, *, model=None) -> OutputGeometry:
    """Read IMAGE and the model file, reproject into `to` and write OUT atomically; the
    geometry used. fov_deg None: DEFAULT_FOV_DEG[to]; size None: the model's image size (or
    'WxH' / (w, h)). Bad input raises CalibkitError before anything is written. model: already
    read (a batch reads it once; the remap table is then built or loaded once, cached_remap_table)."""
    from .lens.files import load_model
    if interpolation not in INTERPOLATIONS:
        raise CalibkitError(f"interpolation {interpolation!r} unknown: use one of {', '.join(INTERPOLATIONS)}")
    image_path, out_path = Path(image_path), Path(out_path)
    ext = out_path.suffix.lower()
    if not ext or not cv2.haveImageWriter(f"x{ext}"):
        raise CalibkitError(f"{out_path}: cannot write images of type {ext or '(no extension)'!r} "
                            "(use .png, .jpg, .tif, .bmp)")
    if image_path.exists() and out_path.exists() and os.path.samefile(image_path, out_path):
        raise CalibkitError(f"{out_path}: is the input image; write the output elsewhere")
    model = load_model(model_path) if model is None else model
    geom = geometry(to, fov_deg, size, model)
    image = read_image(image_path)
    check_format(image, ext, out_path)
    try:
        out = undistort(image, model, geom, INTERPOLATIONS[interpolation], cache_dir)
    except CalibkitError as e:
        raise CalibkitError(f"{image_path}: {e}") from None
    ok, enc = cv2.imencode(ext, out)
    if not ok:
        raise CalibkitError(f"{out_path}: OpenCV could not encode a {out.dtype} image as {ext}")
    atomic.write_bytes(out_path, enc.tobytes())
    return geom
