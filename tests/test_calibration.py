"""icenav calibrate on the simulator's chessboard renders: the lens it was rendered with comes back."""

import shutil

import pytest
import yaml
from typer.testing import CliRunner

from icenav.cli import app
from icenav.core.lens import CameraIntrinsics

runner = CliRunner()


@pytest.mark.parametrize("lens,views", [("radtan", 12), ("fisheye", 12)])
def test_calibrate_recovers_simulated_intrinsics(tmp_path, lens, views):
    cal = tmp_path / "cal"
    assert runner.invoke(app, ["simulate", "calibration", "--views", str(views), "--lens", lens, "--out", str(cal)]).exit_code == 0
    res = runner.invoke(app, ["calibrate", str(cal), "--pattern", "9x6", "--square", "0.025", "--model", lens,
                              "--out", str(tmp_path / "calibration.yaml")])
    assert res.exit_code == 0, res.output
    truth = CameraIntrinsics.from_dict(yaml.safe_load((cal / "truth.yaml").read_text())["intrinsics"])
    got = yaml.safe_load((tmp_path / "calibration.yaml").read_text())
    est = CameraIntrinsics.from_dict(got)
    assert abs(est.fx / truth.fx - 1) < 0.005 and abs(est.fy / truth.fy - 1) < 0.005  # focal within 0.5 %
    assert abs(est.cx - truth.cx) < 2 and abs(est.cy - truth.cy) < 2 and est.model == lens
    assert got["mean_reprojection_error_px"] < 0.3 and (tmp_path / "calibration.png").is_file()
    views = {v["image"]: v for v in got["views"]}
    flags = {v["image"]: v["board_fully_visible"] for v in yaml.safe_load((cal / "truth.yaml").read_text())["views"]}
    for name, full in flags.items():
        if not full and "board not found" in views[name].get("reason", ""):
            assert not views[name]["used"]
    # the written file is a calibration.yaml the dataset reader accepts
    CameraIntrinsics.from_dict(got)


def test_too_few_views_is_one_line_status_2(tmp_path):
    cal = tmp_path / "cal"
    runner.invoke(app, ["simulate", "calibration", "--views", "4", "--out", str(cal)])
    few = tmp_path / "few"
    few.mkdir()
    for p in sorted(cal.glob("*.png"))[:2]:
        shutil.copy(p, few / p.name)
    res = runner.invoke(app, ["calibrate", str(few), "--out", str(tmp_path / "c.yaml")])
    assert res.exit_code == 2 and "at least 3" in res.output and len(res.output.strip().splitlines()) == 1
    res = runner.invoke(app, ["calibrate", str(few), "--pattern", "nine", "--out", str(tmp_path / "c.yaml")])
    assert res.exit_code == 2 and "--pattern" in res.output
