"""The altitude from the sonar's own frames (icenav.sonar.altitude) and where a run takes its altitude from."""

import shutil

import cv2
import numpy as np
import pytest
import yaml

from icenav.core.errors import ConfigError, DatasetError
from icenav.core.geometry import se3
from icenav.io.dataset import Dataset
from icenav.pipeline import _altitude_series, run_sonar_odometry
from icenav.sim.sonar import SonarRenderer, SonarSpec
from icenav.sim.world import IceWorld
from icenav.sonar.altitude import EDGE_BIAS, EdgeAltitudeParams, body_altitude, edge_altitudes


def test_edge_altitudes_follow_the_vehicle_under_level_ice_and_skip_frames_without_ice():
    """Rendered level first-year ice, the body 2.0 m below it for 5 frames and then 2.6 m for 5, with a
    black frame and a missing one among them and, at the 3rd, one frame from 1.8 m (a fish, a keel the
    fan passes): every frame that shows the ice gives a value, the body's altitude to 4 cm (the edge's
    bias taken out), the single odd frame does not move the running median (window 5), and the 0.6 m
    step shows within the window's half (3 frames)."""
    spec = SonarSpec()
    g = spec.geometry
    lever = float(g.T_body_sensor[2, 3])
    world = IceWorld("first-year", 2, [])
    r = SonarRenderer(world, spec, seed=4)
    alts = [2.0, 2.0, 1.8, 2.0, 2.0, 2.6, 2.6, 2.6, 2.6, 2.6]
    frames = [(0.5 * k, r.render(se3(np.eye(3), [0.3 * k, 0.0, world.ice_draft + a]), k)[0]) for k, a in enumerate(alts)]
    frames.insert(4, (1.75, np.zeros((g.n_bins, g.n_beams), np.uint8)))  # black: no edge
    frames.insert(7, (2.6, None))  # unreadable
    t, h, n = edge_altitudes(frames, g, lever, EdgeAltitudeParams(window=5))
    assert n == 12 and len(t) == 10
    assert 1.75 not in t and 2.6 not in t
    raw = edge_altitudes(frames, g, lever, EdgeAltitudeParams(window=1))[1]
    assert np.abs(raw - alts).max() < 0.04, raw  # frame by frame: the body's altitude
    assert abs(raw[2] - 1.8) < 0.04  # the odd frame itself reads its own height ...
    assert np.abs(h[:5] - 2.0).max() < 0.04, h  # ... and the median over 5 does not follow it
    assert np.abs(h[8:] - 2.6).max() < 0.04, h  # the step is in by its 3rd frame (median of 5)
    assert abs(body_altitude(2.0, lever) - (2.0 + EDGE_BIAS - lever)) < 1e-12


def _without_altitude(src, dst):
    shutil.copytree(src, dst)
    (dst / "nav" / "altitude.csv").unlink()
    return dst


def test_a_dive_without_an_altimeter_takes_its_altitude_from_the_sonar(tmp_path, tiny_dataset):
    """nav/altitude.csv removed: the sonar odometry runs on the near edge's altitude (the run says so, and
    it is within 0.1 m of the vehicle's 2.5 m below the ice datum), --altitude still wins when given (auto), the
    sources can be forced, and with neither an altimeter nor a sonar showing ice the error names what is
    missing."""
    nav = Dataset(tiny_dataset).nav("altitude")
    d = _without_altitude(tiny_dataset, tmp_path / "noalt")
    res = run_sonar_odometry(d, tmp_path / "r")
    assert res["pairs"] > 0 and res["altitude"].startswith("sonar fls near edge")
    saved = yaml.safe_load((tmp_path / "r" / "odometry" / "fls.config.yaml").read_text())
    assert saved["altitude"] == res["altitude"]
    s = _altitude_series(Dataset(d), None)
    sonar_alt = np.array([s(t) for t in nav["t"]])
    # the vehicle runs 2.5 m below the ice datum; the altimeter reads the relief straight above (a
    # multi-year dome: down to 2.18 m), the near edge the ice a few metres out
    assert np.abs(sonar_alt - 2.5).max() < 0.1 and nav["altitude"].min() < 2.3
    assert run_sonar_odometry(d, tmp_path / "r2", altitude=2.5)["altitude"] == "fixed 2.5 m"
    assert _altitude_series(Dataset(tiny_dataset), None, source="sonar").source.startswith("sonar")  # forced over nav
    with pytest.raises(DatasetError, match="altitude.csv: missing"):
        _altitude_series(Dataset(d), 2.5, source="nav")
    with pytest.raises(ConfigError, match="fixed"):
        _altitude_series(Dataset(d), None, source="fixed")
    with pytest.raises(ConfigError, match="expected one of"):
        _altitude_series(Dataset(d), None, source="radar")

    black = _without_altitude(tiny_dataset, tmp_path / "black")
    for f in sorted((black / "fls").glob("*.png")):
        cv2.imwrite(str(f), np.zeros_like(cv2.imread(str(f), cv2.IMREAD_UNCHANGED)))
    with pytest.raises(DatasetError, match="frames show the ice.s near edge") as e:
        _altitude_series(Dataset(black), None)
    assert "fls" in str(e.value)

    camera_only = _without_altitude(tiny_dataset, tmp_path / "camonly")
    meta = yaml.safe_load((camera_only / "dataset.yaml").read_text())
    del meta["sensors"]["fls"]
    (camera_only / "dataset.yaml").write_text(yaml.safe_dump(meta))
    with pytest.raises(DatasetError, match="no sonar to take it from"):
        _altitude_series(Dataset(camera_only), None)
    assert _altitude_series(Dataset(camera_only), None, required=False) is None
