"""Laser dots of every appearance a camera produces (calibkit.synth.appearance): the
opt-in camera pipeline leaves today's renders byte-identical, a red dot's G and B fall
below the ceiling, and per appearance class the dot is found where it is discernible
(the truth's ``discernible``: the dot raises some channel, or the red excess
R - max(G, B), by 5 noise sigmas), its height within 4 predicted sigmas, and no wrong
dot, with the laser off and a red glint where the dot would be."""

import hashlib
import math

import numpy as np
import pytest

from calibkit.laser.find import find_dot
from calibkit.synth.appearance import CLASSES, draw_appearance, jpeg_roundtrip, motion_kernel
from calibkit.synth.room import CameraPose, Lamp, Laser, Room, random_scene, render_room, upward_fisheye_model

# sha256 of two renders made with the code at b44076b
DEFAULT_HASHES = ("07639872261e324bd00b39954d56462b62e6225cf78fe0ffa22cfc1a7588e1fd",
                  "ef8d8b58b6e4148cae4526c8e57aba38cc665d1a2cecd265a5f4641d890d637c")


@pytest.fixture(scope="module")
def model():
    return upward_fisheye_model()


def test_default_render_is_byte_identical(model):
    img, _ = render_room(model, Room(5.0, 6.0, 3.0, lamps=((1.0, 1.2),)), CameraPose(2.5, 3.0, 0.3, 0.4),
                         laser=Laser(), glints=((2.0, 2.5, 3.0, 2.0),), rng=np.random.default_rng(11))
    assert hashlib.sha256(img.tobytes()).hexdigest() == DEFAULT_HASHES[0]
    rng = np.random.default_rng(5)
    room, pose, g = random_scene(rng, heights=(2.2, 3.2), bright_window=True, glints=True)
    img, tr = render_room(model, room, pose, laser=Laser(), glints=g, rng=rng)
    assert hashlib.sha256(img.tobytes()).hexdigest() == DEFAULT_HASHES[1]
    assert "appearance" not in tr and "contrast_red_excess" not in tr["laser"]


def test_appearance_draws_are_seeded_and_recorded(model):
    for name in CLASSES:
        a, b = draw_appearance(name, np.random.default_rng(3)), draw_appearance(name, np.random.default_rng(3))
        assert a == b and a.name == name
    room, pose = Room(5.0, 6.0, 3.0, lamps=((1.0, 1.2),)), CameraPose(2.5, 3.0, 0.3, 0.4)
    outs = [render_room(model, room, pose, rng=np.random.default_rng(1),
                        appearance=draw_appearance("jpeg", np.random.default_rng(2))) for _ in range(2)]
    assert np.array_equal(outs[0][0], outs[1][0])
    doc = outs[0][1]["appearance"]
    assert doc["class"] == "jpeg" and 70 <= doc["drawn"]["jpeg_quality"] <= 95 and doc["drawn"]["chroma"] == "4:2:0"


