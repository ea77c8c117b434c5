"""`icenav run`: one pass gives what the separate commands give; a killed run resumed writes the same
files as an uninterrupted one; bad frames and bad config are one clear line."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from conftest import tiny_config
from icenav.cli import app
from icenav.config import RunConfig, load_yaml_config, parse_assignments
from icenav.core.errors import ConfigError
from icenav.io.dataset import Dataset
from icenav.io.odometry import read_camera_odometry, read_sonar_odometry
from icenav.io.tables import read_csv
from icenav.io.tum import read_tum
from icenav.sonar.odometry.base import frames_at_most
from icenav.streaming import merged_events, reason_kind

runner = CliRunner()


@pytest.fixture(scope="module")
def dive(tmp_path_factory):
    """6 s of surge with a 160x120 up-looking camera at 5 Hz and a 64-beam sonar at 5 Hz."""
    from icenav.sim.mission import simulate

    cfg = tiny_config(distance=3.0, camera_rate=5.0, sonar_rate=5.0, seed=11)
    cfg.world.min_anomalies = 2
    return simulate(cfg, tmp_path_factory.mktemp("runds") / "ds")


@pytest.fixture(scope="module")
def ran(dive, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "run"
    cfgf = out.parent / "run.yaml"
    cfgf.write_text("checkpoint_every: 1.0\n")
    r = runner.invoke(app, ["run", str(dive), "--out", str(out), "--config", str(cfgf)])
    assert r.exit_code == 0, r.output
    assert "camera against the sonar: heading drift" in r.output
    return out


def _files(run: Path) -> dict[str, bytes]:
    return {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*"))
            if p.is_file() and p.name not in ("run.yaml", "config.yaml") and "thumbnails" not in p.parts
            and p.suffix != ".png"}


def test_run_writes_the_run_folder(ran):
    for name in ("config.yaml", "run.yaml", "odometry/fls.csv", "odometry/cam_up.csv", "trajectories/fls.tum",
                 "trajectories/fused.tum", "fusion/nodes.csv", "mapping/frames.csv", "mapping/anomalies.geojson"):
        assert (ran / name).is_file(), name
    assert not list(ran.rglob("*.partial")) and not (ran / "checkpoint.pkl").exists()
    summary = yaml.safe_load((ran / "run.yaml").read_text())
    assert summary["state"] == "finished" and summary["frames"] > 40
    # every parameter each odometry estimator ran with, the automatic ones resolved
    est = summary["estimators"]
    assert set(est) == {"fls", "cam_up"} and est["cam_up"]["rotation_model"] in ("on", "off") and "prep" in est["fls"]
    # the camera's biases fitted against the sonar: a short dive, so they stay near their priors' zero
    assert abs(summary["camera_heading_drift_mdeg_per_m"]) < 100 and abs(summary["camera_step_scale"] - 1) < 0.1
    # CPU time per thread: each stream's work on its own thread (parallel by default), the rest OpenCV's and BLAS's pools
    cpu = summary["thread_cpu_s"]
    assert {"main", "sonar", "camera", "camera read", "OpenCV / BLAS threads"} <= set(cpu), cpu
    assert cpu["sonar"] > 0 and cpu["camera"] > 0 and min(cpu.values()) > -0.05, cpu
    assert RunConfig(**yaml.safe_load((ran / "config.yaml").read_text())).checkpoint_every == 1.0


def test_one_pass_equals_the_separate_commands(ran, dive, tmp_path):
    """The same per-pair estimates as `icenav odometry`, and the fused trajectory `icenav fuse` gives on
    those tables with the same (fixed-lag) settings: the streaming loop adds nothing and loses nothing."""
    sep = tmp_path / "sep"
    for args in (["odometry", "sonar", str(dive), "--out", str(sep)],
                 ["odometry", "camera", str(dive), "--out", str(sep), "--camera", "cam_up", "--method", RunConfig().camera.method],
                 ["fuse", str(sep), "--dataset", str(dive), "--smoother", "fixed-lag"]):
        r = runner.invoke(app, args)
        assert r.exit_code == 0, r.output
    for name in ("fls.csv", "cam_up.csv"):
        assert (ran / "odometry" / name).read_text() == (sep / "odometry" / name).read_text(), name
    a, b = read_tum(ran / "trajectories" / "fused.tum"), read_tum(sep / "trajectories" / "fused.tum")
    assert np.array_equal(a.stamps, b.stamps)
    assert np.abs(a.poses - b.poses).max() < 1e-9
    # the mapping of the same frames along the same fused trajectory
    every = str(yaml.safe_load((ran / "run.yaml").read_text())["mapping"]["every"])
    r = runner.invoke(app, ["map", str(sep), "--dataset", str(dive), "--trajectory", "fused", "--every", every])
    assert r.exit_code == 0, r.output
    ha, ra = read_csv(ran / "mapping" / "frames.csv")
    hb, rb = read_csv(sep / "mapping" / "frames.csv")
    assert ha == hb and len(ra) == len(rb)
    pos = [ha.index("x"), ha.index("y")]
    for x, y in zip(ra, rb):
        assert [v for k, v in enumerate(x) if k not in pos] == [v for k, v in enumerate(y) if k not in pos]
        assert all(x[k] == y[k] or abs(float(x[k]) - float(y[k])) < 2e-4 for k in pos)  # TUM-rounded poses


def test_camera_odometry_command_takes_the_run_configs_camera_options(dive, tmp_path):
    out = tmp_path / "f2f"
    r = runner.invoke(app, ["odometry", "camera", str(dive), "--out", str(out), "--camera", "cam_up",
                            "--method", "homography", "--keyframe-max", "0"])
    assert r.exit_code == 0, r.output
    assert yaml.safe_load((out / "odometry" / "cam_up.config.yaml").read_text())["keyframe_max"] == 0
    r = runner.invoke(app, ["odometry", "camera", str(dive), "--out", str(tmp_path / "bad"), "--image-scale", "2"])
    assert r.exit_code != 0 and "image_scale" in r.output and len(r.output.strip().splitlines()) == 1, r.output
    # what is not given is the run config's default (the method and every parameter), as icenav run does
    r = runner.invoke(app, ["odometry", "camera", str(dive), "--out", str(tmp_path / "plain"), "--camera", "cam_up"])
    assert r.exit_code == 0, r.output
    saved = yaml.safe_load((tmp_path / "plain" / "odometry" / "cam_up.config.yaml").read_text())
    c = RunConfig().camera
    assert saved["method"] == c.method and saved["parameters"]["keyframe_max"] == c.keyframe_max
    assert {k: saved[k] for k in ("image_scale", "refine", "faint")} == {"image_scale": c.image_scale, "refine": c.refine, "faint": c.faint}


def test_map_every_changes_nothing_else(ran, dive, tmp_path):
    """The default (auto: about 2.5 mapped frames a second) maps every 2nd frame of the 5 Hz camera;
    map_every 1 maps them all; odometry and fusion are the same either way."""
    assert yaml.safe_load((ran / "run.yaml").read_text())["mapping"]["every"] == 2
    cfgf = tmp_path / "run.yaml"
    cfgf.write_text("checkpoint_every: 1.0\nmap_every: 1\n")
    out = tmp_path / "every1"
    r = runner.invoke(app, ["run", str(dive), "--out", str(out), "--config", str(cfgf)])
    assert r.exit_code == 0, r.output
    for name in ("odometry/fls.csv", "odometry/cam_up.csv", "trajectories/fused.tum"):
        assert (out / name).read_bytes() == (ran / name).read_bytes(), name
    h, rows = read_csv(out / "mapping" / "frames.csv")
    _, auto_rows = read_csv(ran / "mapping" / "frames.csv")
    n = len(read_camera_odometry(ran / "odometry" / "cam_up.csv")) + 1
    assert [int(r[h.index("index")]) for r in rows] == list(range(n))
    assert [int(r[h.index("index")]) for r in auto_rows] == list(range(0, n, 2))
    assert RunConfig(map_every="auto").map_every_frames(10.0) == 4 and RunConfig(map_every=3).map_every_frames(10.0) == 3
    assert RunConfig(map_rate=20.0).map_every_frames(10.0) == 1
    bad = tmp_path / "bad.yaml"
    bad.write_text("map_every: 0\n")
    with pytest.raises(ConfigError, match="map_every"):
        load_yaml_config(bad, RunConfig)


def test_serial_run_equals_the_threaded_one(ran, dive, tmp_path):
    """parallel (the default: stream threads, camera frames read and prepared ahead on their own
    thread) and serial write the same odometry, fusion and mapping."""
    cfgf = tmp_path / "run.yaml"
    cfgf.write_text("checkpoint_every: 1.0\nparallel: false\n")
    out = tmp_path / "serial"
    r = runner.invoke(app, ["run", str(dive), "--out", str(out), "--config", str(cfgf)])
    assert r.exit_code == 0, r.output
    for name in ("odometry/fls.csv", "odometry/cam_up.csv", "trajectories/fused.tum", "fusion/nodes.csv",
                 "mapping/frames.csv"):
        assert (out / name).read_bytes() == (ran / name).read_bytes(), name


def test_mapping_rows_carry_fused_positions(ran):
    header, rows = read_csv(ran / "mapping" / "frames.csv")
    xs = np.array([float(r[header.index("x")]) for r in rows])
    assert np.isfinite(xs).mean() > 0.9  # the first frames precede the first fused node
    fused = read_tum(ran / "trajectories" / "fused.tum")
    assert abs(np.nanmax(xs) - fused.positions[:, 0].max()) < 0.2


def test_killed_run_resumes_to_the_same_files(ran, dive, tmp_path):
    out = tmp_path / "killed"
    cfgf = tmp_path / "run.yaml"
    cfgf.write_text("checkpoint_every: 1.0\n")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    p = subprocess.Popen([sys.executable, "-m", "icenav.cli", "run", str(dive), "--out", str(out), "--config", str(cfgf)],
                         env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ck = out / "checkpoint.pkl"
    t0 = time.time()
    while time.time() - t0 < 120 and p.poll() is None:
        if ck.is_file() and ck.stat().st_mtime > t0 and _checkpoints_seen(out) >= 2:
            break
        time.sleep(0.05)
    assert p.poll() is None, "the run ended before it could be killed"
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert ck.is_file() and (out / "odometry" / "fls.csv.partial").is_file()
    done = sum(1 for _ in (out / "odometry" / "fls.csv.partial").open()) - 1
    total = len(read_sonar_odometry(ran / "odometry" / "fls.csv"))
    assert 0 < done < total, (done, total)  # killed part way, not before or after
    r = runner.invoke(app, ["run", "--resume", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert _files(out) == _files(ran)


@pytest.mark.parametrize("stop_after", [1, 2, 3])
def test_resume_after_any_checkpoint_gives_the_same_files(ran, dive, tmp_path, stop_after):
    """The kill test above stops wherever the signal lands; this one stops right after the first, second
    and third checkpoint.  Resuming after the first once differed (the camera's keyframe state was
    rebuilt one pair short)."""
    from icenav.streaming import run_dive

    out = tmp_path / "stopped"
    _checkpointed(dive, out, stop_after)
    run_dive(None, out, resume=True)
    assert _files(out) == _files(ran)


def _checkpointed(dive, out, checkpoints: int = 1) -> None:
    """A run of ``dive`` into ``out`` stopped right after its ``checkpoints``-th checkpoint."""
    from icenav.streaming import DiveRun

    cfg = RunConfig(checkpoint_every=1.0)
    run = DiveRun(dive, out, cfg)
    seen = 0
    while seen < checkpoints:
        t, _ = run.step()
        if t >= run.next_checkpoint:
            run.checkpoint()
            run.next_checkpoint = t + cfg.checkpoint_every
            seen += 1
    for w in run.workers.values():
        w.stop()


def _resume_fails_in_one_line(out, part, *words):
    before = part.read_bytes()
    r = runner.invoke(app, ["run", "--resume", "--out", str(out)])
    assert r.exit_code == 2
    line = r.output.strip()
    assert "\n" not in line and part.name in line and all(w in line for w in words), line
    assert part.read_bytes() == before  # nothing already written is touched


def test_resume_of_a_table_with_another_versions_columns_is_one_line(dive, tmp_path, monkeypatch):
    """A run checkpointed by a version whose camera table had fewer columns (before ice_roll and
    ice_pitch) must not go on appending this version's rows under the old header."""
    from icenav import streaming

    out = tmp_path / "old"
    old = [c for c in streaming.CAMERA_COLUMNS if c not in ("ice_roll", "ice_pitch")]
    with monkeypatch.context() as m:
        m.setitem(streaming._COLUMNS, 1, old)
        _checkpointed(dive, out)
    part = next((out / "odometry").glob("cam_*.csv.partial"))
    assert part.read_text().splitlines()[0] == ",".join(old)
    _resume_fails_in_one_line(out, part, "another icenav version", "without --resume")


