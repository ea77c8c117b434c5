"""The sonar's yaw on turns on the spot, by the turn per frame: rendered frames of one ice type while
the vehicle turns at a fixed rate over the same sweep of ice, lk-rigid with the run configuration's
parameters (plus overrides), and the ratio of the estimated to the true turn with its standard error.
A ratio that changes with the turn per frame over the same ice is a tracking bias that depends on the
fractional image shift (sub-pixel interpolation), not the scene.

    .venv/bin/python benchmarks/sonar_turn_bias.py [--ice first-year ...] [--turns 0.8 0.88 0.96 1.6]
        [--sweep 64] [--param key=value ...]

Measured 2026-12-24 (first-year, 192 deg of sweep, rendered at the yaw-only missions' spot, altitude
2.5 m; standard error ~0.0003, though the errors are correlated over tens of frames): 0.8 / 0.88 /
0.96 / 1.6 deg per pair 0.9970 / 1.0021 / 0.9980 / 0.9999; with ``--param upsample_refine=2`` 0.8 /
0.88: 0.9996 / 1.0001.  Frazil with upsample_refine 2: 0.8 / 0.88 / 1.0: 1.0004 / 0.9986 / 1.0010.
"""

import argparse
import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[var] = "1"

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from icenav.config import RunConfig, SimulationConfig, parse_assignments  # noqa: E402
from icenav.core.geometry import matrix_to_euler_zyx, rot_z, se3  # noqa: E402
from icenav.sim.mission import sonar_spec  # noqa: E402
from icenav.sim.sonar import SonarRenderer  # noqa: E402
from icenav.sim.world import IceWorld  # noqa: E402
from icenav.sonar.odometry import make_estimator  # noqa: E402

ALTITUDE = 2.5  # m, body below the ice draft


def turn_ratio(renderer: SonarRenderer, world: IceWorld, turn_deg: float, sweep_deg: float, params: dict):
    """(valid pairs, pairs, mean estimated / true turn, its standard error) of turns of ``turn_deg``
    per pair over ``sweep_deg``."""
    g = renderer.spec.geometry
    n = max(2, int(round(sweep_deg / turn_deg)))
    est = make_estimator("lk-rigid", g, **params)
    alt = ALTITUDE + float(g.position[2])
    prev, yaws = None, []
    for k in range(n + 1):
        img = renderer.render(se3(rot_z(np.radians(turn_deg * k)), [0.0, 0.0, world.ice_draft + ALTITUDE]), k)[0]
        if prev is not None:
            m = est.estimate(prev, img, 0.2 * (k - 1), 0.2 * k, alt)
            if m.valid:
                yaws.append(np.degrees(matrix_to_euler_zyx(m.T[:3, :3])[0]) / turn_deg)
        prev = img
    y = np.array(yaws)
    if len(y) == 0:
        return 0, n, float("nan"), float("nan")
    return len(y), n, float(y.mean()), float(y.std() / np.sqrt(len(y)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--ice", nargs="*", default=["first-year"])
    ap.add_argument("--turns", nargs="*", type=float, default=[0.8, 0.88, 0.96, 1.6], help="deg per frame pair")
    ap.add_argument("--sweep", type=float, default=64.0, help="deg of turn per row (the same ice for every row)")
    ap.add_argument("--param", action="append", default=[], help="lk-rigid parameter, key=value (YAML value)")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    params = {**RunConfig().sonar.params(), **parse_assignments(args.param)}
    spec = sonar_spec(SimulationConfig().sonar)
    print(f"\nsonar turns on the spot, {args.sweep:g} deg per row, lk-rigid {params}\n")
    print("| ice | deg per pair | valid | estimated / true turn | se |")
    print("|---|---|---|---|---|")
    for ice in args.ice:
        world = IceWorld(ice, 0, [], ice_draft=3.0)
        renderer = SonarRenderer(world, spec, seed=1)
        for turn in args.turns:
            valid, n, ratio, se = turn_ratio(renderer, world, turn, args.sweep, params)
            print(f"| {ice} | {turn:g} | {valid}/{n} | {ratio:.5f} | {se:.5f} |", flush=True)


if __name__ == "__main__":
    main()
