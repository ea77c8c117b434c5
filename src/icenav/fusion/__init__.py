"""Factor-graph fusion of sonar and camera odometry (dissertation chapter 8; aiding from section 9.3).

:func:`fuse` consumes two ``Motion`` streams merged in time order, exactly as a live system would:
a :class:`~icenav.fusion.steps.StepBuilder` buffers the faster sensor (Figure 100), a
:class:`~icenav.fusion.graph.GraphEmitter` turns steps into factors, and a smoother (batch LM, iSAM2
or fixed-lag) solves them.  No I/O here; the pipeline reads and writes the files.
"""

from __future__ import annotations

import heapq
import math
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator

import numpy as np

import gtsam

from ..config import FusionConfig
from ..core.errors import ConfigError
from ..core.types import Motion, Trajectory
from .graph import GraphEmitter, NavSeries, NewFactors
from .smoothers import NodeEstimate, make_smoother
from .steps import StepBuilder

__all__ = ["fuse", "fuse_stream", "FusionStream", "FusionResult", "NavSeries", "node_sigmas"]


@dataclass
class FusionResult:
    trajectory: Trajectory
    sigmas: np.ndarray  # (N, 6): x y z (world, m), roll pitch yaw (body tangent, rad)
    sources: list[tuple[str, str, str]]  # per node: sonar source, camera source, camera scale
    dropped: Counter
    seconds: float
    smoother: str
    update_times: list[float] = field(default_factory=list)
    iterations: int = 0
    #: the camera's biases against the sonar at the end (``camera_bias_window``): heading drift in rad
    #: per metre travelled, step scale (its step length / the sonar's - 1), sideways slip (m per metre)
    camera_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: the adaptive inflation at the end (``adaptive``): the factor on the camera's covariance, and on the
    #: sonar's yaw variance where the vehicle turns on the spot (``spin_turn``); and the largest of each
    #: over the run (the end says little after the last bad stretch or turn)
    inflation: tuple[float, float] = (1.0, 1.0)
    inflation_max: tuple[float, float] = (1.0, 1.0)
    loops: int = 0  # loop-closure factors in the graph
    #: what each loop said of the sensors' yaw claims (``loop_calibration``; ``fusion.loops.LoopCalibration``)
    loop_calibration: list = field(default_factory=list)

    def adaptation_summary(self) -> dict:
        """The final camera bias estimates and inflation factors in the units people read (summary files)."""
        drift, scale, slip = self.camera_bias
        return {"camera_heading_drift_mdeg_per_m": round(1e3 * math.degrees(drift), 3),
                "camera_step_scale": round(1.0 + scale, 5), "camera_sideways_mm_per_m": round(1e3 * slip, 3),
                "camera_covariance_inflation": round(self.inflation[0], 3),
                "sonar_spin_yaw_inflation": round(self.inflation[1], 3),
                "camera_covariance_inflation_max": round(self.inflation_max[0], 3),
                "sonar_spin_yaw_inflation_max": round(self.inflation_max[1], 3),
                **({"loop_calibration": [c.as_dict() for c in self.loop_calibration]} if self.loop_calibration else {})}

    @property
    def nodes(self) -> int:
        return len(self.trajectory)


