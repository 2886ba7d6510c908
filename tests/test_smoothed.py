"""The saddle fits' smoothed image made in tiles (detect.refine.Smoothed): the whole image's blur,
bit for bit, wherever a patch is read."""

import cv2
import numpy as np

from calibkit.detect.refine import SADDLE_SIGMA, Smoothed, saddle_points


def test_tiles_equal_the_whole_images_blur_to_the_bit():
    rng = np.random.default_rng(1)
    g = (rng.random((203, 331)) * 255).astype(np.uint8)  # not a multiple of the tile: partial tiles at the edges
    whole = cv2.GaussianBlur(g.astype(np.float64), (0, 0), SADDLE_SIGMA)  # OpenCV's own kernel size
    s = Smoothed(g)
    assert s.shape == g.shape
    for _ in range(500):
        y0, x0 = rng.integers(0, 203), rng.integers(0, 331)
        y1, x1 = y0 + rng.integers(1, 203 - y0 + 1), x0 + rng.integers(1, 331 - x0 + 1)
        assert np.array_equal(s[y0:y1, x0:x1], whole[y0:y1, x0:x1]), (y0, y1, x0, x1)
    assert np.array_equal(s[0:203, 0:331], whole)  # every tile, the image's edges included


def test_saddle_points_read_the_same_values_either_way():
    """The saddle fit through the tiles gives what it gives on the whole image's blur."""
    rng = np.random.default_rng(2)
    yy, xx = np.mgrid[0:120, 0:160].astype(np.float64)
    g = np.clip(128 + 100 * np.sign(np.sin((xx - 40.3) / 9.0) * np.sin((yy - 30.7) / 9.0))
                + rng.normal(0, 3, xx.shape), 0, 255).astype(np.uint8)  # a checkerboard, 28 px squares
    pts = np.array([[40.3 + 9 * np.pi * i, 30.7 + 9 * np.pi * j] for i in range(1, 4) for j in range(1, 3)])
    whole = cv2.GaussianBlur(g.astype(np.float64), (0, 0), SADDLE_SIGMA)
    a, b = saddle_points(g, pts, Smoothed(g)), saddle_points(g, pts, whole)
    assert np.isfinite(a).all()  # real X-junctions
    assert np.array_equal(a, b)
