"""APE and RPE through evo (Grupp 2017), so the numbers are the field's: each figure is what
``evo_ape`` / ``evo_rpe`` print for the same two TUM files and the options recorded beside it.

Association, alignment and projection follow evo's command-line tools step by step: nearest-stamp
association within ``max_diff`` s, then origin alignment (odometry starts wherever the vehicle was:
its first pose is put on the truth's first pose) or Sim(3) Umeyama alignment for a trajectory without
metric scale, then projection to the horizontal plane (under the ice, depth comes from the pressure
sensor; the navigation problem is x, y and yaw).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

MAX_DIFF = 0.01  # s, evo's default association window


@dataclass
class TrajectoryMetrics:
    name: str
    poses: int  # associated with the truth
    distance_m: float  # travelled by the truth over the associated stamps (horizontal)
    alignment: str  # origin | sim3
    ape: dict  # rmse, mean, median, std, min, max, sse (m)
    rpe_10m: dict | None  # translation error per 10 m travelled
    rpe_frame: dict  # translation error per frame pair
    rpe_frame_deg: dict  # rotation angle error per frame pair
    final_drift_pct: float | None  # end-point error / distance
    max_drift_pct: float | None  # largest position error / distance
    evo_commands: list[str] = field(default_factory=list)
    #: per associated pose: seconds and metres (truth) from the start, and evo's APE error (m), for figures
    series: dict = field(default_factory=dict, repr=False)

    def as_dict(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "series"}


def _stats(result) -> dict:
    return {k: float(v) for k, v in result.stats.items()}


def evo_trajectory_metrics(truth_tum: str | Path, est_tum: str | Path, name: str | None = None,
                           scale_known: bool = True, max_diff: float = MAX_DIFF) -> TrajectoryMetrics:
    """APE (origin-aligned, or Sim(3) when ``scale_known`` is False), RPE per 10 m and per frame, and
    drift, of ``est_tum`` against ``truth_tum``, all projected to the xy plane."""
    from evo.core.metrics import PoseRelation, Unit
    from evo.core.sync import SyncMethod
    from evo.core.trajectory import Plane
    from evo.main_ape import ape
    from evo.main_rpe import rpe
    from evo.tools import file_interface

    from ..core.errors import EvaluationError, FileFormatError

    truth_tum, est_tum = Path(truth_tum), Path(est_tum)
    try:
        ref0 = file_interface.read_tum_trajectory_file(str(truth_tum))
    except Exception as e:
        raise FileFormatError(truth_tum, f"evo cannot read it as TUM ({e})") from None
    try:
        est0 = file_interface.read_tum_trajectory_file(str(est_tum))
    except Exception as e:
        raise FileFormatError(est_tum, f"evo cannot read it as TUM ({e})") from None
    try:
        ref, est = ref0.sync_with(est0, sync_method=SyncMethod.nearest_time, max_diff=max_diff, offset_2=0.0)
    except Exception as e:
        raise EvaluationError(f"{est_tum}: no stamps in common with {truth_tum} within {max_diff} s ({e})") from None
    align = dict(align_origin=True) if scale_known else dict(align=True, correct_scale=True)
    flags = "--align_origin" if scale_known else "-as"
    common = f"tum {truth_tum} {est_tum} {flags} --project_to_plane xy"

    def run(fn, **kw):  # evo aligns and projects in place: each metric gets fresh copies, as each CLI call does
        return fn(copy.deepcopy(ref), copy.deepcopy(est), project_to_plane=Plane.XY, **align, **kw)

    try:
        a = run(ape, pose_relation=PoseRelation.translation_part)
    except Exception as e:  # evo's GeometryException: Umeyama on a degenerate (e.g. motionless) trajectory
        raise EvaluationError(f"{est_tum}: evo cannot align it with the truth ({e})") from None
    pos_err = np.asarray(a.np_arrays["error_array"])
    xy = ref.positions_xyz[:, :2]
    dist = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())
    r_frame = run(rpe, pose_relation=PoseRelation.translation_part, delta=1, delta_unit=Unit.frames)
    r_deg = run(rpe, pose_relation=PoseRelation.rotation_angle_deg, delta=1, delta_unit=Unit.frames)
    r10 = None
    cmds = [f"evo_ape {common}", f"evo_rpe {common} --delta 1 --delta_unit f",
            f"evo_rpe {common} --delta 1 --delta_unit f --pose_relation angle_deg"]
    if dist > 10.0:
        try:
            r10 = _stats(run(rpe, pose_relation=PoseRelation.translation_part, delta=10, delta_unit=Unit.meters))
            cmds.append(f"evo_rpe {common} --delta 10 --delta_unit m")
        except Exception:  # too few pairs 10 m apart within evo's tolerance
            r10 = None
    pct = (lambda v: 100.0 * v / dist) if dist > 1e-6 else (lambda v: None)
    return TrajectoryMetrics(name or est_tum.stem, int(ref.num_poses), dist, "origin" if scale_known else "sim3",
                             _stats(a), r10, _stats(r_frame), _stats(r_deg),
                             pct(float(pos_err[-1])), pct(float(pos_err.max())), cmds,
                             {"t": np.asarray(est.timestamps) - est.timestamps[0],
                              "distance": np.asarray(a.np_arrays["distances_from_start"]), "error": pos_err})
