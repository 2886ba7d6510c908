"""calibkit.images.read_image: whatever decoder reads a file, the pixels are OpenCV's
imdecode(IMREAD_UNCHANGED) exactly (channel order, depth, alpha), and a damaged file is one
CalibkitError."""

import io
import struct

import cv2
import imagecodecs
import numpy as np
import pytest
from PIL import Image

from calibkit.errors import CalibkitError
from calibkit.images import png_rgb8, read_image


def _noise(shape, dtype=np.uint8, seed=0):
    rng = np.random.default_rng(seed)
    return rng.integers(0, np.iinfo(dtype).max, shape, dtype=dtype, endpoint=True)


def _pil_png(img, **kw):
    buf = io.BytesIO()
    img.save(buf, format="PNG", **kw)
    return buf.getvalue()


def _chunks(*kinds):
    from PIL.PngImagePlugin import PngInfo
    info = PngInfo()
    for k in kinds:
        info.add(k, struct.pack(">I", 45455) if k == b"gAMA" else b"\x00")
    return info


def _files():
    """(name, PNG bytes, takes the imagecodecs path)."""
    bgr = _noise((37, 53, 3))
    out = [
        ("bgr8", cv2.imencode(".png", bgr)[1].tobytes(), True),
        ("bgra8", cv2.imencode(".png", _noise((37, 53, 4), seed=1))[1].tobytes(), True),
        ("bgr8 best compression", cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 9])[1].tobytes(), True),
        ("grey8", cv2.imencode(".png", _noise((37, 53), seed=2))[1].tobytes(), False),
        ("bgr16", cv2.imencode(".png", _noise((37, 53, 3), np.uint16, seed=3))[1].tobytes(), False),
        ("grey16", cv2.imencode(".png", _noise((37, 53), np.uint16, seed=4))[1].tobytes(), False),
    ]
    rgb = Image.fromarray(bgr[:, :, ::-1].copy())
    out += [
        ("palette", _pil_png(rgb.quantize(16)), False),
        ("grey + alpha", _pil_png(Image.fromarray(_noise((37, 53, 2), seed=5), "LA")), False),
        ("rgb + tRNS colour", _pil_png(rgb, transparency=tuple(int(v) for v in bgr[0, 0, ::-1])), False),
        ("1-bit", _pil_png(Image.fromarray(_noise((37, 53), seed=6) > 127)), False),
        ("rgb, PIL's encoder", _pil_png(rgb), True),
        ("rgb, gAMA and sRGB chunks (not applied)", _pil_png(rgb, pnginfo=_chunks(b"gAMA", b"sRGB")), True),
    ]
    return out


@pytest.mark.parametrize("name,data,fast", _files(), ids=[f[0] for f in _files()])
def test_read_image_is_opencvs_decode(tmp_path, monkeypatch, name, data, fast):
    calls = []
    decode = imagecodecs.png_decode
    monkeypatch.setattr(imagecodecs, "png_decode", lambda d: calls.append(1) or decode(d))
    p = tmp_path / "x.png"
    p.write_bytes(data)
    want = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    got = read_image(p)
    assert png_rgb8(np.frombuffer(data, np.uint8)) == fast
    assert bool(calls) == fast  # the path the header chose was the one taken
    assert got.dtype == want.dtype and got.shape == want.shape
    assert np.array_equal(got, want)


def test_other_formats_and_damaged_files(tmp_path):
    bgr = _noise((24, 40, 3), seed=7)
    for ext in (".jpg", ".bmp", ".tif"):
        p = tmp_path / f"x{ext}"
        p.write_bytes(cv2.imencode(ext, bgr)[1].tobytes())
        assert np.array_equal(read_image(p), cv2.imread(str(p), cv2.IMREAD_UNCHANGED))
    good = cv2.imencode(".png", bgr)[1].tobytes()
    cut = tmp_path / "cut.png"
    cut.write_bytes(good[: len(good) // 2])  # the header says RGB8, the pixels stop half-way
    with pytest.raises(CalibkitError, match="cut.png"):
        read_image(cut)
    for name, data in (("empty.png", b""), ("text.png", b"not an image")):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(CalibkitError, match="not an image OpenCV can read"):
            read_image(tmp_path / name)
    with pytest.raises(CalibkitError, match="no such image"):
        read_image(tmp_path / "missing.png")
