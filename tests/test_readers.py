"""Frames from where users keep them: image folders and video files (timestamps or a frame rate);
a truncated video or an unreadable image is a rejected frame, not a failed run."""

import shutil

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from icenav.cli import app
from icenav.io.dataset import Dataset
from icenav.io.odometry import read_camera_odometry

runner = CliRunner()


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """A simulated camera's frames as loose JPEGs, a video, their stamps and the calibration."""
    from conftest import tiny_config
    from icenav.sim.mission import simulate

    d = tmp_path_factory.mktemp("readers")
    ds = Dataset(simulate(tiny_config(distance=2.0, camera_rate=5.0, seed=5), d / "ds"))
    cam = ds.sensors["cam_up"]
    imgs = [cam.read(i) for i in range(len(cam))]
    folder = d / "jpg"
    folder.mkdir()
    for i, im in enumerate(imgs):
        cv2.imwrite(str(folder / f"img_{i:04d}.jpg"), im, [cv2.IMWRITE_JPEG_QUALITY, 95])
    video = d / "dive.avi"
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 5.0, (cam.width, cam.height))
    assert vw.isOpened()
    for im in imgs:
        vw.write(im)
    vw.release()
    stamps = d / "stamps.csv"
    stamps.write_text("t\n" + "".join(f"{t:.9f}\n" for t in cam.stamps))
    return {"ds": ds, "imgs": imgs, "folder": folder, "video": video, "stamps": stamps,
            "calibration": cam.path / "calibration.yaml", "dir": d}


def test_image_folder_with_timestamps(frames, tmp_path):
    out = tmp_path / "ds"
    r = runner.invoke(app, ["import-frames", str(frames["folder"]), "-c", str(frames["calibration"]), "--out", str(out),
                            "--timestamps", str(frames["stamps"])])
    assert r.exit_code == 0, r.output
    s = Dataset(out).sensors["cam_up"]
    assert np.allclose(s.stamps, frames["ds"].sensors["cam_up"].stamps)
    a = s.read(3).astype(int)
    same, other = (np.abs(a - frames["imgs"][k].astype(int)).mean() for k in (3, 1))
    assert same < 5 and same < 0.8 * other, (same, other)  # JPEG of the same noisy frame, not its neighbour
    assert s.T_body_sensor[2, 2] == pytest.approx(frames["ds"].sensors["cam_up"].T_body_sensor[2, 2])


def test_video_with_its_own_rate_runs(frames, tmp_path):
    out = tmp_path / "ds"
    r = runner.invoke(app, ["import-frames", str(frames["video"]), "-c", str(frames["calibration"]), "--out", str(out),
                            "--altitude", "2.5"])
    assert r.exit_code == 0, r.output
    s = Dataset(out).sensors["cam_up"]
    n = len(frames["imgs"])
    assert len(s) == n and s.rate == pytest.approx(5.0)
    assert np.abs(s.read(n - 1).astype(int) - frames["imgs"][n - 1].astype(int)).mean() < 6
    assert np.abs(s.read(2).astype(int) - frames["imgs"][2].astype(int)).mean() < 6  # backwards: reopens
    r = runner.invoke(app, ["run", str(out), "--out", str(tmp_path / "run")])
    assert r.exit_code == 0, r.output
    cam = read_camera_odometry(tmp_path / "run" / "odometry" / "cam_up.csv")
    assert len(cam) == n - 1


def test_truncated_video_rejects_the_missing_frames(frames, tmp_path):
    bad = tmp_path / "cut.avi"
    data = frames["video"].read_bytes()
    bad.write_bytes(data[: len(data) // 2])
    out = tmp_path / "ds"
    r = runner.invoke(app, ["import-frames", str(bad), "-c", str(frames["calibration"]), "--out", str(out),
                            "--rate", "5", "--altitude", "2.5"])
    assert r.exit_code == 0, r.output
    run = tmp_path / "run"
    r = runner.invoke(app, ["run", str(out), "--out", str(run)])
    assert r.exit_code == 0, r.output
    cam = read_camera_odometry(run / "odometry" / "cam_up.csv")
    cut = [m for m in cam if not m.valid and "video ends" in m.reason]
    assert cut, [m.reason for m in cam]
    assert (run / "mapping" / "frames.csv").is_file()


def test_size_mismatch_and_missing_rate_are_one_line(frames, tmp_path):
    small = tmp_path / "small"
    small.mkdir()
    cv2.imwrite(str(small / "a.png"), np.zeros((10, 12, 3), np.uint8))
    r = runner.invoke(app, ["import-frames", str(small), "-c", str(frames["calibration"]), "--out", str(tmp_path / "o"),
                            "--rate", "5"])
    assert r.exit_code == 2 and "12x10" in r.output and "\n" not in r.output.strip()
    r = runner.invoke(app, ["import-frames", str(frames["folder"]), "-c", str(frames["calibration"]), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "--rate" in r.output
