"""A simulated dataset records what made it (truth/provenance.yaml), and a cached folder made by other
code, other libraries or another configuration is told from a fresh one."""

from __future__ import annotations

import yaml
from typer.testing import CliRunner

from conftest import tiny_config
from icenav.cli import app
from icenav.io.files import read_yaml, write_yaml
from icenav.sim import provenance as prov
from icenav.sim.mission import simulate

runner = CliRunner()


def test_a_fresh_dataset_is_up_to_date_and_each_difference_is_named(tmp_path):
    cfg = tiny_config(distance=0.5)
    ds = simulate(cfg, tmp_path / "ds")
    rec = read_yaml(ds / "truth" / prov.PROVENANCE)
    assert rec["simulator_sha256"] == prov.simulator_fingerprint() and len(rec["simulator_sha256"]) == 64
    assert set(rec["libraries"]) == set(prov.LIBRARIES) and all(rec["libraries"].values())
    assert prov.out_of_date(ds, cfg) is None
    assert prov.out_of_date(ds, cfg.model_dump(mode="json")) is None  # a dumped config compares the same

    other = tiny_config(distance=0.5, seed=8)
    assert prov.out_of_date(ds, other) == "simulation config changed: seed"
    other = tiny_config(distance=0.7, camera_rate=3.0)
    assert prov.out_of_date(ds, other) == "simulation config changed: cameras, trajectory"

    write_yaml(ds / "truth" / prov.PROVENANCE, {**rec, "libraries": {**rec["libraries"], "numpy": "1.0"}})
    assert prov.out_of_date(ds, cfg) == f"libraries changed: numpy 1.0 -> {rec['libraries']['numpy']}"
    write_yaml(ds / "truth" / prov.PROVENANCE, {**rec, "simulator_sha256": "0" * 64})
    assert prov.out_of_date(ds, cfg) == "simulator code changed"
    (ds / "truth" / prov.PROVENANCE).unlink()
    assert prov.out_of_date(ds, cfg) == "simulated before its provenance was recorded"
    assert prov.out_of_date(tmp_path / "nothing", cfg) == "no dataset"


def test_the_fingerprint_follows_the_simulators_imports():
    names = [n for n, _ in prov.simulator_sources()]
    assert names == sorted(names)
    # imported relatively by the mission, by the renderers, and through a package: all followed
    for m in ("icenav.sim.mission", "icenav.sim.sonar", "icenav.sim.world", "icenav.sonar.geometry", "icenav.io.dataset",
              "icenav.core.lens", "icenav.io.files"):
        assert m in names, m
    assert "icenav.config" not in names  # compared value by value instead
    assert "icenav.sim.provenance" not in names  # records, renders nothing
    assert not any(n.startswith(("icenav.fusion", "icenav.camera", "icenav.sonar.odometry", "icenav.mapping")) for n in names)


def test_imports_resolve_relative_absolute_and_submodules(tmp_path):
    src = tmp_path / "fake.py"
    src.write_text("import numpy\nimport icenav.io.tum\nfrom ..core import geometry\nfrom . import noise\n"
                   "from .world import IceWorld\n\ndef f():\n    from ..io.files import write_yaml\n")
    got = prov._imports("icenav.sim.fake", src)
    for m in ("icenav.io.tum", "icenav.core", "icenav.core.geometry", "icenav.sim", "icenav.sim.noise",
              "icenav.sim.world", "icenav.io.files", "icenav"):
        assert m in got, m
    assert not any(m.startswith("numpy") for m in got)


def test_cli_reuse_keeps_a_current_folder_and_replaces_a_stale_one(tmp_path):
    out = tmp_path / "ds"
    args = ["simulate", "surge-frazil-up", "--distance", "0.5", "--camera-rate", "2", "--sonar-rate", "2", "--out", str(out)]
    res = runner.invoke(app, args + ["--reuse"])
    assert res.exit_code == 0 and "wrote" in res.output, res.output
    stamp = (out / "truth" / "poses.tum").stat().st_mtime_ns
    res = runner.invoke(app, args + ["--reuse"])
    assert res.exit_code == 0 and "kept" in res.output, res.output
    assert (out / "truth" / "poses.tum").stat().st_mtime_ns == stamp
    res = runner.invoke(app, args + ["--seed", "5", "--reuse"])
    assert res.exit_code == 0 and "re-simulating" in res.output and "simulation config changed: seed" in res.output, res.output
    assert yaml.safe_load((out / "truth" / "simulation.yaml").read_text())["seed"] == 5


