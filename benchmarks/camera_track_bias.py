"""Where the camera odometry's small systematic errors come from: rendered up-camera pairs (a turn, a
surge, both, as on the s-curve) over one ice type, under the simulator's lamp and vignetting and under
uniform light, with the Lucas-Kanade tracks compared with the exact projections of the same points
(flat ice, so the exact image motion is known) and the fitted yaw and step compared with the truth,
sparse and ECC-refined (the refinement's motion gate off; "ECC kept": pairs whose refinement passed
its correlation gate, the others are the sparse fit).

    .venv/bin/python benchmarks/camera_track_bias.py [--ice platelet ...] [--pairs 20] [--relief 0] [--param key=value ...]

Measured 2026-12-15 (platelet, flat, 30 pairs of 0.25 deg + 5 cm): tracks short of the motion by
0.148 px of 9.2 px under the lamp, 0.002 px under uniform light, so the fitted turn was 1.7 % short
(0.1 % under uniform light); a flat field from the mean of 16 frames removed two thirds of the track
bias but only a third of the yaw bias, and on the s-curve mission's own platelet frames it did not
change the yaw or step ratios at all (the step ratio there, 0.976, is the relief and the altimeter).
Measured 2026-12-16, ``--param flatten_sigma=8`` (default 20): platelet track bias -0.151 -> -0.015 px,
yaw 0.977 -> 0.996, step 1.016 -> 1.002 (turn + surge, lamp); frazil unchanged; but camera odometry of
the whole s-curve mission with it: platelet yaw ratio 0.984 -> 0.986, step 0.968 -> 0.970, fused
0.296/0.213/0.140 -> 0.291/0.214/0.138 % (noise), so the default stays.
"""

import argparse
import dataclasses
import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[var] = "1"

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from icenav.camera.odometry import CameraOdometry  # noqa: E402
from icenav.config import CameraConfig, parse_assignments  # noqa: E402
from icenav.core.geometry import euler_zyx_to_matrix, matrix_to_euler_zyx, se3, se3_inverse  # noqa: E402
from icenav.sim.camera import CameraRenderer  # noqa: E402
from icenav.sim.mission import camera_spec  # noqa: E402
from icenav.sim.world import IceWorld  # noqa: E402

MOTIONS = {"turn": (0.25, 0.0), "surge": (0.0, 0.05), "both": (0.25, 0.05)}  # deg, m per frame (10 Hz)
ALTITUDE = 2.5


def renderer(world, lighting: str, lamp_y: float | None = None):
    """Up camera's spec and renderer; ``lamp_y``: the lamp's sideways offset from the camera, m
    (default the simulator's)."""
    spec = camera_spec(CameraConfig(id="up", tilt_deg=90))
    if lamp_y is not None:
        x, _, z = spec.optics.lamp_offset
        spec = dataclasses.replace(spec, optics=dataclasses.replace(spec.optics, lamp_offset=(x, lamp_y, z)))
    if lighting == "uniform":  # no lamp, light through the ice only, no vignetting
        spec = dataclasses.replace(spec, optics=dataclasses.replace(spec.optics, lamp_power=0.0, ambient=1.5))
    r = CameraRenderer(world, spec, seed=3)
    if lighting == "uniform":
        r.gain[:] = spec.optics.exposure
    return spec, r


def exact_pixels(K, px, C0, C1, ice_z):
    """Where the flat ice seen at pixels ``px`` of camera pose C0 appears from C1 (lens model included)."""
    x, y = K.undistort((px[:, 0] - K.cx) / K.fx, (px[:, 1] - K.cy) / K.fy)
    rays = C0[:3, :3] @ np.vstack([x, y, np.ones(len(x))])
    s = (ice_z - C0[2, 3]) / rays[2]
    P = C0[:3, 3:4] + rays * s
    X1 = se3_inverse(C1) @ np.vstack([P, np.ones(len(x))])
    ud, vd = K.distort(X1[0] / X1[2], X1[1] / X1[2])
    return np.column_stack([K.fx * ud + K.cx, K.fy * vd + K.cy])


