"""Vendor sonar readers on the real samples in ../shared/data/real-sonar, and their error messages."""

import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from icenav.cli import app
from icenav.core.errors import FileFormatError
from icenav.core.geometry import se3_inverse
from icenav.io.dataset import Dataset
from icenav.io.odometry import read_sonar_odometry
from icenav.io.sonar_files import read_aris, read_oculus, read_sonar_file
from icenav.pipeline import run_sonar_odometry

# shared/ lies beside the repository (the sessions' and CI's layout)
REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real-sonar"
needs_samples = pytest.mark.skipif(not REAL.is_dir(), reason="real sonar samples not found beside the repository")
runner = CliRunner()


@needs_samples
def test_aris_sample():
    rec = read_aris(REAL / "aris-sample.aris")
    g = rec.geometry
    assert rec.frames.shape == (6, 2000, 48) and rec.frames.dtype == np.uint8
    assert np.all(np.diff(g.ranges) > 0) and 3.2 < g.ranges[0] < 3.4 and 22 < g.ranges[-1] < 24
    assert np.all(np.diff(g.bearings) > 0) and np.isclose(np.degrees(g.bearings[-1]), 6.742)
    assert g.extra["bearing_table"].startswith("Sound Metrics")
    dt = np.diff(rec.stamps)
    assert np.all(np.abs(dt - 0.1527) < 0.005)  # ~6.5 frames/s from the frame times
    # beams are stored right to left: column 0 must now be the port-most beam
    raw0 = np.frombuffer((REAL / "aris-sample.aris").read_bytes(), np.uint8, 48 * 2000, 2048).reshape(2000, 48)
    assert np.array_equal(rec.frames[0][:, 0], raw0[:, -1])


@needs_samples
def test_oculus_sample():
    rec = read_oculus(REAL / "oculus-three-pings-8bit.raw")
    g = rec.geometry
    assert rec.frames.shape == (3, 703, 256) and np.isclose(np.degrees(g.bearings[0]), -30.0)
    assert np.all(np.diff(g.bearings) > 0) and abs(g.ranges[-1] - 2.0) < 0.01
    spacing = np.diff(np.degrees(g.bearings))
    assert spacing.max() - spacing.min() > 0.02  # a real, non-uniform bearing table
    assert rec.meta["ping_ids"] == [415323, 415324, 415325]


@needs_samples
def test_import_and_odometry_on_real_samples(tmp_path):
    for name in ("aris-sample.aris", "oculus-three-pings-8bit.raw"):
        res = runner.invoke(app, ["import-sonar", str(REAL / name), "--out", str(tmp_path / name), "--altitude", "0.01"])
        assert res.exit_code == 0, res.output
        ds = Dataset(tmp_path / name)
        out = run_sonar_odometry(ds, tmp_path / f"run-{name}", max_rate=0)  # every frame, however close
        assert out["valid"] == out["pairs"] == len(next(iter(ds.sensors.values()))) - 1  # near-static: all valid ...
        # ... and near-zero motion of what the sonar sees: the point at the middle of the fan moves
        # < 3 cm per frame (measured 0.5-2.0 cm on the ARIS sample, 0.01-0.03 cm on the Oculus pings).
        # The body's own step is looser: the ARIS fan is narrow, so a sway and a yaw about the fan's
        # middle look alike (1-6 cm of sway with the matching yaw on this sample)
        g = next(iter(ds.sensors.values())).geometry
        mid = np.array([g.position[0] + 0.5 * (g.ranges[0] + g.ranges[-1]), g.position[1], 0.0, 1.0])
        for m in read_sonar_odometry(out["csv"]):
            assert np.linalg.norm((se3_inverse(m.T) @ mid - mid)[:3]) < 0.03
            assert np.linalg.norm(m.T[:3, 3]) < 0.10
    # by default ("auto") frames are paired where the dive's pairs move 0.2 m or turn 0.8 deg, at least
    # every 2 s: a still sonar's 0.8 s (ARIS) or 0.2 s (Oculus) is one frame, and the command says so
    for name, n in (("aris-sample.aris", 6), ("oculus-three-pings-8bit.raw", 3)):
        res = runner.invoke(app, ["odometry", "sonar", str(tmp_path / name), "--out", str(tmp_path / f"default-{name}")])
        assert res.exit_code == 0 and re.search(rf"0 of 0 frame pairs valid \(1 of {n} frames, at most [\d.]+ Hz \(auto\); "
                                                r"--max-rate 0 pairs every frame\)", res.output), res.output
    res = runner.invoke(app, ["odometry", "sonar", str(tmp_path / "aris-sample.aris"), "--out", str(tmp_path / "a"),
                              "--max-rate", "2.5"])
    assert res.exit_code == 0 and "1 of 1 frame pairs valid (2 of 6 frames, at most 2.5 Hz)" in res.output, res.output
    res = runner.invoke(app, ["odometry", "sonar", str(tmp_path / "aris-sample.aris"), "--out", str(tmp_path / "b"),
                              "--max-rate", "fast"])
    assert res.exit_code != 0 and "max_rate" in res.output, res.output


def test_readers_reject_other_files(tmp_path):
    bad = tmp_path / "x.aris"
    bad.write_bytes(b"hello world" * 300)
    with pytest.raises(FileFormatError, match="neither an ARIS"):
        read_sonar_file(bad)
    with pytest.raises(FileFormatError, match="not an ARIS"):
        read_aris(bad)
    with pytest.raises(FileFormatError, match="no Oculus message header"):
        read_oculus(bad)
    res = runner.invoke(app, ["import-sonar", str(bad), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "x.aris" in res.output and len(res.output.strip().splitlines()) == 1


@needs_samples
def test_truncated_oculus_is_reported(tmp_path):
    data = (REAL / "oculus-three-pings-8bit.raw").read_bytes()
    cut = tmp_path / "cut.raw"
    cut.write_bytes(data[: len(data) - 1000])
    with pytest.raises(FileFormatError, match="truncated"):
        read_oculus(cut)
