"""The ceiling's faster paths are the slower ones they replace, to the bit (no timing here:
benchmarks/bench_ceiling.py --speed measures the speed)."""

import cv2
import numpy as np
import pytest

from calibkit.ceiling.edges import SATURATION_MARGIN_PX, near_saturation
from calibkit.ceiling.greatcircle import _chunk_medians, choice_pairs, long_runs
from calibkit.ceiling.region import _zenith_component_labelled, zenith_component


@pytest.mark.parametrize("n", [3, 4, 60, 61, 1261, 99_999, 2 ** 31 + 7, 2 ** 32 - 1])
def test_choice_pairs_is_rng_choice(n):
    """choice_pairs draws what rng.choice(n, 2, replace=False) draws, call for call, and leaves
    the generator in the same state (the pending 32-bit half included); near 2^32 Lemire's
    rejections send it to rng.choice itself."""
    for seed in range(40):
        r1, r2 = np.random.default_rng(seed), np.random.default_rng(seed)
        r1.integers(0, 10, seed % 3)
        r2.integers(0, 10, seed % 3)
        for count in (1, 2, 5, 16, 33, 128):
            want = np.array([r1.choice(n, 2, replace=False) for _ in range(count)])
            got = choice_pairs(r2, n, count)
            assert got.shape == (count, 2)
            assert np.array_equal(got, want), (seed, count)
            assert r1.bit_generator.state == r2.bit_generator.state, (seed, count)
            assert r1.integers(0, 2 ** 20) == r2.integers(0, 2 ** 20)  # a 32-bit draw: flips the pending half


def test_choice_pairs_other_generator():
    """Another bit generator than PCG64 takes rng.choice's own path."""
    r1, r2 = np.random.Generator(np.random.MT19937(5)), np.random.Generator(np.random.MT19937(5))
    want = np.array([r1.choice(500, 2, replace=False) for _ in range(20)])
    assert np.array_equal(choice_pairs(r2, 500, 20), want)
    assert choice_pairs(r2, 500, 0).shape == (0, 2)


def _long_runs_loop(psi, gap):
    order = np.argsort(psi)
    ps = psi[order]
    keep = np.zeros(len(psi), bool)
    start = 0
    for i in range(1, len(ps) + 1):
        if i == len(ps) or ps[i] - ps[i - 1] > gap:
            if i - start >= 12:
                keep[order[start:i]] = True
            start = i
    return keep


def test_long_runs_is_the_loop():
    rng = np.random.default_rng(1)
    for t in range(200):
        n = int(rng.integers(0, 300))
        psi = np.sort(rng.uniform(-1, 1, n)) if t % 2 else rng.uniform(-1, 1, n)
        psi = psi * rng.uniform(0.05, 3)
        if n and t % 7 == 0:
            psi[rng.integers(n)] = np.nan
        got, want = long_runs(psi, 0.02), _long_runs_loop(psi, 0.02)
        assert np.array_equal(got, want), t
    assert 0 < _long_runs_loop(np.linspace(0, 1, 100), 0.02).sum() == long_runs(np.linspace(0, 1, 100), 0.02).sum()


def test_chunk_boundaries_are_array_splits():
    """outer_part cuts the sorted inliers where np.array_split's run g + 1 starts."""
    for n in range(60, 400, 7):
        k = n // 15
        order = np.arange(n)
        chunks = np.array_split(order, k)
        size, extra = divmod(n, k)
        for g in range(k - 1):
            cut = (g + 1) * size + min(g + 1, extra)
            assert np.array_equal(np.concatenate(chunks[:g + 1]), order[:cut])
        x = np.random.default_rng(n).normal(size=n)
        assert np.array_equal(_chunk_medians(x, k), [np.median(c) for c in np.array_split(x, k)])


