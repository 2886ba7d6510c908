"""Checkerboards seen in part (detect.partial): the places a lattice can have on the board,
its colour check, the board's edges, and rendered fisheye views cut by the image edge
against their truth, through calibration."""

import json
import shutil

import cv2
import numpy as np
import pytest

from calibkit.boards import Board
from calibkit.detect import detect_image
from calibkit.detect import partial as P

BOARD = Board(9, 6, 0.04)


def _flat_board(cols=9, rows=6, square=24, origin=(52.5, 52.5), size=(320, 260)):
    """A fronto-parallel checkerboard (first square dark, black 30 / white 220), blurred by 0.7 px,
    with its inner corners (N, 2) px in board order: no lens, for the colour checks."""
    w, h = size
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    u, v = (xx - origin[0]) / square, (yy - origin[1]) / square
    on = (u >= -1) & (u < cols) & (v >= -1) & (v < rows)
    dark = on & ((np.floor(u) + np.floor(v)) % 2 == 0)
    img = cv2.GaussianBlur(np.where(dark, 30.0, 220.0), (0, 0), 0.7).astype(np.uint8)
    gy, gx = np.mgrid[0:rows, 0:cols]
    corners = np.column_stack([origin[0] + square * gx.ravel(), origin[1] + square * gy.ravel()])
    return img, corners


