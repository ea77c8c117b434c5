"""`icenav batch` on 4 short dives with 2 local Dask workers against running them one after another:
the speed-up, and a check that every file is the same.  Dives are simulated once and cached.

    .venv/bin/python benchmarks/bench_batch.py [--dives 4] [--distance 10] [--chunk 600]
"""

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import line as machine_line

CACHE = Path(tempfile.gettempdir()) / "icenav-bench-batch"


def files(run: Path) -> dict:
    return {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*"))
            if p.is_file() and p.name != "run.yaml" and p.suffix != ".png"}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dives", type=int, default=4)
    ap.add_argument("--distance", type=float, default=10.0)
    ap.add_argument("--chunk", type=int, default=600)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    dives = []
    for k in range(args.dives):
        d = CACHE / f"surge-all-up-{args.distance:g}m-seed{k}"
        subprocess.run([sys.executable, "-m", "icenav.cli", "simulate", "surge-all-up", "--distance", str(args.distance),
                        "--seed", str(k), "--out", str(d), "--reuse"], check=True)  # kept while current
        dives.append(d)
    from icenav.batch import run_batch
    from icenav.streaming import run_dive

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t = time.perf_counter()
        for d in dives:
            run_dive(d, tmp / "serial" / d.name)
        serial = time.perf_counter() - t
        t = time.perf_counter()
        res = run_batch(dives, tmp / "batch", workers=args.workers, chunk=args.chunk)
        batch = time.perf_counter() - t
        same = all(files(tmp / "serial" / d.name) == files(tmp / "batch" / r) for d, r in zip(dives, res["dives"]))
        frames = sum(r["frames"] for r in res["dives"].values())
    print(f"\n{machine_line()}")
    print(f"\n{args.dives} dives of {args.distance:g} m ({frames} frames), {args.workers} local workers, chunk {args.chunk} pairs")
    print("| mode | wall s | speed-up | identical files |")
    print("|---|---|---|---|")
    print(f"| one after another | {serial:.1f} | 1.00 | - |")
    print(f"| icenav batch | {batch:.1f} | {serial / batch:.2f} | {'yes' if same else 'NO'} |")


if __name__ == "__main__":
    main()
