"""The batch forms of laser, ceiling and undistort (calibkit.commands.batch): many images as
paths, globs or folders; JSON Lines or a table in input order; a bad image reported in its row;
exit 0 / 1 / 2 by the worst image; outputs checked before any work; one image unchanged."""

import json
import shutil
from pathlib import Path

import pytest

from calibkit.cli import main

from .agree import assert_agree

ROOMS = Path(__file__).resolve().parents[1] / "sessions" / "rooms"
MODEL = str(ROOMS / "model.json")
IMAGES = sorted(str(p) for p in (ROOMS / "images").glob("*.png"))
NO_DOT = str(ROOMS / "images" / "room_005.png")  # the bundled room whose laser dot is not found


def cli(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def lines(out):
    return [json.loads(ln) for ln in out.splitlines() if ln.strip()]


def strip_seconds(doc):
    return {k: v for k, v in doc.items() if k != "seconds"}


@pytest.fixture
def folder(tmp_path):
    d = tmp_path / "photos"
    d.mkdir()
    for p in IMAGES[:3]:
        shutil.copy(p, d)
    (d / "notes.txt").write_text("not an image")
    return d


def test_laser_json_lines_in_input_order_with_the_single_image_fields(capsys):
    order = [IMAGES[2], IMAGES[0], IMAGES[1]]
    code, out, _ = cli(capsys, "laser", *order, "--model", MODEL, "--json", "--workers", 1)
    docs = lines(out)
    assert code == 0 and [d["image"] for d in docs] == order
    code1, out1, _ = cli(capsys, "laser", IMAGES[0], "--model", MODEL, "--json")
    assert code1 == 0 and strip_seconds(json.loads(out1)) == strip_seconds(docs[1])


def test_folder_and_glob_expand_to_the_sorted_images(folder, capsys):
    names = [str(folder / Path(p).name) for p in IMAGES[:3]]
    _, out, _ = cli(capsys, "laser", folder, "--model", MODEL, "--json", "--workers", 1)
    assert [d["image"] for d in lines(out)] == names  # notes.txt is not an image of the folder
    _, out, _ = cli(capsys, "laser", folder / "room_00[0-2].png", "--model", MODEL, "--json", "--workers", 1)
    assert [d["image"] for d in lines(out)] == names
    code, _, err = cli(capsys, "laser", folder / "*.jpg", "--model", MODEL)
    assert code == 2 and "no file matches" in err
    empty = folder / "empty"
    empty.mkdir()
    code, _, err = cli(capsys, "laser", empty, "--model", MODEL)
    assert code == 2 and "without image files" in err


def test_a_bad_image_is_its_row_and_the_batch_goes_on(folder, capsys):
    junk = folder / "junk.png"
    junk.write_bytes(b"not a png")
    args = [IMAGES[0], junk, folder / "missing.png", IMAGES[1]]
    code, out, _ = cli(capsys, "laser", *args, "--model", MODEL, "--json", "--workers", 1)
    docs = lines(out)
    assert code == 2 and [d["image"] for d in docs] == [str(a) for a in args]
    assert docs[0]["ok"] and docs[3]["ok"]
    assert set(docs[1]) == {"image", "error"} and str(junk) in docs[1]["error"]
    assert "no such image" in docs[2]["error"]
    code, out, _ = cli(capsys, "laser", *args, "--model", MODEL, "--workers", 1)
    rows = out.splitlines()
    assert code == 2 and len(rows) == 1 + 4 + 1 and "error:" in rows[2] and "error:" in rows[3]
    assert rows[-1].startswith("4 image(s): 2 ok, 0 found nothing, 2 bad")


def test_exit_1_when_some_image_finds_nothing(capsys):
    code, out, _ = cli(capsys, "laser", IMAGES[0], NO_DOT, "--model", MODEL, "--workers", 1)
    assert code == 1 and "no laser dot" in out.splitlines()[2]
    code, _, err = cli(capsys, "laser", IMAGES[0], IMAGES[1], "--model", ROOMS / "nope.json")
    assert code == 2 and "nope.json" in err  # a bad model stops the batch before any image


def test_one_image_keeps_the_single_image_output(capsys):
    code, out, _ = cli(capsys, "laser", IMAGES[0], "--model", MODEL)
    assert code == 0 and out.startswith(f"{IMAGES[0]}: ceiling ") and len(out.splitlines()) == 2
    code, out, _ = cli(capsys, "laser", NO_DOT, "--model", MODEL, "--json")
    assert code == 1 and json.loads(out)["ok"] is False  # one object, not a line of a batch


def test_threads_give_the_results_of_one_worker(capsys):
    args = ["ceiling", *IMAGES[:3], "--model", MODEL, "--height", 2.8, "--json"]
    _, out1, _ = cli(capsys, *args, "--workers", 1)
    code, out2, _ = cli(capsys, *args, "--workers", 2, "--pool", "thread")
    assert code == 0
    assert_agree([strip_seconds(d) for d in lines(out2)], [strip_seconds(d) for d in lines(out1)])
    code, _, err = cli(capsys, *args, "--debug-image", "x.png")
    assert code == 2 and "one image" in err


@pytest.mark.slow
def test_processes_give_the_results_of_one_worker(capsys):
    args = ["laser", *IMAGES[:4], "--model", MODEL, "--json"]
    _, out1, _ = cli(capsys, *args, "--workers", 1)
    code, out2, _ = cli(capsys, *args, "--workers", 2, "--pool", "process")
    assert code == 0
    assert_agree([strip_seconds(d) for d in lines(out2)], [strip_seconds(d) for d in lines(out1)])


def test_undistort_to_a_folder_and_a_pattern(folder, tmp_path, capsys):
    out = tmp_path / "out" / "persp"
    code, text, _ = cli(capsys, "undistort", folder, "--model", MODEL, "-o", out, "--workers", 2)
    assert code == 0 and sorted(p.name for p in out.iterdir()) == sorted(Path(p).name for p in IMAGES[:3])
    assert text.splitlines()[-1].startswith("3 image(s): 3 ok")
    code, text, _ = cli(capsys, "undistort", *IMAGES[:2], "--model", MODEL, "-o", tmp_path / "{stem}_p.jpg",
                        "--json", "--workers", 1)
    docs = lines(text)
    assert code == 0 and [d["output"] for d in docs] == [str(tmp_path / f"{Path(p).stem}_p.jpg") for p in IMAGES[:2]]
    assert all((tmp_path / f"{Path(p).stem}_p.jpg").is_file() for p in IMAGES[:2])


@pytest.mark.parametrize("case", ["input-folder", "same-name", "one-file", "bad-suffix", "bad-key"])
def test_undistort_outputs_are_checked_before_any_work(folder, tmp_path, case, capsys):
    other = tmp_path / "other"
    other.mkdir()
    shutil.copy(IMAGES[0], other)  # the same file name as folder/room_000.png
    out = {"input-folder": folder, "same-name": tmp_path / "o", "one-file": tmp_path / "same.png",
           "bad-suffix": tmp_path / "o" / "{stem}.xyz", "bad-key": tmp_path / "{size}.png"}[case]
    images = [folder, other / "room_000.png"] if case == "same-name" else [folder]
    before = sorted(str(p) for p in tmp_path.rglob("*"))
    code, _, err = cli(capsys, "undistort", *images, "--model", MODEL, "-o", out, "--workers", 1)
    assert code == 2 and err.startswith("calibkit: error: -o")
    assert sorted(str(p) for p in tmp_path.rglob("*")) == before  # nothing written, no folder made


@pytest.mark.slow
def test_forked_processes_give_the_results_of_one_worker(tmp_path):
    """In a new process (no other thread, jax not started) --pool auto forks its workers; the
    rows equal one worker's."""
    import subprocess
    import sys
    base = [sys.executable, "-m", "calibkit.cli", "ceiling", *map(str, IMAGES[:3]), "--model", str(MODEL),
            "--height", "2.8", "--json", "--quiet"]
    one = subprocess.run(base + ["--workers", "1"], capture_output=True, text=True)
    two = subprocess.run(base + ["--workers", "2", "--pool", "auto"], capture_output=True, text=True)
    assert one.returncode == 0 and two.returncode == 0, two.stderr
    assert_agree([strip_seconds(d) for d in lines(two.stdout)], [strip_seconds(d) for d in lines(one.stdout)])


def test_fork_is_refused_beside_another_thread():
    import threading
    from calibkit.pool import fork_safe
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        assert not fork_safe()
    finally:
        stop.set()
        t.join()


def test_forked_workers_after_opencvs_thread_pool_ran(tmp_path):
    """A process whose OpenCV thread pool has already run (any earlier OpenCV call) forks its
    workers: they used to set OpenCV's thread count in the inherited pool, whose threads a fork does
    not copy, and waited forever (one worker's set-up is now made in the parent before it forks). Run
    in its own process group, its output in a file, so that a hang is killed, never waited on."""
    import os
    import signal
    import subprocess
    import sys
    script = tmp_path / "fork_after_cv2.py"
    script.write_text(
        "import sys, cv2, numpy as np\n"
        "a = np.random.default_rng(0).random((1500, 1500), np.float32)\n"
        "[cv2.GaussianBlur(a, (0, 0), 3) for _ in range(3)]\n"
        "assert cv2.getNumThreads() > 1\n"
        "from calibkit.cli import main\n"
        "from calibkit.pool import fork_safe\n"
        "assert fork_safe()\n"
        f"sys.exit(main(['ceiling', *{list(map(str, IMAGES[:3]))!r}, '--model', {MODEL!r}, '--height', '2.8', "
        "'--json', '--quiet', '--pool', 'process']))\n")
    out = tmp_path / "out.jsonl"
    with open(out, "w") as f:
        p = subprocess.Popen([sys.executable, str(script)], stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            rc = p.wait(timeout=120)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
            pytest.fail("the forked workers hung")
    assert rc == 0, out.read_text()[-2000:]
    assert len(lines(out.read_text())) == 3


def test_a_progress_bar_leaves_tqdm_and_forking_as_they_were():
    import threading

    from tqdm import tqdm

    from calibkit.pool import progress
    before, threads = tqdm.monitor_interval, set(threading.enumerate())
    bar = progress(range(3), disable=False)
    list(bar)
    assert set(threading.enumerate()) <= threads  # no monitor thread: workers may still fork
    bar.close()
    assert tqdm.monitor_interval == before  # the caller's setting, not calibkit's


# ---- calibrate S1 S2 ...: several sessions -----------------------------------------------------

SYNTH = Path(__file__).resolve().parents[1] / "sessions" / "synth-fisheye"


@pytest.mark.parametrize("case", ["same-name", "model-file", "bad-key", "same-session", "ocam-is-model", "video"])
def test_calibrate_sessions_outputs_are_checked_before_any_work(case, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for d in ("x/s", "y/s", "y/t"):
        (tmp_path / d).mkdir(parents=True)
    (tmp_path / "clip.mp4").write_bytes(b"")
    sessions = {"same-name": ["x/s", "y/s"], "same-session": ["x/s", "x/../x/s"], "video": ["x/s", "clip.mp4"]}
    out = {"model-file": ["-o", "models.json"], "bad-key": ["-o", "m/{stem}.json"],
           "ocam-is-model": ["-o", "m/{name}.txt", "--ocamcalib", "m/{name}.txt"]}
    before = sorted(str(p) for p in tmp_path.rglob("*"))
    code, _, err = cli(capsys, "calibrate", *sessions.get(case, ["x/s", "y/t"]), *out.get(case, []))
    want = {"same-name": "would both be written", "model-file": "need a folder or a pattern",
            "bad-key": "{name} only", "same-session": "the same session", "ocam-is-model": "also a model's output",
            "video": "calibrated alone"}[case]
    assert code == 2 and err.startswith("calibkit: error: ") and want in err and len(err.splitlines()) == 1
    assert sorted(str(p) for p in tmp_path.rglob("*")) == before  # nothing written, no folder made


@pytest.mark.slow
def test_calibrate_sessions_are_a_batch(tmp_path, capsys):
    for name in ("a", "b"):
        shutil.copytree(SYNTH, tmp_path / name)
    code, out, _ = cli(capsys, "calibrate", tmp_path / "a", tmp_path / "b", tmp_path / "missing",
                       "-o", tmp_path / "m" / "{name}.json", "--ocamcalib", tmp_path / "ocam", "--quiet")
    rows = out.splitlines()
    assert code == 2 and rows[0].startswith("session") and len(rows) == 1 + 3 + 1
    assert rows[1].startswith(str(tmp_path / "a")) and rows[1].endswith(str(tmp_path / "m" / "a.json"))
    assert "error:" in rows[3] and rows[-1].startswith("3 session(s): 2 ok, 0 found nothing, 1 bad")
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == ["a.json", "b.json"]
    assert sorted(p.name for p in (tmp_path / "ocam").iterdir()) == ["a.calib_results.txt", "b.calib_results.txt"]
    a = json.loads((tmp_path / "m" / "a.json").read_text())
    assert a["params"] == json.loads((tmp_path / "m" / "b.json").read_text())["params"]  # one process's numpy
