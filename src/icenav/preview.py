"""``icenav preview``: one PNG with the truth map and a strip of frames from every sensor."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .io.dataset import Dataset

ICE_COLOURS = {"first-year": "#dfe9f2", "multi-year": "#a9c7e3", "platelet": "#79a6cf", "frazil": "#4a7fb0"}
KIND_COLOURS = {"ice-crack": "#222222", "ice-deformation": "#8c8c8c", "anemone-group": "#ffffff", "sea-star": "#ffe9e9",
                "green-ice": "#2e8b3a", "sponge": "#d4c22a", "sea-slug": "#000000", "shrimp": "#6b3a2a"}


def write_preview(dataset: str | Path, out: str | Path | None = None, frames: int = 5) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch, Polygon

    ds = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
    out = Path(out) if out is not None else ds.path / "preview.png"
    sensors = list(ds.sensors.values())
    fig = plt.figure(figsize=(3.2 * frames, 5.5 + 2.6 * len(sensors)), dpi=90)
    gs = fig.add_gridspec(1 + len(sensors), frames, height_ratios=[5.5] + [2.6] * len(sensors))
    ax = fig.add_subplot(gs[0, :])

    if ds.has_truth:
        traj = ds.truth_poses()
        xy = traj.positions[:, :2]
        world = ds.truth_world() or {}
        lo = xy.min(axis=0) - 8
        hi = xy.max(axis=0) + 8
        if world:
            from .sim.ice import ICE_TYPES
            from .sim.world import Layout

            res = max(0.1, float(np.max(hi - lo)) / 900)
            gx = np.arange(lo[0], hi[0], res)
            gy = np.arange(lo[1], hi[1], res)
            X, Y = np.meshgrid(gx, gy, indexing="ij")
            lay = Layout(world.get("ice", "all"), int(world.get("seed", 0)), block=float(world.get("layout", {}).get("block", 40.0)))
            types = lay.ice_type_at(X, Y)
            cmap = ListedColormap([ICE_COLOURS[t] for t in ICE_TYPES])
            ax.imshow(types, origin="lower", cmap=cmap, vmin=-0.5, vmax=3.5,
                      extent=[gy[0], gy[-1], gx[0], gx[-1]], interpolation="nearest")
            handles = [Patch(color=ICE_COLOURS[t], label=t) for t in ICE_TYPES if np.any(types == ICE_TYPES.index(t))]
        else:
            handles = []
        an = ds.truth_anomalies() or {"features": []}
        seen_kinds = set()
        for f in an["features"]:
            g = f["geometry"]
            polys = [g["coordinates"][0]] if g["type"] == "Polygon" else [p[0] for p in g["coordinates"]]
            kind = f["properties"].get("kind", "")
            col = KIND_COLOURS.get(kind, "red")
            for p in polys:
                p = np.asarray(p)
                ax.add_patch(Polygon(p, closed=True, facecolor=col, edgecolor="red", linewidth=0.6, zorder=3))
            c = f["properties"]
            r = max(c.get("radius", 0.3), 0.6)
            ax.add_patch(Polygon(np.column_stack([c["center_east"] + r * np.cos(np.linspace(0, 2 * np.pi, 20)),
                                                  c["center_north"] + r * np.sin(np.linspace(0, 2 * np.pi, 20))]),
                                 fill=False, edgecolor="red", linewidth=0.8, zorder=3))
            seen_kinds.add(kind)
        ax.plot(xy[:, 1], xy[:, 0], color="#d62728", linewidth=1.2, label="trajectory", zorder=4)
        ax.plot(xy[0, 1], xy[0, 0], "o", color="#2ca02c", label="start", zorder=5)
        ax.set_xlim(lo[1], hi[1])
        ax.set_ylim(lo[0], hi[0])
        ax.set_aspect("equal")
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        handles += [Patch(facecolor="none", edgecolor="red", label=f"anomalies ({len(an['features'])})")]
        ax.legend(handles=handles, loc="upper right", fontsize=8)
        ax.set_title(f"{ds.name}: truth map (map view from above; north up)")
    else:
        ax.text(0.5, 0.5, "no truth in this dataset", ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()

    for row, s in enumerate(sensors, start=1):
        n = len(s)
        picks = np.linspace(0, n - 1, frames).round().astype(int) if n else []
        maps = s.geometry.fan_maps(width=400) if s.type == "fls" else None
        for k, i in enumerate(picks):
            a = fig.add_subplot(gs[row, k])
            img = s.read(int(i))
            if s.type == "camera":
                a.imshow(img[..., ::-1] if img.ndim == 3 else img, cmap=None if img.ndim == 3 else "gray")
            else:
                fan = s.geometry.to_fan(img, maps=maps)
                a.imshow(fan, cmap="copper", vmin=0, vmax=max(40, np.percentile(img, 99.5)))
            a.set_title(f"{s.id} #{i}  t={s.stamps[i]:.1f} s", fontsize=8)
            a.set_axis_off()
    fig.tight_layout()
    tmp = out.with_name(f".{out.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(out)
    return out