def test_placements_fit_inside_the_board_with_the_lattice_colours():
    size = (4, 3)
    for dark in (True, False):
        places = P.placements(size, BOARD, dark)
        assert places and len(places) == len({tuple(p) for p in places})
        for p in places:
            idx = P.board_indices(p, size, BOARD)
            assert len(set(idx.tolist())) == 12 and idx.min() >= 0 and idx.max() < BOARD.n_corners
            # the lattice's first square on a board square of its colour (the board's first square is dark)
            sq = idx[[0, 1, size[0], size[0] + 1]]
            assert (((sq % BOARD.cols).min() + (sq // BOARD.cols).min()) % 2 == 0) == dark
            # lattice_ab undoes board_xy, beyond the lattice too
            a, b = np.meshgrid(np.arange(-2, 6), np.arange(-2, 5))
            x, y = P.board_xy(p, size, a.ravel(), b.ravel())
            a2, b2 = P.lattice_ab(p, size, x, y)
            assert np.array_equal(a2, a.ravel()) and np.array_equal(b2, b.ravel())
    # the colour halves the places (either colour: both parities)
    assert len(P.placements(size, BOARD, True)) + len(P.placements(size, BOARD, False)) == len(
        P.placements(size, BOARD, None))
    assert P.placements((10, 3), BOARD, None) == []  # longer than the board either way


def test_the_bow_is_known_along_an_axis_the_lattice_spans():
    full_width = {"size": [9, 3], "placements": P.placements((9, 3), BOARD, True)}
    assert P.bow_known(full_width, BOARD) == (True, False)  # 9 wide fits only unturned or turned 180
    small = {"size": [4, 3], "placements": P.placements((4, 3), BOARD, True)}
    assert P.bow_known(small, BOARD) == (False, False)
    one = {"size": [4, 3], "placements": [[0, 2, 1]]}
    assert P.bow_known(one, BOARD) == (True, True) and P.bow_known(None, BOARD) == (True, True)


def test_the_board_edges_narrow_the_places():
    lat = {"size": [4, 3], "placements": P.placements((4, 3), BOARD, True), "first_dark": True}
    # its a- and b- sides on the board's edges, its first square dark: the board's top-left corner
    # unturned, or its bottom-left corner turned three quarters (a board corner whose square there
    # is dark; the other two corners' squares are light, 9 + 6 being odd)
    keep = P.narrowed(lat, {"a-": "end", "b-": "end", "a+": "more", "b+": "more"}, BOARD)
    assert keep == [[0, 0, 0], [3, 0, 2]]
    assert P.bow_known({**lat, "placements": keep}, BOARD) == (False, False)
    assert P.narrowed(lat, {"a-": "end", "b-": "end"}, BOARD) == keep  # a+ and b+ cannot be ends of a 9x6 board
    assert [0, 0, 0] not in P.narrowed(lat, {"a-": "more"}, BOARD)
    # a 4x6 lattice: its b sides on the board's edges, the a- side too: the left edge, unturned or turned 180
    tall = {"size": [4, 6], "placements": P.placements((4, 6), BOARD, True), "first_dark": True}
    keep = P.narrowed(tall, {"a-": "end", "b-": "end", "b+": "end"}, BOARD)
    assert keep == [[0, 0, 0]] and P.bow_known({**tall, "placements": keep}, BOARD) == (True, True)
    # the evidence fits no place: nothing left (resolve_place then keeps the places it had)
    assert P.narrowed(lat, {"a-": "end", "a+": "end"}, BOARD) == []


def test_a_lattice_must_alternate_in_colour_square_by_square():
    img, truth = _flat_board()
    g = truth.reshape(6, 9, 2)
    sub = g[1:4, 2:7].reshape(-1, 2)  # 5 x 3, first square (2, 1): light
    assert P.lattice_colour(img, sub, (5, 3)) == (False, "")
    assert P.lattice_colour(img, g[:3, :5].reshape(-1, 2), (5, 3))[0] is True
    # the board's diagonal taken for a lattice column (each row one square on): points of a lattice, mid-grey cells
    sheared = np.stack([g[1 + b, 1 + b:6 + b] for b in range(3)]).reshape(-1, 2)
    dark, why = P.lattice_colour(img, sheared, (5, 3))
    assert dark is None and "do not alternate" in why
    # one row slipped by a row (its cells span two rows of the board): refused
    slipped = np.stack([g[1, 2:7], g[2, 2:7], g[4, 2:7]]).reshape(-1, 2)
    dark, why = P.lattice_colour(img, slipped, (5, 3))
    assert dark is None and "not clearly" in why, why
    # a dropped corner (NaN) leaves its squares out, not the lattice
    holed = sub.copy()
    holed[7] = np.nan
    assert P.lattice_colour(img, holed, (5, 3)) == (False, "")


def test_the_edge_evidence_of_a_flat_board():
    """Corners beyond each side of a lattice, through the exact (flat) projection: the board's own
    first line ends its a- and b- sides, more board lies beyond a+ and b+."""
    img, truth = _flat_board()
    sq, o = 24.0, np.array([52.5, 52.5])
    size = (4, 3)  # the lattice: board corners (0..3, 0..2)
    project = lambda ab: o + sq * np.asarray(ab, np.float64).reshape(-1, 2)  # noqa: E731
    ev = P.edge_evidence(img, project, size, True)
    assert ev == {"a-": "end", "b-": "end", "a+": "more", "b+": "more"}, ev
    # the lattice at board corners (5..8, 3..5): the board's last lines end its a+ and b+ sides
    inner = lambda ab: o + sq * (np.asarray(ab, np.float64).reshape(-1, 2) + [5, 3])  # noqa: E731
    assert P.edge_evidence(img, inner, size, True) == {"a-": "more", "b-": "more", "a+": "end", "b+": "end"}


# ---- rendered fisheye views cut by the image edge -----------------------------------------

def _truth(out):
    return {v["image"]: np.array([[np.nan, np.nan] if c is None else c for c in v["corners_px"]])
            for v in json.loads((out / "truth.json").read_text())["views"]}


def _lattice_motion(found, truth, board):
    """(k, dx, dy) when the found corners' board indices map onto the true ones' by one proper
    quarter turn and shift of the board grid (nearest true corner of each), else None; and the
    distances (M,) px to those true corners."""
    ok = np.flatnonzero(np.isfinite(found[:, 0]))
    d = np.linalg.norm(found[ok][:, None] - truth[None], axis=-1)
    j = np.nanargmin(d, axis=1)
    e = d[np.arange(len(ok)), j]
    xi, yi, xj, yj = ok % board.cols, ok // board.cols, j % board.cols, j // board.cols
    for k, (fx, fy) in enumerate([(xi, yi), (-yi, xi), (-xi, -yi), (yi, -xi)]):
        dx, dy = np.unique(xj - fx), np.unique(yj - fy)
        if len(dx) == 1 and len(dy) == 1:
            return (k, int(dx[0]), int(dy[0])), e
    return None, e


@pytest.fixture(scope="module")
def cut_session(tmp_path_factory):
    """5 whole views and 8 cut by the image edge through the 190-degree default lens (render
    noise 2 grey levels, blur 0.7 px), with the truth; seed 6: 6 of the 8 show a lattice the
    detector follows (seeds 2-5: 2-5)."""
    out = _cut_render(tmp_path_factory.mktemp("partial") / "s", 6)
    return out, _truth(out)


@pytest.mark.slow
def test_cut_views_are_found_at_the_truth(cut_session):
    """Every corner a partial view keeps is within 0.5 px of a true corner (first-pass corners on
    these renders: 0.05-0.1 px RMS, worst 0.3 px, tests/test_detect.py; a square is 6 px or more),
    and its board indices are the true ones up to one quarter turn and whole-square shift of the
    grid (the place on the board is not known yet) that keeps the squares' colours."""
    out, truth = cut_session
    n = 0
    for name in sorted(truth)[5:]:
        r = detect_image(out / "images" / name, BOARD)
        if r.detector != "partial":
            continue
        n += 1
        motion, e = _lattice_motion(r.corners, truth[name], BOARD)
        assert motion is not None, (name, r.reason)
        assert e.max() < 0.5, (name, e.max())
        k, dx, dy = motion
        # the motion keeps the squares' colours: the found indices' square (0, 0), dark, lands on a dark one
        x, y = np.array([0, 1, 0, 1]), np.array([0, 0, 1, 1])
        x, y = [(x, y), (-y, x), (-x, -y), (y, -x)][k]
        assert (x.min() + dx + y.min() + dy) % 2 == 0, (name, motion)
        # the stored place is one of those its lattice can have, and the truth's is among them
        lc = P.lattice_corners(r.corners, r.lattice, BOARD)
        hits = [p for p in r.lattice["placements"]
                if np.nanmax(np.linalg.norm(P.place(lc, r.lattice["size"], p, BOARD) - truth[name], axis=1)) < 0.5]
        assert len(hits) == 1, (name, hits)
        assert r.n_used >= 12
    assert n >= 3  # the set really has partial views


def _rays(truth_model):
    """(M, 3) rays 2.5-92.5 deg off-axis at 36 azimuths that the true model puts in the image."""
    th = np.radians(np.arange(2.5, 95, 5.0))
    az = np.linspace(0, 2 * np.pi, 36, endpoint=False)
    T, A = np.meshgrid(th, az)
    v = np.stack([np.sin(T) * np.cos(A), np.sin(T) * np.sin(A), np.cos(T)], -1).reshape(-1, 3)
    return v[np.isfinite(truth_model.world2cam(v, exact=True)).all(axis=1)]


def _model_error(model, truth_model):
    """RMS px between two models' projections of `_rays`."""
    v = _rays(truth_model)
    return float(np.sqrt(np.nanmean(np.sum((model.world2cam(v, exact=True) - truth_model.world2cam(v, exact=True))
                                           ** 2, axis=1))))


def _cut_render(out, seed):
    from calibkit.synth import default_true_model, random_poses, render_session
    model = default_true_model()
    rng = np.random.default_rng(seed)
    poses = random_poses(model, BOARD, 5, rng) + random_poses(model, BOARD, 8, rng, cut=True)
    return render_session(out, model, board=BOARD, views=13, seed=seed, poses=poses, progress=False)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [6, 3])
def test_calibration_with_partial_views(cut_session, tmp_path, seed):
    """The partial views join the calibration once they fit a pose under the whole views' model;
    their places on the board are narrowed by the board edges seen (the stored corners then at
    the true indices exactly), the bow bends only the views whose place is known, and the model
    is at least as close to the truth as from the whole views alone, beyond chance: its error is
    within twice its own projection uncertainty (calibration.uncertainty, 1 sigma, over the same
    rays), that uncertainty is below the whole views' alone, and it is no further from the truth
    than the whole views' model unless that one's is within the partial model's own 2 sigma
    (measured, seed 6: 0.045 px with the 6 partial views, sigma 0.057, against 0.032 px, sigma
    0.154, from the 5 whole ones; seed 3: 0.076 px, sigma 0.068, against 0.142 px, sigma 0.241)."""
    from calibkit.calibration.session import calibrate
    from calibkit.calibration.uncertainty import projection_sigma
    from calibkit.synth import default_true_model
    out, truth = cut_session if seed == 6 else (lambda o: (o, _truth(o)))(_cut_render(tmp_path / "s", seed))
    cal = calibrate(out, use_cache=False, rectified=False)
    parts = [n for n in cal.images if cal.detections[n]["method"] == "partial"]
    assert len(parts) >= 3, cal.detections
    rows = {r["image"]: r for r in cal.per_image()}
    for n in parts:
        d = cal.detections[n]
        assert rows[n]["method"] == "partial" and rows[n]["n"] + rows[n]["outliers"] == d["corners_used"]
        i = cal.images.index(n)
        e = np.linalg.norm(cal.observed[i] - truth[n], axis=1)
        if all(d["lattice"]["place_known"]):  # narrowed to one place: the true indices
            assert np.nanmax(e) < 0.5, (n, d["reason"])
        assert cal.bow is None or list(cal.bow[i]) == [float(v) for v in d["lattice"]["place_known"]]
    whole = tmp_path / "whole"
    shutil.copytree(out, whole, ignore=shutil.ignore_patterns(".calibkit"))
    for n in truth:
        if n not in cal.images or n in parts:
            (whole / "images" / n).unlink()
    base = calibrate(whole, use_cache=False, rectified=False)
    assert sorted(base.images) == sorted(set(cal.images) - set(parts))
    true = default_true_model()
    rays = _rays(true)
    err, err0 = _model_error(cal.model, true), _model_error(base.model, true)
    sig = float(np.sqrt(np.mean(projection_sigma(cal.model, cal.cov_intrinsics, rays) ** 2)))
    sig0 = float(np.sqrt(np.mean(projection_sigma(base.model, base.cov_intrinsics, rays) ** 2)))
    assert err <= 2 * sig and sig < sig0, (err, sig, sig0)
    assert err <= max(err0, 2 * sig), (err, err0, sig)


@pytest.mark.slow
def test_a_close_bent_board_is_found_in_its_own_plane(tmp_path):
    """A whole board 0.17 m away, 65 deg off-axis and 93 deg across (seen through the 190-degree
    lens): the whole-board detectors miss it, the sector detector follows 12 of its corners; the
    94 default rectified views (70 and 100 deg) miss it too (measured through the true model, 80 s).
    The view of the board's own plane through the partial view's pose finds it, every corner kept
    within 0.5 px of the truth (render noise 2 grey levels, blur 0.7 px): through the true model,
    and in a calibration whose first model comes from 4 other, whole views."""
    from calibkit.calibration.session import calibrate
    from calibkit.detect import rectified
    from calibkit.synth import default_true_model, random_poses, render_session
    model = default_true_model()
    close = (np.array([-0.6487533987268607, 0.645321954040767, 2.3650521615426907]),
             np.array([-0.05212832408309431, 0.02159207671862052, 0.1547410753735768]))
    poses = [close] + random_poses(model, BOARD, 4, np.random.default_rng(21))
    out = render_session(tmp_path / "s", model, board=BOARD, views=5, seed=21, poses=poses, progress=False)
    truth = _truth(out)["view_00.png"]
    assert np.isfinite(truth).all()  # the whole board is in the image
    p = out / "images" / "view_00.png"
    r = detect_image(p, BOARD)
    assert r.detector == "partial" and "classic: no 9x6 board" in r.reason and "sb: no 9x6 board" in r.reason
    got = rectified.detect_board_plane(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), BOARD, model, r)
    assert got.status == "found" and got.detector == "rectified", got.reason
    e = np.linalg.norm(got.corners - truth, axis=1)
    assert got.n_used >= 50 and np.nanmax(e) < 0.5, (got.n_used, np.nanmax(e))
    cal = calibrate(out, use_cache=False)
    d = cal.detections["view_00.png"]
    assert d["method"] == "rectified" and "board-plane view" in d["reason"], d
    assert cal.second_pass["found"] == ["view_00.png"] and len(cal.images) == 5
    e = np.linalg.norm(cal.observed[cal.images.index("view_00.png")] - truth, axis=1)
    assert d["corners_used"] >= 50 and np.nanmax(e) < 0.5, (d["corners_used"], np.nanmax(e))
