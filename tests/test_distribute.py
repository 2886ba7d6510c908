"""The batch commands on Dask (--scheduler; calibkit.distribute): the rows of the local pool, in
input order; a worker killed mid-batch loses no result, its images are redone and their rows
say so; the dask extra missing, or a scheduler that does not answer, is one line and exit 2
before any work. The cluster is a LocalCluster of 2 worker processes of one thread, started
once for the module (about 2 s: its tests are slow)."""

import json
import shutil
import sys
from pathlib import Path

import pytest


from .agree import assert_agree
from .test_batch import cli, lines

LASER_B = Path(__file__).resolve().parents[2] / "shared" / "rooms" / "laser-b"
PNGS = ["laser_00.png", "laser_02.png", "laser_06.png", "laser_08.png", "laser_09.png", "laser_10.png"]
ROOMS = Path(__file__).resolve().parents[1] / "sessions" / "rooms"
ROOM_MODEL = str(ROOMS / "model.json")
ROOM_IMAGES = sorted(str(p) for p in (ROOMS / "images").glob("*.png"))
SYNTH = Path(__file__).resolve().parents[1] / "sessions" / "synth-fisheye"




def strip(docs, *keys):
    """The rows without what a run's clock gives (seconds, also the second pass's own), redone and keys."""
    drop = {"seconds", "redone", *keys}
    out = [{k: v for k, v in d.items() if k not in drop} for d in docs]
    for d in out:
        if isinstance(d.get("second_pass"), dict):
            d["second_pass"] = {k: v for k, v in d["second_pass"].items() if k != "seconds"}
    return out


def laser_b():
    if not LASER_B.is_dir():
        pytest.skip(f"{LASER_B} not found: these tests need ../shared/rooms/laser-b beside the checkout")
    return [str(LASER_B / n) for n in PNGS], str(LASER_B / "calib_results.txt")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    import logging

    import distributed
    # the workers' caches (remap tables, corners) where the tests' own go (conftest._private_cache)
    env = {"XDG_CACHE_HOME": str(tmp_path_factory.getbasetemp() / "xdg-cache")}
    lc = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0",
                                  scheduler_kwargs={"dashboard": False}, silence_logs=logging.ERROR, env=env)
    client = distributed.Client(lc, set_as_default=False)
    try:
        yield client
    finally:
        client.close()
        lc.close()


def lost_items(client, since):
    """The batch items the scheduler's remove-worker events (after the first `since`) say a lost
    worker took with it."""
    out = set()
    for _, msg in client.get_events("all")[since:]:
        if isinstance(msg, dict) and msg.get("action") == "remove-worker":
            for key in (*msg["processing-tasks"], *msg["lost-computed-tasks"]):
                if isinstance(key, str) and key.startswith("calibkit-") and key.rsplit("-", 1)[1].isdigit():
                    out.add(int(key.rsplit("-", 1)[1]))
    return out


def with_plugin(client, args, name, run):
    """run() with the worker plugin KillOnce(*args) registered on the cluster's workers."""
    from .dask_plugins import KillOnce
    client.register_plugin(KillOnce(*args), name=name)
    try:
        return run()
    finally:
        client.unregister_worker_plugin(name)
        client.wait_for_workers(2, timeout=60)  # the nanny's new worker, for the next test


@pytest.mark.slow
def test_a_worker_killed_mid_batch_loses_no_result(cluster, tmp_path, capsys):
    photos, model = laser_b()
    args = ["laser", *photos, "--model", model, "--json", "--quiet"]
    code0, out0, _ = cli(capsys, *args, "--workers", 1)
    marker = tmp_path / "killed"
    since = len(cluster.get_events("all"))
    code, out, err = with_plugin(cluster, (str(marker), 3), "kill-once",
                                 lambda: cli(capsys, *args, "--scheduler", cluster.scheduler.address))
    assert marker.exists(), "no worker was killed"
    docs = lines(out)
    assert code == code0 and [d["image"] for d in docs] == photos  # every result, in input order
    # item 3 was running on the killed worker: its result can only be the redone one. Others the
    # worker held (queued, or done and not yet fetched) are redone too; every row that says so is
    # one the scheduler said the worker took with it (an item fetched just before the worker
    # died is listed there too, but its row has the first result and says nothing)
    redone = {i for i, d in enumerate(docs) if d.get("redone")}
    assert 3 in redone and redone <= lost_items(cluster, since)
    assert all(d.get("redone") in (None, True) for d in docs)
    assert_agree(strip(docs), strip(lines(out0)))  # the local pool's results, to rounding (another process)
    assert "Traceback" not in err


