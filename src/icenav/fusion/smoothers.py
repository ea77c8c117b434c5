"""Smoothers over the fusion graph, one interface: ``add(new)``, ``estimate(key)``, ``finish()``.

- ``batch``: Levenberg-Marquardt over the whole trajectory (the dissertation's optimiser).  The LM loop
  is ours (linearise, damp, solve, retract with GTSAM's linear algebra): the 4.3 Python wheel's
  ``LevenbergMarquardtOptimizer`` costs time quadratic in the node count with Python factors in the
  graph (1.3 s per iteration at 2 000 nodes against 0.1 s for the same linearise + solve).
- ``isam2``: incremental smoothing and mapping 2, one update per node, relinearised to convergence at
  the end so its final trajectory equals batch LM.
- ``fixed-lag``: GTSAM's ``IncrementalFixedLagSmoother``; nodes older than ``lag`` seconds are
  marginalised out and handed to ``on_final`` with their estimate and marginal covariance at that
  moment, so memory stays bounded on long dives.

Covariances are 6x6 in GTSAM's Pose3 tangent order (rotation, then translation), body frame.
"""

from __future__ import annotations

import math
import time
from array import array
from collections import deque
from dataclasses import dataclass
from typing import Callable

import gtsam
import numpy as np

from ..core.errors import FusionError
from .graph import NewFactors


@dataclass
class NodeEstimate:
    key: int
    t: float
    T: np.ndarray  # 4x4 body in world
    cov: np.ndarray  # 6x6, gtsam tangent order


def levenberg_marquardt(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, max_iterations: int = 50,
                        relative_tol: float = 1e-10, lam: float = 0.0, lam_first: float = 1e-5) -> tuple[gtsam.Values, int]:
    """Minimise ``graph`` from ``values`` (identity damping, lambda x10 on a failed step, /10 on success),
    until an iteration lowers the error by less than ``relative_tol`` of it.  1e-8 is not enough: the
    600 m rectangle in ``inliers`` mode then stops after 13 iterations 31 mm short of the optimum
    (1e-10: 16 iterations, 0.8 mm; 1e-13: 20, 0.06 mm).

    Each iteration first tries the undamped (Gauss-Newton) step while ``lam`` is 0, its start: odometry
    starts the graph close to its optimum, where damping of 1e-5 against variances of millimetres
    changes nothing but costs a factor per node (a third of the batch solve's time at 10k nodes); a
    step that fails or raises the error is retried with ``lam_first`` and LM's usual schedule."""
    keys = list(values.keys())
    err = graph.error(values)
    it = 0
    for it in range(1, max_iterations + 1):
        lin = graph.linearize(values)
        while True:
            if lam > 0:
                damped = gtsam.GaussianFactorGraph()
                damped.push_back(lin)
                A = math.sqrt(lam) * np.eye(6)
                unit = gtsam.noiseModel.Unit.Create(6)
                for k in keys:
                    damped.add(gtsam.JacobianFactor(k, A, np.zeros(6), unit))
            else:
                damped = lin
            try:
                delta = _solve(damped)
            except RuntimeError as e:
                if lam == 0:
                    lam = lam_first
                    continue
                raise FusionError(f"fusion graph is indeterminate: {str(e).strip().splitlines()[0]}") from None
            new = values.retract(delta)
            new_err = graph.error(new)
            if new_err <= err:
                break
            lam = lam * 10.0 if lam > 0 else lam_first
            if lam > 1e10:
                return values, it
        improvement = err - new_err
        values, err = new, new_err
        lam = lam / 10.0 if lam >= 1e-11 else 0.0
        if improvement <= relative_tol * max(err, 1e-300) or err < 1e-14:
            break
    return values, it


class BatchSmoother:
    name = "batch"

    def __init__(self, **_):
        self.graph = gtsam.NonlinearFactorGraph()
        self.values = gtsam.Values()
        self.stamps: dict[int, float] = {}
        self.iterations = 0

    def add(self, new: NewFactors) -> None:
        self.graph.push_back(new.graph)
        self.values.insert(new.values)
        self.stamps.update(new.stamps)

    def estimate(self, key: int) -> gtsam.Pose3 | None:
        return None  # batch: the emitter's running initial guess is used

    def finish(self, covariances: bool = True) -> list[NodeEstimate]:
        if self.values.size() == 0:
            return []
        result, self.iterations = levenberg_marquardt(self.graph, self.values)
        marg = _marginals(self.graph, result) if covariances else None
        return [NodeEstimate(k, t, result.atPose3(k).matrix(), marg.marginalCovariance(k) if marg else np.full((6, 6), np.nan))
                for k, t in sorted(self.stamps.items())]


class _QRMarginals:
    """Marginal covariances from a QR-eliminated Bayes tree (``gtsam.Marginals`` always uses Cholesky,
    which fails on these graphs where the sonar pins yaw to 1e-5 rad beside degree-level priors)."""

    def __init__(self, graph, values):
        self.tree = graph.linearize(values).eliminateMultifrontal(None, gtsam.EliminateQR)

    def marginalCovariance(self, key):
        return self.tree.marginalCovariance(key)


def _solve(lin: gtsam.GaussianFactorGraph) -> gtsam.VectorValues:
    """Cholesky (fast); QR when Cholesky meets the cancellation of a long, tightly chained graph."""
    try:
        return lin.optimize()
    except RuntimeError:
        return lin.optimize(gtsam.EliminateQR)


def _marginals(graph, values):
    try:
        return gtsam.Marginals(graph, values)
    except RuntimeError:
        pass
    try:
        return _QRMarginals(graph, values)
    except RuntimeError as e:
        raise FusionError(f"marginals failed: {str(e).strip().splitlines()[0]}") from None


