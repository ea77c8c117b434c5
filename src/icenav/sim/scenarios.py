"""Named scenarios ``{trajectory}-{ice}-{camera}`` and the dissertation's reference set.

Reference settings (section 4.2-4.3, Tables 9-10): vehicle 0.5 m/s, 2.5 m below the ice, camera 10 Hz,
sonar 2 Hz for translation (0.25 m per sonar frame), 5 deg/s with sonar 5 Hz for yaw-only (1 deg per
sonar frame); surge 600 m, rectangle 600 m (200 sway / 100 surge / 200 / 100), s-curve 377 m,
yaw-only 360 deg.
"""

from __future__ import annotations

from ..config import CameraConfig, SimulationConfig, TrajectoryConfig, WorldConfig
from ..core.errors import ConfigError
from .ice import ICE_SHORT

TRAJECTORY_DEFAULTS = {
    "surge": dict(kind="surge", distance=600.0),
    "yaw": dict(kind="yaw", angle_deg=360.0, yaw_rate_deg=5.0),
    "rectangle": dict(kind="rectangle", distance=600.0),
    "scurve": dict(kind="scurve", distance=377.0),
    "lawnmower": dict(kind="lawnmower", distance=600.0),
}
ICE_NAMES = {"all": "all", **ICE_SHORT}
CAMERAS = {
    "up": [dict(id="cam_up", tilt_deg=90.0)],
    "fwd": [dict(id="cam_fwd", tilt_deg=0.0)],
    "both": [dict(id="cam_up", tilt_deg=90.0), dict(id="cam_fwd", tilt_deg=0.0)],
}

#: The dissertation's simulated datasets (Table 9 cameras; Table 10 sonar rides along on each).
REFERENCE = [f"{t}-{i}-{c}" for i in ("firstyear", "platelet", "multiyear", "frazil") for c in ("up", "fwd") for t in ("yaw", "surge")]
REFERENCE += ["surge-all-up", "rectangle-all-up", "scurve-all-up", "surge-all-fwd", "scurve-all-fwd"]


def all_names() -> list[str]:
    return [f"{t}-{i}-{c}" for t in TRAJECTORY_DEFAULTS for i in ICE_NAMES for c in CAMERAS]


def scenario(name: str) -> SimulationConfig:
    """The configuration of a named scenario; raises ConfigError for an unknown name."""
    parts = name.split("-")
    if len(parts) != 3 or parts[0] not in TRAJECTORY_DEFAULTS or parts[1] not in ICE_NAMES or parts[2] not in CAMERAS:
        raise ConfigError(
            f"unknown scenario {name!r}: expected {{trajectory}}-{{ice}}-{{camera}} with trajectory in "
            f"{'/'.join(TRAJECTORY_DEFAULTS)}, ice in {'/'.join(ICE_NAMES)}, camera in {'/'.join(CAMERAS)} "
            "(icenav simulate --list)"
        )
    t, i, c = parts
    traj = TrajectoryConfig(**TRAJECTORY_DEFAULTS[t])
    sonar_rate = 5.0 if t == "yaw" else 2.0
    cfg = SimulationConfig(
        name=name,
        trajectory=traj,
        world=WorldConfig(ice=ICE_NAMES[i]),
        cameras=[CameraConfig(**d) for d in CAMERAS[c]],
    )
    cfg.sonar.rate = sonar_rate
    return cfg
