"""Undistortion: straight lines in the perspective output, the projections' geometry,
out-of-FOV pixels, the table cache and bad input."""

import math

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calibkit import undistort as U
from calibkit.boards import Board, board_points
from calibkit.cli import main
from calibkit.errors import CalibkitError
from calibkit.lens.files import save_model
from calibkit.lens.model import make_model
from calibkit.synth import default_true_model, render_view

BOARD = Board(9, 6, 0.04)


@pytest.fixture(scope="module")
def model():
    return default_true_model()


@pytest.fixture(scope="module")
def model_path(model, tmp_path_factory):
    return save_model(model, tmp_path_factory.mktemp("model") / "model.json")


def _pose(euler_deg, centre_m):
    """T_cam_board with the board's centre at centre_m (camera frame)."""
    R = Rotation.from_euler("xyz", euler_deg, degrees=True).as_matrix()
    t = np.asarray(centre_m, float) - R @ board_points(BOARD).mean(axis=0)
    return R, t


def _corners(img):
    ok, c = cv2.findChessboardCorners(img, BOARD.pattern_size,
                                      flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    assert ok, "checkerboard not found"
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    return cv2.cornerSubPix(img, c, (7, 7), (-1, -1), crit).reshape(-1, 2).astype(np.float64)


def _match(c, ref):
    """The detector's corners in the board's order (a 9x6 board is not 180-degree
    symmetric, but the detector may start from either end)."""
    g = c.reshape(BOARD.rows, BOARD.cols, 2)
    return min((g.reshape(-1, 2), g[::-1, ::-1].reshape(-1, 2)), key=lambda x: np.linalg.norm(x - ref))


def _worst_line_residual(c):
    """Largest distance (px) of a corner from the total-least-squares line through its
    row or column of corners."""
    g = c.reshape(BOARD.rows, BOARD.cols, 2)
    worst = 0.0
    for line in list(g) + list(g.transpose(1, 0, 2)):
        d = line - line.mean(axis=0)
        normal = np.linalg.svd(d)[2][1]
        worst = max(worst, float(np.max(np.abs(d @ normal))))
    return worst


# Why 0.3 px: the table itself is exact to < 0.001 px (the fast world2cam path, measured
# per model) and float32 rounding adds < 1e-4 px, so what remains is the corner detector.
# cornerSubPix on these renders (3x3 supersampled, 0.7 px blur, 2 grey levels of noise)
# is good to 0.12-0.22 px worst case on the *fisheye* image itself against the exact
# projection (checked below), and the perspective warp stretches the blur unevenly,
# which biases saddles a little more. 0.3 px is that with some margin; a lens error
# that matters is far above it: a2 off by 5 % moves corners by ~6 px and bends rows by ~1 px,
# and the fisheye's own rows are ~8 px from straight.
LINE_TOL_PX = 0.3


@pytest.mark.parametrize("euler_deg, centre_m", [([15, -25, 5], [0.06, 0.03, 0.26]),
                                                 ([25, 20, -5], [-0.05, 0.05, 0.24])])
def test_perspective_output_has_straight_lines_at_the_pinhole_positions(model, euler_deg, centre_m):
    R, t = _pose(euler_deg, centre_m)
    img = render_view(model, BOARD, Rotation.from_matrix(R).as_rotvec(), t, rng=np.random.default_rng(1))
    geom = U.OutputGeometry("perspective", (1032, 778), 120.0)
    pc = board_points(BOARD) @ R.T + t
    # the pinhole of the documented geometry, written out: f = (w/2) / tan(fov/2), centre ((w-1)/2, (h-1)/2)
    f = 516 / math.tan(math.radians(60))
    pred = np.stack([515.5 + f * pc[:, 0] / pc[:, 2], 388.5 + f * pc[:, 1] / pc[:, 2]], axis=1)

    out = U.undistort(img, model, geom)
    assert out.shape == (778, 1032) and out.dtype == np.uint8
    c = _match(_corners(out), pred)
    err = np.linalg.norm(c - pred, axis=1)
    assert err.max() < LINE_TOL_PX, f"corner {err.argmax()} is {err.max():.3f} px from its pinhole projection"
    # a half-pixel convention slip would show as a common offset of ~0.5 px
    assert np.linalg.norm((c - pred).mean(axis=0)) < 0.05
    assert _worst_line_residual(c) < LINE_TOL_PX

    # controls: the measures discriminate. The detector on the fisheye itself is accurate ...
    q = model.world2cam(pc, exact=True)
    cf = _match(_corners(img), q)
    assert np.linalg.norm(cf - q, axis=1).max() < LINE_TOL_PX
    # ... and its rows there are far from straight
    assert _worst_line_residual(cf) > 5.0
    # a table from a wrong lens (a2 off by 5 %) puts the corners pixels off and bends the rows
    p2 = np.array(model.params)
    p2[1] *= 1.05
    wrong = cv2.remap(img, *U.remap_table(make_model("ocam4", p2, model.image_size), geom), cv2.INTER_LINEAR)
    cw = _match(_corners(wrong), pred)
    assert np.linalg.norm(cw - pred, axis=1).max() > 3.0
    assert _worst_line_residual(cw) > 2 * LINE_TOL_PX


def test_perspective_centre_maps_to_the_distortion_centre(model):
    # odd size: the output centre is a pixel, and it sees the optical axis
    geom = U.OutputGeometry("perspective", (1031, 777), 100.0)
    mx, my = U.remap_table(model, geom)
    assert mx.shape == (777, 1031) and mx.dtype == np.float32 and my.dtype == np.float32
    np.testing.assert_allclose([mx[388, 515], my[388, 515]], model.center, atol=1e-3)
    K = geom.camera_matrix
    np.testing.assert_allclose(K[0, 0], (1031 / 2) / math.tan(math.radians(50)))


def test_equirectangular_round_trip(model):
    # 361 px across 180.5 deg: exactly 2 px per degree, centre pixel (180, 90)
    geom = U.OutputGeometry("equirectangular", (361, 181), 180.5)
    assert geom.focal_px == pytest.approx(2 * 180 / math.pi)
    assert geom.vfov_deg == pytest.approx(90.5)
    lon, lat = math.radians(30), math.radians(-20)  # right of the axis and up (y is down)
    ray = np.array([math.cos(lat) * math.sin(lon), math.sin(lat), math.cos(lat) * math.cos(lon)])
    x, y = 180 + 60, 90 - 40
    np.testing.assert_allclose(U.output_pixels(geom, ray[None])[0], [x, y], atol=1e-9)
    np.testing.assert_allclose(U.output_rays(geom)[y, x], ray, atol=1e-12)
    mx, my = U.remap_table(model, geom)
    np.testing.assert_allclose([mx[y, x], my[y, x]], model.world2cam(ray[None], exact=True)[0], atol=0.01)


def test_cylindrical_round_trip(model):
    geom = U.OutputGeometry("cylindrical", (361, 241), 180.5)
    f = 2 * 180 / math.pi  # px per radian of azimuth; height is f * tan(elevation)
    az, dy = math.radians(-45), 70
    ray = np.array([math.sin(az), dy / f, math.cos(az)])
    ray /= np.linalg.norm(ray)
    x, y = 180 - 90, 120 + dy
    np.testing.assert_allclose(U.output_pixels(geom, ray[None])[0], [x, y], atol=1e-9)
    np.testing.assert_allclose(U.output_rays(geom)[y, x], ray, atol=1e-12)
    mx, my = U.remap_table(model, geom)
    np.testing.assert_allclose([mx[y, x], my[y, x]], model.world2cam(ray[None], exact=True)[0], atol=0.01)
    # vertical lines stay vertical: one output column is one azimuth, a plane through the y axis
    rays = U.output_rays(geom)[:, 300]
    assert np.ptp(np.arctan2(rays[:, 0], rays[:, 2])) < 1e-12


def test_out_of_fov_pixels_are_minus_one_and_black(model):
    # all around: this lens sees 268 deg across its diagonal, not behind itself
    geom = U.OutputGeometry("equirectangular", (720, 360), 360.0)
    mx, my = U.remap_table(model, geom)
    theta = np.arccos(np.clip(U.output_rays(geom)[..., 2], -1, 1))
    outside = theta > model.theta_max + 1e-6
    inside = theta < model.theta_max - 1e-6
    assert outside.any() and inside.any()
    assert np.all(mx[outside] == -1) and np.all(my[outside] == -1)
    assert np.all(mx[inside] != -1) and np.all(np.isfinite(mx[inside])) and np.all(np.isfinite(my[inside]))
    white = np.full(model.image_size[::-1], 255, np.uint8)
    out = U.undistort(white, model, geom)
    assert np.all(out[outside] == 0)
    # the centre of the image is white, not painted over
    assert out[180, 360] == 255


def test_cache_memory_and_disk(model, tmp_path):
    geom = U.OutputGeometry("perspective", (320, 240), 90.0)
    U.clear_memory_cache()
    s0 = dict(U.CACHE_STATS)
    a = U.cached_remap_table(model, geom, tmp_path)
    assert U.CACHE_STATS["builds"] == s0["builds"] + 1
    path = tmp_path / f"{U.table_key(model, geom)}.npz"
    assert path.is_file() and [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary left
    b = U.cached_remap_table(model, geom, tmp_path)
    assert U.CACHE_STATS["memory_hits"] == s0["memory_hits"] + 1 and b[0] is a[0]
    U.clear_memory_cache()
    c = U.cached_remap_table(model, geom, tmp_path)
    assert U.CACHE_STATS["disk_hits"] == s0["disk_hits"] + 1
    assert U.CACHE_STATS["builds"] == s0["builds"] + 1
    np.testing.assert_array_equal(c[0], a[0])
    np.testing.assert_array_equal(c[1], a[1])
    np.testing.assert_array_equal(c[0], U.remap_table(model, geom)[0])
    # another geometry, or a recalibrated model, is another table
    keys = {U.table_key(model, geom), U.table_key(model, U.OutputGeometry("perspective", (320, 240), 91.0)),
            U.table_key(model, U.OutputGeometry("cylindrical", (320, 240), 90.0))}
    p2 = np.array(model.params)
    p2[4] += 0.5
    keys.add(U.table_key(make_model("ocam4", p2, model.image_size), geom))
    assert len(keys) == 4
    # a damaged cache file is rebuilt, not trusted
    path.write_bytes(b"not a table")
    U.clear_memory_cache()
    d = U.cached_remap_table(model, geom, tmp_path)
    assert U.CACHE_STATS["builds"] == s0["builds"] + 2
    np.testing.assert_array_equal(d[0], a[0])


def test_default_cache_dir_follows_xdg(model, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    geom = U.OutputGeometry("cylindrical", (64, 48), 120.0)
    U.cached_remap_table(model, geom)
    assert (tmp_path / "calibkit" / "remap" / f"{U.table_key(model, geom)}.npz").is_file()


def test_cmd_undistort_writes_the_image(model, model_path, tmp_path, capsys):
    R, t = _pose([15, -25, 5], [0.06, 0.03, 0.26])
    img = render_view(model, BOARD, Rotation.from_matrix(R).as_rotvec(), t, rng=np.random.default_rng(2))
    src = tmp_path / "in.png"
    cv2.imwrite(str(src), img)
    out = tmp_path / "out" / "persp.png"
    out.parent.mkdir()  # a missing output folder is refused (tests/test_bad_input.py)
    assert main(["undistort", str(src), "--model", str(model_path), "--to", "perspective", "--fov", "100",
                 "--size", "640x480", "-o", str(out)]) == 0
    geom = U.OutputGeometry("perspective", (640, 480), 100)
    assert capsys.readouterr().out == f"{out}: {geom.describe()} from in.png\n"
    got = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(got, U.undistort(img, model, geom))
    # defaults: the model's image size
    out2 = tmp_path / "eq.png"
    assert U.undistort_file(src, model_path, "equirectangular", None, None, out2) == U.geometry(
        "equirectangular", model=model)
    assert cv2.imread(str(out2), cv2.IMREAD_UNCHANGED).shape == (778, 1032)


@pytest.mark.parametrize("case", ["missing", "not-an-image", "wrong-size", "fov-180", "fov-0", "kind", "size",
                                  "equirect-too-tall", "extension"])
def test_cmd_undistort_bad_input(model_path, tmp_path, case, capsys):
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), np.zeros((778, 1032), np.uint8))
    args = dict(image_path=good, model_path=model_path, to="perspective", fov_deg=120, size=None,
                out_path=tmp_path / "out.png")
    if case == "missing":
        args["image_path"] = tmp_path / "nope.png"
    elif case == "not-an-image":
        (tmp_path / "bad.png").write_text("hello")
        args["image_path"] = tmp_path / "bad.png"
    elif case == "wrong-size":
        cv2.imwrite(str(tmp_path / "small.png"), np.zeros((480, 640), np.uint8))
        args["image_path"] = tmp_path / "small.png"
    elif case == "fov-180":
        args["fov_deg"] = 180
    elif case == "fov-0":
        args["fov_deg"] = 0
    elif case == "kind":
        args["to"] = "fisheye"
    elif case == "size":
        args["size"] = "640"
    elif case == "equirect-too-tall":
        args.update(to="equirectangular", fov_deg=360, size="720x400")
    elif case == "extension":
        args["out_path"] = tmp_path / "out.xyz"
    with pytest.raises(CalibkitError) as e:
        U.undistort_file(**args)
    assert "\n" not in str(e.value)
    assert not args["out_path"].exists()
    if case != "kind":  # argparse refuses an unknown --to itself
        argv = ["undistort", str(args["image_path"]), "--model", str(model_path), "--to", args["to"],
                "-o", str(args["out_path"])]
        argv += ["--fov", str(args["fov_deg"])] * (args["fov_deg"] is not None)
        argv += ["--size", args["size"]] * (args["size"] is not None)
        assert main(argv) == 2
        got = capsys.readouterr()
        assert got.out == "" and got.err == f"calibkit: error: {e.value}\n"
        assert not args["out_path"].exists()
