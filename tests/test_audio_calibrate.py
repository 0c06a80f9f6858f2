"""``soundseek calibrate`` (issue 27): the front end's DoA error against the true bearing grows
with distance at a fixed noise floor, and the k_θ it writes is 1/mean(ε²) of its inliers."""

import json
import math

import pytest

from soundseek.app import calibrate, cli
from soundseek.core.params import Physics, Scenario, Sensing


def test_the_error_grows_with_distance_and_k_theta_follows():
    s = Scenario(physics=Physics(control_period_ms=64), sensing=Sensing(mode="audio", snr_db=20.0))
    doc = calibrate.calibrate(s, [2.0, 40.0], [20.0], frames=12, outlier_deg=15.0)
    near, far = doc["cells"]
    assert near["rms_deg"] < 2.0 < far["rms_deg"]
    assert near["k_theta"] > far["k_theta"]
    assert near["k_theta"] == pytest.approx(1.0 / near["mse_rad2"])
    assert 0.0 <= far["outlier_rate"] <= 1.0 and near["outlier_rate"] == 0.0
    # the pooled k_θ weighs every inlier of the scenario's SNR once
    n = near["inliers"] + far["inliers"]
    pooled = (near["mse_rad2"] * near["inliers"] + far["mse_rad2"] * far["inliers"]) / n
    assert doc["k_theta"] == pytest.approx(1.0 / pooled)
    assert doc["outlier_rate"] == pytest.approx(1.0 - n / 24.0)


def test_the_command_writes_the_calibration_and_its_curve(tmp_path, capsys):
    out = tmp_path / "cal"
    argv = ["calibrate", "--out", str(out), "--distances", "3", "--snrs", "40", "--frames", "4"]
    assert cli.main(argv) == 0
    doc = json.loads((out / "calibration.json").read_text())
    assert doc["front_end"]["doa"] == "srp-fast" and len(doc["cells"]) == 1
    assert math.isfinite(doc["k_theta"]) and doc["k_theta"] > 100.0
    assert (out / "calibration.png").stat().st_size > 0
    assert f"--k-theta {doc['k_theta']:.0f}" in capsys.readouterr().out


def test_k_theta_is_said_at_the_snrs_it_pools(tmp_path, capsys):
    """Measured at the scenario's SNR (40 dB by default), k_θ pools those cells; measured only at
    others, it pools them all and says which."""
    for snrs, said in (("40,60", "at 40 dB"), ("20", "at 20 dB"), ("20,60", "at 20, 60 dB")):
        out = tmp_path / snrs
        argv = ["calibrate", "--out", str(out), "--distances", "3", "--snrs", snrs, "--frames", "3"]
        assert cli.main(argv) == 0
        doc = json.loads((out / "calibration.json").read_text())
        assert calibrate.snr_text(doc) == said[3:]
        assert said in capsys.readouterr().out


def test_bad_calibration_input_is_one_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="sensing.snr_db must be a number in"):
        cli.main(["calibrate", "--out", str(tmp_path), "--snrs", "20,400", "--frames", "3"])
    with pytest.raises(SystemExit, match="not a list of numbers"):
        cli.main(["calibrate", "--out", str(tmp_path), "--distances", "far"])
