"""Fusion speed and memory on synthetic odometry streams (camera 10 Hz, sonar 5 Hz, noisy, with dropouts).

Prints nodes/s end to end (Python included: step building, factor creation, solving, marginals),
iSAM2 update times per node (median, p99) around 10k and 100k nodes, and peak memory per mode; the
fixed-lag run streams a 10-hour mission and samples its resident memory as it goes.

    .venv/bin/python benchmarks/bench_fusion.py [--modes batch isam2 fixed-lag] [--hours 10] [--isam2-max 100000]
"""

import argparse
import gc
import os
import resource
import sys
import time

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[var] = "1"

import numpy as np  # noqa: E402

from icenav.config import FusionConfig  # noqa: E402
from icenav.core.geometry import euler_zyx_to_matrix, rot_z, se3  # noqa: E402
from icenav.core.types import ALL_AXES, SONAR_AXES, Motion  # noqa: E402
from icenav.fusion import fuse  # noqa: E402
from machine import line as machine_line  # noqa: E402


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def stream(seconds: float, cam_rate=10.0, son_rate=5.0, seed=0):
    """Motions in arrival order (by t1), generated lazily: constant surge 0.5 m/s with a slow turn,
    noise on both sensors, camera blind 20 s and sonar silent 20 s once an hour."""
    rng = np.random.default_rng(seed)
    yaw_rate = np.radians(0.5)
    cs, ss = 1.0 / cam_rate, 1.0 / son_rate
    tc, ts = 0.013, 0.041
    while min(tc, ts) + max(cs, ss) < seconds:
        if tc + cs <= ts + ss:
            a, b = tc, tc + cs
            tc = b
            phase = a % 3600
            if 600 <= phase < 620:
                yield "c", Motion.rejected(a, b, "black frame", axes=ALL_AXES.copy())
                continue
            dt = b - a
            y, p, r = yaw_rate * dt + rng.normal(0, 2e-4), rng.normal(0, 1e-3), rng.normal(0, 1e-3)
            T = se3(euler_zyx_to_matrix(y, p, r), [0.5 * dt + rng.normal(0, 1e-3), rng.normal(0, 1e-3), rng.normal(0, 1e-3)])
            yield "c", Motion(a, b, T, ALL_AXES.copy(), True, int(rng.integers(80, 400)), None, True, extra={"model": "homography"})
        else:
            a, b = ts, ts + ss
            ts = b
            phase = a % 3600
            if 1800 <= phase < 1820:
                yield "s", Motion.rejected(a, b, "no returns", axes=SONAR_AXES.copy())
                continue
            dt = b - a
            T = se3(rot_z(yaw_rate * dt + rng.normal(0, 1e-4)), [0.5 * dt + rng.normal(0, 1e-3), rng.normal(0, 1e-3), 0])
            cov = np.full((6, 6), np.nan)
            cov[np.ix_([0, 1, 5], [0, 1, 5])] = np.diag([1e-6, 1e-6, 1e-8])
            yield "s", Motion(a, b, T, SONAR_AXES.copy(), True, int(rng.integers(150, 600)), cov, True)


def split(seconds):
    son, cam = [], []
    for kind, m in stream(seconds):
        (son if kind == "s" else cam).append(m)
    return son, cam


def run_mode(mode: str, nodes: int):
    seconds = nodes / 10.0
    son, cam = split(seconds)
    gc.collect()
    base = rss_mb()
    cfg = FusionConfig(smoother=mode, aiding={"depth": False})
    t, c = time.perf_counter(), time.process_time()
    res = fuse(son, cam, cfg)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    ut = np.array(res.update_times) * 1000
    row = {"mode": mode, "nodes": res.nodes, "wall_s": wall, "nodes_per_s": res.nodes / wall, "nodes_per_cpu_s": res.nodes / cpu,
           "rss_growth_mb": rss_mb() - base, "peak_mb": peak_mb()}
    if ut.size:
        for n in (10_000, 100_000):
            if ut.size >= n:
                w = ut[max(0, n - 1000):n]
                row[f"update@{n // 1000}k median/p99 ms"] = f"{np.median(w):.2f} / {np.percentile(w, 99):.2f}"
        row["update median/p99 ms"] = f"{np.median(ut):.2f} / {np.percentile(ut, 99):.2f}"
    return row


def run_fixed_lag_stream(hours: float, lag: float = 10.0):
    """The arrival-ordered stream straight through ``fuse_stream`` (nodes counted, not kept), RSS
    sampled every half hour of mission time."""
    from icenav.fusion import fuse_stream

    cfg = FusionConfig(smoother="fixed-lag", lag=lag, aiding={"depth": False})
    count = [0]
    samples = []
    next_sample = [0.0]

    def arrivals():
        for kind, m in stream(hours * 3600):
            if m.t1 >= next_sample[0]:
                samples.append((m.t1 / 3600, rss_mb(), count[0]))
                next_sample[0] += 1800
            yield ("sonar" if kind == "s" else "camera"), m

    def on_node(node, src):
        count[0] += 1

    t = time.perf_counter()
    res = fuse_stream(arrivals(), cfg, on_node=on_node)
    wall = time.perf_counter() - t
    return wall, count[0], samples, np.array(res.update_times) * 1000


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--modes", nargs="*", default=["batch", "isam2", "fixed-lag"])
    ap.add_argument("--nodes", nargs="*", type=int, default=[10_000, 100_000])
    ap.add_argument("--hours", type=float, default=10.0, help="fixed-lag streaming run (0: skip)")
    ap.add_argument("--isam2-max", type=int, default=20_000,
                    help="largest whole-mission iSAM2 run: its update time grows with the mission (1.3 ms at 10k "
                         "nodes, 35 ms at 90k), so 100k nodes take about 40 minutes")
    args = ap.parse_args()
    rows = []
    for mode in args.modes:
        for n in args.nodes:
            if mode == "batch" and n > 20_000:
                continue  # batch is for missions, not for 100k-node stress
            if mode == "isam2" and n > args.isam2_max:
                print(f"isam2 at {n} nodes skipped (--isam2-max {args.isam2_max})", flush=True)
                continue
            r = run_mode(mode, n)
            rows.append(r)
            print(r, flush=True)
    print(f"\n{machine_line()}")
    print("\n| mode | nodes | wall s | nodes/s wall (>= 2000) | nodes per CPU-s | RSS growth MB | process peak MB | iSAM2 update median / p99 ms |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        upd = "; ".join(f"{k.split(' ')[0]} {v}" for k, v in r.items() if k.startswith("update"))
        print(f"| {r['mode']} | {r['nodes']} | {r['wall_s']:.1f} | {r['nodes_per_s']:.0f} | {r['nodes_per_cpu_s']:.0f} | {r['rss_growth_mb']:.0f} | "
              f"{r['peak_mb']:.0f} | {upd or '-'} |")
    if args.hours > 0:
        wall, n, samples, ut = run_fixed_lag_stream(args.hours)
        print(f"\nfixed-lag (10 s window), {args.hours:g} h stream at 10 Hz camera + 5 Hz sonar: {n} nodes in {wall:.0f} s "
              f"({n / wall:.0f} nodes/s), update median {np.median(ut):.2f} ms, p99 {np.percentile(ut, 99):.2f} ms")
        print("| mission hour | RSS MB | nodes final |")
        print("|---|---|---|")
        for h, mb, c in samples:
            print(f"| {h:.1f} | {mb:.0f} | {c} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