def test_info_says_what_simulated_a_dataset(tmp_path):
    ds = simulate(tiny_config(distance=0.5), tmp_path / "ds")
    res = runner.invoke(app, ["info", str(ds)])
    text = " ".join(res.output.split())  # rich wraps the line to the terminal
    assert res.exit_code == 0 and "simulated: icenav" in text and "what this installation simulates" in text, res.output
    rec = read_yaml(ds / "truth" / prov.PROVENANCE)
    write_yaml(ds / "truth" / prov.PROVENANCE, {**rec, "simulator_sha256": "0" * 64})
    assert prov.describe(ds).endswith("not what this installation simulates (simulator code changed)")
    (ds / "truth" / "simulation.yaml").unlink()
    assert prov.describe(ds) is None  # not simulated (an imported recording)


def test_one_sensor_rendered_alone_is_the_same_bytes_as_in_the_whole_mission(tmp_path):
    import numpy as np
    import pytest

    from icenav.core.errors import ConfigError
    from icenav.io.dataset import Dataset

    cfg = tiny_config(distance=1.0)
    whole = Dataset(simulate(cfg, tmp_path / "whole"))
    alone = Dataset(simulate(cfg, tmp_path / "alone", sensors=["fls"]))
    assert set(alone.sensors) == {"fls"} and set(whole.sensors) == {"cam_up", "fls"}
    a, w = alone.sensors["fls"], whole.sensors["fls"]
    assert np.array_equal(a.stamps, w.stamps) and len(a.stamps) >= 4
    assert all(np.array_equal(a.read(i), w.read(i)) for i in range(len(a.stamps)))
    # without the camera in the config the anomalies move (they are placed along the cameras' views)
    assert (tmp_path / "whole" / "truth" / "anomalies.geojson").read_text() == (tmp_path / "alone" / "truth" / "anomalies.geojson").read_text()
    assert prov.out_of_date(tmp_path / "alone", cfg, ["fls"]) is None
    assert prov.out_of_date(tmp_path / "alone", cfg) == "sensors rendered: fls -> cam_up, fls"
    with pytest.raises(ConfigError, match="this mission has"):
        simulate(cfg, tmp_path / "bad", sensors=["sonar0"])


def test_the_fingerprint_reads_code_not_documentation(tmp_path):
    a, b, c = tmp_path / "a.py", tmp_path / "b.py", tmp_path / "c.py"
    a.write_text('"""Module doc."""\n\ndef f(x):\n    """Doc."""\n    return x + 1  # a comment\n')
    b.write_text('"""Another module doc,\nlonger."""\n\n\ndef f(x):\n    """Other doc."""\n    # new comment\n    return x + 1\n')
    c.write_text('"""Module doc."""\n\ndef f(x):\n    """Doc."""\n    return x + 2\n')
    assert prov.code_of(a) == prov.code_of(b) != prov.code_of(c)


def test_a_worker_that_cannot_start_says_why(tmp_path):
    import pytest

    from icenav.sim import mission

    saved = dict(mission._worker)
    try:
        mission._worker.clear()
        mission._worker_start({"trajectory": {"kind": "no-such-kind"}}, str(tmp_path), ["fls"])
        with pytest.raises(RuntimeError, match="a simulation worker could not start: ValidationError: .* trajectory.kind"):
            mission._worker_chunk([])
    finally:
        mission._worker.clear()
        mission._worker.update(saved)


def test_simulate_unless_current_keeps_a_current_folder(tmp_path):
    from icenav.sim.mission import simulate_unless_current

    cfg = tiny_config(distance=0.5)
    assert simulate_unless_current(cfg, tmp_path / "ds", ["fls"]) == "no dataset"
    stamp = (tmp_path / "ds" / "truth" / "poses.tum").stat().st_mtime_ns
    assert simulate_unless_current(cfg, tmp_path / "ds", ["fls"]) is None
    assert (tmp_path / "ds" / "truth" / "poses.tum").stat().st_mtime_ns == stamp
    assert simulate_unless_current(cfg, tmp_path / "ds") == "sensors rendered: fls -> cam_up, fls"
    assert prov.out_of_date(tmp_path / "ds", cfg) is None and prov.sensor_ids(cfg) == ["cam_up", "fls"]
