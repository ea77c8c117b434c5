"""Factor-graph fusion of sonar and camera odometry (dissertation chapter 8; aiding from section 9.3).

:func:`fuse` consumes two ``Motion`` streams merged in time order, exactly as a live system would:
a :class:`~icenav.fusion.steps.StepBuilder` buffers the faster sensor (Figure 100), a
:class:`~icenav.fusion.graph.GraphEmitter` turns steps into factors, and a smoother (batch LM, iSAM2
or fixed-lag) solves them.  No I/O here; the pipeline reads and writes the files.
"""

from __future__ import annotations

import heapq
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator

import numpy as np

from ..config import FusionConfig
from ..core.types import Motion, Trajectory
from .graph import GraphEmitter, NavSeries
from .smoothers import NodeEstimate, make_smoother
from .steps import StepBuilder

__all__ = ["fuse", "fuse_stream", "FusionResult", "NavSeries", "node_sigmas"]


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

    @property
    def nodes(self) -> int:
        return len(self.trajectory)


def node_sigmas(node: NodeEstimate) -> np.ndarray:
    """Standard deviations (x, y, z in the world frame; roll, pitch, yaw about the body axes) of a node
    from its GTSAM marginal (tangent order rotation, translation; both in the body frame)."""
    R = node.T[:3, :3]
    ct = R @ node.cov[3:, 3:] @ R.T
    return np.sqrt(np.clip(np.concatenate([np.diag(ct), np.diag(node.cov[:3, :3])]), 0, None))


def _merged(sonar: list[Motion], camera: list[Motion]) -> Iterator[tuple[str, Motion]]:
    """Both streams by arrival time (t1), as a live system receives them."""
    both = heapq.merge(((m.t1, 0, i, m) for i, m in enumerate(sonar)), ((m.t1, 1, i, m) for i, m in enumerate(camera)))
    return (("sonar" if kind == 0 else "camera", m) for _, kind, _, m in both)


def fuse(sonar: list[Motion], camera: list[Motion], cfg: FusionConfig | None = None, nav: NavSeries | None = None,
         on_node: Callable[[NodeEstimate, tuple[str, str, str]], None] | None = None,
         progress: Callable[[int, int], None] | None = None, covariances: bool = True) -> FusionResult:
    """Fuse two complete odometry streams (merged in arrival order); see :func:`fuse_stream`."""
    return fuse_stream(_merged(sonar, camera), cfg, nav, on_node, progress, covariances, total=len(sonar) + len(camera))


def fuse_stream(arrivals: Iterable[tuple[str, Motion]], cfg: FusionConfig | None = None, nav: NavSeries | None = None,
                on_node: Callable[[NodeEstimate, tuple[str, str, str]], None] | None = None,
                progress: Callable[[int, int], None] | None = None, covariances: bool = True,
                total: int | None = None) -> FusionResult:
    """Fuse motions as they arrive: ``arrivals`` yields ("sonar" | "camera", Motion) and may be an
    endless generator.  ``on_node`` (fixed-lag) receives each node as it leaves the window (then the
    result holds no poses: they were streamed).  ``progress(done, total)`` counts motions."""
    cfg = cfg or FusionConfig()
    t_start = time.perf_counter()
    builder = StepBuilder(cfg)
    emitter = GraphEmitter(cfg, nav)

    def final(node: NodeEstimate):
        on_node(node, emitter.pop_sources(node.key))

    smoother = make_smoother(cfg.smoother, lag=cfg.lag, on_final=final if on_node else None, sigmas_every=cfg.sigmas_every)
    streaming = cfg.smoother != "batch"

    def commit(steps):
        for st in steps:
            if not emitter.count:
                smoother.add(emitter.start(st.t0))
            prev = smoother.estimate(emitter.count - 1) if streaming else None
            smoother.add(emitter.add(st, prev))

    n = 0
    for n, (kind, m) in enumerate(arrivals, 1):
        (builder.add_sonar if kind == "sonar" else builder.add_camera)(m)
        if streaming:
            commit(builder.steps())
        if progress is not None and n % 200 == 0:
            progress(n, total or n)
    commit(builder.steps(final=True))
    nodes = smoother.finish(covariances=covariances)
    sources_of = [emitter.sources.get(nd.key, ("", "", "")) for nd in nodes]
    if on_node is not None and cfg.smoother == "fixed-lag":
        nodes, sources_of = [], []
    elif on_node is not None:
        for node in nodes:
            final(node)
    stamps = [nd.t for nd in nodes]
    poses = [nd.T for nd in nodes]
    sig = np.array([node_sigmas(nd) for nd in nodes]).reshape(-1, 6)
    if progress is not None:
        progress(n, total or n)
    return FusionResult(Trajectory(stamps, poses) if nodes else Trajectory([0.0], [np.eye(4)]), sig, sources_of,
                        builder.dropped, time.perf_counter() - t_start, cfg.smoother,
                        getattr(smoother, "update_times", []), getattr(smoother, "iterations", 0))