def sigmas(T: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Standard deviations (x, y, z in the world frame; roll, pitch, yaw about the body axes) of poses
    ``T`` (N, 4, 4) from their GTSAM marginals ``cov`` (N, 6, 6; tangent order rotation, translation,
    both in the body frame): (N, 6)."""
    R = T[:, :3, :3]
    var_t = np.einsum("nij,njk,nik->ni", R, cov[:, 3:, 3:], R)  # diagonal of R C R^T
    var_r = np.diagonal(cov[:, :3, :3], axis1=1, axis2=2)
    return np.sqrt(np.clip(np.concatenate([var_t, var_r], axis=1), 0, None))


def node_sigmas(node: NodeEstimate) -> np.ndarray:
    """:func:`sigmas` of one node."""
    return sigmas(node.T[None], node.cov[None])[0]


def _merged(sonar: list[Motion], camera: list[Motion]) -> Iterator[tuple[str, Motion]]:
    """Both streams by arrival time (t1), as a live system receives them."""
    both = heapq.merge(((m.t1, 0, i, m) for i, m in enumerate(sonar)), ((m.t1, 1, i, m) for i, m in enumerate(camera)))
    return (("sonar" if kind == 0 else "camera", m) for _, kind, _, m in both)


def fuse(sonar: list[Motion], camera: list[Motion], cfg: FusionConfig | None = None, nav: NavSeries | None = None,
         on_node: Callable[[NodeEstimate, tuple[str, str, str]], None] | None = None,
         progress: Callable[[int, int], None] | None = None, covariances: bool = True,
         loops: list[Motion] | None = None) -> FusionResult:
    """Fuse two complete odometry streams (merged in arrival order); see :func:`fuse_stream`.  ``loops``:
    the sonar's loop closures (:mod:`icenav.fusion.loops`), added once every node is in (``cfg.loops``);
    with ``cfg.loop_calibration`` each first judges both sensors' yaw variances over its span
    (:func:`~icenav.fusion.loops.loop_calibration`), which needs the whole dive: batch and isam2 given
    complete streams, not a live stream."""
    cfg = cfg or FusionConfig()
    calibration = []
    if loops and cfg.loops and cfg.loop_calibration and cfg.noise == "covariance":
        from .loops import loop_calibration

        sonar, camera, calibration = loop_calibration(loops, sonar, camera)
    res = fuse_stream(_merged(sonar, camera), cfg, nav, on_node, progress, covariances, total=len(sonar) + len(camera),
                      loops=(loops, sonar) if loops else None)
    res.loop_calibration = calibration
    return res


class FusionStream:
    """Push-style fusion, for a loop that owns the sensor streams: ``push(kind, motion)`` as each motion
    arrives ("sonar" | "camera"), ``finish()`` at the end.  ``on_node(node, sources)`` receives each node
    once it is final: as it leaves the fixed-lag window, or at ``finish()`` for the other smoothers."""

    def __init__(self, cfg: FusionConfig | None = None, nav: NavSeries | None = None,
                 on_node: Callable[[NodeEstimate, tuple[str, str, str]], None] | None = None):
        self.cfg = cfg = cfg or FusionConfig()
        self.t_start = time.perf_counter()
        self.builder = StepBuilder(cfg)
        self.emitter = GraphEmitter(cfg, nav)
        self.on_node = on_node
        final = (lambda node: on_node(node, self.emitter.pop_sources(node.key))) if on_node else None
        self._final = final
        self.smoother = make_smoother(cfg.smoother, lag=cfg.lag, on_final=final, sigmas_every=cfg.sigmas_every)
        self.streaming = cfg.smoother != "batch"
        self.pushed = 0
        self.loops_used = 0

    def _commit(self, steps) -> None:
        for st in steps:
            if not self.emitter.count:
                self.smoother.add(self.emitter.start(st.t0))
            prev = self.smoother.estimate(self.emitter.count - 1) if self.streaming else None
            self.smoother.add(self.emitter.add(st, prev))

    def push(self, kind: str, m: Motion) -> None:
        (self.builder.add_sonar if kind == "sonar" else self.builder.add_camera)(m)
        self.pushed += 1
        if self.streaming:
            self._commit(self.builder.steps())

    def latest(self) -> np.ndarray | None:
        """The newest node's current estimate (streaming smoothers; None for batch or before the first)."""
        if not self.streaming or not self.emitter.count:
            return None
        try:
            return self.smoother.estimate(self.emitter.count - 1).matrix()
        except RuntimeError:
            return None

    def add_loops(self, loops: list[Motion], sonar: list[Motion]) -> None:
        """Loop-closure factors between nodes already in the graph (the sonar's pairs carry each loop end
        to its node); batch and isam2 only: a fixed-lag window has let the earlier node go."""
        from .loops import loop_factors

        if self.cfg.smoother == "fixed-lag":
            raise ConfigError("loop closures need the batch or isam2 smoother (fixed-lag has marginalised the "
                              "earlier node); set fusion.loops: false")
        stamps = [t for _, t in sorted(self.smoother.stamps.items())]
        g, counts = loop_factors(loops, sonar, stamps, self.cfg)
        self.builder.dropped.update({k: v for k, v in counts.items() if k != "loops used"})
        self.loops_used += counts["loops used"]
        if g.size():
            self.smoother.add(NewFactors(g, gtsam.Values(), {}))

    def finish(self, covariances: bool = True, loops: tuple[list[Motion], list[Motion]] | None = None) -> FusionResult:
        """The final nodes; ``loops``: (loop closures, the sonar's pairs) to add first (``cfg.loops``)."""
        cfg = self.cfg
        self._commit(self.builder.steps(final=True))
        if loops is not None and cfg.loops and self.emitter.count:
            self.add_loops(*loops)
        nodes = self.smoother.finish(covariances=covariances)
        sources_of = [self.emitter.sources.get(nd.key, ("", "", "")) for nd in nodes]
        if self.on_node is not None and cfg.smoother == "fixed-lag":
            nodes, sources_of = [], []
        elif self.on_node is not None:
            for node in nodes:
                self._final(node)
        stamps = [nd.t for nd in nodes]
        poses = [nd.T for nd in nodes]
        sig = sigmas(np.array(poses).reshape(-1, 4, 4), np.array([nd.cov for nd in nodes]).reshape(-1, 6, 6))
        return FusionResult(Trajectory(stamps, poses) if nodes else Trajectory([0.0], [np.eye(4)]), sig, sources_of,
                            self.builder.dropped, time.perf_counter() - self.t_start, cfg.smoother,
                            getattr(self.smoother, "update_times", []), getattr(self.smoother, "iterations", 0),
                            self.builder.camera_bias, (self.builder.camera_inflation, self.builder.sonar_yaw_inflation),
                            self.builder.inflation_peaks, self.loops_used)


def fuse_stream(arrivals: Iterable[tuple[str, Motion]], cfg: FusionConfig | None = None, nav: NavSeries | None = None,
                on_node: Callable[[NodeEstimate, tuple[str, str, str]], None] | None = None,
                progress: Callable[[int, int], None] | None = None, covariances: bool = True,
                total: int | None = None, loops: tuple[list[Motion], list[Motion]] | None = None) -> FusionResult:
    """Fuse motions as they arrive: ``arrivals`` yields ("sonar" | "camera", Motion) and may be an
    endless generator.  ``on_node`` (fixed-lag) receives each node as it leaves the window (then the
    result holds no poses: they were streamed).  ``progress(done, total)`` counts motions."""
    fs = FusionStream(cfg, nav, on_node)
    n = 0
    for n, (kind, m) in enumerate(arrivals, 1):
        fs.push(kind, m)
        if progress is not None and n % 200 == 0:
            progress(n, total or n)
    res = fs.finish(covariances, loops)
    if progress is not None:
        progress(n, total or n)
    return res