def test_motion_kernel_and_jpeg():
    k = motion_kernel(3.0, 0.0)
    assert k.sum() == pytest.approx(1.0) and k[:, k.shape[1] // 2].sum() < 0.5  # spread along x
    img = np.full((32, 32, 3), 200, np.uint8)
    img[14:18, 14:18] = (40, 40, 250)
    out = jpeg_roundtrip(img, 80)
    assert out.shape == img.shape and np.abs(out.astype(int) - img).max() > 0


def test_red_dot_lowers_green_and_blue_and_is_found(model):
    """The red class: the dot's G and B fall below the ceiling round it (the mean goes
    down); found from the red excess, within 0.5 px and 4 sigma."""
    rng = np.random.default_rng(4)
    app = draw_appearance("red", rng)
    img, tr = render_room(model, Room(5.0, 6.0, 3.0, lamps=((1.0, 1.2),)), CameraPose(2.5, 3.0, 0.3, 0.4),
                          rng=rng, appearance=app)
    lz = tr["laser"]
    x, y = np.rint(lz["dot_px"]).astype(int)
    dot, ceil = img[y, x].astype(int), img[y, x + 14].astype(int)
    assert dot[2] >= 245 and dot[0] < ceil[0] - 30 and dot[1] < ceil[1] - 30, (dot, ceil)
    assert lz["contrast_bgr"][0] <= 1 and lz["contrast_bgr"][1] <= 1 and lz["contrast_red_excess"] > 50
    r = find_dot(img, model)
    assert r.ok, r.reason
    assert np.hypot(*(np.array(r.dot_px) - lz["dot_px"])) < 0.5
    assert abs(r.height_m - tr["ceiling_height_m"]) < 4 * r.sigma_m
    assert r.candidates[0].features["kind"] == "red"


# 'discernible' (5 noise sigmas of contrast) is not 'found': a dot is refused where its colour
# cannot be seen (the red clipped round it), where two credible spots lie on the curve
# (ambiguous), or where its red runs out of the measuring window as a lamp's red rim does.
# REGRESSION FLOOR, not a tolerance: found / discernible on the seed never used to set the
# gates (benchmarks/bench_laser.py --n 15 --seed 5151, this commit): white-core 12/13,
# red 10/14, dim 12/14, jpeg 14/14, motion-blur 14/14, awb 13/13. On these 5 rooms a class
# may miss that rate's share of its discernible dots (rounded up) plus one room: a change
# that finds fewer is a regression. clip-low, small-red, small-red-jpeg: what this test's 5 rooms gave when the
# classes were added (all, all, 2 of 4 discernible).
UNTUNED_FOUND = {"white-core": 12 / 13, "red": 10 / 14, "dim": 12 / 14, "jpeg": 14 / 14, "motion-blur": 14 / 14,
                 "awb": 13 / 13, "clip-low": 1.0, "small-red": 1.0,
                 "small-red-jpeg": 2 / 4}


@pytest.mark.slow
@pytest.mark.parametrize("cls", list(CLASSES))
def test_class_found_where_discernible_never_wrong(model, cls):
    n_disc = n_found = 0
    for k, sq in enumerate(np.random.SeedSequence(4242).spawn(5)):
        rng = np.random.default_rng(sq)
        room, pose, g = random_scene(rng, heights=(2.2, 3.2), bright_window=False, glints=k % 2 == 0)
        img, tr = render_room(model, room, pose, laser=Laser(), glints=g, rng=rng,
                              appearance=draw_appearance(cls, rng), exposure=float(rng.uniform(0.8, 1.2)),
                              noise_sigma=float(rng.uniform(1.0, 2.0)))
        lz = tr["laser"]
        r = find_dot(img, model)
        if r.ok:  # found something: it must be the true, visible dot, its height within 4 sigma
            assert lz["visible"] and np.hypot(*(np.array(r.dot_px) - lz["dot_px"])) < 1.0, (k, r.dot_px)
            assert abs(r.height_m - tr["ceiling_height_m"]) < 4 * r.sigma_m, (k, r.height_m, r.sigma_m)
        if lz["discernible"]:
            n_disc += 1
            n_found += r.ok
    assert n_disc >= 3
    allowed = math.ceil(round(n_disc * (1.0 - UNTUNED_FOUND[cls]), 6)) + 1
    assert n_disc - n_found <= allowed, (n_found, n_disc, allowed)


@pytest.mark.slow
@pytest.mark.parametrize("cls", list(CLASSES))
def test_class_impostor_glint_where_the_dot_would_be(model, cls):
    """Laser off, a red glint (drawn in the laser's own colour) where the dot would be: a
    single photo's colour and geometry cannot refuse it, and size is no evidence, so the
    evidence is the laser-off photo of the same pose (another noise draw, the glint in both):
    refused in every appearance."""
    for sq in np.random.SeedSequence(777).spawn(3):
        rng = np.random.default_rng(sq)
        room, pose, g = random_scene(rng, heights=(2.2, 3.2), glints=True)
        H = room.height_m - pose.z_m
        dot_w = pose.R_world_cam @ np.array([0.22, 0.0, H]) + pose.t_world_cam
        g = (*g, (*dot_w, float(rng.uniform(0.5, 3.0))))
        app = draw_appearance(cls, rng)
        img, off = (render_room(model, room, pose, laser=Laser(on=False), glints=g, rng=np.random.default_rng(s),
                                appearance=app)[0] for s in (1, 2))
        r = find_dot(img, model, off=off)
        assert not r.ok and r.dot_px is None and r.height_m is None, (cls, r.dot_px)


def test_clip_low_and_small_red_classes_render_what_they_say(model):
    """The classes the second renderer showed: a white core clipped at the camera's white of 240-248 inside a red
    halo, and a small unsaturated red dot (raw and through JPEG 4:2:0): drawn as recorded, found at the truth."""
    room, pose = Room(5.0, 6.0, 3.0, lamps=((1.0, 1.2),)), CameraPose(2.5, 3.0, 0.3, 0.4)
    for cls, seed in (("clip-low", 3), ("small-red", 4), ("small-red-jpeg", 5)):
        rng = np.random.default_rng(seed)
        app = draw_appearance(cls, rng)
        img, tr = render_room(model, room, pose, laser=Laser(), rng=rng, appearance=app, noise_sigma=1.5)
        x, y = np.rint(tr["laser"]["dot_px"]).astype(int)
        win = img[y - 6:y + 7, x - 6:x + 7].astype(int)
        if cls == "clip-low":
            assert 240 <= app.white_level <= 248 and img.max() == round(app.white_level)
            assert (win.min(axis=2) == round(app.white_level)).sum() >= 1  # a core clipped in every channel
        else:
            assert 0.7 <= app.laser_sigma_px[0] <= 1.6
            exc = win[..., 2] - win[..., :2].max(axis=2)
            assert exc.max() >= 20 and win[..., 2].max() < 255  # red, unsaturated (0.25-0.6 of the ceiling's grey)
        r = find_dot(img, model)
        assert r.ok and np.hypot(*(np.array(r.dot_px) - tr["laser"]["dot_px"])) < 1.0, (cls, r.reason)
        assert abs(r.height_m - tr["ceiling_height_m"]) < 4 * r.sigma_m, (cls, r.height_m, r.sigma_m)


@pytest.mark.parametrize("lamp_m,wall_m", [(0.4, 0.3), (0.35, 0.2)])
def test_small_red_jpeg_dot_beside_a_lamp_is_centred_on_its_red(model, lamp_m, wall_m):
    """A small red dot through JPEG 4:2:0 with a lamp 0.35-0.4 m to one side and the wall's edge 0.2-0.3 m to the
    other: the glow and the edge bend the background away from a plane, so the channels' light never falls to the
    ceiling's within the window. Its footprint is where its red excess ends, and its centre is the luma where the
    chroma is red: found at the truth (it was centred 1.4 px towards the lamp, or refused as off its curve)."""
    cx = 5.0 - 0.22 - wall_m
    room = Room(5.0, 6.0, 3.0, lamps=(Lamp(cx + 0.22 - lamp_m, 3.0, 0.25, 0.25, 4.0),))
    rng = np.random.default_rng(1)
    img, tr = render_room(model, room, CameraPose(cx, 3.0, 0.3, 0.0), laser=Laser(), rng=rng,
                          appearance=draw_appearance("small-red-jpeg", rng), noise_sigma=1.5)
    assert tr["laser"]["discernible"]
    r = find_dot(img, model)
    assert r.ok, r.reason
    assert np.hypot(*(np.array(r.dot_px) - tr["laser"]["dot_px"])) < 0.5, r.dot_px
    assert r.candidates[0].features["kind"] == "red"
    assert abs(r.height_m - tr["ceiling_height_m"]) < 4 * r.sigma_m, (r.height_m, r.sigma_m)
