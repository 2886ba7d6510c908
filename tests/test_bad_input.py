"""Every bad input gives exit 2 and one line naming it, checked before any work,
with nothing written and existing outputs untouched. Runs calibkit.cli.main in process
(the same code path as the `calibkit` command: parse, run, CalibkitError -> exit 2)."""

import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibkit.cli import main

ROOT = Path(__file__).resolve().parents[1]
ROOMS = ROOT / "sessions" / "rooms"
IMG = ROOMS / "images" / "room_000.png"
MODEL = ROOMS / "model.json"
H = str(json.loads((ROOMS / "truth.json").read_text())["heights_m"][0])


def cli(capsys, *args):
    try:
        code = main([str(a) for a in args])
    except SystemExit as e:  # argparse's refusal of a flag's value: the exit code, its one line on stderr
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


def assert_refused(capsys, args, *words, folder=None, untouched=()):
    """Exit 2, one stderr line `calibkit: error: ...` holding `words`; nothing new in `folder`
    (no partial or temporary file), the files `untouched` byte for byte as they were."""
    before = {p: p.read_bytes() for p in untouched}
    listing = sorted(os.listdir(folder)) if folder else None
    code, out, err = cli(capsys, *args)
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("calibkit: error: "), err
    for w in words:
        assert w in lines[0], lines[0]
    if folder:
        assert sorted(os.listdir(folder)) == listing
    for p, b in before.items():
        assert p.read_bytes() == b
    return lines[0]


def edited(tmp_path, name, change):
    d = json.loads(MODEL.read_text())
    change(d)
    p = tmp_path / name
    p.write_text(json.dumps(d))
    return p


@pytest.fixture()
def out(tmp_path):
    d = tmp_path / "out"
    d.mkdir()
    (d / "existing.json").write_text("old\n")
    (d / "adir").mkdir()
    return d


# ---- item 1 through the CLI: a file that contradicts itself --------------------------------------

@pytest.mark.parametrize("name,change,field", [
    ("prov", lambda d: d.__setitem__("provenance", "x"), "provenance"),
    ("a0", lambda d: d["params"].__setitem__(0, 300.0), "field_of_view"),
    ("thmax", lambda d: d["field_of_view"].__setitem__("theta_max_rad", 3.0), "theta_max_rad"),
    ("sing", lambda d: d["params"].__setitem__(slice(-3, None), [0.0, 0.0, 0.0]), "singular"),
    ("zsize", lambda d: d.__setitem__("image_size", [0, 480]), "image_size"),
    ("negsd", lambda d: d.__setitem__("params_stdev", [-1.0] * len(d["params"])), "params_stdev"),
])
def test_self_contradicting_model_file_in_every_command(tmp_path, out, capsys, name, change, field):
    m = edited(tmp_path, f"{name}.json", change)
    for args in (["info", m], ["undistort", IMG, "--model", m, "-o", out / "u.png"],
                 ["export", m, "--to", "calibkit", "-o", out / "e.json"], ["laser", IMG, "--model", m],
                 ["ceiling", IMG, "--model", m, "--height", H]):
        assert_refused(capsys, args, str(m), field, folder=out)


def test_calib_results_with_inf(tmp_path, out, capsys):
    p = out / "calib_results.txt"
    assert cli(capsys, "export", MODEL, "--to", "ocamcalib", "-o", p)[0] == 0
    t = p.read_text().splitlines()
    i = next(i for i, ln in enumerate(t) if ln.startswith("#polynomial coefficients for the DIRECT")) + 2
    t[i] = " ".join(["inf"] + t[i].split()[1:])
    bad = tmp_path / "calib_inf.txt"
    bad.write_text("\n".join(t) + "\n")
    assert_refused(capsys, ["info", bad], str(bad))
    assert_refused(capsys, ["export", bad, "--to", "calibkit", "-o", out / "x.json"], str(bad), folder=out)


# ---- item 2: output paths, before any work -------------------------------------------------------

def _writers(out, src):
    """(name, args, the output flag) of every command that writes, -o given as {o}."""
    return [
        ("export", ["export", MODEL, "--to", "calibkit", "-o", "{o}"], "-o"),
        ("undistort", ["undistort", src, "--model", MODEL, "-o", "{o}"], "-o"),
        ("ceiling", ["ceiling", src, "--model", MODEL, "--height", H, "--debug-image", "{o}"], "--debug-image"),
        ("laser calibrate", ["laser", "calibrate", f"{src}={H}", "--model", MODEL, "-o", "{o}"], "-o"),
        ("pattern", ["pattern", "--board", "9x7", "--square", "20mm", "-o", "{o}"], "-o"),
    ]


@pytest.mark.parametrize("case", ["existing dir", "missing parent"])
@pytest.mark.parametrize("which", ["export", "undistort", "ceiling", "laser calibrate", "pattern"])
def test_output_checked_before_work(out, capsys, case, which):
    src = out / "src.png"
    shutil.copy(IMG, src)
    _, args, flag = next(w for w in _writers(out, src) if w[0] == which)
    target = out / "adir" if case == "existing dir" else out / "nodir" / "sub" / "x.png"
    if which == "export" and case == "missing parent":
        target = out / "nodir" / "x.json"
    if which == "pattern" and case == "missing parent":
        target = out / "nodir" / "p.pdf"
    words = ["existing folder"] if case == "existing dir" else ["does not exist"]
    assert_refused(capsys, [str(target) if a == "{o}" else a for a in args], flag, str(target), *words,
                   folder=out, untouched=[src, out / "existing.json"])
    assert not (out / "nodir").exists() and not any((out / "adir").iterdir())


@pytest.mark.parametrize("which", ["export", "undistort", "ceiling", "laser calibrate"])
def test_output_equal_to_an_input(out, tmp_path, capsys, which):
    src = out / "src.png"
    shutil.copy(IMG, src)
    model = tmp_path / "model.json"
    shutil.copy(MODEL, model)
    args = next(w for w in _writers(out, src) if w[0] == which)[1]
    args = [model if a == MODEL else a for a in args]
    target = model if which == "export" else src
    assert_refused(capsys, [str(target) if a == "{o}" else a for a in args], "is the input",
                   folder=out, untouched=[src, model])


def test_undistort_output_equal_to_input_through_a_symlink(out, capsys):
    src = out / "src.png"
    shutil.copy(IMG, src)
    (out / "link.png").symlink_to(src)
    assert_refused(capsys, ["undistort", src, "--model", MODEL, "-o", out / "link.png"], "is the input",
                   folder=out, untouched=[src])


