"""The command line as a user meets it: bad input gives one line and a non-zero
exit, never a traceback, and nothing half-written; good input gives the figures."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BUNDLED = ROOT / "sessions" / "synth-fisheye"


def run(*args, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "calibkit.cli", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=600)


def assert_one_line_error(r, *words):
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("calibkit: error:")]
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    for w in words:
        assert w in lines[0], lines[0]


def make_session(tmp_path, images, board="[9, 6]", square="0.04"):
    s = tmp_path / "s"
    (s / "images").mkdir(parents=True)
    (s / "session.toml").write_text(f"[board]\nkind = \"checkerboard\"\ninner_corners = {board}\nsquare_m = {square}\n")
    for i, src in enumerate(images):
        if isinstance(src, bytes):
            (s / "images" / f"img{i:02d}.png").write_bytes(src)
        else:
            shutil.copy(src, s / "images" / f"img{i:02d}{Path(src).suffix}")
    return s


def bundled_images():
    return sorted((BUNDLED / "images").glob("*.png"))


def test_help_is_fast_and_lists_commands():
    r = run("--help")
    assert r.returncode == 0 and "calibrate" in r.stdout and "synth" in r.stdout


def test_folder_without_images(tmp_path):
    (tmp_path / "empty" / "images").mkdir(parents=True)
    assert_one_line_error(run("calibrate", tmp_path / "empty", "--board", "9x6", "--square", "0.04"), "no images")


def test_missing_session(tmp_path):
    assert_one_line_error(run("calibrate", tmp_path / "nope"), "no such folder")


@pytest.mark.slow
def test_wrong_board_size_says_which_would_match(tmp_path):
    s = make_session(tmp_path, bundled_images()[:4], board="[10, 7]")
    out = tmp_path / "m.json"
    # a 10x7 board would show its 9x6 parts too (detect.partial): the error names the size the images show whole
    assert_one_line_error(run("calibrate", s, "-o", out), "shows the whole 10x7 board", "--board 9x6")
    assert not out.exists()


def test_too_few_views_and_corrupt_files(tmp_path):
    s = make_session(tmp_path, bundled_images()[:2] + [b"\x89PNG\r\n\x1a\n not really a png"])
    assert_one_line_error(run("calibrate", s, "-o", tmp_path / "m.json"), "at least 3")
    assert not (tmp_path / "m.json").exists()


@pytest.mark.slow
def test_degenerate_views(tmp_path):
    # four photos of one pose: the same view with a different grey level in one corner
    # pixel each, so that they are not identical files (those are used once, see test_bad_input)
    import cv2
    img = cv2.imread(str(bundled_images()[3]), cv2.IMREAD_UNCHANGED)
    copies = []
    for k in range(4):
        v = img.copy()
        v[0, 0] = (int(v[0, 0].flat[0]) + k) % 256
        copies.append(cv2.imencode(".png", v)[1].tobytes())
    s = make_session(tmp_path, copies)
    assert_one_line_error(run("calibrate", s, "-o", tmp_path / "m.json"), "degenerate")


def test_calibrate_json_skips_corrupt_images(tmp_path):
    s = make_session(tmp_path, bundled_images() + [b"garbage bytes"])
    out = tmp_path / "model.json"
    r = run("calibrate", s, "-o", out, "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    for k in ("rms_px", "mean_px", "median_px", "max_px", "images_total", "images_used", "images_rejected",
              "outliers", "order", "center", "model_path", "seconds"):
        assert k in d
    assert d["images_total"] == len(bundled_images()) + 1 and d["images_used"] == len(bundled_images())
    assert [x["image"] for x in d["images_rejected"]] == [f"img{len(bundled_images()):02d}.png"]
    assert "unreadable" in d["images_rejected"][0]["reason"]
    assert d["rms_px"] < 0.1 and d["order"] == 4
    assert Path(d["model_path"]) == out.resolve()
    info = run("info", out)
    assert info.returncode == 0 and "ocam4" in info.stdout


def test_broken_model_file(tmp_path):
    p = tmp_path / "m.json"
    p.write_text('{"format": "calibkit-camera-model", "version": 7}')
    assert_one_line_error(run("info", p), "version 7 unknown")
    p.write_text("{ not json")
    assert_one_line_error(run("info", p), "not valid JSON")


@pytest.mark.parametrize("cmd", [
    ["info", "{model}"],
    ["export", "{model}", "--to", "calibkit", "-o", "{tmp}/e.json"],
    ["undistort", "{image}", "--model", "{model}", "-o", "{tmp}/u.png"],
    ["laser", "{image}", "--model", "{model}"],
    ["ceiling", "{image}", "--model", "{model}", "--height", "2.8"],
    ["ceiling", "{images}", "--model", "{model}", "--height", "2.8", "--quiet"],
], ids=["info", "export", "undistort", "laser", "ceiling", "ceiling-batch"])
def test_consumers_never_load_jax(tmp_path, cmd):
    """Applying a model (undistort, laser, ceiling) or reading one needs no jax: its start-up
    (0.4 s and more) is not paid. Each command in a new process, its modules listed after it ran."""
    rooms = ROOT / "sessions" / "rooms"
    args = [a.format(model=rooms / "model.json", image=rooms / "images" / "room_000.png", images=rooms / "images",
                     tmp=tmp_path) for a in cmd]
    code = ("import sys, contextlib, io\nfrom calibkit.cli import main\n"
            f"with contextlib.redirect_stdout(io.StringIO()):\n    rc = main({args!r})\n"
            "print(rc, sorted(m for m in ('jax', 'jaxopt', 'jaxlib') if m in sys.modules))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    rc, loaded = r.stdout.strip().split(" ", 1)
    assert rc in ("0", "1"), r.stderr
    assert loaded == "[]", f"{cmd[0]} loaded {loaded}"


@pytest.mark.slow
def test_too_few_views_of_a_board_name_the_size_the_others_show(tmp_path):
    # one view of a 10x7 board among three of the bundled 9x6: with --board 10x7 only that view
    # shows the board, and the error names the size the other images show
    from calibkit.boards import Board
    from calibkit.synth import render_session
    odd = render_session(tmp_path / "odd", board=Board(10, 7, 0.03), views=1, seed=1, progress=False)
    s = make_session(tmp_path, bundled_images()[:3] + sorted((odd / "images").glob("*.png")), board="[10, 7]")
    out = tmp_path / "m.json"
    assert_one_line_error(run("calibrate", s, "-o", out), "only 1 of 4 image(s) show the whole 10x7 board",
                          "9x6 would match (in img00.png)")
    assert not out.exists()
