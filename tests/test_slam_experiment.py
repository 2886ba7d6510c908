"""The 2017 thesis's simulated experiment: a short seeded Monte Carlo, the measurement-noise
derivation, and the command's JSON."""

import json
import math

import numpy as np
import pytest

from calibkit.cli import main
from calibkit.errors import CalibkitError
from calibkit.slam import experiment


@pytest.fixture(scope="module")
def short_mc():
    # 4 runs: enough for the ANEES bounds [1.10, 5.83] (an average of 4 chi2(3)) to mean something
    cases, settings = experiment.run_experiment(runs=4, filters=("ekf", "ukf"), landmarks=(4,), seed=1,
                                                progress=False)
    return {c["case"]: c for c in cases}, settings


def test_slam_is_far_better_than_odometry_and_consistent(short_mc):
    cases, _ = short_mc
    odo = cases["odometry only"]
    assert odo["position_rmse_m"] > 0.15  # 10-degree steering noise: ~0.5 m RMS over one lap (0.29 m here, 4 runs)
    for name in ("EKF SLAM, 4 landmarks", "UKF SLAM, 4 landmarks"):
        c = cases[name]
        # the corners are known to a few cm (sigma_xy ~ 5-8 cm at 5 m): 10 cm is generous; ~10x below
        # odometry is expected (0.03 m vs 0.29 m here), 5x leaves room for the 4-run sampling spread
        assert c["position_rmse_m"] < 0.1 and c["position_rmse_m"] < 0.2 * odo["position_rmse_m"]
        assert c["anees_inside"], (name, c["anees"], c["anees_bounds"])
        assert c["landmarks_confirmed_mean"] == 4
        assert c["map_rmse_m"] < 0.15


def test_false_ceilmark_rejected_in_every_run(short_mc):
    cases, settings = short_mc
    for c in cases.values():
        if c["filter"] is not None:
            assert c["false_rejected"] == settings["runs"]


def test_measurement_covariance_is_derived_from_pixel_and_height_sigmas():
    mm = experiment.MeasurementModel()
    # the laser stage: sigma_H ~ H^2 / b * sigma_theta, sigma_theta = 0.3 px / f (f = 271.9 px/rad)
    assert mm.sigma_H == pytest.approx(3.0 ** 2 / 0.22 * 0.3 / 271.9, rel=0.1)
    xy = np.array([[0.0, 0.0], [4.0, 3.0], [100.0, 0.0]])
    cov, vis = mm(xy)
    assert list(vis) == [True, True, False]  # 100 m away is 88 deg off the axis: outside 170 deg
    # straight overhead the height does not move the point: only the pixel term, H * 0.3 px / f
    s0 = 3.0 * 0.3 / 271.9
    np.testing.assert_allclose(np.sqrt(np.diag(cov[0])), [s0, s0], rtol=0.02)
    # at 5 m the height term |xy| / H sigma_H dominates along the radius
    radial = np.array([0.8, 0.6])
    assert math.sqrt(radial @ cov[1] @ radial) > 5.0 / 3.0 * mm.sigma_H
    np.testing.assert_allclose(cov[1], cov[1].T)


ARGS = ["slam", "experiment", "--runs", "2", "--filter", "ekf", "--landmarks", "4"]


def test_slam_experiment_command_json(capsys):
    assert main([*ARGS, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["format"] == experiment.FORMAT and doc["settings"]["runs"] == 2
    assert [c["case"] for c in doc["cases"]] == ["odometry only", "EKF SLAM, 4 landmarks"]
    for c in doc["cases"]:
        for k in ("position_rmse_m", "position_std_m", "heading_rmse_deg", "anees", "anees_bounds", "anis",
                  "anis_bounds", "ate_m", "false_rejected"):
            assert k in c
    assert doc["cases"][1]["false_rejected"] == 2


def test_bad_arguments_are_one_line_errors():
    with pytest.raises(CalibkitError, match="runs"):
        experiment.run_experiment(runs=0)
    with pytest.raises(CalibkitError, match="landmarks"):
        experiment.run_experiment(runs=1, landmarks=(5,))


@pytest.mark.slow
def test_experiment_report_pages(tmp_path, capsys):
    out = tmp_path / "rep"
    assert main([*ARGS, "--report", str(out)]) == 0
    assert f"report: {out / 'index.html'}" in capsys.readouterr().out
    page = (out / "index.html").read_text()
    assert "EKF SLAM, 4 landmarks" in page and "odometry" in page
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert "map-det.png" in pngs and any(n.startswith("trajectory-") for n in pngs)
    # a second run replaces its own report; a foreign non-empty folder is refused
    assert main([*ARGS, "--report", str(out)]) == 0
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "keep.txt").write_text("x")
    capsys.readouterr()
    assert main([*ARGS, "--report", str(tmp_path / "other")]) == 2
    assert "calibkit: error:" in capsys.readouterr().err
    assert (tmp_path / "other" / "keep.txt").read_text() == "x"
