"""Shared fixtures: tiny simulated datasets (small images, few frames) built once per session."""

from __future__ import annotations

import os

import cv2
import pytest

from icenav.config import CameraConfig, SimulationConfig

cv2.setNumThreads(1)
os.environ.setdefault("OMP_NUM_THREADS", "1")


def tiny_config(**kw) -> SimulationConfig:
    """A seconds-long surge over all ice types with a 160x120 camera and a 64-beam sonar."""
    cfg = SimulationConfig(name="tiny", seed=kw.pop("seed", 7))
    cfg.trajectory.kind = kw.pop("kind", "surge")
    cfg.trajectory.distance = kw.pop("distance", 2.0)
    cfg.cameras = [CameraConfig(id="cam_up", width=160, height=120, rate=kw.pop("camera_rate", 5.0))]
    cfg.sonar.n_beams = 64
    cfg.sonar.range_max = 10.0
    cfg.sonar.rate = kw.pop("sonar_rate", 2.0)
    for k, v in kw.items():
        setattr(cfg, k, v)
    return cfg


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    from icenav.sim.mission import simulate

    out = tmp_path_factory.mktemp("ds") / "tiny"
    return simulate(tiny_config(), out)
