"""Reference data for the fusion benchmarks: each scenario simulated with camera and sonar, full length,
and both odometries run on it (cached; a finished step is never redone), the camera's with the
method and parameters ``icenav run`` uses by default.

    .venv/bin/python benchmarks/fusion_data.py [--data DIR] [--only NAME ...] [--distance-scale F]

Scenario names are the simulator's (``icenav simulate --list``); ``+dropouts`` adds a 20 s camera
dropout at 25 % of the mission and 20 s of sonar without returns at 60 %; ``@N`` simulates it with
seed N instead of the scenario's (another draw of the ice, anomalies and noise: ``yaw-firstyear-up@1``),
so a figure can be told from its draw.
"""

import argparse
import os
import shutil
import sys
import time
from contextlib import contextmanager
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[var] = "1"

import cv2  # noqa: E402

from icenav.config import EventConfig, RunConfig  # noqa: E402
from icenav.io.dataset import Dataset  # noqa: E402
from icenav.pipeline import (camera_estimator, odometry_out_of_date, run_camera_odometry, run_sonar_odometry,  # noqa: E402
                             sonar_estimator, sonar_pairing)
from icenav.sim.mission import build, simulate_unless_current  # noqa: E402
from icenav.sim.scenarios import scenario  # noqa: E402

DEFAULT = ["yaw-firstyear-up", "yaw-multiyear-up", "yaw-platelet-up", "yaw-frazil-up", "scurve-all-up",
           "scurve-all-up+dropouts", "surge-all-up", "rectangle-all-up"]
DATA = Path("/tmp/icenav-fusion-reference")


def config_of(name: str, distance_scale: float = 1.0):
    name, _, seed = name.partition("@")
    base, _, extra = name.partition("+")
    cfg = scenario(base)
    if seed:
        try:
            cfg.seed = int(seed)
        except ValueError:
            raise SystemExit(f"{name}@{seed}: the seed after @ must be an integer") from None
    cfg.trajectory.distance *= distance_scale
    cfg.trajectory.angle_deg *= distance_scale
    if extra == "dropouts":
        duration = build(cfg).trajectory.duration
        cfg.trajectory.events = [EventConfig(kind="camera-dropout", start=0.25 * duration, duration=20.0),
                                 EventConfig(kind="sonar-no-returns", start=0.60 * duration, duration=20.0)]
    elif extra:
        raise SystemExit(f"unknown scenario suffix +{extra}")
    return cfg


@contextmanager
def exclusive(path: Path):
    """Hold an exclusive lock on ``path`` (made if missing): two benchmark processes preparing the same
    scenario used to read each other's partial odometry and clobber each other's ``.partial`` files; the
    second now waits and then finds the work done."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        try:
            import fcntl
        except ImportError:  # not POSIX: no lock, as before
            yield
            return
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def prepare(name: str, data: Path = DATA, distance_scale: float = 1.0, log=print) -> tuple[Path, Path]:
    """(dataset folder, run folder with odometry/ for both sensors) of one scenario."""
    tag = f"{name}-x{distance_scale:g}"
    with exclusive(data / "locks" / f"{tag}.lock"):
        return _prepare(name, tag, data, distance_scale, log)


def _prepare(name: str, tag: str, data: Path, distance_scale: float, log) -> tuple[Path, Path]:
    ds_path, run = data / tag, data / "runs" / tag
    t = time.perf_counter()
    why = simulate_unless_current(config_of(name, distance_scale), ds_path)
    if why:  # missing, or made by other simulator code, libraries or settings: its odometry goes with it
        shutil.rmtree(run, ignore_errors=True)
        log(f"{tag}: simulated ({why}) in {time.perf_counter() - t:.0f} s")
    ds = Dataset(ds_path)
    son = next(s for s in ds.sensors.values() if s.type == "fls")
    stale = odometry_out_of_date(run, son.id, sonar_estimator(son, "lk-rigid"), sonar_pairing(ds, "lk-rigid", son.id))
    if stale:  # missing, or made by other parameters than the current defaults
        t = time.perf_counter()
        r = run_sonar_odometry(ds, run, "lk-rigid")
        log(f"{tag}: sonar odometry ({stale}) {r['valid']}/{r['pairs']} valid in {time.perf_counter() - t:.0f} s")
    cam = next(s for s in ds.sensors.values() if s.type == "camera")
    c = RunConfig().camera  # what icenav run does by default
    stale = odometry_out_of_date(run, cam.id, camera_estimator(cam, c.method, c.params()))
    if stale:
        t = time.perf_counter()
        r = run_camera_odometry(ds, run, cam.id, c.method, params=c.params())
        log(f"{tag}: camera odometry ({stale}) {r['valid']}/{r['pairs']} valid in {time.perf_counter() - t:.0f} s")
    return ds_path, run


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--distance-scale", type=float, default=1.0)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    for name in args.only or DEFAULT:
        prepare(name, args.data, args.distance_scale, log=lambda s: print(s, flush=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
