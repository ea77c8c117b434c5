"""Peak memory (and throughput) of simulating a reference scenario end to end, written to disk.

The world is procedural with a bounded tile cache and frames stream to disk, so the peak should not
grow with mission length.  Default: the largest reference scenario, rectangle-all-up (600 m,
12 000 camera and 2 400 sonar frames); ``--distance`` shortens it.  Budget: < 2 GB.

    .venv/bin/python benchmarks/bench_memory.py [SCENARIO] [--distance M] [--keep DIR]
"""

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import line as machine_line


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scenario", nargs="?", default="rectangle-all-up")
    ap.add_argument("--distance", type=float, default=None)
    ap.add_argument("--keep", type=Path, default=None, help="keep the dataset here")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="icenav-bench-"))
    out = args.keep or tmp / "ds"
    cmd = [sys.executable, "-m", "icenav.cli", "simulate", args.scenario, "--out", str(out), "--force"]
    if args.distance is not None:
        cmd += ["--distance", str(args.distance)]
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"simulation failed: {proc.stdout}")
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    frames = sum(1 for _ in out.rglob("[0-9]" * 6 + ".png"))
    size_gb = sum(p.stat().st_size for p in out.rglob("*") if p.is_file()) / 1e9
    print(f"\n{machine_line()}")
    print("\n| scenario | distance | frames | wall (s) | frames/s | peak RSS (MB) | on disk (GB) | budget < 2048 MB |")
    print("|---|---|---|---|---|---|---|---|")
    dist = f"{args.distance:g} m" if args.distance else "full"
    print(f"| {args.scenario} | {dist} | {frames} | {wall:.0f} | {frames / wall:.1f} | {peak_mb:.0f} | {size_gb:.2f} | "
          f"{'ok' if peak_mb < 2048 else 'MISSED'} |")
    if args.keep is None:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