def test_resume_of_a_table_shorter_than_its_checkpoint_is_one_line(dive, tmp_path):
    """A result file cut short after the checkpoint (a full disk, a careless copy) would have been
    padded with zero bytes up to the checkpoint's offset; it is an error naming the file."""
    out = tmp_path / "cut"
    _checkpointed(dive, out)
    part = out / "odometry" / "fls.csv.partial"
    part.write_bytes(part.read_bytes()[:-10])
    _resume_fails_in_one_line(out, part, "the checkpoint says", "without --resume")


def test_camera_chunks_starting_anywhere_equal_the_stream(ran, dive):
    """odometry_rows (a chunk of a long dive on a Dask worker) from every start frame repeats the
    one-pass table row for row."""
    from icenav.streaming import odometry_rows

    whole = read_csv(ran / "odometry" / "cam_up.csv")[1]
    for first in range(1, min(len(whole), 14)):
        rows = odometry_rows(dive, RunConfig(), 1, "cam_up", first, first + 1)
        assert rows == [whole[first - 1]], first


def _checkpoints_seen(out: Path) -> int:
    """How far the run got: rows of the sonar table on disk, as a proxy for checkpoints passed."""
    p = out / "odometry" / "fls.csv.partial"
    return sum(1 for _ in p.open()) // 5 if p.is_file() else 0


