"""numpy-only core: geometry, shared types, errors.  No I/O here."""

from .errors import ConfigError, DatasetError, FileFormatError, IcenavError, SimulationError
from .types import ALL_AXES, MOTION_AXES, SONAR_AXES, Frame, Motion, Trajectory

__all__ = [
    "ALL_AXES",
    "MOTION_AXES",
    "SONAR_AXES",
    "ConfigError",
    "DatasetError",
    "FileFormatError",
    "Frame",
    "IcenavError",
    "Motion",
    "SimulationError",
    "Trajectory",
]
