"""The report: a self-contained page whose every section and figure exists, the
per-image table worst first, the cross-check from a stand-in object, atomic
writing, and the uncertainty map's shape (finite where the data are, growing
away from them)."""

import html.parser
import os
import struct
import types
from pathlib import Path

import numpy as np
import pytest

from calibkit.boards import Board
from calibkit.errors import CalibkitError

BOARD = Board(9, 6, 0.04)
COMMAND = "calibkit report synthetic-corners --out REPORT"
DATA_IDS = ["summary", "per-image", "residuals", "histogram", "coverage", "rho-theta", "poses", "crosscheck",
            "uncertainty", "parameters", "limits", "provenance"]
DATA_FIGURES = {"residuals.png", "histogram.png", "coverage.png", "rho_theta.png", "poses.png", "uncertainty.png"}


@pytest.fixture(scope="module")
def cal():
    from calibkit.calibration import solve
    from calibkit.synth import default_true_model, noisy_corners
    truth = default_true_model()
    q, _ = noisy_corners(truth, BOARD, 8, 0.1, seed=0)
    q[1, 7] += (2.5, -2.0)  # one gross error: an outlier to mark
    return solve(q, [f"view_{i:02d}.png" for i in range(len(q))], BOARD, truth.image_size, order=4, warp=False)


class _Page(html.parser.HTMLParser):
    """ids, headings, image sources, link targets, and the rows of every table with an id."""

    def __init__(self):
        super().__init__()
        self.ids, self.imgs, self.hrefs, self.tables, self.text = set(), [], [], {}, []
        self._table = None
        self._row = None
        self._cell = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.add(a["id"])
        if tag == "img":
            self.imgs.append(a["src"])
        if tag == "a" and "href" in a:
            self.hrefs.append(a["href"])
        if tag == "table":
            self._table = a.get("id")
            if self._table:
                self.tables[self._table] = []
        if tag == "tr" and self._table:
            self._row = []
        if tag in ("td", "th") and self._row is not None:
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append("".join(self._cell).strip())
            self._cell = None
        if tag == "tr" and self._row is not None:
            self.tables[self._table].append(self._row)
            self._row = None
        if tag == "table":
            self._table = None

    def handle_data(self, data):
        self.text.append(data)
        if self._cell is not None:
            self._cell.append(data)


def _parse(index: Path) -> _Page:
    p = _Page()
    p.feed(index.read_text(encoding="utf-8"))
    return p