@pytest.mark.slow
def test_an_image_whose_workers_keep_dying_is_its_row(cluster, tmp_path, capsys):
    """distributed gives a task up after allowed-failures deaths (KilledWorker): that image is
    an internal error in its row (exit 3), every other image is there."""
    photos, model = laser_b()
    photos = photos[:3]
    before = cluster.run_on_scheduler(_allowed_failures, 0)
    try:
        code, out, err = with_plugin(cluster, (str(tmp_path / "killed"), 1, True), "kill-always",
                                     lambda: cli(capsys, "ceiling", *photos, "--model", model, "--height", 2.8,
                                                 "--json", "--quiet", "--scheduler", cluster.scheduler.address))
    finally:
        cluster.run_on_scheduler(_allowed_failures, before)
    docs = lines(out)
    assert code == 3 and [d["image"] for d in docs] == photos
    assert set(docs[1]) <= {"image", "error", "redone"} and "given up: 1 workers died running it" in docs[1]["error"]
    # another image queued on the killed worker may be given up with it (allowed-failures 0): never lost
    assert all("corners" in d or "given up" in d["error"] for d in docs)
    assert "Traceback" not in err


def _allowed_failures(n, dask_scheduler=None):
    before, dask_scheduler.allowed_failures = dask_scheduler.allowed_failures, n
    return before


@pytest.mark.slow
def test_undistort_and_ceiling_on_the_cluster_give_the_local_results(cluster, tmp_path, capsys):
    address = cluster.scheduler.address
    base = ["undistort", *ROOM_IMAGES[:3], "--model", ROOM_MODEL, "--quiet"]
    code1, _, _ = cli(capsys, *base, "-o", tmp_path / "local", "--workers", 1)
    code2, text, _ = cli(capsys, *base, "-o", tmp_path / "dask", "--scheduler", address)
    assert code1 == code2 == 0 and text.splitlines()[-1].startswith("3 image(s): 3 ok")
    assert "dask: 2 workers, 2 threads" in text.splitlines()[-1]
    for p in ROOM_IMAGES[:3]:  # the same remap of the same pixels: the same bytes
        name = Path(p).name
        assert (tmp_path / "dask" / name).read_bytes() == (tmp_path / "local" / name).read_bytes()
    args = ["ceiling", *ROOM_IMAGES[:3], "--model", ROOM_MODEL, "--height", 2.8, "--json", "--quiet"]
    _, out1, _ = cli(capsys, *args, "--workers", 1)
    code, out2, _ = cli(capsys, *args, "--scheduler", address)
    assert code == 0 and [d["image"] for d in lines(out2)] == ROOM_IMAGES[:3]
    assert_agree(strip(lines(out2)), strip(lines(out1)))


@pytest.mark.slow
def test_scheduler_local_starts_and_closes_its_own_cluster(tmp_path, capsys):
    """--scheduler local: a LocalCluster of --workers processes for the run, nothing on stderr
    (even with the default dashboard port 8787 taken, as by another cluster), none left after."""
    import socket
    import threading
    held = socket.socket()
    try:
        held.bind(("127.0.0.1", 8787))
        held.listen()
    except OSError:  # taken already: by another cluster, which is the case tested
        held.close()
    base = ["undistort", *ROOM_IMAGES[:2], "--model", ROOM_MODEL, "--quiet"]
    loops = {t for t in threading.enumerate() if "IO loop" in t.name}  # another test's cluster's
    try:
        code, text, err = cli(capsys, *base, "-o", tmp_path / "dask", "--scheduler", "local", "--workers", 1)
    finally:
        held.close()
    assert code == 0 and err == "" and "(dask: 1 worker, 1 thread on a LocalCluster)" in text.splitlines()[-1]
    code, _, _ = cli(capsys, *base, "-o", tmp_path / "local", "--workers", 1)
    assert code == 0 and all((tmp_path / "dask" / Path(p).name).read_bytes() == (tmp_path / "local" / Path(p).name)
                             .read_bytes() for p in ROOM_IMAGES[:2])
    assert {t for t in threading.enumerate() if "IO loop" in t.name} <= loops  # the command's cluster closed


