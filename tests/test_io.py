"""File formats: TUM round trip and strictness, dataset folder validation (one line, exit 2)."""

import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from icenav.cli import app
from icenav.core.errors import DatasetError, FileFormatError
from icenav.core.geometry import euler_zyx_to_matrix, se3
from icenav.core.types import Trajectory
from icenav.io.dataset import Dataset
from icenav.io.tum import format_tum, read_tum, write_tum

runner = CliRunner()


def _traj(n=20):
    rng = np.random.default_rng(1)
    stamps = 1_700_000_000.0 + np.cumsum(rng.uniform(0.05, 0.15, n))
    poses = [se3(euler_zyx_to_matrix(*rng.uniform(-1, 1, 3)), rng.uniform(-50, 50, 3)) for _ in range(n)]
    return Trajectory(stamps, poses)


def test_tum_round_trip_and_format(tmp_path):
    tr = _traj()
    p = tmp_path / "a.tum"
    write_tum(p, tr)
    for line in p.read_text().splitlines():
        fields = line.split(" ")
        assert len(fields) == 8 and line == line.strip() and "  " not in line
        assert len(fields[0].split(".")[1]) == 9  # 9 decimals on stamps (ns), even at epoch scale
    back = read_tum(p)
    assert np.allclose(back.stamps, tr.stamps, atol=1e-9, rtol=0)
    assert np.allclose(back.poses, tr.poses, atol=1e-8)
    assert format_tum(read_tum(p)) == format_tum(back)


@pytest.mark.parametrize("content,problem", [
    ("0 1 2 3 0 0 0 1\n0.5 1 2 3 0 0 0\n", "line 2: expected 8"),
    ("0 1 2 3 0 0 0 1\n0.5  1 2 3 0 0 0 1\n", "line 2: expected 8"),
    ("0 1 2 3 0 0 0 1\n0.5 1 2 nan 0 0 0 1\n", "NaN"),
    ("0 1 2 3 0 0 0 1\n0 1 2 3 0 0 0 1\n", "not increasing"),
    ("0 1 2 3 0 0 0 2\n", "unit length"),
    ("", "no poses"),
])
def test_tum_strict_reading(tmp_path, content, problem):
    p = tmp_path / "bad.tum"
    p.write_text(content)
    with pytest.raises(FileFormatError, match=problem) as e:
        read_tum(p)
    assert str(p) in str(e.value)


def test_dataset_opens_and_info(tiny_dataset):
    ds = Dataset(tiny_dataset)
    assert set(ds.sensors) == {"cam_up", "fls"} and ds.has_truth
    s = ds.summary()
    cam = next(x for x in s["sensors"] if x["id"] == "cam_up")
    assert cam["frames"] == len(ds.sensors["cam_up"]) and abs(cam["rate_hz"] - 5.0) < 0.1
    assert s["nav"]["depth"]["samples"] > 0 and s["truth"]["poses"] >= cam["frames"]
    res = runner.invoke(app, ["info", str(tiny_dataset)])
    assert res.exit_code == 0 and "cam_up" in res.output and "fls" in res.output and "truth" in res.output
    img = ds.sensors["fls"].read(0)
    assert img.shape == (ds.sensors["fls"].geometry.n_bins, 64) and img.dtype == np.uint8


def _set_stamp(p: Path, line: int, value: str) -> None:
    lines = p.read_text().splitlines()
    lines[line] = lines[line].split(",")[0] + "," + value
    p.write_text("\n".join(lines) + "\n")


def _broken(tmp_path, tiny_dataset, how):
    d = tmp_path / "broken"
    shutil.copytree(tiny_dataset, d)
    if how == "missing-file":
        (d / "fls" / "000001.png").unlink()
        return d, "000001.png"
    if how == "wrong-size":
        import cv2

        cv2.imwrite(str(d / "cam_up" / "000002.png"), np.zeros((10, 10, 3), np.uint8))
        return d, "000002.png"
    if how == "bad-yaml":
        (d / "cam_up" / "calibration.yaml").write_text("width: [640\nheight: 480\n")
        return d, "calibration.yaml"
    if how == "not-increasing":
        _set_stamp(d / "fls" / "timestamps.csv", 3, "0.0")
        return d, "timestamps.csv"
    if how == "nan":
        _set_stamp(d / "cam_up" / "timestamps.csv", 2, "nan")
        return d, "timestamps.csv"
    if how == "no-dataset-yaml":
        (d / "dataset.yaml").unlink()
        return d, "dataset.yaml"
    raise AssertionError(how)


@pytest.mark.parametrize("how", ["missing-file", "wrong-size", "bad-yaml", "not-increasing", "nan", "no-dataset-yaml"])
def test_malformed_dataset_gives_one_line_and_status_2(tmp_path, tiny_dataset, how):
    d, name = _broken(tmp_path, tiny_dataset, how)
    with pytest.raises(DatasetError):
        Dataset(d)
    res = runner.invoke(app, ["info", str(d)])
    assert res.exit_code == 2
    err = res.output.strip().splitlines()
    assert len(err) == 1 and name in err[0] and "Traceback" not in res.output, res.output


def test_nav_and_truth_files(tiny_dataset):
    ds = Dataset(tiny_dataset)
    alt = ds.nav("altitude")
    assert np.all((alt["altitude"] > 1.9) & (alt["altitude"] < 2.7))  # 2.5 m below the datum, less relief (a deformation)
    header, rows = ds.truth_labels()
    assert header[:4] == ["camera", "index", "t", "ice_type"] and len(rows) == len(ds.sensors["cam_up"])
    an = ds.truth_anomalies()
    assert an["type"] == "FeatureCollection" and all(f["geometry"]["type"] in ("Polygon", "MultiPolygon") for f in an["features"])
    world = ds.truth_world()
    assert world["ice"] == "all" and len(world["anomalies"]) == len(an["features"])
    truth = ds.truth_poses()
    cam_t = ds.sensors["cam_up"].stamps
    assert np.all(np.isin(np.round(cam_t, 9), np.round(truth.stamps, 9)))  # a truth pose at every frame
