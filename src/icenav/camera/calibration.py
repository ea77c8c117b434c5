"""Chessboard calibration: pinhole with radial-tangential distortion, or a fisheye model for dome ports.

Corners are found per view and refined to sub-pixel; views where the board is not found are kept out
with that reason; after a first solve, views whose mean reprojection error is far above the others'
(over 3x the median and over 1 px) are left out and the solve is repeated.  The per-view and mean
reprojection errors are reported as in the dissertation's Figure 48.  No I/O here: images come in
as arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..core.errors import ConfigError
from ..core.lens import CameraIntrinsics

MIN_VIEWS = 3


@dataclass
class ViewResult:
    name: str
    used: bool
    error_px: float | None = None
    reason: str = ""


@dataclass
class CalibrationResult:
    intrinsics: CameraIntrinsics
    rms_px: float
    mean_error_px: float
    views: list[ViewResult] = field(default_factory=list)
    pattern: tuple[int, int] = (9, 6)
    square: float = 0.025

    def to_dict(self) -> dict:
        d = self.intrinsics.to_dict()
        d.update({
            "rms_reprojection_error_px": round(self.rms_px, 4),
            "mean_reprojection_error_px": round(self.mean_error_px, 4),
            "pattern": list(self.pattern), "square": self.square,
            "views": [{"image": v.name, "used": v.used, "error_px": None if v.error_px is None else round(v.error_px, 4),
                       **({"reason": v.reason} if v.reason else {})} for v in self.views],
        })
        return d


def board_points(pattern: tuple[int, int], square: float) -> np.ndarray:
    cols, rows = pattern
    g = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float32)
    return np.column_stack([g * square, np.zeros(len(g), np.float32)]).astype(np.float32)


def find_corners(gray: np.ndarray, pattern: tuple[int, int]) -> np.ndarray | None:
    """(N, 1, 2) sub-pixel inner corners, or None when the whole board is not in view."""
    found, corners = cv2.findChessboardCorners(gray, pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not found:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    return cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), crit)


def _solve(obj, img, size, model):
    if model == "radtan":
        rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, size, None, None)
        dist = dist.ravel()[:5]
    else:
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-9)
        rms, K, dist, rvecs, tvecs = cv2.fisheye.calibrate([o.reshape(-1, 1, 3).astype(np.float64) for o in obj],
                                                          [i.reshape(-1, 1, 2).astype(np.float64) for i in img],
                                                          size, None, None, flags=flags, criteria=crit)
        dist = dist.ravel()[:4]
    intr = CameraIntrinsics(size[0], size[1], K[0, 0], K[1, 1], K[0, 2], K[1, 2], model, tuple(float(v) for v in dist))
    errs = []
    for o, i, r, t in zip(obj, img, rvecs, tvecs):
        R, _ = cv2.Rodrigues(r)
        proj = intr.project(o.reshape(-1, 3) @ R.T + np.asarray(t).reshape(1, 3))
        errs.append(float(np.linalg.norm(proj - i.reshape(-1, 2), axis=1).mean()))
    return intr, float(rms), errs


def calibrate(images: list[tuple[str, np.ndarray]], pattern: tuple[int, int] = (9, 6), square: float = 0.025,
              model: str = "radtan") -> CalibrationResult:
    """Calibrate from (name, image) pairs; raises ConfigError when fewer than 3 views show the board."""
    if model not in ("radtan", "fisheye"):
        raise ConfigError(f"--model {model!r}: expected radtan or fisheye")
    if not images:
        raise ConfigError("no calibration images")
    sizes = {im.shape[:2] for _, im in images}
    if len(sizes) != 1:
        raise ConfigError(f"calibration images differ in size ({', '.join(f'{w}x{h}' for h, w in sorted(sizes))})")
    h, w = sizes.pop()
    obj_pts = board_points(pattern, square)
    views, obj, img = [], [], []
    for name, im in images:
        gray = cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) if im.ndim == 3 else im
        c = find_corners(gray, pattern)
        if c is None:
            views.append(ViewResult(name, False, reason=f"{pattern[0]}x{pattern[1]} board not found"))
            continue
        views.append(ViewResult(name, True))
        obj.append(obj_pts)
        img.append(c.astype(np.float32))
    used = [v for v in views if v.used]
    if len(used) < MIN_VIEWS:
        raise ConfigError(f"only {len(used)} of {len(images)} images show the whole {pattern[0]}x{pattern[1]} board; "
                          f"at least {MIN_VIEWS} are needed")
    intr, rms, errs = _solve(obj, img, (w, h), model)
    # leave out views that disagree with the others, then solve again
    med = float(np.median(errs))
    bad = [k for k, e in enumerate(errs) if e > max(3 * med, 1.0)]
    if bad and len(used) - len(bad) >= MIN_VIEWS:
        for k in bad:
            used[k].used, used[k].reason, used[k].error_px = False, f"outlier view ({errs[k]:.2f} px)", errs[k]
        keep = [k for k in range(len(errs)) if k not in bad]
        intr, rms, errs2 = _solve([obj[k] for k in keep], [img[k] for k in keep], (w, h), model)
        for k, e in zip(keep, errs2):
            used[k].error_px = e
        errs = errs2
    else:
        for v, e in zip(used, errs):
            v.error_px = e
    return CalibrationResult(intr, rms, float(np.mean(errs)), views, tuple(pattern), float(square))


def calibration_figure(res: CalibrationResult, path) -> None:
    """Per-view mean reprojection error and the intrinsics table (after the dissertation's Fig. 48)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, tx) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [3, 2]})
    names = [v.name for v in res.views]
    vals = [v.error_px or 0.0 for v in res.views]
    cols = ["#1f77b4" if v.used else "#d62728" for v in res.views]
    ax.bar(range(len(names)), vals, color=cols)
    for k, v in enumerate(res.views):
        if v.error_px is None:
            ax.plot(k, 0, "x", color="#d62728", ms=8)
    ax.axhline(res.mean_error_px, color="k", ls="--", lw=1, label=f"mean {res.mean_error_px:.3f} px")
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels(names, rotation=90, fontsize=7)
    ax.set_ylabel("mean reprojection error (px)")
    ax.set_title("per view (red: left out; x: board not found)")
    ax.legend()
    K = res.intrinsics
    rows = [["fx", f"{K.fx:.3f}"], ["fy", f"{K.fy:.3f}"], ["cx", f"{K.cx:.3f}"], ["cy", f"{K.cy:.3f}"],
            ["model", K.model]] + [[f"d{k}", f"{v:.5f}"] for k, v in enumerate(K.dist)] + \
           [["rms (px)", f"{res.rms_px:.4f}"], ["views used", f"{sum(v.used for v in res.views)} of {len(res.views)}"]]
    tx.axis("off")
    tx.table(cellText=rows, loc="center", colWidths=[0.4, 0.5]).scale(1, 1.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