@pytest.mark.slow
def test_calibrate_sessions_on_the_cluster(cluster, tmp_path, capsys):
    """calibrate S1 S2 on the cluster: one model per session, written here, equal to the
    single-session command's; a session that cannot be calibrated is its row's error."""
    for name in ("a", "b"):
        shutil.copytree(SYNTH, tmp_path / name)
    (tmp_path / "empty").mkdir()
    sessions = [tmp_path / "a", tmp_path / "empty", tmp_path / "b"]
    code, out, _ = cli(capsys, "calibrate", *sessions, "-o", tmp_path / "models", "--json", "--quiet",
                       "--scheduler", cluster.scheduler.address)
    docs = lines(out)
    assert code == 2 and [d["session"] for d in docs] == [str(s) for s in sessions]
    assert "error" in docs[1] and "texts" not in docs[0]
    assert sorted(p.name for p in (tmp_path / "models").iterdir()) == ["a.model.json", "b.model.json"]
    _, one, _ = cli(capsys, "calibrate", tmp_path / "a", "-o", tmp_path / "one.json", "--json")
    want = strip([json.loads(one)], "model_path")[0]
    for d in (docs[0], docs[2]):
        assert_agree(strip([d], "model_path", "session")[0], want)
    m1 = json.loads((tmp_path / "models" / "a.model.json").read_text())
    m0 = json.loads((tmp_path / "one.json").read_text())
    assert_agree(m1["params"], m0["params"])


# ---- the runner's rows, without a cluster -------------------------------------------------------

class _Runner:
    """A runner whose item 1 was redone and item 2 given up (as a Dask scheduler reports them)."""

    def imap(self, fn, items, setup, setup_args, lost=None):
        state = setup(*setup_args)
        for i, it in enumerate(items):
            yield (lost(it, "given up: 4 workers died running it") if i == 2 else fn(state, it)), i == 1

    def describe(self, n):
        return "a test's runner"


def _setup():
    return None


def _work(state, path):
    return "ok", {"image": str(path), "value": 1.0}


def test_rows_say_which_images_were_redone(capsys):
    from calibkit.commands.batch import run_batch
    kw = dict(row=lambda s, d, sec, w: f"{d['image']:{w}s}  {d['value']}", header=lambda w: "image",
              runner=_Runner(), quiet=True, desc="t")
    code = run_batch(["a", "b", "c"], _work, _setup, (), as_json=False, **kw)
    rows = capsys.readouterr().out.splitlines()
    assert code == 3 and rows[2] == "b  1.0  (redone after a worker was lost)" and "(redone" not in rows[1]
    assert rows[3].startswith("c  error: internal error: given up: 4 workers died running it")
    assert rows[-1].endswith("(a test's runner; 1 redone after a worker was lost)")
    code = run_batch(["a", "b", "c"], _work, _setup, (), as_json=True, **kw)
    docs = lines(capsys.readouterr().out)
    assert [d.get("redone") for d in docs] == [None, True, None] and "given up" in docs[2]["error"]


# ---- refused before any work --------------------------------------------------------------------

def test_without_the_dask_extra_scheduler_is_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` fails, as without the extra
    for args in (["laser", *ROOM_IMAGES[:2], "--model", ROOM_MODEL],
                 ["undistort", *ROOM_IMAGES[:2], "--model", ROOM_MODEL, "-o", tmp_path / "out"],
                 ["calibrate", SYNTH, "-o", tmp_path / "m.json"]):
        code, out, err = cli(capsys, *args, "--scheduler", "local")
        assert (code, out) == (2, "")
        assert err == "calibkit: error: --scheduler needs the dask extra: pip install calibkit[dask]\n"
    assert list(tmp_path.iterdir()) == []  # nothing written, no folder made


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:9", "host:8786"])
def test_a_scheduler_that_does_not_answer_is_one_line(address, tmp_path, capsys):
    import dask
    with dask.config.set({"distributed.comm.timeouts.connect": "0.2s"}):
        code, out, err = cli(capsys, "undistort", *ROOM_IMAGES[:2], "--model", ROOM_MODEL, "-o", tmp_path / "out",
                             "--scheduler", address)
    assert code == 2 and out == "" and len(err.splitlines()) == 1
    assert err.startswith(f"calibkit: error: --scheduler {address if '://' in address else repr(address)}:")
    assert "Traceback" not in err and list(tmp_path.iterdir()) == []
