"""Mapping scores against the simulator's truth, in the terms of the dissertation's Tables 14-20.

Per frame the scorer gets the frame's truth ice type, its texture, and each detector's boxes, plus the
truth anomalies in view (``mapping_truth``).  A detection that touches no truth anomaly in view is
false; an anomaly is *present* in a frame when at least ``present_px`` of it are visible, and *found*
by a detector when some detection of that detector touches it in some frame.  A frame is correct for a
detector when it has no false detection and every present anomaly is touched (Table 20's per-frame
accuracy).  Texture consistency (Table 15): the frame's texture class is its truth ice type, or, when
the ice types in view are known (``mix``), an ice type making at least ``mixed_share`` of the view.  A
frame over an ice-type boundary shows both types, and its texture lies between theirs; the
dissertation's Table 15 counted such frames ("the estimated texture value makes a linear translation,
as would be expected") as consistent, listing only missed deformations and false features as errors.
The strict figure (the class is the view's larger share) is kept beside it.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from .mapping_truth import TruthAnomaly, TruthView, touches

COLOURED = ("green-ice", "sponge")  # the kinds whose hue differs from the ice (the hue detectors' targets)


def _pair() -> list[int]:
    return [0, 0]


class MappingScorer:
    def __init__(self, anomalies: list[TruthAnomaly], detectors: tuple[str, ...], present_px: int = 30,
                 transition_m: float = 2.5, mixed_share: float = 1 / 3):
        self.anoms = {a.id: a for a in anomalies}
        self.detectors = detectors
        self.present_px = present_px
        self.visible: set[int] = set()  # anomalies present in at least one frame
        self.found = {d: set() for d in detectors}
        self.frames = 0
        self.false_frames = {d: 0 for d in detectors}
        self.correct = {d: defaultdict(int) for d in detectors}
        self.by_ice = defaultdict(int)
        self.texture = defaultdict(list)  # group -> values
        self.consistent = defaultdict(_pair)  # picklable (a run's checkpoint holds the scorer)
        self.consistent_strict = defaultdict(_pair)
        self.mixed_share = mixed_share
        self.transition_m = transition_m
        self.classes: list[tuple[str, str, float]] = []  # (truth ice, class, distance along the path)

    def add(self, ice_type: str, texture: float, ice_class: str, dets: dict[str, list], views: dict[int, TruthView],
            along: float = float("nan"), mix: dict[str, float] | None = None):
        """``along``: the frame's distance along the truth path (m), to tell ice-type transitions;
        ``mix``: the share of each ice type in the view, when known."""
        self.frames += 1
        self.by_ice[ice_type] += 1
        present = {i for i, v in views.items() if v.area >= self.present_px}
        self.visible |= present
        if np.isfinite(texture):
            group = ice_type if not views else (ice_type + " with features" if present else None)
            if group:
                self.texture[group].append(texture)
            strict = ice_class == ice_type
            for table, ok in ((self.consistent_strict, strict),
                              (self.consistent, strict or (mix is not None and mix.get(ice_class, 0.0) >= self.mixed_share))):
                c = table[ice_type]
                c[0] += ok
                c[1] += 1
            self.classes.append((ice_type, ice_class, along))
        for d in self.detectors:
            boxes = [x.bbox for x in dets.get(d, [])]
            hit: set[int] = set()
            false = False
            for b in boxes:
                ids = {i for i, v in views.items() if touches(b, v)}
                if ids:
                    hit |= ids
                else:
                    false = True
            self.found[d] |= hit & present if present else set()
            self.found[d] |= {i for i in hit if views[i].area >= self.present_px}
            self.false_frames[d] += false
            self.correct[d][ice_type] += (not false) and present <= hit

    def _steady(self) -> dict:
        """Texture consistency away from ice-type transitions: frames more than ``transition_m`` along
        the path from a change of the truth ice type (the footprint straddles two types there, and the
        texture moves linearly between them, as the dissertation notes)."""
        if not self.classes:
            return {}
        ice = np.array([c[0] for c in self.classes])
        cls = np.array([c[1] for c in self.classes])
        s = np.array([c[2] for c in self.classes], float)
        if not np.isfinite(s).all():
            return {}
        change = s[1:][ice[1:] != ice[:-1]]
        near = np.zeros(len(s), bool)
        for c in change:
            near |= np.abs(s - c) < self.transition_m
        out = {k: 100.0 * float((cls[(ice == k) & ~near] == k).mean()) for k in sorted(set(ice)) if ((ice == k) & ~near).any()}
        out["all"] = 100.0 * float((cls[~near] == ice[~near]).mean()) if (~near).any() else None
        out["frames_excluded"] = int(near.sum())
        return out

    def summary(self) -> dict:
        vis = sorted(self.visible)
        kinds = defaultdict(list)
        for i in vis:
            kinds[self.anoms[i].kind].append(i)
        coloured = [i for i in vis if self.anoms[i].kind in COLOURED]
        out = {"frames": self.frames, "frames_by_ice": dict(self.by_ice), "anomalies_visible": len(vis),
               "texture": {g: {"mean": float(np.mean(v)), "median": float(np.median(v)), "frames": len(v)}
                           for g, v in sorted(self.texture.items())},
               "texture_consistent_pct": {k: 100.0 * c[0] / c[1] for k, c in sorted(self.consistent.items()) if c[1]},
               "detectors": {}}
        strict = getattr(self, "consistent_strict", {})  # not in checkpoints of older runs
        out["texture_consistent_strict_pct"] = {k: 100.0 * c[0] / c[1] for k, c in sorted(strict.items()) if c[1]}
        for key, table in (("texture_consistent_pct", self.consistent), ("texture_consistent_strict_pct", strict)):
            tot = sum(c[1] for c in table.values())
            out[key]["all"] = 100.0 * sum(c[0] for c in table.values()) / tot if tot else None
        out["mixed_share"] = getattr(self, "mixed_share", 1 / 3)
        out["texture_consistent_steady_pct"] = self._steady()
        for d in self.detectors:
            f = self.found[d]
            out["detectors"][d] = {
                "found": len(f & set(vis)), "found_pct": 100.0 * len(f & set(vis)) / len(vis) if vis else None,
                "coloured_found": len(f & set(coloured)), "coloured": len(coloured),
                "found_by_kind": {k: f"{len(set(v) & f)}/{len(v)}" for k, v in sorted(kinds.items())},
                "missed": sorted(set(vis) - f),
                "false_frames": self.false_frames[d],
                "false_frames_pct": 100.0 * self.false_frames[d] / self.frames if self.frames else None,
                "frame_accuracy_pct": {k: 100.0 * self.correct[d][k] / n for k, n in sorted(self.by_ice.items())},
            }
        return out