def _png_size(path: Path):
    """(width, height) of a PNG, asserting the signature and IHDR."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def _check_images(index: Path, page: _Page):
    assert page.imgs, "no figures"
    for src in page.imgs:
        assert not src.startswith(("/", "http:", "https:", "file:")), f"{src}: not a relative path"
        f = index.parent / src
        assert f.is_file(), f"{src} is referenced but missing"
        w, h = _png_size(f)
        assert w >= 400 and h >= 250 and f.stat().st_size > 10_000, f"{src}: trivial PNG ({w}x{h})"


def _standin_crosscheck(n_diffs=2):
    gx, gy = np.linspace(8, 1024, 40), np.linspace(8, 770, 30)
    X, Y = np.meshgrid(gx, gy)
    r = np.hypot(X - 520, Y - 385) / 320
    fits = [types.SimpleNamespace(name="mrcal", lensmodel="LENSMODEL_OPENCV8", ok=True, reason="", rms_px=0.141,
                                  median_px=0.12, max_px=0.41, rms_all_px=0.15, outliers=1, images_used=8,
                                  images_dropped=[], seconds=1.5, project=None, unproject=None, params=None),
            types.SimpleNamespace(name="opencv-fisheye", lensmodel="fisheye", ok=False, reason="did not converge",
                                  rms_px=float("nan"), median_px=float("nan"), max_px=float("nan"),
                                  rms_all_px=float("nan"), outliers=0, images_used=7,
                                  images_dropped=[{"image": "view_03.png", "reason": "beyond its field of view"}],
                                  seconds=0.2, project=None, unproject=None, params=None)]
    diffs = [types.SimpleNamespace(name=f"peer {k}", grid_x=gx, grid_y=gy, diff_px=np.where(r < 1.4, 0.05 * (k + 1) * r, np.nan),
                                   covered=r < 0.9, rotation_rad=np.array([1e-4, -2e-4, 5e-5]), threshold_px=0.1,
                                   agree_fraction=0.9 - 0.1 * k, median_px=0.04, p95_px=0.09,
                                   verdict="agree" if k == 0 else "differs")
             for k in range(n_diffs)]
    return {"calibkit": {"rms_px": 0.14, "median_px": 0.12, "max_px": 0.4}, "fits": fits, "diffs": diffs}


@pytest.mark.slow
def test_report_has_every_section_and_figure(cal, tmp_path):
    from calibkit.provenance import calibkit_version
    from calibkit.report import write_report
    index = write_report(tmp_path / "r", cal=cal, board=BOARD, command=COMMAND)
    assert index == (tmp_path / "r" / "index.html").absolute() and index.is_file()
    page = _parse(index)
    for sid in DATA_IDS:
        assert sid in page.ids, f"section {sid} missing"
    _check_images(index, page)
    assert DATA_FIGURES <= set(page.imgs)
    text = " ".join(page.text)
    assert COMMAND in text and calibkit_version() in text
    assert "id=\"command\"" in index.read_text()
    # the per-image table, worst (largest mean) first, as Calibration.per_image
    rows = page.tables["per-image-table"]
    assert rows[0][:4] == ["image", "corners", "mean px", "std px"] and "max px" in rows[0]
    body = rows[1:]
    assert [r[0] for r in body] == [r["image"] for r in cal.per_image()]
    means = [float(r[2]) for r in body]
    assert means == sorted(means, reverse=True) and len(body) == len(cal.images)
    # the parameters with their standard deviations; the limits section says what is not measured
    params = page.tables["params-table"]
    assert [r[0] for r in params[1:]] == cal.model.params_info
    assert all(r[2].startswith("±") for r in params[1:])
    limits = index.read_text()
    for phrase in ("model error", "sampling error", "not how accurate", "detector"):
        assert phrase in limits
    assert "not run" in text  # no cross-check given: the page says so
    assert (index.parent / "report-model.json").is_file()


@pytest.mark.slow
def test_crosscheck_table_and_one_map_per_diff(cal, tmp_path):
    from calibkit.report import DEFAULT_COMMAND, write_report
    cc = _standin_crosscheck(2)
    index = write_report(tmp_path / "r", cal=cal, board=BOARD, crosscheck=cc, command=COMMAND)
    page = _parse(index)
    _check_images(index, page)
    table = page.tables["crosscheck-table"]
    assert [r[0] for r in table[1:]] == ["calibkit", "mrcal", "opencv-fisheye"]
    assert "did not converge" in table[3][-1]
    assert table[0][:5] == ["fit", "lens model", "RMS px", "median px", "worst px"]
    diff_maps = [s for s in page.imgs if s.startswith("crosscheck-")]
    assert len(diff_maps) == 2 and len(set(diff_maps)) == 2
    assert [r[0] for r in page.tables["diff-table"][1:]] == ["peer 0", "peer 1"]
    assert "view_03.png" in " ".join(page.text)  # a peer's dropped image, with its reason
    # a second report without the cross-check replaces the first whole: no stale difference map
    (index.parent / "notes.txt").write_text("mine")
    write_report(tmp_path / "r", cal=cal, board=BOARD)  # no command given: the page says it came from the API
    assert DEFAULT_COMMAND in " ".join(_parse(index).text) and COMMAND not in index.read_text()
    assert not list(index.parent.glob("crosscheck-*.png"))
    assert (index.parent / "notes.txt").read_text() == "mine"  # a file the report did not write is kept


@pytest.mark.slow
def test_failed_report_leaves_no_partial_folder(cal, tmp_path, monkeypatch):
    from calibkit.report import figures, write_report

    def boom(*a, **k):
        raise RuntimeError("figure failed")
    monkeypatch.setattr(figures, "histogram", boom)
    with pytest.raises(RuntimeError, match="figure failed"):
        write_report(tmp_path / "new", cal=cal, board=BOARD, command=COMMAND)
    assert os.listdir(tmp_path) == []  # neither the report nor a temporary folder
    # over an existing report: the old one stays, byte for byte
    monkeypatch.undo()
    index = write_report(tmp_path / "old", cal=cal, board=BOARD, command=COMMAND)
    before = {p.name: p.read_bytes() for p in index.parent.iterdir()}
    monkeypatch.setattr(figures, "uncertainty", boom)
    with pytest.raises(RuntimeError):
        write_report(tmp_path / "old", cal=cal, board=BOARD, command="another command")
    assert {p.name: p.read_bytes() for p in index.parent.iterdir()} == before
    assert sorted(os.listdir(tmp_path)) == ["old"]


def test_report_refuses_a_folder_it_did_not_write(cal, tmp_path):
    from calibkit.report import write_report
    d = tmp_path / "site"
    d.mkdir()
    (d / "index.html").write_text("somebody's page")
    with pytest.raises(CalibkitError, match="not from a calibkit report"):
        write_report(d, cal=cal, board=BOARD, command=COMMAND)
    assert (d / "index.html").read_text() == "somebody's page"


def test_uncertainty_map_finite_near_data_and_larger_far_away(cal):
    from scipy.spatial import cKDTree
    from calibkit.crosscheck import covered_region
    from calibkit.report import uncertainty_map
    gx, gy, sig = uncertainty_map(cal, grid=(48, 36))
    assert gx.shape == (48,) and gy.shape == (36,) and sig.shape == (36, 48)
    X, Y = np.meshgrid(gx, gy)
    px = np.column_stack([X.ravel(), Y.ravel()])
    covered = covered_region(cal, gx, gy)
    assert covered.mean() > 0.15
    assert np.all(np.isfinite(sig[covered])) and np.all(sig[covered] > 0)
    # the same NaN pattern as the model's valid region
    valid = np.all(np.isfinite(cal.model.cam2world(px)), axis=1).reshape(sig.shape)
    assert np.array_equal(np.isfinite(sig), valid)
    obs = cal.observed[cal.inlier]
    dist = cKDTree(obs).query(px)[0].reshape(sig.shape)
    near = sig[covered & (dist < 20)]
    far = sig[np.isfinite(sig) & (dist > np.percentile(dist[np.isfinite(sig)], 90))]
    assert np.median(far) > 1.2 * np.median(near), (np.median(far), np.median(near))


def test_model_only_report(tmp_path, capsys):
    from calibkit.cli import main
    from calibkit.lens.files import save_model
    from calibkit.synth import default_true_model
    path = save_model(default_true_model(), tmp_path / "truth.json")
    assert main(["report", str(path), "--out", str(tmp_path / "rep")]) == 0
    index = tmp_path / "rep" / "index.html"
    assert f"wrote {index}" in capsys.readouterr().out
    page = _parse(index)
    for sid in ("summary", "parameters", "rho-theta", "fov", "limits", "provenance"):
        assert sid in page.ids
    assert "per-image" not in page.ids and "uncertainty" not in page.ids
    _check_images(index, page)
    assert "names no session" in " ".join(page.text)
    assert main(["report", str(tmp_path / "missing"), "--out", str(tmp_path / "rep2")]) == 2  # bad input
    assert "no such session folder or model file" in capsys.readouterr().err
    assert not (tmp_path / "rep2").exists()


def test_calibkit_version_is_the_one_importlib_metadata_reads():
    """The version read from the dist-info folder's name is the installed distribution's."""
    from importlib.metadata import version
    from calibkit.provenance import calibkit_version
    assert calibkit_version() == version("calibkit")
