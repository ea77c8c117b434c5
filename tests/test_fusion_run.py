"""`icenav fuse` on a run folder: the files it writes, read back strictly, and its errors."""

import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from icenav.cli import app
from icenav.io.odometry import read_camera_odometry, read_sonar_odometry
from icenav.io.tables import read_csv
from icenav.io.tum import read_tum
from icenav.pipeline import FUSION_NODE_COLUMNS, run_camera_odometry, run_sonar_odometry

runner = CliRunner()


@pytest.fixture(scope="module")
def odometry_run(tiny_dataset, tmp_path_factory):
    run = tmp_path_factory.mktemp("run") / "r"
    son = run_sonar_odometry(tiny_dataset, run, "lk-rigid")
    cam = run_camera_odometry(tiny_dataset, run, None, "auto")
    return run, son, cam


def test_odometry_tables_read_back_as_written(odometry_run):
    run, son, cam = odometry_run
    s = read_sonar_odometry(run / "odometry" / "fls.csv")
    c = read_camera_odometry(run / "odometry" / "cam_up.csv")
    assert len(s) == son["pairs"] and len(c) == cam["pairs"]
    assert sum(m.valid for m in s) == son["valid"] and sum(m.valid for m in c) == cam["valid"]
    for m in s:
        assert list(m.axes) == [True, True, False, False, False, True]


@pytest.mark.parametrize("smoother", ["batch", "isam2", "fixed-lag"])
def test_fuse_cli_writes_trajectory_and_node_table(odometry_run, smoother):
    run, son, cam = odometry_run
    r = runner.invoke(app, ["fuse", str(run), "--smoother", smoother, "--lag", "1"])
    assert r.exit_code == 0, r.output
    assert "nodes" in r.output and "against truth" in r.output and "camera against the sonar (fitted)" in r.output
    traj = read_tum(run / "trajectories" / "fused.tum")  # strict: 8 fields, single spaces
    header, rows = read_csv(run / "fusion" / "nodes.csv")
    assert header == FUSION_NODE_COLUMNS and len(rows) == len(traj) >= cam["pairs"]
    sd = np.array([[float(v) for v in row[7:13]] for row in rows])
    assert np.all(sd > 0) and np.all(np.isfinite(sd))
    assert not list((run / "fusion").glob("*.partial")) and not list((run / "trajectories").glob("*.partial"))
    assert (run / "fusion" / "config.yaml").exists() and (run / "fusion" / "summary.yaml").exists()


def test_fuse_errors_are_one_line(tmp_path, odometry_run):
    r = runner.invoke(app, ["fuse", str(tmp_path)])
    assert r.exit_code == 2 and "no odometry/" in r.output and "Traceback" not in r.output
    run, _, _ = odometry_run
    bad = tmp_path / "bad"
    shutil.copytree(run / "odometry", bad / "odometry")
    p = bad / "odometry" / "fls.csv"
    lines = p.read_text().splitlines()
    lines[3] = lines[3].replace(",", ";", 2)
    p.write_text("\n".join(lines) + "\n")
    r = runner.invoke(app, ["fuse", str(bad)])
    assert r.exit_code == 2 and "fls.csv" in r.output and "row 4" in r.output
    r = runner.invoke(app, ["fuse", str(run), "--noise", "guess"])
    assert r.exit_code == 2 and "noise" in r.output


def test_camera_table_without_covariance_column_still_reads(tmp_path, odometry_run):
    run, _, cam = odometry_run
    src = (run / "odometry" / "cam_up.csv").read_text().splitlines()
    old = [",".join(line.split(",")[:13]) for line in src]  # the columns before covariance existed
    p = tmp_path / "cam_up.csv"
    p.write_text("\n".join(old) + "\n")
    ms = read_camera_odometry(p)
    assert len(ms) == cam["pairs"] and all(m.covariance is None for m in ms)
    new = read_camera_odometry(run / "odometry" / "cam_up.csv")
    assert any(m.covariance is not None for m in new if m.valid and m.extra["model"] == "homography")
