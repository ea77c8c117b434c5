"""Everything mapping computes for one camera frame, as one algorithm object (no I/O).

``FrameMapper.process(image, features=None)`` -> :class:`FrameMap`: texture (% point cover), the ice
class it points to, non-ice colour (% non-blue), and the detections of each detector: ``features`` (k-means
clusters), ``local-max`` and ``blue-threshold`` (hue) and ``fused``.  Features computed by odometry
can be passed in; otherwise they are extracted here.  A frame that cannot be used gives
``valid=False`` and a reason, never an exception.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..core.types import Detection
from .clusters import dense_clusters
from .features import FeatureExtractor, MapFeatures
from .flatfield import FlatField, region_candidates, spread
from .fused import ReliefContext, decide, fused_candidates, is_relief, scaled_config
from .hue import blue_threshold_detections, local_max_detections, non_blue_percent, outside_band
from .texture import ice_class, point_cover, settled_class

DETECTORS = ("features", "local-max", "blue-threshold", "fused")


@dataclass
class FrameMap:
    valid: bool
    reason: str = ""
    texture: float = float("nan")
    ice_class: str = ""  # settled across ice-type boundaries by ``MappingStream`` (``texture_class`` before)
    non_blue: float = float("nan")
    n_features: int = 0
    detections: dict[str, list[Detection]] = field(default_factory=dict)
    #: the fused detector's candidates, before the relief context decides (``MappingStream``)
    candidates: list[Detection] = field(default_factory=list)
    shape: tuple[int, int] = (0, 0)
    #: whether the ice around the frame shows its own relief as edges (set by ``MappingStream``)
    relief_ice: bool = False
    #: robust spread of the frame's brightness over the lamp pattern (the ice's large-scale relief)
    relief_sigma: float = float("nan")
    #: the ice class the frame's own texture points to
    texture_class: str = ""

    def __post_init__(self):
        self.texture_class = self.texture_class or self.ice_class

    @property
    def has_relief(self) -> bool:
        """The ice shows its own topography: relief-shaped edges among the fused detector's candidates,
        or the texture of multi-year ice (its cells raise the local noise above most wall edges)."""
        return self.texture_class == "multi-year" or any(is_relief(d) for d in self.candidates)


def is_grayscale(image: np.ndarray) -> bool:
    """A single channel, or three identical channels (a mono camera saved as BGR)."""
    if image.ndim == 2 or image.shape[2] == 1:
        return True
    s = image[::7, ::7]
    return bool(np.array_equal(s[..., 0], s[..., 1]) and np.array_equal(s[..., 1], s[..., 2]))


class FrameMapper:
    """Frames must come in time order: the lamp's illumination pattern is learnt as they pass."""

    def __init__(self, cfg, shape: tuple[int, int] | None = None, static_mask: np.ndarray | None = None):
        """``shape`` (rows, cols) expected of every frame; ``static_mask``: nonzero = the vehicle's own
        structure, never used."""
        self.cfg = cfg
        self.shape = shape
        self.usable = None if static_mask is None else (static_mask == 0).astype(np.uint8)
        self._u_small: np.ndarray | None = None
        self._tools()
        self.flat = FlatField(cfg.flat_scale, cfg.flat_frames)
        self.small_cfg = scaled_config(cfg, cfg.fused_scale)

    def _tools(self) -> None:
        cfg = self.cfg
        self.clahe = cv2.createCLAHE(clipLimit=cfg.clahe_clip, tileGridSize=(cfg.clahe_tiles, cfg.clahe_tiles))
        self.extractor = FeatureExtractor(cfg)

    def __getstate__(self):  # OpenCV objects do not pickle; they are remade from the config
        st = self.__dict__.copy()
        del st["clahe"], st["extractor"]
        return st

    def __setstate__(self, st):
        self.__dict__.update(st)
        self._tools()

    def _usable_small(self, shape):
        """The static mask at the lamp pattern's size (computed once)."""
        if self.usable is None:
            return None
        if self._u_small is None or self._u_small.shape != shape:
            self._u_small = cv2.resize(self.usable, shape[::-1], interpolation=cv2.INTER_NEAREST)
        return self._u_small

    def check(self, image) -> str:
        if image is None:
            return "unreadable frame"
        if image.ndim not in (2, 3) or image.dtype != np.uint8:
            return f"unsupported image ({image.dtype}, {image.ndim} dims)"
        if self.shape is not None and image.shape[:2] != tuple(self.shape):
            return f"wrong size {image.shape[1]}x{image.shape[0]} (calibration: {self.shape[1]}x{self.shape[0]})"
        m = float(np.mean(cv2.mean(image)[: 1 if image.ndim == 2 else image.shape[2]]))  # ~10x numpy's speed
        if m < 3 or m > 252:
            return "black or saturated frame"
        return ""

    def process(self, image: np.ndarray, features: MapFeatures | None = None) -> FrameMap:
        why = self.check(image)
        if why:
            return FrameMap(False, why)
        cfg, usable = self.cfg, self.usable
        raw = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        f = features if features is not None else self.extractor.extract(self.clahe.apply(raw), usable)
        pts = f.points
        tex = point_cover(pts, raw.shape, cfg.cover_radius, usable)
        dets: dict[str, list[Detection]] = {}
        dets["features"] = dense_clusters(pts, cfg.n_cluster, cfg.box, cfg.t_cluster, cfg.cluster_min_points)
        hsv = None
        nb = float("nan")
        if not is_grayscale(image):
            hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
            hue = cv2.extractChannel(hsv, 0)  # contiguous: OpenCV's calls take it without a copy each
            outside = outside_band(hue, cfg.blue_low, cfg.blue_high)
            nb = non_blue_percent(hue, cfg.blue_low, cfg.blue_high, usable, outside)
            dets["local-max"] = local_max_detections(hue, cfg, usable)
            dets["blue-threshold"] = blue_threshold_detections(hue, cfg, usable, outside)
        cands = fused_candidates(None if hsv is None else image, raw, tex, dets["features"], cfg, usable, self.small_cfg)
        small = self.flat.small(raw if usable is None else np.where(usable > 0, raw, 0).astype(np.uint8))
        u = self._usable_small(small.shape)
        ratio = self.flat.ratio(small)
        relief = float("nan")
        if ratio is not None:
            cands += region_candidates(ratio, self.flat.scale, cfg, u)
            relief = spread(ratio, u)[1]
        if u is None or self.flat.flat is None:
            self.flat.update(small)
        else:  # the structure's pixels keep the pattern they had
            self.flat.update(np.where(u > 0, small, self.flat.flat))
        return FrameMap(True, "", tex, ice_class(tex, len(f), relief, cfg), nb, len(f), dets, cands, raw.shape[:2],
                        relief_sigma=relief)