def test_near_saturation_is_the_dilated_mask():
    """near_saturation at any pixel is cv2.dilate(sat, the 2 SATURATION_MARGIN_PX + 1 ellipse) there."""
    rng = np.random.default_rng(2)
    m = 2 * SATURATION_MARGIN_PX + 1
    ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (m, m))
    hits = 0
    for t in range(40):
        h, w = (int(v) for v in rng.integers(5, 160, 2))
        sat = rng.random((h, w)) < rng.choice([0.0005, 0.003, 0.02])
        want = cv2.dilate(sat.view(np.uint8), ker).ravel() > 0
        got = near_saturation(sat, np.arange(h * w))
        assert np.array_equal(got, want), t
        hits += int(want.sum())
    assert hits > 0


def _discs(h, w, zx, zy):
    yy, xx = np.ogrid[0:h, 0:w]
    r2 = ((xx - zx) ** 2 + (yy - zy) ** 2).ravel()
    rads = np.arange(4.0, 0.3 * min(w, h), 4.0)
    near = np.flatnonzero(r2 <= rads[-1] ** 2)
    order = near[np.argsort(r2[near], kind="stable")]
    return order, np.searchsorted(r2[order], rads * rads, side="right")


def test_zenith_component_is_connected_components():
    """The flooded component near the zenith is the one cv2.connectedComponents' labels give,
    ties included (two components as large in the disc: the first in raster order)."""
    rng = np.random.default_rng(3)
    found = 0
    for t in range(300):
        h, w = (int(v) for v in rng.integers(20, 120, 2))
        if t % 3 == 0:
            allowed = cv2.GaussianBlur(rng.random((h, w)), (0, 0), 2) > 0.5
        else:
            allowed = rng.random((h, w)) < rng.uniform(0.3, 0.7)
        order, sizes = _discs(h, w, rng.uniform(0, w), rng.uniform(0, h))
        got, want = zenith_component(allowed, order, sizes), _zenith_component_labelled(allowed, order, sizes)
        assert (got is None) == (want is None), t
        if got is not None:
            assert np.array_equal(got, want), t
            found += 1
    assert found > 50
    # a tie: two vertical bars, as many pixels of each in every disc round the centre
    allowed = np.zeros((41, 41), bool)
    allowed[:, 18] = allowed[:, 22] = True
    order, sizes = _discs(41, 41, 20.0, 20.0)
    got, want = zenith_component(allowed, order, sizes), _zenith_component_labelled(allowed, order, sizes)
    assert got is not None and np.array_equal(got, want) and got[:, 18].all() and not got[:, 22].any()


def test_edges_and_gradient_is_the_two_calls():
    """One blur for Canny and the smoothed gradient where the lens's field fills the image: the
    same edges, flat indices and gradients as detect_edges and smoothed_gradient, to the bit;
    and the border strips redone give cv2.GaussianBlur's border wherever the check says so."""
    from calibkit.ceiling.edges import (CANNY_SIGMA, _shared_blur_ok, _with_reflected_border, as_grey, detect_edges,
                                        edges_and_gradient, geometry, smoothed_gradient)
    from calibkit.ceiling.canny import gaussian_ksize
    from calibkit.synth.room import random_scene, render_room, upward_fisheye_model
    model = upward_fisheye_model()
    geo = geometry(model)
    rng = np.random.default_rng(4)
    for k in range(2):
        room, pose, glints = random_scene(rng, bright_window=k == 1, glints=False)
        img, _ = render_room(model, room, pose, glints=glints, rng=rng)
        grey = as_grey(img, model)
        (e1, f1), (gx1, gy1) = edges_and_gradient(grey, geo)
        e2, f2 = detect_edges(grey, geo)
        gx2, gy2 = smoothed_gradient(grey)
        assert f1.size > 1000
        assert np.array_equal(e1, e2) and np.array_equal(f1, f2)
        assert np.array_equal(gx1, gx2) and np.array_equal(gy1, gy2)
    kk = gaussian_ksize(CANNY_SIGMA)
    for shape in [(480, 640), (720, 1280), (37, 53), (101, 77), (20, 300)]:
        g = rng.integers(0, 256, shape).astype(np.float32)
        if _shared_blur_ok(shape):
            a = cv2.GaussianBlur(g, (kk, kk), CANNY_SIGMA, borderType=cv2.BORDER_CONSTANT)
            assert np.array_equal(_with_reflected_border(g, a), cv2.GaussianBlur(g, (0, 0), CANNY_SIGMA)), shape
