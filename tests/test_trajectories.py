"""Trajectories after Tables 9-10, events and sensor timing."""

import numpy as np
import pytest

from icenav.core.errors import ConfigError
from icenav.sim.trajectories import Event, TrajectoryParams, generate, sensor_times

DRAFT = 3.0


def _length(d):
    return float(np.linalg.norm(np.diff(d.xyz[:, :2], axis=0), axis=1).sum())


def test_surge_is_straight_at_constant_heading():
    d = generate(TrajectoryParams(kind="surge", distance=600), DRAFT)
    assert np.isclose(d.duration, 1200, atol=0.01) and np.isclose(_length(d), 600, atol=0.01)
    assert np.allclose(d.xyz[:, 1], 0) and np.allclose(d.ypr, 0) and np.allclose(d.xyz[:, 2], DRAFT + 2.5)


def test_rectangle_legs_and_return_to_start():
    d = generate(TrajectoryParams(kind="rectangle", distance=600), DRAFT)
    x, y = d.xyz[:, 0], d.xyz[:, 1]
    assert np.allclose(d.xyz[-1, :2], 0, atol=0.01) and np.allclose(d.ypr[:, 0], 0)
    assert np.isclose(y.max(), 200, atol=0.01) and np.isclose(x.max(), 100, atol=0.01)
    first_leg = d.t <= 400
    assert np.allclose(x[first_leg], 0, atol=1e-9)  # 200 m of pure sway first


def test_scurve_semicircles_couple_yaw_and_translation():
    p = TrajectoryParams(kind="scurve", distance=377, radius=30)
    d = generate(p, DRAFT)
    assert np.isclose(_length(d), 377, atol=0.1)
    yaw_rate = np.gradient(d.ypr[:, 0], d.t)
    assert np.mean(np.isclose(np.abs(yaw_rate), 0.5 / 30, rtol=0.02)) > 0.99  # v / R (but at the switches)
    assert np.sign(yaw_rate[100]) != np.sign(yaw_rate[int(np.pi * 30 / 0.5 / 0.01) + 100])  # alternating
    heading = np.arctan2(np.gradient(d.xyz[:, 1]), np.gradient(d.xyz[:, 0]))
    assert np.allclose(np.angle(np.exp(1j * (heading[5:-5] - d.ypr[5:-5, 0]))), 0, atol=1e-3)  # yaw = tangent
    assert np.isclose(d.xyz[-1, 1], 4 * 2 * 30 * (377 / (4 * np.pi * 30)), atol=1.0)


def test_yaw_only_turns_in_place():
    d = generate(TrajectoryParams(kind="yaw", angle=360, yaw_rate=5), DRAFT)
    assert np.isclose(d.duration, 72, atol=0.01) and np.allclose(d.xyz[:, :2], 0)
    assert np.isclose(d.ypr[-1, 0], 2 * np.pi, atol=1e-3)


def test_lawnmower_covers_lines():
    d = generate(TrajectoryParams(kind="lawnmower", distance=300, leg=50, spacing=4), DRAFT)
    assert np.isclose(_length(d), 300, atol=0.2)
    assert d.xyz[:, 0].max() > 50 and d.xyz[:, 1].max() > 8


def test_oscillation_current_and_events():
    p = TrajectoryParams(kind="surge", distance=60, roll_pitch_amplitude=2.0, current=(0.0, 0.05),
                         events=[Event("ice-out-of-view", 40, 40, "descend", 16.0), Event("ice-out-of-view", 90, 10, "pitch")])
    d = generate(p, DRAFT)
    assert np.degrees(np.abs(d.ypr[d.t < 40, 2]).max()) == pytest.approx(2.0, abs=0.01)
    assert np.isclose(d.xyz[-1, 1], 0.05 * d.duration, atol=1e-6)  # sway drift from the current
    z = d.xyz[:, 2]
    assert np.isclose(z[np.searchsorted(d.t, 60)], DRAFT + 2.5 + 16, atol=1e-6) and np.isclose(z[0], DRAFT + 2.5)
    assert np.degrees(d.ypr[np.searchsorted(d.t, 95), 1]) < -30
    assert d.flags("ice-out-of-view", np.array([10.0, 50.0]))[1] and not d.flags("camera-dropout", np.array([50.0]))[0]


def test_bad_parameters_are_config_errors():
    with pytest.raises(ConfigError, match="distance"):
        generate(TrajectoryParams(kind="surge", distance=-5), DRAFT)
    with pytest.raises(ConfigError, match="kind"):
        generate(TrajectoryParams(kind="spiral"), DRAFT)
    with pytest.raises(ConfigError):
        Event("meteor", 0, 1)


def test_sensor_times_rate_offset_jitter():
    rng = np.random.default_rng(0)
    t = sensor_times(100.0, 10.0, 0.013, 0.002, rng)
    assert np.all(np.diff(t) > 0) and len(t) == 1000
    assert np.isclose(1 / np.median(np.diff(t)), 10.0, rtol=0.01)
    resid = t - (0.013 + np.arange(len(t)) / 10.0)
    assert 0.001 < resid.std() < 0.003 and abs(resid.mean()) < 0.0005
    with pytest.raises(ConfigError):
        sensor_times(0.05, 10.0, 0.0, 0.0, rng)
