"""Chessboard views through the simulated lens, so calibration can be exercised end to end.

Each pixel is supersampled (2 x 2) through the same distorted lens the mission cameras use; the board
plane is intersected exactly, so the corners' true image positions are known.  A few views put the
board partly outside the image, as happens in real calibration sessions, to exercise rejection.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import CameraConfig
from ..core.errors import ConfigError
from ..core.geometry import euler_zyx_to_matrix
from ..io.files import StagedFolder, write_png, write_yaml
from .mission import camera_spec


def board_corners(pattern: tuple[int, int], square: float) -> np.ndarray:
    """(N, 3) inner-corner coordinates on the board plane, OpenCV's order (row by row)."""
    cols, rows = pattern
    g = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(float)
    return np.column_stack([g * square, np.zeros(len(g))])


def render_board(K, R_cb: np.ndarray, t_cb: np.ndarray, pattern, square: float, rng: np.random.Generator,
                 rays: np.ndarray) -> np.ndarray:
    """Grey BGR image of a chessboard with pose (R_cb, t_cb) (board -> camera)."""
    cols, rows = pattern
    Rt = R_cb.T
    o = Rt @ t_cb  # camera origin is at -Rt t in board coordinates
    acc = np.zeros(rays.shape[1:3])
    for r in rays:  # supersamples
        d = r @ Rt.T  # rays in board coordinates
        with np.errstate(divide="ignore", invalid="ignore"):
            s = o[2] / d[..., 2]
        a = s * d[..., 0] - o[0]
        b = s * d[..., 1] - o[1]
        # squares: inner corners at multiples of `square`; the board has one extra square each side
        i = np.floor(a / square + 1)
        j = np.floor(b / square + 1)
        on_board = (s > 0) & (i >= 0) & (i <= cols) & (j >= 0) & (j <= rows)
        margin = (s > 0) & (a > -2 * square) & (a < (cols + 1) * square) & (b > -2 * square) & (b < (rows + 1) * square)
        black = ((i + j) % 2 == 0) & on_board
        v = np.where(margin, 0.85, 0.12)
        v = np.where(black, 0.08, v)
        acc += v
    img = acc / len(rays)
    img = img * (0.9 + 0.1 * np.linspace(1, 0.6, img.shape[1])[None, :])  # uneven light
    img += rng.normal(0, 0.012, img.shape)
    g = np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8)
    return np.repeat(g[..., None], 3, axis=2)


#: a dome-port camera: wide field, equidistant fisheye lens
FISHEYE = dict(hfov_deg=110.0, distortion_model="fisheye", distortion=[0.04, -0.012, 0.002, -0.0004])


def write_calibration_set(out: str | Path, camera: str = "up", views: int = 20, seed: int = 0,
                          pattern: tuple[int, int] = (9, 6), square: float = 0.025, overwrite: bool = False,
                          lens: str = "radtan") -> Path:
    if camera not in ("up", "fwd"):
        raise ConfigError(f"--camera {camera!r}: expected up or fwd")
    if lens not in ("radtan", "fisheye"):
        raise ConfigError(f"--lens {lens!r}: expected radtan or fisheye")
    if views < 3:
        raise ConfigError(f"--views {views}: at least 3 views are needed for a calibration")
    spec = camera_spec(CameraConfig(id=f"cam_{camera}", tilt_deg=90.0 if camera == "up" else 0.0,
                                    **(FISHEYE if lens == "fisheye" else {})))
    K = spec.intrinsics
    rng = np.random.default_rng(seed)
    offs = [(-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25)]
    v, u = np.mgrid[0:K.height, 0:K.width].astype(float)
    rays = np.stack([K.pixel_rays(u + du, v + dv) for du, dv in offs])
    obj = board_corners(pattern, square)
    centre = obj.mean(axis=0)
    writer = StagedFolder(out, overwrite=overwrite)
    try:
        records = []
        n_partial = max(1, views // 10)
        for k in range(views):
            partial = k >= views - n_partial
            for _ in range(500):
                R = euler_zyx_to_matrix(rng.uniform(-0.5, 0.5), rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6))
                dist = rng.uniform(0.28, 0.6)
                ux, uy = rng.uniform(-0.35, 0.35, 2) * dist
                t = np.array([ux, uy, dist]) - R @ centre
                px = K.project((obj @ R.T) + t)
                inside = (px[:, 0] > 8) & (px[:, 0] < K.width - 8) & (px[:, 1] > 8) & (px[:, 1] < K.height - 8)
                if (inside.all() and not partial) or (partial and 0.3 < inside.mean() < 0.8):
                    break
            img = render_board(K, R, t, pattern, square, rng, rays)
            name = f"{k:06d}.png"
            write_png(writer.tmp / name, img)
            records.append({"image": name, "board_fully_visible": bool(inside.all()),
                            "R_camera_board": R.round(9).tolist(), "t_camera_board": t.round(9).tolist()})
        write_yaml(writer.tmp / "truth.yaml", {
            "pattern": list(pattern), "square": square, "camera": spec.id,
            "intrinsics": K.to_dict(), "views": records,
        })
        return writer.commit()
    except BaseException:
        writer.abort()
        raise
