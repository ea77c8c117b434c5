"""How the simulator's coloured anomalies look through the water, against the dissertation's images."""

import cv2
import numpy as np
import pytest

from icenav.config import CameraConfig, MappingConfig
from icenav.core.geometry import se3
from icenav.mapping.hue import local_max_detections, outside_band
from icenav.sim.anomalies import make_anomaly
from icenav.sim.camera import CameraRenderer
from icenav.sim.mission import camera_spec
from icenav.sim.world import IceWorld

CFG = MappingConfig()


def sponge(colour: str, seed: int = 3):
    rng = np.random.default_rng(seed)
    while True:
        a = make_anomaly(1, "sponge", 20.0, 0.0, rng)
        if a.extra["colour"] == colour:
            return a


def sponge_pixels(ice: str, colour: str, altitude: float):
    """(frame, bool mask of the pixels the sponge changes) seen from ``altitude`` below the ice."""
    spec = camera_spec(CameraConfig(id="up", tilt_deg=90))
    with_it, without = IceWorld(ice, 5, [sponge(colour)]), IceWorld(ice, 5, [])
    pose = se3(np.eye(3), [19.6, 0.0, with_it.ice_draft + altitude])
    img = CameraRenderer(with_it, spec, seed=1).render(pose, 0)[0]
    ref = CameraRenderer(without, spec, seed=1).render(pose, 0)[0]
    return img, np.abs(img.astype(int) - ref.astype(int)).sum(axis=2) > 30


@pytest.mark.parametrize("ice", ["first-year", "platelet"])
def test_purple_sponge_shows_at_the_top_edge_of_the_blue_band_at_mission_altitude(ice):
    """Section 6.3.3: the purple sponge is close to the blue band and found in fragments.  At 2.5 m
    (measured: median hue 143, 32-37 % of its pixels outside [82, 151]) the local maximum finds it."""
    img, m = sponge_pixels(ice, "purple", 2.5)
    hue = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)[..., 0]
    assert m.sum() > 1000
    assert 135 <= np.median(hue[m]) <= 151
    share = outside_band(hue[m], CFG.blue_low, CFG.blue_high).mean()
    assert 0.15 < share < 0.6, share
    dets = local_max_detections(hue, CFG)
    ys, xs = np.nonzero(m)
    assert any(d.bbox[0] <= xs.mean() <= d.bbox[0] + d.bbox[2] and d.bbox[1] <= ys.mean() <= d.bbox[1] + d.bbox[3]
               for d in dets)


def test_yellow_sponge_is_well_outside_the_band():
    img, m = sponge_pixels("first-year", "yellow", 2.5)
    hue = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)[..., 0]
    assert outside_band(hue[m], CFG.blue_low, CFG.blue_high).mean() > 0.7  # measured 0.78-0.83