def _isam_params(relinearize_threshold: float = 0.1, skip: int = 10, qr: bool = True) -> gtsam.ISAM2Params:
    p = gtsam.ISAM2Params()
    p.setRelinearizeThreshold(relinearize_threshold)
    p.relinearizeSkip = skip
    # QR: sonar yaw steps known to 1e-5 rad chained over thousands of nodes make the root's Schur
    # complement cancel in Cholesky ("indeterminate system" on the full s-curve and surge, and after
    # ~1300 s even in a 10 s fixed-lag window, through the marginal it carries).  A whole-mission
    # iSAM2 update then costs 1.3 ms at 10k nodes and grows with the mission (35 ms at 90k); the
    # fixed-lag window's stay at 0.2-0.4 ms (benchmarks/bench_fusion.py).
    if qr:
        p.setFactorization("QR")
    return p


class ISAM2Smoother:
    name = "isam2"

    def __init__(self, **_):
        self.isam = gtsam.ISAM2(_isam_params())
        self.stamps: dict[int, float] = {}
        self.update_times: list[float] = []

    def add(self, new: NewFactors) -> None:
        t = time.perf_counter()
        try:
            self.isam.update(new.graph, new.values)
        except RuntimeError as e:
            raise FusionError(f"iSAM2 update failed at t={max(new.stamps.values()):.3f}: "
                              f"{str(e).strip().splitlines()[0]}") from None
        self.update_times.append(time.perf_counter() - t)
        self.stamps.update(new.stamps)

    def estimate(self, key: int) -> gtsam.Pose3 | None:
        return self.isam.calculateEstimatePose3(key)

    def finish(self, covariances: bool = True, max_extra: int = 20) -> list[NodeEstimate]:
        if not self.stamps:
            return []
        prev = self.isam.calculateEstimate()
        up = gtsam.ISAM2UpdateParams()
        up.force_relinearize = True
        up.forceFullSolve = True  # no wildfire threshold: every node's delta is solved
        for _ in range(max_extra):  # relinearise everything until nothing moves: the result is batch LM's
            self.isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), up)
            cur = self.isam.calculateBestEstimate()
            moved = max(np.linalg.norm(prev.atPose3(k).localCoordinates(cur.atPose3(k))) for k in self.stamps)
            prev = cur
            if moved < 1e-4:  # 0.1 mm: batch LM and iSAM2 then agree well inside 1 mm
                break
        # one batch marginals object: iSAM2's per-key marginal walks the tree from the root (the newest
        # node), which makes all N of them cost O(N^2)
        marg = _marginals(self.isam.getFactorsUnsafe(), prev) if covariances else None
        return [NodeEstimate(k, t, prev.atPose3(k).matrix(), marg.marginalCovariance(k) if marg else np.full((6, 6), np.nan))
                for k, t in sorted(self.stamps.items())]


class FixedLagSmoother:
    name = "fixed-lag"

    def __init__(self, lag: float = 10.0, on_final: Callable[[NodeEstimate], None] | None = None,
                 sigmas_every: int = 1, **_):
        self.lag = float(lag)
        self.sigmas_every = max(1, int(sigmas_every))  # a marginal costs ~2.5 ms at 100 nodes in the window
        params = _isam_params(0.05, 10)
        params.findUnusedFactorSlots = True  # marginalised factors leave slots: reuse them (bounded memory)
        self.smoother = gtsam.IncrementalFixedLagSmoother(self.lag, params)
        self.window: deque[tuple[int, float]] = deque()
        self.on_final = on_final
        self.finished: list[NodeEstimate] = []
        self.update_times = array("d")  # 8 bytes a node, for the benchmark's percentiles

    def _emit(self, key: int, t: float) -> None:
        T = self.smoother.calculateEstimatePose3(key).matrix()
        if key % self.sigmas_every == 0:
            cov = self.smoother.getISAM2().marginalCovariance(key)
        else:
            cov = np.full((6, 6), np.nan)
        node = NodeEstimate(key, t, T, cov)
        if self.on_final is not None:
            self.on_final(node)
        else:
            self.finished.append(node)

    def add(self, new: NewFactors) -> None:
        t_now = max(new.stamps.values())
        while self.window and self.window[0][1] < t_now - self.lag:
            self._emit(*self.window.popleft())
        ts = gtsam.FixedLagSmootherKeyTimestampMap()
        for k, t in new.stamps.items():
            ts.insert((k, t))
        t0 = time.perf_counter()
        try:
            self.smoother.update(new.graph, new.values, ts)
        except RuntimeError as e:
            raise FusionError(f"fixed-lag update failed at t={t_now:.3f}: {str(e).strip().splitlines()[0]}") from None
        self.update_times.append(time.perf_counter() - t0)
        self.window.extend(sorted(new.stamps.items()))

    def estimate(self, key: int) -> gtsam.Pose3 | None:
        return self.smoother.calculateEstimatePose3(key)

    def finish(self, covariances: bool = True) -> list[NodeEstimate]:
        while self.window:
            self._emit(*self.window.popleft())
        out, self.finished = self.finished, []
        return out


SMOOTHERS = {"batch": BatchSmoother, "isam2": ISAM2Smoother, "fixed-lag": FixedLagSmoother}


def make_smoother(name: str, **kw):
    if name not in SMOOTHERS:
        raise ValueError(f"unknown smoother {name!r}: expected {', '.join(SMOOTHERS)}")
    return SMOOTHERS[name](**kw)
