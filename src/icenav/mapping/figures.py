"""The map figures of the dissertation's chapter 6: texture along the trajectory (Figure 72), non-ice
colour along it (Figure 80), mapped anomalies per detector over the truth map (Figures 74 and 78), and
texture and colour against the frame number (Figures 73 and 81)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


from ..evaluation.figures import pyplot as _plt
from ..evaluation.figures import save_figure as _save


def _truth(ax, truth):
    if not truth:
        return
    for a in truth.values():
        for ring in a.rings:
            ax.fill(ring[:, 1], ring[:, 0], facecolor="none", edgecolor="0.55", lw=0.6)
        ax.annotate(str(a.id), (a.centre[1], a.centre[0]), fontsize=5, color="0.4", ha="center", va="center")


ICE_COLOURS = {"first-year": "#9ecae1", "multi-year": "#c6dbef", "platelet": "#fdd0a2", "frazil": "#d9d9d9"}


def _ice_band(ax, ne, idx, ice_of) -> list:
    """The truth ice type under the trajectory as a broad pale band (Figure 69's truth map); returns
    legend handles."""
    from matplotlib.lines import Line2D

    if not ice_of:
        return []
    kinds = np.array([ice_of.get(int(i), "") for i in idx])
    out = []
    for k, col in ICE_COLOURS.items():
        sel = kinds == k
        if sel.any():
            ax.scatter(ne[sel, 1], ne[sel, 0], s=60, color=col, alpha=0.35, linewidths=0)
            out.append(Line2D([], [], marker="o", ls="", color=col, markersize=8, label=f"truth: {k}"))
    return out


def map_figures(folder: Path, per_frame: list[tuple], mapped: dict[str, list[tuple]], truth: dict | None,
                have_positions: bool, align: np.ndarray, ice_of: dict | None = None) -> list[Path]:
    """``per_frame``: (index, t, texture %, non-blue %, {detector: count}, x, y) in the trajectory's frame;
    ``mapped``: detector -> [(north, east), radius] already in the truth's frame; ``align`` takes
    trajectory positions there; ``ice_of``: frame index -> truth ice type, when known."""
    plt = _plt()
    out = []
    if not per_frame:
        return out
    idx = np.array([p[0] for p in per_frame])
    tex = np.array([p[2] for p in per_frame], float)
    nb = np.array([np.nan if p[3] is None else p[3] for p in per_frame], float)
    xy = np.array([(p[5], p[6]) for p in per_frame], float)
    ne = xy @ align[:2, :2].T + align[:2, 3]
    dets = list(per_frame[0][4])

    # Figures 73 and 81: against the frame number (needs no position)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(11, 5.5), sharex=True)
    a1.plot(idx, tex, color="0.2", lw=0.7)
    a1.set_ylabel("texture (% point cover)")
    a1.grid(alpha=0.3)
    a2.plot(idx, nb, color="tab:green", lw=0.7)
    a2.set_ylabel("non-ice colour (% non-blue)")
    a2.set_xlabel("frame")
    a2.grid(alpha=0.3)
    fig.suptitle("Texture and colour over the dive (dissertation Figures 73, 81)")
    fig.tight_layout()
    out.append(_save(fig, folder / "texture_colour_frames.png"))
    if not have_positions or not np.isfinite(ne).any():
        return out

    for name, val, label, cmap in (("texture_map", tex, "texture (% point cover)", "gray"),
                                   ("colour_map", nb, "non-ice colour (% non-blue)", "gray")):
        if not np.isfinite(val).any():
            continue
        fig, ax = plt.subplots(figsize=(8, 7))
        ax.set_facecolor("#1c3550")
        bands = _ice_band(ax, ne, idx, ice_of)
        _truth(ax, truth)
        sc = ax.scatter(ne[:, 1], ne[:, 0], c=val, cmap=cmap, s=6, vmin=0, vmax=np.nanpercentile(val, 99.5) or 1)
        fig.colorbar(sc, ax=ax, label=label)
        if bands:
            ax.legend(handles=bands, loc="upper right", fontsize=7)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.set_title({"texture_map": "Texture along the trajectory (Figure 72)",
                      "colour_map": "Non-ice colour along the trajectory (Figure 80)"}[name])
        out.append(_save(fig, folder / f"{name}.png"))

    n = len(dets)
    cols = 2
    rows = (n + 1) // 2
    fig, axes = plt.subplots(rows, cols, figsize=(13, 6 * rows), squeeze=False)
    for ax, d in zip(axes.ravel(), dets):
        from matplotlib.lines import Line2D

        hit = np.array([p[4].get(d, 0) > 0 for p in per_frame])
        bands = _ice_band(ax, ne, idx, ice_of)
        _truth(ax, truth)
        ax.scatter(ne[~hit, 1], ne[~hit, 0], s=2, color="tab:red")
        ax.scatter(ne[hit, 1], ne[hit, 0], s=2, color="tab:green")
        marks = [Line2D([], [], marker="o", ls="", color=c, markersize=5, label=lab)
                 for c, lab in (("tab:red", "nothing detected"), ("tab:green", "detection"), ("tab:blue", "mapped anomaly"))]
        for (pn, pe), r in mapped.get(d, []):
            ax.add_patch(plt.Circle((pe, pn), max(r, 0.15), color="tab:blue", alpha=0.55))
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{d}: {len(mapped.get(d, []))} mapped anomalies")
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.legend(handles=bands + marks, loc="upper right", fontsize=7)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.suptitle("Mapped anomalies (blue) per detector over the truth (grey outlines) (Figures 74, 78)")
    fig.tight_layout()
    out.append(_save(fig, folder / "anomaly_map.png"))
    return out
