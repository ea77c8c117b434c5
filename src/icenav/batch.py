"""``icenav batch``: many dives on Dask (``pip install 'icenav[batch]'``): a local cluster by default,
an existing Dask scheduler when given its address.

Each dive becomes one task that runs it exactly as ``icenav run`` would.  A long dive's frame-pair
odometry (the one stage whose frames are independent of each other: RANSAC is seeded per pair) is
first split into chunks of ``chunk`` pairs that run anywhere in the cluster (when there are fewer dives
than workers: otherwise whole dives keep every worker busy); the dive's task then takes
those rows instead of estimating them again, and streams the fusion and the mapping (which carry state
from frame to frame) in one pass.  The results are the files a run of each dive alone writes.  A dive
that fails is reported in ``batch.yaml`` with its one-line reason; the others go on.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

from .config import RunConfig
from .core.errors import IcenavError
from .io.files import write_yaml


def _dask():
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        from .io.rosbag import MissingExtraError

        raise MissingExtraError("icenav batch needs Dask: pip install 'icenav[batch]'") from None
    return Client, LocalCluster, as_completed


def _run_one(dataset: str, out: str, cfg: RunConfig, odometry: dict | None = None) -> dict:
    from .streaming import run_dive

    t = time.perf_counter()
    res = run_dive(dataset, out, cfg, odometry=odometry)
    res["task_wall_s"] = round(time.perf_counter() - t, 2)
    return res


def _chunks(n_frames: int, chunk: int) -> list[tuple[int, int]]:
    """[first, last) frame ranges covering pairs (i-1, i), i = 1 .. n-1."""
    return [(a, min(a + chunk, n_frames)) for a in range(1, n_frames, chunk)]


def run_batch(dives: list[str | Path], out: str | Path, cfg: RunConfig | None = None, scheduler: str | None = None,
              workers: int = 2, chunk: int = 600, progress: Callable[[int, int], None] | None = None) -> dict:
    from .io.dataset import Dataset
    from .streaming import odometry_rows, run_sensors, run_stream

    Client, LocalCluster, as_completed = _dask()
    cfg = cfg or RunConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict] = {}
    plans = []
    used: set[str] = set()
    for d in dives:
        try:
            ds = Dataset(d, check_images=False)
        except IcenavError as e:
            results[Path(d).name] = {"dataset": str(d), "state": "failed", "error": str(e)}
            continue
        name = ds.name if ds.name not in used else f"{ds.name}-{len(used)}"
        used.add(name)
        plans.append((name, ds))
        results[name] = {"dataset": str(ds.path), "state": "queued"}  # the summary lists dives in the order given
    cluster = None
    split = False
    t0 = time.perf_counter()
    if scheduler:
        client = Client(scheduler)
    else:
        import dask

        # a dive sizes its own threads (stream threads, OpenCV's); Dask's worker environment (one BLAS
        # thread, glibc trimming freed memory from 64 kB) made each dive 1.3-1.7x slower than alone
        # (bench_batch.py, 2026-12-24)
        with dask.config.set({"distributed.nanny.pre-spawn-environ": {}}):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    try:
        # a long dive's odometry is split only when there are fewer dives than workers (so that idle
        # workers share it); otherwise every worker has whole dives to do, and chunks only repeat work
        # (their replays, reading the frames twice): bench_batch.py, 4 dives of 40 m on 2 workers, 0.88x
        # one after another with chunks of 600 pairs, 1.30x without (2026-12-24)
        n_workers = workers if not scheduler else max(1, len(client.scheduler_info().get("workers", {})))
        split = len(plans) < n_workers
        futures = {}
        for name, ds in plans:
            try:
                sids = run_sensors(ds, cfg)
            except IcenavError as e:
                results[name] = {"dataset": str(ds.path), "state": "failed", "error": str(e)}
                continue
            odo = {}
            for kind, sid in enumerate(sids):
                if sid is None:
                    continue
                n = len(run_stream(ds, cfg, kind, sid))
                if split and n - 1 > chunk:
                    parts = [client.submit(odometry_rows, str(ds.path), cfg, kind, sid, a, b, pure=False)
                             for a, b in _chunks(n, chunk)]
                    odo[kind] = client.submit(_concat, parts, pure=False)
            fut = client.submit(_run_one, str(ds.path), str(out / name), cfg, odo or None, pure=False)
            futures[fut] = (name, ds)
        done = 0
        for fut in as_completed(list(futures)):
            name, ds = futures[fut]
            try:
                r = fut.result()
                results[name] = {"dataset": str(ds.path), "state": "finished", "run": str(out / name),
                                 "frames": r["frames"], "wall_s": r["task_wall_s"], "real_time_factor": r["real_time_factor"]}
            except IcenavError as e:
                results[name] = {"dataset": str(ds.path), "state": "failed", "error": str(e)}
            except Exception as e:  # noqa: BLE001 - one dive's bug does not stop the batch; it is reported
                results[name] = {"dataset": str(ds.path), "state": "failed", "error": f"{type(e).__name__}: {e}"}
            done += 1
            if progress:
                progress(done, len(futures))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    summary = {"dives": results, "wall_s": round(time.perf_counter() - t0, 2), "workers": workers if not scheduler else None,
               "scheduler": scheduler or "local", "chunk_pairs": chunk, "split": split}
    write_yaml(out / "batch.yaml", summary)
    return summary


def _concat(parts: list[list[list[str]]]) -> list[list[str]]:
    return [row for p in parts for row in p]