def measure(ice: str, lighting: str, motion: str, n: int, relief: float, params: dict | None = None) -> dict:
    world = IceWorld(ice, 3, [], relief_scale=relief)
    spec, r = renderer(world, lighting)
    K, Tbc = spec.intrinsics, spec.T_body_sensor
    p = {"keyframe_max": 0, **(params or {})}
    ests = {"sparse": CameraOdometry(K, Tbc, "homography", **{**p, "refine": "none"}),
            "ecc": CameraOdometry(K, Tbc, "homography", **{"ecc_rotation_share": 0.0, **p})}
    dyaw, step = MOTIONS[motion]
    out = {k: {"yaw": [], "step": []} for k in ests}
    bias, valid, refined = [], 0, 0
    for k in range(n):
        T0 = se3(euler_zyx_to_matrix(np.radians(37 * k), 0, 0), [20.0 + 3 * k, 5.0 - 2 * k, world.ice_draft + ALTITUDE])
        T1 = T0 @ se3(euler_zyx_to_matrix(np.radians(dyaw), 0, 0), [step, 0, 0])
        a, b = r.render(T0, 2 * k)[0], r.render(T1, 2 * k + 1)[0]
        ms = {name: e.estimate(a, b, 0.0, 0.1, ALTITUDE) for name, e in ests.items()}
        if not all(m.valid for m in ms.values()):
            continue
        valid += 1
        refined += ms["ecc"].extra.get("refine") == "ecc"
        for name, m in ms.items():
            out[name]["yaw"].append(np.degrees(matrix_to_euler_zyx(m.T[:3, :3])[0]))
            out[name]["step"].append(float(m.T[0, 3]))
        if relief == 0.0:  # the tracks against the exact image motion, along it
            e = ests["sparse"]
            g0, g1 = e.prepare(a), e.prepare(b)
            a0, a1, _ = e.track(g0, g1, e.features(g0))
            exact = exact_pixels(K, a0, T0 @ Tbc, T1 @ Tbc, world.ice_draft)
            flow = exact - a0
            along = flow / np.maximum(np.linalg.norm(flow, axis=1, keepdims=True), 1e-9)
            bias.append(float(np.mean(np.sum((a1 - exact) * along, axis=1))))
    row = {"valid": valid, "refined": refined, "bias_px": float(np.mean(bias)) if bias else float("nan")}
    for name in ests:
        y, s = np.array(out[name]["yaw"]), np.array(out[name]["step"])
        row[f"yaw {name}"] = y.mean() / dyaw if dyaw and len(y) else (1e3 * y.mean() if len(y) else float("nan"))
        row[f"step {name}"] = s.mean() / step if step and len(s) else (1e3 * s.mean() if len(s) else float("nan"))
    return row


def arguments(pairs: int, relief: float, relief_help: str) -> argparse.ArgumentParser:
    """The options these rendered-pair benchmarks share (ice types, pairs per row, relief, parameters)."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--ice", nargs="*", default=["platelet"])
    ap.add_argument("--pairs", type=int, default=pairs)
    ap.add_argument("--relief", type=float, default=relief, help=relief_help)
    ap.add_argument("--param", action="append", default=[], help="CameraOdometryParams override, key=value (YAML value: 1.3, plane, [1, 2])")
    return ap


def parsed(ap: argparse.ArgumentParser) -> tuple[argparse.Namespace, dict]:
    """The options, their parameter overrides, and OpenCV held to one thread."""
    args = ap.parse_args()
    cv2.setNumThreads(1)
    return args, parse_assignments(args.param)


def main():
    args, params = parsed(arguments(20, 0.0, "relief scale (0: flat ice, tracks checked against exact motion)"))
    print(f"\nrendered pairs, {args.pairs} per row, relief {args.relief:g}: turn 0.25 deg, surge 5 cm, both; "
          "ratios estimated / true (turn rows: step in mm; surge rows: yaw in mdeg)\n")
    print("| ice | lighting | motion | valid | ECC kept | track bias along motion px | yaw sparse | yaw ecc | step sparse | step ecc |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for ice in args.ice:
        for lighting in ("lamp", "uniform"):
            for motion in MOTIONS:
                r = measure(ice, lighting, motion, args.pairs, args.relief, params)
                print(f"| {ice} | {lighting} | {motion} | {r['valid']}/{args.pairs} | {r['refined']} | {r['bias_px']:+.3f} | "
                      f"{r['yaw sparse']:.4f} | {r['yaw ecc']:.4f} | {r['step sparse']:.4f} | {r['step ecc']:.4f} |", flush=True)


if __name__ == "__main__":
    main()
