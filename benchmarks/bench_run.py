"""`icenav run` end to end on a 10 Hz camera + 10 Hz sonar mission (budget: >= 3x real time on this
machine), with its peak memory and where the time goes.  Each configuration runs in its own process
(peak RSS is per process); the dataset is simulated once and cached.

    .venv/bin/python benchmarks/bench_run.py [--distance 40] [--dataset PATH] [--variants] [--serial-too] [--no-map-too]
        [--sonar-every-frame-too]
"""

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from machine import line as machine_line

CACHE = Path(tempfile.gettempdir()) / "icenav-bench-run"

CHILD = r"""
import json, resource, sys, time
from icenav.config import RunConfig
from icenav.streaming import run_dive
cfg = RunConfig(**json.loads(sys.argv[3]))
t = time.perf_counter()
res = run_dive(sys.argv[1], sys.argv[2], cfg)
res["wall_total_s"] = time.perf_counter() - t
res["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps(res))
"""


def dataset(distance: float, given: str | None) -> Path:
    if given:
        return Path(given)
    ds = CACHE / f"surge-all-up-{distance:g}m-10hz"
    # simulated once and then kept while it is what this command would make (--reuse)
    subprocess.run([sys.executable, "-m", "icenav.cli", "simulate", "surge-all-up", "--distance", str(distance),
                    "--sonar-rate", "10", "--camera-rate", "10", "--out", str(ds), "--reuse"], check=True)
    return ds


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--distance", type=float, default=40.0, help="m of the all-ice surge (0.5 m/s)")
    ap.add_argument("--dataset", help="use this dataset instead")
    ap.add_argument("--serial-too", action="store_true", help="also without the stream threads")
    ap.add_argument("--no-map-too", action="store_true", help="also without mapping")
    ap.add_argument("--sonar-every-frame-too", action="store_true",
                    help="also with every sonar frame paired (sonar.max_rate 0; the default pairs at most 2.5 Hz)")
    ap.add_argument("--variants", action="store_true", help="also: mapping every frame, camera on half-size frames")
    args = ap.parse_args()
    ds = dataset(args.distance, args.dataset)
    runs = [("defaults", {})]
    if args.variants:
        runs += [("map_every 1 (every frame)", {"map_every": 1}), ("camera image_scale 0.5", {"camera": {"image_scale": 0.5}})]
    if args.serial_too:
        runs.append(("serial", {"parallel": False}))
    if args.no_map_too:
        runs.append(("no mapping", {"map": False}))
    if args.sonar_every_frame_too:
        runs.append(("sonar every frame", {"sonar": {"max_rate": 0}}))
    rows = []
    for label, cfg in runs:
        with tempfile.TemporaryDirectory() as tmp:
            out = subprocess.run([sys.executable, "-c", CHILD, str(ds), str(Path(tmp) / "run"), json.dumps(cfg)],
                                 capture_output=True, text=True)
            if out.returncode != 0:
                sys.exit(out.stderr)
            rows.append((label, json.loads(out.stdout.strip().splitlines()[-1])))
    print(f"\ndataset {ds}; {machine_line()}")
    print("| run | frames | sonar frames paired | mission s | wall s | x real time | frames/s | peak RSS MB | budget 3x |")
    print("|---|---|---|---|---|---|---|---|---|")
    for label, r in rows:
        f = r.get("sonar", {}).get("frames") or {}
        paired = f"{f['taken']} of {f['of']}" if f else "-"
        print(f"| {label} | {r['frames']} | {paired} | {r['mission_s']:.1f} | {r['wall_s']:.1f} | {r['real_time_factor']:.2f} | "
              f"{r['frames'] / r['wall_s']:.1f} | {r['peak_rss_mb']:.0f} | {'ok' if r['real_time_factor'] >= 3 else 'MISSED'} |")
    print("\nseconds per stage (stream threads overlap the main loop; budget: 3x real time = "
          f"{rows[0][1]['mission_s'] / 3:.1f} s wall)")
    stages = sorted({k for _, r in rows for k in r["stage_seconds"]})
    print("| stage | " + " | ".join(label for label, _ in rows) + " |")
    print("|---|" + "---|" * len(rows))
    for st in sorted(stages, key=lambda k: -rows[0][1]["stage_seconds"].get(k, 0)):
        print(f"| {st} | " + " | ".join(f"{r['stage_seconds'].get(st, 0):.1f}" for _, r in rows) + " |")
    print("\nCPU seconds per thread (the whole process: setup and the end's products included; the busiest "
          "thread bounds the wall time from below, the sum over the 2 cores too)")
    threads = list(dict.fromkeys(k for _, r in rows for k in r["thread_cpu_s"]))
    print("| thread | " + " | ".join(label for label, _ in rows) + " |")
    print("|---|" + "---|" * len(rows))
    for th in [*threads, "all"]:
        vals = [sum(r["thread_cpu_s"].values()) if th == "all" else r["thread_cpu_s"].get(th) for _, r in rows]
        print(f"| {th} | " + " | ".join("-" if v is None else f"{v:.1f}" for v in vals) + " |")


if __name__ == "__main__":
    main()
