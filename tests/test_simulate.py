"""Missions end to end: determinism, every named scenario, interruption, bad arguments, calibration views."""

import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from conftest import tiny_config
from typer.testing import CliRunner

from icenav.cli import app
from icenav.io.dataset import Dataset
from icenav.sim import scenarios
from icenav.sim.mission import build, simulate

runner = CliRunner()


def _digest(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes(tmp_path, tiny_dataset):
    again = simulate(tiny_config(), tmp_path / "again")
    assert _digest(again) == _digest(tiny_dataset)
    other = simulate(tiny_config(seed=8), tmp_path / "other")
    a, b = _digest(other), _digest(tiny_dataset)
    assert a.keys() == b.keys() and a["cam_up/000000.png"] != b["cam_up/000000.png"]


def test_worker_processes_write_the_same_bytes(tmp_path, tiny_dataset):
    """Frames rendered by two spawned processes, in chunks out of order, make the same dataset."""
    par = simulate(tiny_config(), tmp_path / "par", workers=2)
    assert _digest(par) == _digest(tiny_dataset)


def test_interrupted_parallel_simulation_leaves_nothing(tmp_path):
    out = tmp_path / "cut"

    def stop(done, total):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        simulate(tiny_config(), out, progress=stop, workers=2)
    assert not out.exists() and not list(tmp_path.glob("cut*"))


def test_every_named_scenario_builds():
    names = scenarios.all_names()
    assert len(names) == 75 and set(scenarios.REFERENCE) <= set(names)
    for name in names:
        cfg = scenarios.scenario(name)
        cfg.trajectory.distance = 3.0
        cfg.trajectory.angle_deg = 20.0
        m = build(cfg)
        assert m.times and all(np.all(np.diff(t) > 0) for t in m.times.values())
    # full-length reference settings hold what the dissertation used
    s = scenarios.scenario("surge-all-up")
    assert (s.trajectory.distance, s.trajectory.speed, s.trajectory.altitude, s.cameras[0].rate, s.sonar.rate) == (600, 0.5, 2.5, 10, 2)
    y = scenarios.scenario("yaw-frazil-fwd")
    assert y.sonar.rate == 5 and y.trajectory.yaw_rate_deg == 5 and y.cameras[0].tilt_deg == 0
    assert scenarios.scenario("rectangle-all-up").trajectory.distance == 600
    assert scenarios.scenario("scurve-all-fwd").trajectory.distance == 377



@pytest.mark.parametrize("name", scenarios.all_names())
def test_every_named_scenario_simulates(tmp_path, name):
    """Each of the 75 named scenarios simulates end to end (shortened, small images)."""
    cfg = scenarios.scenario(name)
    cfg.trajectory.distance, cfg.trajectory.angle_deg = 0.6, 3.0
    for c in cfg.cameras:
        c.width, c.height, c.rate = 96, 72, 4.0
    cfg.sonar.n_beams, cfg.sonar.rate = 32, 2.0
    ds = Dataset(simulate(cfg, tmp_path / name))
    assert all(len(s) >= 2 for s in ds.sensors.values()) and ds.has_truth


def test_full_length_all_ice_world_has_24_anomalies_of_every_kind():
    m = build(scenarios.scenario("surge-all-up"))
    kinds = {}
    for a in m.world.anomalies:
        kinds.setdefault(a.kind, set()).add(a.ice_type)
    assert len(m.world.anomalies) >= 24 and len(kinds) == 8
    assert all(len(v) >= 2 for v in kinds.values()), kinds


def test_events_reach_the_images(tmp_path):
    from icenav.config import EventConfig

    cfg = tiny_config(distance=4.0)
    cfg.trajectory.events = [EventConfig(kind="camera-dropout", start=2.0, duration=2.0),
                             EventConfig(kind="sonar-no-returns", start=4.0, duration=3.0)]
    ds = Dataset(simulate(cfg, tmp_path / "ev"))
    cam, fls = ds.sensors["cam_up"], ds.sensors["fls"]
    means = np.array([cam.read(i).mean() for i in range(len(cam))])
    dark = (cam.stamps >= 2.0) & (cam.stamps < 4.0)
    assert means[dark].max() < 5 and means[~dark].min() > 40
    g = fls.geometry
    far = g.ranges > 2.0
    sm = np.array([fls.read(i)[far].mean() for i in range(len(fls))])
    silent = (fls.stamps >= 4.0) & (fls.stamps < 7.0)
    assert sm[silent].max() < 2 and sm[~silent].min() > 3
    header, rows = ds.truth_labels()
    assert sum(int(r[header.index("dropout")]) for r in rows) == int(dark.sum())


def test_interrupted_simulation_leaves_nothing_that_looks_complete(tmp_path):
    out = tmp_path / "cut"

    def stop(done, total):
        if done == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        simulate(tiny_config(), out, progress=stop)
    assert not out.exists() and not list(tmp_path.glob("cut*"))


@pytest.mark.parametrize("args,needle", [
    (["simulate", "orbit-all-up", "--out", "x"], "unknown scenario"),
    (["simulate", "surge-all-up", "--distance", "-5", "--out", "x"], "distance"),
    (["simulate", "surge-all-up", "--event", "meteor:1:2", "--out", "x"], "meteor"),
    (["simulate", "surge-all-up", "--speed", "0", "--out", "x"], "speed"),
    (["simulate", "surge-all-up"], "--out"),
])
def test_bad_arguments_give_one_line_and_status_2(args, needle):
    res = runner.invoke(app, args)
    assert res.exit_code == 2 and needle in res.output and "Traceback" not in res.output
    assert len(res.output.strip().splitlines()) == 1, res.output


def test_unwritable_output_folder(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    res = runner.invoke(app, ["simulate", "surge-all-up", "--distance", "1", "--out", str(blocker / "ds")])
    assert res.exit_code == 2 and str(blocker) in res.output and len(res.output.strip().splitlines()) == 1


def test_existing_output_needs_force(tmp_path, tiny_dataset):
    res = runner.invoke(app, ["simulate", "surge-all-up", "--out", str(tiny_dataset)])
    assert res.exit_code == 2 and "--force" in res.output


def test_cli_list_and_dump_config():
    res = runner.invoke(app, ["simulate", "--list"])
    assert res.exit_code == 0 and "surge-all-up  (reference)" in res.output and "scurve-all-fwd" in res.output
    res = runner.invoke(app, ["simulate", "scurve-all-fwd", "--distance", "40", "--seed", "3", "--dump-config"])
    cfg = yaml.safe_load(res.output)
    assert cfg["trajectory"]["distance"] == 40 and cfg["seed"] == 3 and cfg["cameras"][0]["tilt_deg"] == 0


def test_cli_simulate_info_preview(tmp_path):
    out = tmp_path / "cli"
    res = runner.invoke(app, ["simulate", "surge-frazil-up", "--distance", "1", "--camera-rate", "4", "--out", str(out)])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["preview", str(out)])
    assert res.exit_code == 0 and (out / "preview.png").is_file()
    img = cv2.imread(str(out / "preview.png"))
    assert img is not None and img.shape[0] > 400 and img.std() > 10


def test_calibration_views_recover_the_lens(tmp_path):
    res = runner.invoke(app, ["simulate", "calibration", "--views", "12", "--out", str(tmp_path / "cal")])
    assert res.exit_code == 0, res.output
    truth = yaml.safe_load((tmp_path / "cal" / "truth.yaml").read_text())
    from icenav.core.lens import CameraIntrinsics
    from icenav.sim.calibration import board_corners

    K = CameraIntrinsics.from_dict(truth["intrinsics"])
    obj = board_corners(tuple(truth["pattern"]), truth["square"]).astype(np.float32)
    objs, imgs = [], []
    for v in truth["views"]:
        g = cv2.imread(str(tmp_path / "cal" / v["image"]), cv2.IMREAD_GRAYSCALE)
        found, corners = cv2.findChessboardCorners(g, tuple(truth["pattern"]))
        if not v["board_fully_visible"]:
            assert not found
            continue
        assert found
        corners = cv2.cornerSubPix(g, corners, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4))
        expect = K.project(obj @ np.array(v["R_camera_board"]).T + np.array(v["t_camera_board"]))
        assert np.abs(corners.reshape(-1, 2) - expect).max() < 0.5  # rendered where the lens puts them
        objs.append(obj)
        imgs.append(corners)
    rms, Kest, dist, _, _ = cv2.calibrateCamera(objs, imgs, (K.width, K.height), None, None)
    assert rms < 0.3 and abs(Kest[0, 0] / K.fx - 1) < 0.005 and abs(Kest[1, 1] / K.fy - 1) < 0.005
