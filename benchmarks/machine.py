"""How fast this machine is right now: a fixed single-core workload (numpy element-wise float32, a
Gaussian blur and pyramidal Lucas-Kanade on a fixed random texture, a PNG encode), in ms.  Printed
with each benchmark's table, because this machine's speed varies: the same code on the same kind of
data ran `icenav run` at 1.36-1.44x real time on 2026-12-17 and 0.51x on 2026-12-18.  Compare
figures across sessions only beside their index (lower is faster).

    .venv/bin/python benchmarks/machine.py [--repeat N]
"""

import argparse
import time

import cv2
import numpy as np


def speed_index(repeat: int = 3) -> float:
    """Median ms of the workload over ``repeat`` runs, OpenCV on one thread (restored after)."""
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        rng = np.random.default_rng(0)
        a = rng.standard_normal(1_000_000).astype(np.float32)
        img = cv2.GaussianBlur((rng.random((480, 640)) * 255).astype(np.uint8), (0, 0), 2.0)
        shifted = np.roll(img, (2, 3), axis=(0, 1))
        pts = (rng.random((500, 1, 2)) * [600, 440] + 20).astype(np.float32)
        out = []
        for _ in range(repeat):
            t = time.perf_counter()
            for _ in range(10):
                b = np.sqrt(a * a + 1.0) * np.exp(-0.5 * a) + a
            blur = cv2.GaussianBlur(img, (0, 0), 3.0)
            cv2.calcOpticalFlowPyrLK(img, shifted, pts, None, winSize=(21, 21), maxLevel=3)
            cv2.imencode(".png", blur)
            out.append(1e3 * (time.perf_counter() - t))
        del b
        return float(np.median(out))
    finally:
        cv2.setNumThreads(threads)


def line() -> str:
    return f"machine speed index {speed_index():.0f} ms (benchmarks/machine.py; lower is faster)"


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    print(f"{speed_index(ap.parse_args().repeat):.1f} ms")
