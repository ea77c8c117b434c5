"""The altitude to the ice from the sonar's own frames, for a dive without an altimeter.

Both odometries need the height of the ice above the vehicle: the sonar to map slant range to
horizontal range, the camera to give its plane model metric scale.  Without ``nav/altitude.csv``
a single configured number was the only choice, and the vehicle's height under the ice is not one
number: on the reference rectangle (600 m, altitude 2.46 m mean, sd 0.08 from the relief) a fixed
2.5 m made the sonar alone 0.89 / 0.90 % of distance off in x / y against 0.26 / 0.10 with the
altimeter.

Every frame of an upward-tilted fan shows where the ice begins: nearer than where the upper edge of
the vertical beam meets the ice there is water (:func:`~icenav.sonar.geometry.near_edge_height`, the
median over the beams of the height at each beam's first half-maximum).  That height, plus the
edge's bias (:data:`EDGE_BIAS`) and minus the sonar's lever arm, is the body's
altitude; a running median over the last ``window`` frames that show an edge takes out single frames
an anomaly or a fish misleads.  Causal (each value from frames up to its own), so a vehicle could
compute it live and a resumed or chunked run gets the same numbers.  It sees the ice a few metres
out rather than straight above, which is what the sonar's ranges need; on multi-year ice's domes it
reads ~0.10 m higher than the altimeter's mean, on the other ice types within 0.03 m.

Algorithm code, no I/O: frames come in as arrays.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from .geometry import SonarGeometry, near_edge_height

#: m the near edge (:func:`~icenav.sonar.geometry.near_edge_height`) reads short of level ice: the
#: half-maximum lies inside the elevation pattern's edge (the simulator's sonar; calibrate a real one
#: against an altimeter)
EDGE_BIAS = 0.08


@dataclass
class EdgeAltitudeParams:
    bias: float = EDGE_BIAS  # m added to the edge's height (it reads short on level ice)
    window: int = 9  # frames with an edge in the causal running median
    min_share: float = 0.2  # share of frames that must show an edge for the series to be used


def body_altitude(edge_height: float, lever_z: float, bias: float = EDGE_BIAS) -> float:
    """The body's altitude below the ice from the sonar's near-edge height (m above the sonar): the
    sonar sits ``lever_z`` below (+) the body origin, so it is that much farther from the ice."""
    return edge_height + bias - lever_z


def frame_edge_height(img: np.ndarray, g: SonarGeometry) -> float | None:
    """A polar frame's near-edge height of the ice above the sonar (m, before the bias), grey or
    colour; None where the fan shows no edge."""
    h = near_edge_height(img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), g)
    return h if h is not None and np.isfinite(h) else None


def edge_altitudes(frames: Iterable[tuple[float, np.ndarray | None]], g: SonarGeometry, lever_z: float,
                   p: EdgeAltitudeParams | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """(times, body altitudes, frames seen) from ``(t, polar frame)`` in time order: one value per
    frame whose fan shows the ice's near edge (a frame that is None or shows no edge gives none),
    each the median of the last ``window`` edge altitudes up to it."""
    p = p or EdgeAltitudeParams()
    last: deque = deque(maxlen=max(1, int(p.window)))
    ts, alts, n = [], [], 0
    for t, img in frames:
        n += 1
        if img is None:
            continue
        h = frame_edge_height(img, g)
        if h is None:
            continue
        last.append(body_altitude(h, lever_z, p.bias))
        ts.append(float(t))
        alts.append(float(np.median(last)))
    return np.asarray(ts, float), np.asarray(alts, float), n
