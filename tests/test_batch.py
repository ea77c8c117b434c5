"""`icenav batch` on Dask: each dive's files equal a run of that dive alone, also when its odometry was
computed in chunks on other workers; a bad dive is reported and the others finish."""

from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from conftest import tiny_config
from icenav.cli import app

runner = CliRunner()


def _files(run: Path) -> dict[str, bytes]:
    return {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*"))
            if p.is_file() and p.name not in ("run.yaml",) and p.suffix != ".png"}


@pytest.fixture(scope="module")
def dives(tmp_path_factory):
    from icenav.sim.mission import simulate

    d = tmp_path_factory.mktemp("dives")
    out = []
    for k in range(2):
        cfg = tiny_config(distance=3.0, camera_rate=5.0, sonar_rate=10.0, seed=20 + k)
        cfg.name = f"dive{k}"
        out.append(simulate(cfg, d / f"dive{k}"))
    return out


def test_batch_equals_runs_alone(dives, tmp_path):
    pytest.importorskip("dask.distributed")
    bad = tmp_path / "not-a-dive"
    bad.mkdir()
    out = tmp_path / "batch"
    # fewer dives than workers: the idle worker takes chunks of the dives' odometry (the sonar's too: "auto"
    # pairs 15 of its 60 frames at 10 Hz and 0.5 m/s, 14 pairs in chunks of 10)
    r = runner.invoke(app, ["batch", *map(str, dives), str(bad), "--out", str(out), "--workers", "3", "--chunk", "10"])
    assert r.exit_code == 1, r.output  # one dive failed, and says so
    summary = yaml.safe_load((out / "batch.yaml").read_text())
    assert summary["split"] is True
    assert summary["dives"]["not-a-dive"]["state"] == "failed" and "dataset.yaml" in summary["dives"]["not-a-dive"]["error"]
    for ds in dives:
        name = ds.name
        assert summary["dives"][name]["state"] == "finished"
        paired = yaml.safe_load((out / name / "run.yaml").read_text())["sonar_frames"]
        assert paired["taken"] - 1 > 10 and 3 * paired["taken"] < paired["of"], paired  # sonar pairs in 2 chunks
        alone = tmp_path / f"alone-{name}"
        r = runner.invoke(app, ["run", str(ds), "--out", str(alone)])
        assert r.exit_code == 0, r.output
        a, b = _files(out / name), _files(alone)
        assert a.keys() == b.keys() and a == b, [k for k in a if a[k] != b.get(k)]
