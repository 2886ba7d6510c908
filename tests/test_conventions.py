"""Pixel conventions at the boundaries that are not OCamCalib's (tests/test_ocamcalib.py
covers that one): integer = pixel centre, x = column, 0-based, everywhere.

The OpenCV fisheye YAML and the mrcal .cameramodel are checked through their own
libraries in tests/test_export.py (the stated error reproduced by cv2.fisheye and
mrcal.project) and tests/test_peer_models.py (each peer's callables against its
library to 1e-9 px). Here: the grids the report and the cross-check sample, and
the rendered rooms' truth against what the image shows.
"""

import math

import numpy as np
import pytest

from calibkit.crosscheck import corner_to_corner_grid
from calibkit.lens.presets import upward_fisheye_model
from calibkit.report.uncertainty import cell_centre_grid
from calibkit.synth.room import render_room
from calibkit.synth.scene import CameraPose, Laser, Room


@pytest.mark.parametrize("size", [(640, 480), (1032, 778), (7, 5)])
def test_sampling_grids_are_symmetric_about_the_image_centre(size):
    # The image's centre is ((w - 1) / 2, (h - 1) / 2) when integers are pixel centres;
    # a grid built on pixel corners (0..w) would be shifted by half a pixel.
    w, h = size
    for gx, gy in (corner_to_corner_grid(size, (9, 7)), cell_centre_grid(size, (8, 6))):
        assert np.allclose(gx + gx[::-1], w - 1, atol=1e-9) and np.allclose(gy + gy[::-1], h - 1, atol=1e-9)
        assert gx.min() >= -0.5 and gx.max() <= w - 0.5 and gy.min() >= -0.5 and gy.max() <= h - 0.5
    gx, gy = corner_to_corner_grid(size, (9, 7))
    assert (gx[0], gx[-1], gy[0], gy[-1]) == (0.0, w - 1.0, 0.0, h - 1.0)  # first to last pixel centre


def test_room_truth_pixel_is_where_the_image_shows_the_dot():
    """The laser dot's truth pixel (model.world2cam of its 3-D point) against the
    centroid of what the dot adds to the image (laser on minus laser off, no noise):
    a half-pixel slip in the renderer would show as 0.5 px. The blob is symmetric and
    the image's gradients under it (vignetting, the ceiling's shading) are below 0.1 %
    per pixel, so the centroid's own bias is far below the 0.05 px allowed."""
    model = upward_fisheye_model()
    room = Room(width_m=4.0, length_m=6.0, height_m=2.9)
    pose = CameraPose(1.3, 2.2, 0.3, math.radians(20))
    kw = dict(noise_sigma=0.0, rng=np.random.default_rng(0), laser=Laser(0.22))
    on, truth = render_room(model, room, pose, **kw)
    off, _ = render_room(model, room, pose, **dict(kw, laser=Laser(on=False), rng=np.random.default_rng(0)))
    diff = on.astype(float).sum(2) - off.astype(float).sum(2)
    x0, y0 = truth["laser"]["dot_px"]
    yy, xx = np.mgrid[0:diff.shape[0], 0:diff.shape[1]]  # integer = pixel centre
    near = (np.hypot(xx - x0, yy - y0) < 12) & (diff > 0)
    w = diff * near
    c = np.array([np.sum(w * xx), np.sum(w * yy)]) / np.sum(w)
    assert np.linalg.norm(c - [x0, y0]) < 0.05, (c, (x0, y0))


def test_every_cache_lives_where_xdg_says(tmp_path, monkeypatch):
    """The corner, remap and jax caches share one rule: $XDG_CACHE_HOME when absolute, else
    ~/.cache (a relative XDG_CACHE_HOME is ignored, as the XDG spec says)."""
    from pathlib import Path

    from calibkit.undistort import default_cache_dir
    from calibkit.xdg import cache_dir
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_cache_dir() == tmp_path / "calibkit" / "remap" and cache_dir("jax") == tmp_path / "calibkit" / "jax"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/dir")
    assert default_cache_dir() == Path.home() / ".cache" / "calibkit" / "remap"