class MappingStream:
    """Frames in time order in, finished frames out: ``FrameMapper`` plus the relief context the fused
    detector needs (a centred window of ``relief_window`` s, so frames come out that much later).
    ``push(index, t, image)`` and ``finish()`` return ``[(index, t, FrameMap)]`` with
    ``detections["fused"]`` filled in."""

    def __init__(self, mapper: FrameMapper):
        self.mapper = mapper
        c = mapper.cfg
        self.context = ReliefContext(c.relief_window, c.relief_share, c.multiyear_relief)

    def _done(self, decided):
        out = []
        cfg = self.mapper.cfg
        where: dict = {}
        if cfg.boundary_run > 0 and any(it[2].valid and it[2].texture_class == "multi-year" for it, _ in decided):
            # only a multi-year frame can be settled; the context's buffer holds the frames around each
            # decided one (half its window either side)
            valid = [b[3] for b in self.context.buf if b[3][2].valid]
            times = [it[1] for it in valid]
            classes = [it[2].texture_class for it in valid]
            where = {id(it): n for n, it in enumerate(valid)}
        for item, relief_ice in decided:
            i, t, fm = item
            if fm.valid:
                fm.detections["fused"] = decide(fm.candidates, relief_ice, fm.shape, cfg)
                fm.relief_ice = relief_ice
                k = where.get(id(item))
                if k is not None:  # (none unless multi-year; not there after a gap longer than half the window)
                    fm.ice_class = settled_class(times, classes, k, cfg.boundary_run)
            out.append((i, t, fm))
        return out

    def push(self, index: int, t: float, image, features: MapFeatures | None = None, reason: str = ""):
        """``reason``: the frame could not be read (it is passed through, rejected, in order)."""
        fm = FrameMap(False, reason) if reason else self.mapper.process(image, features)
        return self._done(self.context.push(t, fm.valid and fm.has_relief, (index, t, fm),
                                            fm.relief_sigma if fm.valid else float("nan")))

    def finish(self):
        return self._done(self.context.finish())