def test_folder_outputs(out, tmp_path, capsys):
    f = out / "existing.json"
    assert_refused(capsys, ["report", MODEL, "--out", f, "--no-crosscheck"], "--out", "not a folder",
                   folder=out, untouched=[f])
    assert_refused(capsys, ["slam", "experiment", "--runs", "1", "--report", f], "--report", "not a folder",
                   folder=out, untouched=[f])
    assert_refused(capsys, ["demo", "--out", f], "--out", folder=out, untouched=[f])


def test_unwritable_folder_is_refused(out, capsys, monkeypatch):
    # root ignores permission bits and there is no read-only mount here: the probe is what decides
    from calibkit.commands import common
    monkeypatch.setattr(common, "_writable_dir", lambda d: False)
    assert_refused(capsys, ["export", MODEL, "--to", "calibkit", "-o", out / "x.json"], "not writable", folder=out)


def test_writable_dir_probe(tmp_path):
    from calibkit.commands.common import _writable_dir
    assert _writable_dir(tmp_path)
    assert not _writable_dir(tmp_path / "missing")


# ---- item 3: depth and channels ------------------------------------------------------------------

@pytest.fixture(scope="module")
def deep_images(tmp_path_factory):
    d = tmp_path_factory.mktemp("deep")
    img8 = cv2.imread(str(IMG), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(d / "img16.png"), img8.astype(np.uint16) * 257)
    cv2.imwrite(str(d / "imgf.tif"), img8.astype(np.float32) / 255.0)
    return d


@pytest.mark.parametrize("src,ext,which", [("img16.png", ".jpg", ".png or .tif for 16-bit"),
                                           ("img16.png", ".bmp", ".png or .tif for 16-bit"),
                                           ("imgf.tif", ".png", ".tif for float32"),
                                           ("imgf.tif", ".jpg", ".tif for float32")])
def test_undistort_refuses_a_format_that_cannot_hold_the_depth(deep_images, out, capsys, src, ext, which):
    assert_refused(capsys, ["undistort", deep_images / src, "--model", MODEL, "-o", out / f"u{ext}"], which,
                   f"u{ext}", folder=out)


@pytest.mark.parametrize("src,ext,dtype", [("img16.png", ".png", np.uint16), ("img16.png", ".tif", np.uint16),
                                           ("imgf.tif", ".tif", np.float32)])
def test_undistort_keeps_depth_and_channels(deep_images, out, capsys, src, ext, dtype):
    o = out / f"u{ext}"
    code, _, err = cli(capsys, "undistort", deep_images / src, "--model", MODEL, "-o", o)
    assert code == 0, err
    a = cv2.imread(str(o), cv2.IMREAD_UNCHANGED)
    assert a.dtype == dtype and a.shape == (480, 640, 3)
    assert float(a.max()) > 0.5 * float(cv2.imread(str(deep_images / src), cv2.IMREAD_UNCHANGED).max())


# ---- item 7: the remap cache ---------------------------------------------------------------------

