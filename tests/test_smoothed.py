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


def _saddle_one_by_one(g, pts):
    """The saddle fit a corner at a time, as it was written before it was vectorised: the reference."""
    from calibkit.detect.refine import SADDLE_ITERATIONS, SADDLE_RADIUS as r
    yy, xx = (a.ravel() for a in np.mgrid[-r:r + 1, -r:r + 1].astype(np.float64))
    fit = np.linalg.pinv(np.stack([xx * xx, xx * yy, yy * yy, xx, yy, np.ones_like(xx)], 1))
    h, w = g.shape
    out = np.full_like(pts, np.nan)
    for k, p in enumerate(pts):
        if not np.all(np.isfinite(p)):
            continue
        cx, cy = int(round(p[0])), int(round(p[1]))
        for _ in range(SADDLE_ITERATIONS):
            if cx - r < 0 or cy - r < 0 or cx + r >= w or cy + r >= h:
                break
            a, b, c, d, e, _g = fit @ g[cy - r:cy + r + 1, cx - r:cx + r + 1].ravel()
            hess = np.array([[2 * a, b], [b, 2 * c]])
            if np.linalg.det(hess) >= 0:
                break
            o = np.linalg.solve(hess, [-d, -e])
            if np.abs(o).max() > r:
                break
            step = np.round(o).astype(int)
            if not step.any():
                out[k] = (cx + o[0], cy + o[1])
                break
            cx, cy = cx + int(step[0]), cy + int(step[1])
    return out


def test_saddle_points_all_at_once_equal_the_fit_a_corner_at_a_time():
    """Every corner's step at once gives what the loop over corners gave: the same corners found
    and refused (no saddle, leaving the patch or the image, not settling) and the same points
    to rounding (the 2 x 2 solve in closed form, not LAPACK's: 1e-9 px is a million times below
    the corners' 0.05 px noise)."""
    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:150, 0:200].astype(np.float64)
    g = np.clip(128 + 100 * np.sign(np.sin((xx - 20.3) / 6.0) * np.sin((yy - 11.7) / 5.0))
                + rng.normal(0, 6, xx.shape), 0, 255).astype(np.uint8)  # small squares, noisy: saddles and edges
    pts = np.column_stack([rng.uniform(-3, 203, 3000), rng.uniform(-3, 153, 3000)])  # the image's edges too
    pts[::97] = np.nan
    junctions = np.array([(20.3 + 6 * np.pi * i, 11.7 + 5 * np.pi * j) for i in range(10) for j in range(9)])
    pts = np.concatenate([pts, junctions + rng.normal(0, 1.0, junctions.shape)])  # near the X-junctions
    smooth = cv2.GaussianBlur(g.astype(np.float64), (0, 0), SADDLE_SIGMA)
    got, want = saddle_points(g, pts), _saddle_one_by_one(smooth, pts)
    assert np.array_equal(np.isnan(got), np.isnan(want))
    assert np.isfinite(got[:, 0]).sum() > 100 and np.isnan(got[:, 0]).sum() > 100  # both outcomes
    np.testing.assert_allclose(got, want, atol=1e-9, rtol=0)


def test_no_saddle_on_a_patch_flat_to_the_bit():
    """A clipped highlight: its fit is rounding noise, whose Hessian has either sign; the loop over
    corners took some of it for saddles. None is found (SADDLE_DET_FLOOR)."""
    g = np.full((60, 80), 255, np.uint8)
    pts = np.random.default_rng(5).uniform(10, 50, (400, 2))
    assert np.isnan(saddle_points(g, pts)).all()