def test_corrupt_frame_is_a_rejected_row(dive, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(dive, ds)
    (ds / "cam_up" / "000008.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    out = tmp_path / "run"
    r = runner.invoke(app, ["run", str(ds), "--out", str(out)])
    assert r.exit_code == 0, r.output
    cam = read_camera_odometry(out / "odometry" / "cam_up.csv")
    bad = [m for m in cam if not m.valid and m.reason.startswith("frame 8:")]
    assert len(bad) == 2  # the pairs 7-8 and 8-9
    header, rows = read_csv(out / "mapping" / "frames.csv")
    row8 = [r for r in rows if r[0] == "8"][0]  # a mapped frame (every 2nd at 5 Hz)
    assert row8[header.index("valid")] == "0" and row8[header.index("reason")]
    paired = yaml.safe_load((out / "run.yaml").read_text())["sonar_frames"]  # "auto": every 2nd frame at 5 Hz, 0.5 m/s
    taken = frames_at_most(Dataset(ds, check_images=False).sensors["fls"].stamps, paired["max_rate"])
    assert len(read_sonar_odometry(out / "odometry" / "fls.csv")) == len(taken) - 1 == paired["taken"] - 1 > 10
    assert 2 * paired["taken"] - 2 <= paired["of"] <= 2 * paired["taken"]


def test_a_dive_without_an_altimeter_runs_on_the_sonars_altitude(ran, dive, tmp_path):
    """nav/altitude.csv removed: `icenav run` takes the altitude from the sonar's near edge (run.yaml says
    so; the run with the altimeter says nav/altitude.csv), both streams estimate, the fused track stays
    within 2 % of the dive's length of the altimeter run's, the run keeps the altitude it used
    (altitude.csv), which the report draws, and a run stopped and resumed gives the same files."""
    ds = tmp_path / "ds"
    shutil.copytree(dive, ds)
    (ds / "nav" / "altitude.csv").unlink()
    out = tmp_path / "run"
    r = runner.invoke(app, ["run", str(ds), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert yaml.safe_load((ran / "run.yaml").read_text())["altitude"] == "nav/altitude.csv"
    assert yaml.safe_load((out / "run.yaml").read_text())["altitude"].startswith("sonar fls near edge")
    assert sum(m.valid for m in read_camera_odometry(out / "odometry" / "cam_up.csv")) > 10
    assert sum(m.valid for m in read_sonar_odometry(out / "odometry" / "fls.csv")) > 10  # of 14 (every 2nd frame at 5 Hz)
    a, b = read_tum(ran / "trajectories" / "fused.tum"), read_tum(out / "trajectories" / "fused.tum")
    gap = np.linalg.norm(a.poses[-1][:2, 3] - b.poses[-1][:2, 3])
    assert gap < 0.02 * 3.0, gap
    header, rows = read_csv(out / "altitude.csv")  # the altitude used, frame by frame, for the report
    assert header == ["t", "altitude", "source"] and len(rows) > 20 and rows[0][2].startswith("sonar")
    assert all(2.3 < float(r[1]) < 2.7 for r in rows)
    from icenav.report_run import write_report

    html = write_report(out).read_text()
    assert '<section id="altitude">' in html and "sonar fls near edge" in html

    from icenav.streaming import run_dive

    whole, stopped = tmp_path / "whole", tmp_path / "stopped"
    run_dive(ds, whole, RunConfig(checkpoint_every=1.0))
    _checkpointed(ds, stopped, 2)
    from icenav import pipeline

    pipeline._SONAR_ALTITUDES.clear()  # a resume is a new process: the sonar's altitude is read again
    said = []
    run_dive(None, stopped, resume=True, progress=lambda done, total, status="": said.append(status))
    assert _files(stopped) == _files(whole)
    assert "altitude from the sonar's near edge" in said  # the resumed run's altitude pass is on the bar


def test_config_typo_is_one_line(dive, tmp_path):
    cfgf = tmp_path / "bad.yaml"
    cfgf.write_text("fusion:\n  smoothr: batch\n")
    r = runner.invoke(app, ["run", str(dive), "--out", str(tmp_path / "run"), "--config", str(cfgf)])
    assert r.exit_code == 2
    line = r.output.strip()
    assert "\n" not in line and str(cfgf) in line and "fusion.smoothr" in line


def test_resume_without_checkpoint_is_one_line(tmp_path):
    r = runner.invoke(app, ["run", "--resume", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "nothing to resume" in r.output


def test_config_dump_round_trips():
    r = runner.invoke(app, ["config", "dump"])
    assert r.exit_code == 0
    assert RunConfig(**yaml.safe_load(r.output)) == RunConfig()


def test_parameter_assignments_read_yaml_values():
    got = parse_assignments(["range_blur_sigma=1.3", "noise_model=plane", "pixel_sigma=[1, 2]", "adaptive=false"])
    assert got == {"range_blur_sigma": 1.3, "noise_model": "plane", "pixel_sigma": [1, 2], "adaptive": False}
    for bad in ("range_blur_sigma", "=3", "x=[1,"):
        with pytest.raises(ConfigError, match="--param"):
            parse_assignments([bad])


def test_merged_events_put_sonar_first_on_a_tie():
    ev = merged_events([0.0, 0.5, 1.0], [0.25, 0.5])
    assert [(t, k) for t, k, _ in ev] == [(0.0, 0), (0.25, 1), (0.5, 0), (0.5, 1), (1.0, 0)]


def test_reason_kind_drops_numbers():
    assert reason_kind("too few tracks (12 of 80)") == "too few tracks"
    assert reason_kind("frame 7: not a PNG") == "frame 7: not a PNG"


def _evo_cli_rmse(tool: str, args: list[str], tmp_path: Path) -> float:
    """RMSE from evo's own command-line tool, read from its saved result (full precision)."""
    from evo.tools import file_interface

    zip_ = tmp_path / f"{tool}-{len(list(tmp_path.glob('*.zip')))}.zip"
    exe = Path(sys.executable).parent / tool
    r = subprocess.run([str(exe), *args, "--save_results", str(zip_), "--no_warnings"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return float(file_interface.load_res_file(str(zip_)).stats["rmse"])


def test_evaluate_matches_evo_command_line(ran, dive, tmp_path):
    r = runner.invoke(app, ["evaluate", str(ran), "--truth", str(dive)])
    assert r.exit_code == 0, r.output
    import json

    m = json.loads((ran / "metrics.json").read_text())
    assert set(m["trajectories"]) >= {"fused", "fls"}
    md = (ran / "metrics.md").read_text()
    assert md.startswith("# ")
    # the simulated truth has a pose at every sensor's stamps: every pose of every trajectory is judged
    assert all(t["dissertation"]["poses_outside_truth"] == 0 for t in m["trajectories"].values() if "dissertation" in t)
    assert "Not judged" not in md
    from icenav.evaluate_run import metrics_markdown

    m["trajectories"]["fls"]["dissertation"]["poses_outside_truth"] = 3  # as against a truth of other stamps
    assert "Not judged, outside the truth's time span: fls 3 poses." in metrics_markdown(m, ran)
    m["trajectories"]["fls"]["dissertation"]["poses_outside_truth"] = 0
    # each odometry table's covariances against the truth, on the axes it measures
    son = m["odometry"]["fls"]["consistency"]
    assert set(son) == {"x", "y", "yaw"} and son["yaw"]["pairs"] > 0 and son["yaw"]["rms_z"] > 0
    cam = next(o for o in m["odometry"].values() if o["kind"] == "camera")["consistency"]
    assert "yaw" in cam and "roll" in cam
    assert "Do the claimed covariances hold?" in md and "| fls | yaw |" in md
    fused = m["fused_consistency"]  # the fused nodes' marginal sigmas against their drift
    assert set(fused) == {"x", "y", "yaw"} and fused["yaw"]["pairs"] > 20 and fused["x"]["rms_z"] > 0
    assert "| fused nodes | yaw |" in md
    # what each trajectory gained over each ice type, by the up camera's labels (the ice above the vehicle)
    b = m["by_ice"]
    assert b["labels_of"] == "cam_up" and b["labels_see"] == "the ice above the vehicle"
    assert set(b["trajectories"]) >= {"fused", "fls"}
    from icenav.evaluation.metrics import _xy_yaw, truth_from_first

    fls = read_tum(ran / m["trajectories"]["fls"]["file"])
    final = np.degrees(_xy_yaw(fls)[-1, 2] - truth_from_first(read_tum(dive / "truth" / "poses.tum"), fls.stamps)[-1, 2])
    shares = b["trajectories"]["fls"].values()
    assert sum(v["yaw_deg"] for v in shares) == pytest.approx(final, abs=1e-9)
    assert sum(v["seconds"] for v in shares) == pytest.approx(fls.stamps[-1] - fls.stamps[0])
    assert "## Where the errors came from, by ice type" in md and "| fls | " in md.split("by ice type")[1]
    nodes = ran / "fusion" / "nodes.csv"
    text = nodes.read_text()
    try:  # a node table with a word where a number should be: one line naming the file
        nodes.write_text(text.replace("\n", "\nbad,", 1).replace("bad,", "bad", 1))
        from icenav.core.errors import FileFormatError
        from icenav.evaluate_run import evaluate_run

        with pytest.raises(FileFormatError, match="nodes.csv"):
            evaluate_run(ran, dive)
    finally:
        nodes.write_text(text)
    truth = str(dive / "truth" / "poses.tum")
    for name, t in m["trajectories"].items():
        if "error" in t:  # e.g. Sim(3) alignment of an unscaled camera track that barely moved
            assert name != "fused" and "evo" in t["error"]
            continue
        est = str(ran / t["file"])
        flags = ["--align_origin"] if t["alignment"] == "origin" else ["-as"]
        common = ["tum", truth, est, *flags, "--project_to_plane", "xy"]
        assert abs(_evo_cli_rmse("evo_ape", common, tmp_path) - t["ape"]["rmse"]) < 1e-9, name
        rpe = _evo_cli_rmse("evo_rpe", [*common, "--delta", "1", "--delta_unit", "f"], tmp_path)
        assert abs(rpe - t["rpe_frame"]["rmse"]) < 1e-9, name
        rdeg = _evo_cli_rmse("evo_rpe", [*common, "--delta", "1", "--delta_unit", "f", "--pose_relation", "angle_deg"], tmp_path)
        assert abs(rdeg - t["rpe_frame_deg"]["rmse"]) < 1e-9, name
        assert t["evo_commands"][0] == "evo_ape " + " ".join(common)


def test_evaluate_without_truth_is_one_line(ran, tmp_path):
    (tmp_path / "dataset.yaml").write_text("schema_version: 1\nname: x\nsensors: {}\n")
    r = runner.invoke(app, ["evaluate", str(ran), "--truth", str(tmp_path)])
    assert r.exit_code == 2 and "\n" not in r.output.strip(), r.output


def test_report_is_self_contained_and_renders(ran, dive, tmp_path):
    import re

    from icenav.io.browser import find_chromium

    shot = tmp_path / "report.png"
    args = ["report", str(ran), "--truth", str(dive)] + (["--screenshot", str(shot)] if find_chromium() else [])
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    html = (ran / "report.html").read_text()
    for section in ("summary", "trajectories", "errors", "odometry", "altitude", "maps", "anomalies", "metrics"):
        assert f'<section id="{section}">' in html, section
    assert "camera against the sonar (fitted)" in html and "step scale" in html
    assert "altitude to the ice from" in html and "nav/altitude.csv" in html
    assert re.search(r"sonar pairs valid \(fls, lk-rigid; \d+ of \d+ frames, at most [\d.]+ Hz \(auto\)\)", html)  # every 2nd
    assert "Do the claimed covariances hold?" in html and "<td>fls</td><td>yaw</td>" in html
    srcs = re.findall(r'src="([^"]*)"', html)
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)  # nothing to fetch
    assert not re.search(r'(href|src)="(https?:)?//', html)
    if not find_chromium():
        pytest.skip("no Chromium here: the page was checked, its rendering was not")
    import cv2

    img = cv2.imread(str(shot))
    assert img is not None and img.shape[1] == 1400
    top = img[:1500]
    assert top.std() > 20  # figures and text, not a blank page
    header = img[5:60, 5:600].reshape(-1, 3).mean(axis=0)  # the dark blue header band rendered
    assert header[0] > header[2] + 30, header


def test_rerun_recording(ran, dive, tmp_path):
    rr = pytest.importorskip("rerun", reason="rerun-sdk is an optional extra (icenav[rerun])")
    from icenav.io.rerun_export import write_recording

    rrd = write_recording(ran, tmp_path / "review.rrd", dive, every=2)
    exe = Path(sys.executable).parent / "rerun"
    out = subprocess.run([str(exe), "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "RERUN_ANALYTICS": "0"}).stdout
    for entity in ("/world/trajectories/truth", "/world/trajectories/fused", "/world/vehicle", "/cam_up/image",
                   "/cam_up/image/detections", "/fls/fan", "/odometry/fls/inliers"):
        assert entity in out, entity
    assert rr is not None


def test_missing_extra_gives_the_install_command(monkeypatch, ran, tmp_path):
    import builtins

    real = builtins.__import__

    def no_rerun(name, *a, **k):
        if name == "rerun" or name.startswith("rerun."):
            raise ImportError(name)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_rerun)
    from icenav.core.errors import IcenavError
    from icenav.io.rerun_export import write_recording

    with pytest.raises(IcenavError, match=r"pip install 'icenav\[rerun\]'"):
        write_recording(ran, tmp_path / "x.rrd")


def test_the_camera_taken_when_none_is_named_is_the_first_up_looking_one():
    """``icenav run``, ``icenav odometry camera`` and ``icenav map`` take one camera by one rule: the
    named one, else the first up-looking, else the first; a dataset without it says so, naming its file."""
    from types import SimpleNamespace

    from icenav.core.errors import DatasetError
    from icenav.core.geometry import se3
    from icenav.pipeline import pick_camera

    fwd = SimpleNamespace(id="cam_fwd", type="camera", T_body_sensor=se3(np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0.0]]), [0.4, 0, 0]))
    up = SimpleNamespace(id="cam_up", type="camera", T_body_sensor=se3(np.array([[0, 1, 0], [-1, 0, 0], [0, 0, -1.0]]), [0.4, 0, 0]))
    sonar = SimpleNamespace(id="fls", type="fls", T_body_sensor=np.eye(4))
    ds = SimpleNamespace(path=Path("/data/dive"), sensors={"cam_fwd": fwd, "fls": sonar, "cam_up": up})
    assert pick_camera(ds).id == "cam_up" and pick_camera(ds, "cam_fwd").id == "cam_fwd"
    assert pick_camera(SimpleNamespace(path=ds.path, sensors={"cam_fwd": fwd})).id == "cam_fwd"
    with pytest.raises(DatasetError, match="dataset.yaml.*no camera 'cam_x'"):
        pick_camera(ds, "cam_x")
    with pytest.raises(DatasetError, match="no camera in this dataset"):
        pick_camera(SimpleNamespace(path=ds.path, sensors={"fls": sonar}))