def test_truncated_remap_cache_entry_is_rebuilt(out, tmp_path, capsys, monkeypatch):
    from calibkit import undistort
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    undistort.clear_memory_cache()
    assert cli(capsys, "undistort", IMG, "--model", MODEL, "-o", out / "a.png")[0] == 0
    [entry] = (tmp_path / "xdg" / "calibkit" / "remap").glob("*.npz")
    for damage in (lambda b: b[: len(b) // 2], lambda b: b[:100] + bytes(len(b) - 100), lambda b: b""):
        entry.write_bytes(damage(entry.read_bytes()))
        undistort.clear_memory_cache()
        code, _, err = cli(capsys, "undistort", IMG, "--model", MODEL, "-o", out / "b.png")
        assert code == 0, err
        assert (out / "a.png").read_bytes() == (out / "b.png").read_bytes()
        undistort.clear_memory_cache()  # the rebuilt entry loads again
        assert cli(capsys, "undistort", IMG, "--model", MODEL, "-o", out / "c.png")[0] == 0


def test_remap_cache_is_capped_lru(tmp_path, monkeypatch):
    from calibkit import undistort
    from calibkit.lens.files import load_model
    model = load_model(MODEL)
    geoms = [undistort.geometry("perspective", fov, (200, 150)) for fov in (60, 70, 80)]
    one = 2 * 200 * 150 * 4
    monkeypatch.setenv("CALIBKIT_REMAP_CACHE_MB", str(2.5 * one / 1e6))  # room for two entries
    d = tmp_path / "remap"
    for i, g in enumerate(geoms[:2]):
        undistort.cached_remap_table(model, g, d)
        os.utime(d / f"{undistort.table_key(model, g)}.npz", (1000 + i, 1000 + i))
    undistort.clear_memory_cache()
    undistort.cached_remap_table(model, geoms[0], d)  # a hit: the first is now the most recent
    undistort.cached_remap_table(model, geoms[2], d)
    names = {p.name for p in d.glob("*.npz")}
    assert names == {f"{undistort.table_key(model, g)}.npz" for g in (geoms[0], geoms[2])}
    monkeypatch.setenv("CALIBKIT_REMAP_CACHE_MB", "0")  # off: nothing stored
    undistort.clear_memory_cache()
    undistort.cached_remap_table(model, geoms[1], d)
    assert len(list(d.glob("*.npz"))) == 2


# ---- item 5: plausible ranges --------------------------------------------------------------------

@pytest.mark.parametrize("args,words", [
    (["ceiling", IMG, "--model", MODEL, "--height", "1e-9"], ["--height", "0.1 <= height <= 20 m"]),
    (["ceiling", IMG, "--model", MODEL, "--height", "1e9"], ["--height", "CALIBKIT_ALLOW_IMPLAUSIBLE"]),
    (["ceiling", IMG, "--model", MODEL, "--height", "nan"], ["--height"]),
    (["ceiling", IMG, "--model", MODEL, "--height", H, "--sigma-height", "-1"], ["--sigma-height"]),
    (["ceiling", IMG, "--model", MODEL, "--baseline", "50"], ["--baseline", "<= 2 m"]),
    (["ceiling", IMG, "--model", MODEL, "--baseline", "0"], ["--baseline", "0 < baseline"]),
    (["laser", IMG, "--model", MODEL, "--band", "0"], ["--band", "1 <= band"]),
    (["laser", IMG, "--model", MODEL, "--band", "1e-300"], ["--band", "1 <= band"]),
    (["laser", IMG, "--model", MODEL, "--band", "nan", "--json"], ["--band"]),
    (["laser", IMG, "--model", MODEL, "--tilt", "inf"], ["--tilt"]),
    (["laser", IMG, "--model", MODEL, "--tilt", "60"], ["--tilt", "-45 <= tilt <= 45 deg"]),
    (["laser", IMG, "--model", MODEL, "--baseline", "-1"], ["--baseline"]),
    (["slam", "experiment", "--runs", "0"], ["--runs"]),
    (["undistort", IMG, "--model", MODEL, "--fov", "0", "-o", "{o}/u.png"], ["field of view 0"]),
    (["undistort", IMG, "--model", MODEL, "--fov", "nan", "-o", "{o}/u.png"], ["field of view nan"]),
    (["undistort", IMG, "--model", MODEL, "--size", "0x0", "-o", "{o}/u.png"], ["size"]),
    (["export", MODEL, "--to", "mrcal", "--fov", "400", "-o", "{o}/m.cameramodel"], ["--fov", "<= 360"]),
    (["export", MODEL, "--to", "mrcal", "--fov", "-5", "-o", "{o}/m.cameramodel"], ["--fov"]),
])
def test_implausible_numbers_are_refused(out, capsys, args, words):
    args = [a.replace("{o}", str(out)) if isinstance(a, str) else a for a in args]
    assert_refused(capsys, args, *words, folder=out)


def test_implausible_height_with_the_override(capsys, monkeypatch):
    monkeypatch.setenv("CALIBKIT_ALLOW_IMPLAUSIBLE", "1")
    code, out, err = cli(capsys, "ceiling", IMG, "--model", MODEL, "--height", "25", "--json")
    assert code in (0, 1) and json.loads(out)["height_m"] == 25.0, err
    assert_refused(capsys, ["ceiling", IMG, "--model", MODEL, "--height", "0.01"], "--height")  # low stays


@pytest.mark.slow
def test_heights_and_baselines_take_units(capsys):
    # the one length grammar: '260cm' is 2.6 m, as every length flag reads it; a bare number is metres
    runs = {}
    for height in (H, f"{float(H) * 100:.10g}cm", f"{H}m"):
        code, out, err = cli(capsys, "ceiling", IMG, "--model", MODEL, "--height", height, "--json")
        assert code in (0, 1), err
        runs[height] = {k: v for k, v in json.loads(out).items() if k != "seconds"}
    assert len({json.dumps(r, sort_keys=True) for r in runs.values()}) == 1  # the same run, whatever the spelling
    assert runs[H]["height_m"] == float(H)


def test_square_m_true_is_not_one_metre(tmp_path):
    from calibkit.session_folder import read_session
    from calibkit.errors import CalibkitError
    s = tmp_path / "s"
    (s / "images").mkdir(parents=True)
    shutil.copy(IMG, s / "images" / "a.png")
    (s / "session.toml").write_text('[board]\nkind = "checkerboard"\ninner_corners = [9, 6]\nsquare_m = true\n')
    with pytest.raises(CalibkitError, match="square size True"):
        read_session(s)


# ---- item 6: exports that mean nothing -----------------------------------------------------------

def test_export_refuses_a_tiny_fov(out, capsys):
    assert_refused(capsys, ["export", MODEL, "--to", "mrcal", "--fov", "1e-9", "-o", out / "m.cameramodel"],
                   "--fov 1e-09", "narrower than 5 deg", folder=out)


@pytest.mark.parametrize("to", ["mrcal", "opencv-fisheye", "calibkit", "ocamcalib"])
def test_export_refuses_a_centre_far_outside_the_image(tmp_path, out, capsys, to):
    from calibkit.lens import make_model, save_model
    d = json.loads(MODEL.read_text())
    p = np.array(d["params"])
    p[-5] = 5000.0
    m = tmp_path / "c5000.json"
    save_model(make_model(d["lensmodel"], p, tuple(d["image_size"])), m)
    assert_refused(capsys, ["export", m, "--to", to, "-o", out / "x.out"], "valid region", "centre (5000",
                   folder=out)


def test_absurd_coefficients_are_refused():
    from calibkit.errors import CalibkitError
    from calibkit.export.fit import check_coefficients
    from calibkit.lens.files import load_model
    model = load_model(MODEL)
    check_coefficients("mrcal", model, [300, 300, 320, 240], [0.1, -0.01, 0, 0, 0, 0, 0, 0])
    with pytest.raises(CalibkitError, match="9e\\+63"):
        check_coefficients("mrcal", model, [300, 300, 320, 240], [9e63, 0, 0, 0, 0, 0, 0, 0])
    with pytest.raises(CalibkitError, match="not finite"):
        check_coefficients("opencv-fisheye", model, [300, 300, 320, 240], [np.nan, 0, 0, 0])


# ---- item 8: a scaled model, and ceiling on a large image ----------------------------------------

@pytest.mark.parametrize("s", [0.125, 0.5, 2.0, 12.5])
def test_scale_model_projects_like_the_original(s):
    from calibkit.lens import scale_model
    from calibkit.lens.files import load_model
    m = load_model(MODEL)
    sm = scale_model(m, s)
    assert sm.image_size == (round(640 * s), round(480 * s))
    q = np.random.default_rng(0).uniform([0, 0], [639, 479], (400, 2))
    v = m.cam2world(q)
    ok = np.isfinite(v).all(axis=1)
    assert ok.sum() > 300
    np.testing.assert_allclose(sm.world2cam(v[ok], exact=True), (q[ok] + 0.5) * s - 0.5, atol=1e-6 * max(s, 1))
    np.testing.assert_allclose(sm.cam2world((q[ok] + 0.5) * s - 0.5), v[ok], atol=1e-9)
    assert abs(sm.fov_deg - m.fov_deg) < 1e-6


def test_ceiling_on_a_large_image_is_decimated(tmp_path):
    import resource
    from calibkit.ceiling.corners import decimation, find_ceiling
    from calibkit.lens import scale_model
    from calibkit.lens.files import load_model
    m = load_model(MODEL)
    big_model = scale_model(m, 12.5)  # 8000 x 6000
    img = cv2.resize(cv2.imread(str(IMG)), big_model.image_size, interpolation=cv2.INTER_CUBIC)
    assert decimation(big_model.image_size) == 8 and decimation((1280, 720)) == 1
    # searched at an eighth of the size (its speed is benchmarks/bench_cli.py's; a timed test fails on a loaded
    # machine): the bound on the process's memory shows no full-size work image was made
    small = find_ceiling(cv2.imread(str(IMG)), m, float(H))
    res = find_ceiling(img, big_model, float(H), debug=True)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss < 2_000_000  # kB: the whole test process
    assert len(res.corners) == len(small.corners) == 4
    for a, b in zip(res.corners, small.corners):
        assert np.linalg.norm(np.subtract(a.xyz_m, b.xyz_m)) < 0.05
        if a.pixel is not None and b.pixel is not None:
            assert np.linalg.norm((np.asarray(b.pixel) + 0.5) * 12.5 - 0.5 - a.pixel) < 12.5
    assert res.debug["region"].shape == (6000, 8000)


# ---- calibrate's outputs, duplicate images, synth's ranges, SIGTERM -----------------------------

SYNTH = ROOT / "sessions" / "synth-fisheye"


def _small_session(tmp_path, n=4, duplicate=True):
    s = tmp_path / "sess"
    (s / "images").mkdir(parents=True)
    shutil.copy(SYNTH / "session.toml", s / "session.toml")
    imgs = sorted((SYNTH / "images").iterdir())[:n]
    for p in imgs:
        shutil.copy(p, s / "images" / p.name)
    if duplicate:
        shutil.copy(imgs[0], s / "images" / ("copy_of_" + imgs[0].name))
    return s, imgs[0].name


@pytest.mark.parametrize("which", ["-o folder", "-o missing folder", "--ocamcalib folder", "--ocamcalib = -o"])
def test_calibrate_outputs_checked_before_the_calibration(tmp_path, out, capsys, which):
    s, _ = _small_session(tmp_path, duplicate=False)
    model = out / "m.json"
    args = {"-o folder": ["-o", out / "adir"],
            "-o missing folder": ["-o", out / "nowhere" / "m.json"],
            "--ocamcalib folder": ["-o", model, "--ocamcalib", out / "adir"],
            "--ocamcalib = -o": ["-o", model, "--ocamcalib", model]}[which]
    assert_refused(capsys, ["calibrate", s, *args], which.split()[0], folder=out)
    assert not model.exists()  # the JSON model is not written alone


def test_the_same_image_twice_is_used_once_with_a_warning(tmp_path, capsys):
    s, first = _small_session(tmp_path)
    code, outp, err = cli(capsys, "calibrate", s, "-o", tmp_path / "m.json", "--json")
    assert code == 0, err
    doc = json.loads(outp)
    assert doc["images_total"] == 5 and doc["images_used"] == 4
    dup = [r for r in doc["images_rejected"] if r["reason"].startswith("duplicate")]
    assert len(dup) == 1 and first in dup[0]["image"] + dup[0]["reason"] and "copy_of_" in dup[0]["image"] + dup[0]["reason"]
    assert any("identical content" in w for w in doc["warnings"])


@pytest.mark.parametrize("flag, value", [("--noise", "-1"), ("--blur", "-1"), ("--noise", "nan"), ("--views", "0")])
def test_synth_session_refuses_implausible_numbers(tmp_path, capsys, flag, value):
    assert_refused(capsys, ["synth", "session", tmp_path / "s", flag, value], flag, folder=tmp_path)


def test_synth_room_refuses_zero_images(tmp_path, capsys):
    assert_refused(capsys, ["synth", "room", tmp_path / "r", "--n", "0"], "--n", folder=tmp_path)


def test_sigterm_during_synth_leaves_no_partial_folder_and_stale_ones_are_removed(tmp_path):
    import signal
    import subprocess
    import sys
    import time
    outdir = tmp_path / "s"
    p = subprocess.Popen([sys.executable, "-m", "calibkit.cli", "synth", "session", str(outdir), "--views", "40"],
                         stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not list(tmp_path.glob(".s.*.partial")):
        time.sleep(0.1)  # rendering has begun once its temporary folder exists
    assert list(tmp_path.glob(".s.*.partial")), "the renderer never started"
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 143 and "terminated" in err
    assert not list(tmp_path.iterdir()), "a partial folder was left behind"
    # a folder left by a process that was killed outright (SIGKILL cannot be caught): the next run removes it
    stale = tmp_path / ".s.999999999.abcd.partial"
    stale.mkdir()
    from calibkit.atomic import remove_stale_partials
    remove_stale_partials(outdir)
    assert not stale.exists()


@pytest.mark.parametrize("args", [["slam", "experiment", "--runs", "1"],
                                  ["slam", "run", ROOT / "sessions" / "missing-sequence"]])
def test_slam_report_into_a_foreign_folder_is_refused_before_the_run(out, capsys, args):
    (out / "adir" / "notes.txt").write_text("mine\n")
    assert_refused(capsys, [*args, "--report", out / "adir"], "not empty", folder=out / "adir")


# ---- outputs that would overwrite an input, or what is not a file -----------------------

@pytest.mark.parametrize("which", ["-o image", "--ocamcalib session.toml", "--ocamcalib image"])
def test_calibrate_never_writes_over_the_sessions_own_files(tmp_path, out, capsys, which):
    s, first = _small_session(tmp_path, duplicate=False)
    img, toml = s / "images" / first, s / "session.toml"
    args = {"-o image": ["-o", img],
            "--ocamcalib session.toml": ["-o", out / "m.json", "--ocamcalib", toml],
            "--ocamcalib image": ["-o", out / "m.json", "--ocamcalib", img]}[which]
    assert_refused(capsys, ["calibrate", s, *args], which.split()[0], "is the input", folder=out,
                   untouched=[img, toml])


def test_frames_target_that_holds_the_input_is_refused(tmp_path, out, capsys):
    fr = tmp_path / "fr"
    (fr / "images").mkdir(parents=True)
    imgs = sorted((SYNTH / "images").iterdir())[:3]
    for p in imgs:
        shutil.copy(p, fr / "images" / p.name)
    (fr / "frames.json").write_text('{"format": "calibkit-frames"}\n')  # an earlier run's output: replaceable
    assert_refused(capsys, ["calibrate", fr / "images", "--every", "1f", "--max-frames", "3", "--frames", fr,
                            "--board", "9x6", "--square", "0.04", "-o", out / "m.json"],
                   "--frames", "holds the input", folder=fr / "images",
                   untouched=[fr / "images" / p.name for p in imgs])


@pytest.mark.parametrize("target", ["fifo", "link to fifo", "link to /dev/null"])
def test_an_output_that_is_a_device_or_a_pipe_is_refused(out, capsys, target):
    os.mkfifo(out / "fifo")
    (out / "link to fifo").symlink_to(out / "fifo")
    (out / "link to /dev/null".replace("/", "_")).symlink_to("/dev/null")
    o = out / target.replace("/", "_")
    assert_refused(capsys, ["export", MODEL, "--to", "calibkit", "-o", o], str(o), "not a regular file", folder=out)
    assert o.is_symlink() == target.startswith("link")  # the link (and /dev/null) left as they were
    assert Path("/dev/null").is_char_device()


def test_pattern_never_replaces_a_sibling_it_did_not_write(out, capsys):
    svg, toml = out / "mine.svg", out / "mine.session.toml"
    svg.write_text("my drawing\n")
    assert_refused(capsys, ["pattern", "--board", "9x7", "--square", "20mm", "-o", out / "mine.pdf"],
                   "mine.svg", "did not write", folder=out, untouched=[svg])
    svg.unlink()
    toml.write_text("[camera]\nname = 'mine'\n")
    assert_refused(capsys, ["pattern", "--board", "9x7", "--square", "20mm", "-o", out / "mine.pdf"],
                   "mine.session.toml", folder=out, untouched=[toml])
    toml.unlink()
    for _ in range(2):  # its own earlier files are replaced
        assert cli(capsys, "pattern", "--board", "9x7", "--square", "20mm", "-o", out / "mine.pdf")[0] == 0
    assert svg.read_text().startswith("<?xml")


def test_a_report_killed_outright_leaves_nothing_the_next_one_keeps(out, capsys):
    from calibkit.report.folder import make_tmp
    stale = out / ".rep.999999999.abcd.partial"  # what a report killed by SIGKILL leaves
    stale.mkdir()
    (stale / "index.html").write_text("half")
    tmp = make_tmp(out / "rep")  # the report's temporary folder: the stale one goes first
    assert not stale.exists() and tmp.parent == out
    tmp.rmdir()


@pytest.mark.slow
def test_a_report_after_a_killed_one_through_the_cli(out, capsys):
    stale = out / ".rep.999999999.abcd.partial"
    stale.mkdir()
    assert cli(capsys, "report", MODEL, "--out", out / "rep", "--no-crosscheck")[0] == 0
    assert not stale.exists() and not [p for p in out.iterdir() if p.name.startswith(".rep")]



# ---- internal errors and hangs on bad input --------------------------------------------

@pytest.mark.parametrize("args", [["synth", "session", "{t}/s", "--views", "3"], ["synth", "room", "{t}/r", "--n", "1"],
                                  ["synth", "sequence", "{t}/q"], ["slam", "experiment", "--runs", "1"],
                                  ["crosscheck", SYNTH, "--cross-validate", "halves"], ["demo", "--out", "{t}/d"]])
def test_a_negative_seed_is_refused_before_any_work(tmp_path, capsys, args):
    args = [a.replace("{t}", str(tmp_path)) if isinstance(a, str) else a for a in args]
    assert_refused(capsys, [*args, "--seed", "-1"], "--seed -1", "0 <= seed", folder=tmp_path)


@pytest.mark.parametrize("size", ["32767x1", "1x40000", "100000000x1"])
def test_undistort_sizes_beyond_opencvs_remap_are_refused(out, capsys, size):
    assert_refused(capsys, ["undistort", IMG, "--model", MODEL, "--size", size, "-o", out / "u.png"],
                   "output size", "32766", folder=out)


def _session_with_toml(tmp_path, toml):
    s = tmp_path / "s"
    (s / "images").mkdir(parents=True)
    shutil.copy(IMG, s / "images" / "a.png")
    if toml is None:
        (s / "session.toml").mkdir()
    else:
        (s / "session.toml").write_text(toml)
    return s


@pytest.mark.parametrize("toml,words", [("board = 5\n", ["board = 5", "must be a table [board]"]),
                                        ('camera = "x"\n[board]\ninner_corners = [9, 6]\nsquare_m = 0.04\n',
                                         ["camera = 'x'", "must be a table [camera]"]),
                                        (None, ["is a folder, not a session.toml"])])
def test_session_toml_of_the_wrong_type(tmp_path, capsys, toml, words):
    s = _session_with_toml(tmp_path, toml)
    for cmd in ("detect", "calibrate"):
        assert_refused(capsys, [cmd, s], "session.toml", *words, folder=s)


def test_a_bom_in_session_toml_is_read_as_text(tmp_path, capsys):
    from calibkit.session_folder import read_session
    s = _session_with_toml(tmp_path, "\ufeff[board]\ninner_corners = [9, 6]\nsquare_m = 0.04\n")
    assert read_session(s).board.cols == 9


@pytest.mark.parametrize("value,words", [("Infinity", ["Infinity", "line 30"]), ("NaN", ["NaN", "line 30"]),
                                         ("1e400", ["1e400", "beyond floating-point range", "line 30"]),
                                         ("1" + "0" * 400, ["401 digits", "line 30"]),
                                         ("1" * 5000, ["5000 digits", "line 30"]),
                                         ("40000", ["image_size", "40000", "32766"]),
                                         ("true", ["image_size", "True"])])
def test_model_json_with_absurd_numbers(tmp_path, out, capsys, value, words):
    m = tmp_path / "m.json"
    m.write_text(MODEL.read_text().replace('"image_size": [\n    640,', f'"image_size": [\n    {value},', 1))
    assert value in m.read_text()
    for args in (["info", m], ["undistort", IMG, "--model", m, "-o", out / "u.png"]):
        assert_refused(capsys, args, str(m), *words, folder=out)


def test_model_json_nested_too_deep_and_with_a_bom(tmp_path, capsys):
    deep = tmp_path / "deep.json"
    deep.write_text('{"format": "calibkit-camera-model", "x": ' + "[" * 100000 + "]" * 100000 + "}")
    assert_refused(capsys, ["info", deep], str(deep), "nested too deeply")
    bom = tmp_path / "bom.json"
    bom.write_bytes(b"\xef\xbb\xbf" + MODEL.read_bytes())
    code, outp, err = cli(capsys, "info", bom)
    assert code == 0 and "ocam" in outp, err
    vtrue = tmp_path / "vtrue.json"
    vtrue.write_text(MODEL.read_text().replace('"version": 1', '"version": true', 1))
    assert_refused(capsys, ["info", vtrue], "version True")


def test_info_of_a_device_or_a_fifo_is_refused_without_reading(tmp_path, capsys):
    os.mkfifo(tmp_path / "fifo")  # opening it would block until a writer comes: never opened
    assert_refused(capsys, ["info", tmp_path / "fifo"], "a pipe (FIFO), not a model file")
    assert_refused(capsys, ["info", "/dev/zero"], "/dev/zero", "a character device")
    assert_refused(capsys, ["info", tmp_path], "a folder, not a model file")
    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    assert_refused(capsys, ["info", tmp_path / "loop"], "a symlink loop")


@pytest.mark.parametrize("damage", ["deep", "found without corners"])
def test_a_damaged_corner_cache_is_detected_again(tmp_path, capsys, damage):
    s, _ = _small_session(tmp_path, n=3, duplicate=False)
    assert cli(capsys, "detect", s)[0] == 0
    cache = s / ".calibkit" / "corners.json"
    if damage == "deep":
        cache.write_text("[" * 100000 + "]" * 100000)
    else:
        doc = json.loads(cache.read_text())
        for e in doc["images"]:
            e["corners"] = None
        cache.write_text(json.dumps(doc))
    code, outp, err = cli(capsys, "detect", s, "--json")
    assert code == 0 and json.loads(outp)["images_found"] == 3, err


def test_a_symlink_loop_in_a_sequences_image_column(tmp_path, capsys):
    from tests.test_sequence import _write_seq
    folder = _write_seq(tmp_path / "q")
    (folder / "images" / "0002.png").unlink()
    (folder / "images" / "0002.png").symlink_to(folder / "images" / "0002.png")
    assert_refused(capsys, ["slam", "run", folder], "odometry.csv row 4", "0002.png", "symlink loop")


def test_two_odometry_rows_with_one_photo(tmp_path, capsys):
    from tests.test_sequence import _edit, _write_seq
    folder = _write_seq(tmp_path / "q")
    _edit(folder / "odometry.csv", "images/0002.png", "images/0000.png")
    assert_refused(capsys, ["slam", "run", folder], "odometry.csv row 4", "0000.png", "photo of row 2")


@pytest.mark.parametrize("every", ["1e308f", "1e308", "1e308s"])
def test_absurd_frame_steps(tmp_path, out, capsys, every):
    fr = tmp_path / "fr"
    fr.mkdir()
    shutil.copy(IMG, fr / "a.png")
    assert_refused(capsys, ["calibrate", fr, "--every", every, "--board", "9x6", "--square", "0.04",
                            "-o", out / "m.json"], "--every", "at most", folder=out)


def test_an_absurd_remap_cache_cap_is_no_cap(tmp_path, out, capsys, monkeypatch):
    from calibkit import undistort
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("CALIBKIT_REMAP_CACHE_MB", "1e308")
    assert undistort.disk_cap_bytes() == int(undistort.MAX_DISK_CAP_MB * 1e6)
    undistort.clear_memory_cache()
    code, _, err = cli(capsys, "undistort", IMG, "--model", MODEL, "--size", "64x48", "-o", out / "u.png")
    assert code == 0, err
    assert len(list((tmp_path / "xdg" / "calibkit" / "remap").glob("*.npz"))) == 1


@pytest.mark.parametrize("pattern", ["{stem:>300}.png", "{stem!r}.png", "{0}.png", "{stem.upper}.png", "{stem"])
def test_output_patterns_hold_stem_and_name_only(tmp_path, out, capsys, pattern):
    d = tmp_path / "in"
    d.mkdir()
    for n in ("a.png", "b.png"):
        shutil.copy(IMG, d / n)
    assert_refused(capsys, ["undistort", d, "--model", MODEL, "-o", str(out / pattern)], "{stem} and {name} only",
                   folder=out)


def test_an_output_name_too_long_for_a_file_system(out, capsys):
    o = out / ("x" * 300 + ".json")
    assert_refused(capsys, ["export", MODEL, "--to", "calibkit", "-o", o], "longer than the 255", folder=out)


def test_a_closed_stdout_ends_quietly():
    import subprocess
    import sys
    p = subprocess.Popen([sys.executable, "-m", "calibkit.cli", "info", "--json", str(MODEL)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()  # the reader is gone before calibkit writes (as `| head -0`)
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 141 and err == "", err


def test_sigterm_while_an_error_is_being_reported(capsys, monkeypatch):
    import signal
    from calibkit.commands import common
    said = []

    def eprint(*a):
        said.append(" ".join(map(str, a)))
        if len(said) == 1:  # the signal lands inside the CalibkitError handler
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(common, "eprint", eprint)
    before = signal.getsignal(signal.SIGTERM)
    assert main(["info", str(ROOT / "no-such-model.json")]) == 143
    assert said[0].startswith("calibkit: error:") and said[-1] == "calibkit: terminated"
    assert signal.getsignal(signal.SIGTERM) == before


def test_laser_tilt_with_a_rig_and_a_shot_given_twice(tmp_path, out, capsys):
    rig = tmp_path / "rig.json"
    rig.write_text("{}")
    assert_refused(capsys, ["laser", IMG, "--model", MODEL, "--rig", rig, "--tilt", "2"], "--tilt 2", "--rig")
    assert_refused(capsys, ["laser", "calibrate", f"{IMG}={H}", f"{IMG}=2.5", "--model", MODEL, "-o", out / "r.json"],
                   "the same image", "counts once", folder=out)


# ---- silently wrong results --------------------------------------------------------------

def test_a_fast_path_outside_its_contract_is_refitted_on_reading(tmp_path, capsys):
    from calibkit.lens import ocam_np
    from calibkit.lens.files import load_model
    m = load_model(MODEL)
    d = json.loads(MODEL.read_text())
    cut = np.array(d["inverse"]["coefficients"][:3])
    d["inverse"]["coefficients"] = cut.tolist()
    d["inverse"]["max_error_px"] = ocam_np.inverse_error_px(m.params, m.order, m.rho_max, m.theta_max, cut)
    assert d["inverse"]["max_error_px"] > 0.01  # honest about itself, but far outside the 0.01 px contract
    p = tmp_path / "cut.json"
    p.write_text(json.dumps(d))
    code, outp, err = cli(capsys, "info", p, "--json")
    doc = json.loads(outp)
    assert code == 0 and doc["inverse"]["max_error_px"] < 0.01 and "inverse_refitted" in doc["provenance"], err
    q = np.random.default_rng(1).uniform([0, 0], [639, 479], (200, 2))
    v = m.cam2world(q)
    ok = np.isfinite(v).all(axis=1)
    np.testing.assert_allclose(load_model(p).world2cam(v[ok]), q[ok], atol=0.01)


def test_a_calib_results_whose_fast_path_cannot_hold_is_refused(tmp_path, out, capsys):
    p = tmp_path / "calib_results.txt"
    assert cli(capsys, "export", MODEL, "--to", "ocamcalib", "-o", p)[0] == 0
    t = p.read_text().splitlines()
    i = next(i for i, ln in enumerate(t) if ln.startswith("#center")) + 2
    t[i] = "5000 5000"
    p.write_text("\n".join(t) + "\n")
    for args in (["info", p], ["undistort", IMG, "--model", p, "-o", out / "u.png"]):
        assert_refused(capsys, args, str(p), "fast path", "0.01 px contract", "centre (5000.0, 5000.0)", folder=out)


@pytest.mark.slow
def test_a_board_size_no_image_shows_is_refused_before_the_full_detection(tmp_path, out, capsys, monkeypatch):
    from calibkit.detect import session as detect_session
    s, _ = _small_session(tmp_path, duplicate=False)
    monkeypatch.setattr(detect_session, "image_corners", lambda *a: pytest.fail("the full detection ran"))
    for cmd in (["detect", s], ["calibrate", s, "-o", out / "m.json"]):
        assert_refused(capsys, [*cmd, "--board", "9x5"], "board 9x5 matches no image", "9x6 would match", folder=out)


@pytest.mark.slow
def test_a_calibration_on_a_smaller_board_than_the_printed_one_is_refused(tmp_path, out, capsys, monkeypatch):
    # 4x3 of the rendered 9x6 board: the detector "finds" parts of it with wrong corner numbers,
    # the calibration is several px RMS (0.3 px with 9x6), and no model may be written
    import calibkit.detect.board_size as bs
    monkeypatch.setattr(bs, "wrong_board_size", lambda *a, **k: None)  # past the quick check, to the rule
    # 8 views: the per-corner checks drop most of the false 4x3 grids, and the rule needs 3 left
    s, _ = _small_session(tmp_path, n=8, duplicate=False)
    line = assert_refused(capsys, ["calibrate", s, "--board", "4x3", "-o", out / "m.json", "--json"],
                          "board 4x3 looks wrong", "calibrate with --board 9x6", "nothing written", folder=out)
    assert not (out / "m.json").exists() and float(line.split("RMS is ")[1].split(" px")[0]) > 1.0
    code, _, err = cli(capsys, "calibrate", s, "-o", out / "m.json")  # the right board passes the rule
    assert code == 0 and (out / "m.json").exists(), err


# ---- messages that mislead ---------------------------------------------------------------

def test_export_to_a_name_ending_in_a_slash(out, capsys):
    assert_refused(capsys, ["export", MODEL, "--to", "calibkit", "-o", f"{out / 'newdir'}/"], "names a folder",
                   folder=out)
    assert not (out / "newdir").exists()


def test_a_stale_model_inverse_message_names_no_impossible_fix(tmp_path, capsys):
    d = json.loads(MODEL.read_text())
    d["inverse"]["coefficients"][1] += 1e-3
    p = tmp_path / "m.json"
    p.write_text(json.dumps(d))
    line = assert_refused(capsys, ["info", p], "does not belong to these params")
    assert "remove" not in line and "overwrite=True" not in line


def test_a_non_empty_folder_names_the_flag_the_command_has(tmp_path, capsys):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "mine.txt").write_text("mine")
    line = assert_refused(capsys, ["synth", "session", tmp_path / "s", "--views", "3"], "--overwrite replaces it")
    assert "overwrite=True" not in line


def test_slam_run_names_the_photo(tmp_path, capsys):
    from tests.test_sequence import _write_seq
    folder = _write_seq(tmp_path / "q")  # 4x4 photos, a 640x480 model
    assert_refused(capsys, ["slam", "run", folder, "--model", MODEL, "--quiet"], str(folder / "images" / "0000.png"),
                   "640x480")


def test_a_bom_in_odometry_csv_is_read(tmp_path):
    from calibkit.slam.sequence import read_sequence
    from tests.test_sequence import _write_seq
    folder = _write_seq(tmp_path / "q")
    odo = folder / "odometry.csv"
    odo.write_bytes(b"\xef\xbb\xbf" + odo.read_bytes())
    assert read_sequence(folder).n_steps == 4


def test_one_dictionary_spelling_for_pattern_and_session_toml(tmp_path, out, capsys):
    assert cli(capsys, "pattern", "--board", "charuco:5x4", "--square", "30mm", "--marker", "22mm",
               "--dict", "DICT_5X5_100", "-o", out / "p.pdf")[0] == 0
    from calibkit.session_folder import read_session
    s = _session_with_toml(tmp_path, '[board]\nkind = "charuco"\nsquares = [5, 4]\nsquare_m = 0.03\n'
                                     'marker_m = 0.022\ndictionary = "DICT_5X5_100"\n')
    assert read_session(s).board.dictionary == "5x5_100"
    assert 'dictionary = "5x5_100"' in (out / "p.session.toml").read_text()


@pytest.mark.parametrize("which", ["itself", "a copy"])
def test_cross_validating_a_session_against_its_own_photos_is_refused(tmp_path, capsys, which):
    s, first = _small_session(tmp_path, duplicate=False)
    other = s
    if which == "a copy":
        other = tmp_path / "copy"
        shutil.copytree(s, other)
    assert_refused(capsys, ["crosscheck", s, "--cross-validate", other], "--cross-validate", "4 of its 4 image(s)",
                   "independent photos")


@pytest.mark.slow
def test_capture_plan_of_a_model_whose_session_lost_images_warns(tmp_path, out, capsys):
    s, first = _small_session(tmp_path, duplicate=False)
    m = out / "m.json"
    assert cli(capsys, "calibrate", s, "-o", m, "--json")[0] == 0
    (s / "images" / first).unlink()
    code, outp, err = cli(capsys, "capture-plan", m, "--next", "0", "--json")
    assert code == 0, err
    warn = [ln for ln in err.splitlines() if ln.startswith("calibkit: warning:")]
    assert len(warn) == 1 and "from 4 image(s)" in warn[0] and "now gives 3" in warn[0]


def _jpeg_with_orientation(png, out, orientation=3):
    """`png` as a JPEG whose EXIF says Orientation = `orientation` (3: turned 180 degrees)."""
    import struct
    ok, enc = cv2.imencode(".jpg", cv2.imread(str(png)), [cv2.IMWRITE_JPEG_QUALITY, 95])
    ifd = struct.pack("<H", 1) + struct.pack("<HHIHH", 0x0112, 3, 1, orientation, 0) + struct.pack("<I", 0)
    body = b"Exif\x00\x00" + b"II*\x00" + struct.pack("<I", 8) + ifd
    b = enc.tobytes()
    out.write_bytes(b[:2] + b"\xff\xe1" + struct.pack(">H", len(body) + 2) + body + b[2:])


@pytest.mark.slow
def test_exif_orientation_is_ignored_on_the_frames_path_as_on_the_session_path(tmp_path, capsys):
    s = tmp_path / "S"
    fr = tmp_path / "fr"
    (s / "images").mkdir(parents=True)
    fr.mkdir()
    shutil.copy(SYNTH / "session.toml", s / "session.toml")
    for p in sorted((SYNTH / "images").iterdir())[:4]:
        _jpeg_with_orientation(p, s / "images" / (p.stem + ".jpg"))
        shutil.copy(s / "images" / (p.stem + ".jpg"), fr / (p.stem + ".jpg"))
    gray = cv2.imread(str(fr / "view_00.jpg"), cv2.IMREAD_GRAYSCALE)  # OpenCV's default turns it
    raw = cv2.imread(str(fr / "view_00.jpg"), cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION)
    assert np.abs(gray.astype(int) - raw.astype(int)).mean() > 10
    code, a, err = cli(capsys, "calibrate", s, "-o", tmp_path / "s.json", "--json")
    assert code == 0, err
    code, b, err = cli(capsys, "calibrate", fr, "--every", "1f", "--board", "9x6", "--square", "0.04",
                       "--frames", tmp_path / "fr.frames", "-o", tmp_path / "f.json", "--json")
    assert code == 0, err
    np.testing.assert_allclose(json.loads(b)["center"], json.loads(a)["center"], atol=0.05)


def _kb_both_ways(model, yaml_path):
    """Worst pixel error of the OpenCV fisheye YAML over its stated field of view, both ways with
    OpenCV's own functions: projectPoints of calibkit's rays, and undistortPoints of calibkit's
    pixels (its rays projected by calibkit)."""
    fs = cv2.FileStorage(str(yaml_path), cv2.FILE_STORAGE_READ)
    K, D, fov = fs.getNode("K").mat(), fs.getNode("D").mat(), fs.getNode("fov_deg").real()
    th = np.radians(np.linspace(1.0, fov / 2, 40))[:, None]
    phi = np.linspace(0, 2 * np.pi, 24, endpoint=False)[None, :]
    v = np.stack([np.sin(th) * np.cos(phi), np.sin(th) * np.sin(phi), np.cos(th) + 0 * phi], -1).reshape(-1, 3)
    q = model.world2cam(v, exact=True)
    ok = np.isfinite(q).all(axis=1) & (q >= 0).all(axis=1) & (q < np.array(model.image_size) - 1).all(axis=1)
    v, q = v[ok], q[ok]
    fwd = cv2.fisheye.projectPoints(v.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)[0].reshape(-1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-15)
    u = cv2.fisheye.undistortPoints(q.reshape(-1, 1, 2), K, D, criteria=crit).reshape(-1, 2)
    back = model.world2cam(np.column_stack([u, np.ones(len(u))]), exact=True)
    return fov, float(np.max(np.linalg.norm(fwd - q, axis=1))), float(np.max(np.linalg.norm(back - q, axis=1)))


def test_the_opencv_fisheye_export_holds_both_ways_over_its_stated_range(tmp_path, capsys):
    # a stereographic lens (g = f - rho^2 / 4f): Kannala-Brandt's theta_d = 2 tan(theta / 2) reaches
    # pi/2 at 76.3 deg, where cv2.fisheye.undistortPoints clamps it; projectPoints holds to 89.5 deg
    from calibkit.lens import make_model, save_model
    m = make_model("ocam4", np.array([250.0, -1e-3, 0.0, 0.0, 399.5, 299.5, 1.0, 0.0, 0.0]), (800, 600))
    save_model(m, tmp_path / "m.json")
    assert cli(capsys, "export", tmp_path / "m.json", "--to", "opencv-fisheye", "-o", tmp_path / "k.yaml")[0] == 0
    fov, fwd, inv = _kb_both_ways(m, tmp_path / "k.yaml")
    assert 150 < fov < 153 and fwd <= 0.1 and inv <= 0.1, (fov, fwd, inv)  # calibkit 0.2: 179 deg, 51 px back


@pytest.mark.slow
@pytest.mark.real
def test_the_opencv_fisheye_export_of_vmrimage_stops_where_undistortpoints_clamps(tmp_path, capsys):
    from calibkit.lens.files import load_model
    from tests.conftest import real_session
    s = real_session("ocam-vmrimage")
    assert cli(capsys, "calibrate", s, "-o", tmp_path / "m.json", "--json")[0] == 0
    assert cli(capsys, "export", tmp_path / "m.json", "--to", "opencv-fisheye", "-o", tmp_path / "k.yaml")[0] == 0
    fov, fwd, inv = _kb_both_ways(load_model(tmp_path / "m.json"), tmp_path / "k.yaml")
    assert fov < 160 and fwd <= 0.1 and inv <= 0.1, (fov, fwd, inv)  # calibkit 0.2 said 179 deg; 3.2 deg off at 80


def test_a_flag_argparse_refuses_is_one_line(capsys):
    """A value of the wrong type, an unknown command or a missing argument: exit 2, one line."""
    from calibkit.cli import main
    for argv in (["synth", "session", "out", "--seed", "abc"], ["nope"], ["calibrate"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        err = capsys.readouterr().err
        assert e.value.code == 2 and err.startswith("calibkit: error:") and len(err.strip().splitlines()) == 1, err
