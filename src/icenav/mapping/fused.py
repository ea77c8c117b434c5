"""The fused anomaly detector the dissertation left open (sections 6.3.4 and 9.3).

Three cues, weighed by the texture of the ice around them:

- colour: pixels outside the blue band *and* saturated enough for their hue to mean something (the
  hue of a dark or grey pixel is noise, which is what made frazil ice light up in Table 20);
- brightness: pixels far brighter or darker than the local background (white anemones and sea stars,
  black sea slugs and shrimp, cracks), in units of the frame's own robust residual spread, so textured
  ice raises the bar by itself;
- feature density: the dissertation's k-means clusters (``clusters``), trusted only where the point
  cover says the ice is smooth; on platelet and frazil ice every patch is dense.

Touching candidates from different cues become one detection that lists its evidence.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..core.blur import half_res_gaussian
from ..core.robust import mad_sigma, median
from ..core.types import Detection
from .hue import big_components, close, components, min_area_px


def colour_mask(image: np.ndarray, cfg, usable: np.ndarray | None = None) -> np.ndarray:
    """Pixels whose colour leaves the frame's own ice colour: the chroma component perpendicular to the
    ice's mean chroma direction (in the opponent plane R-G, R+G-2B), beyond ``colour_k`` robust sigmas
    (or chroma opposite to the ice's).  Unlike a fixed hue band
    this measures colour in units of the noise: the hue of a dark or grey pixel (vignetted corners,
    shadows) is noise, the cross-hue chroma of one is small."""
    B, G, R = (p.astype(np.float32) for p in cv2.split(image))
    # opponent chroma plane (linear in the pixel values, so no hue quantisation), blurred after the
    # projection (the same as blurring the colours first: two planes to blur instead of three); in
    # place, the same float32 operations as (R - G) * c and (R + G - 2 B) * c
    ca = np.subtract(R, G)
    ca *= np.float32(1 / np.sqrt(2))
    cb = np.add(R, G, out=R)
    B *= np.float32(2)
    cb -= B
    cb *= np.float32(1 / np.sqrt(6))
    if cfg.colour_blur > 0:
        ca, cb = (cv2.GaussianBlur(x, (0, 0), cfg.colour_blur) for x in (ca, cb))
    c = cv2.magnitude(ca, cb)
    step = max(1, c.size // 20000)
    med = median(c.ravel()[::step] if usable is None else c[usable > 0][::step])
    sel = (c > med).view(np.uint8) if usable is None else ((c > med) & (usable > 0)).view(np.uint8)
    # the ice's chroma direction: the mean chroma of the more colourful half
    u = np.array(cv2.mean(ca, sel)[:1] + cv2.mean(cb, sel)[:1], float) if cv2.countNonZero(sel) else np.zeros(2)
    u /= max(np.linalg.norm(u), 1e-9)
    cross = ca * np.float32(-u[1])
    cross += cb * np.float32(u[0])
    along = np.multiply(ca, np.float32(u[0]), out=ca)
    along += np.multiply(cb, np.float32(u[1]), out=cb)
    s = cross.ravel()[:: max(1, cross.size // 20000)]
    sigma = max(mad_sigma(s), 0.25)
    m = ((np.abs(cross) > cfg.colour_k * sigma) | (along < -cfg.colour_k * sigma)).view(np.uint8)
    return m if usable is None else m & (usable > 0).astype(np.uint8)


def odd_pad(a: np.ndarray, n: int) -> np.ndarray:
    """``np.pad(a, n, mode="reflect", reflect_type="odd")`` of a 2-D array, bit for bit, at half its cost:
    each padded value is twice the edge minus its mirror image, rows first, then columns (corners
    from the padded rows)."""
    h, w = a.shape
    if n <= 0 or n >= min(h, w):
        return np.pad(a, n, mode="reflect", reflect_type="odd")
    p = np.empty((h + 2 * n, w + 2 * n), a.dtype)
    p[n:n + h, n:n + w] = a
    np.subtract(2 * a[0], a[n:0:-1], out=p[:n, n:n + w])
    np.subtract(2 * a[-1], a[-2:-n - 2:-1], out=p[n + h:, n:n + w])
    np.subtract(2 * p[:, n:n + 1], p[:, 2 * n:n:-1], out=p[:, :n])
    np.subtract(2 * p[:, n + w - 1:n + w], p[:, n + w - 2:w - 2:-1], out=p[:, n + w:])
    return p


def brightness_z(gray: np.ndarray, cfg, usable: np.ndarray | None = None) -> np.ndarray:
    """Each pixel's ratio to the local background (a Gaussian of ``contrast_scale`` px) minus one, less
    its local robust mean, in local sigmas.  The sigma is the local mean absolute ratio over a wider window (each pixel's share
    capped at ``noise_clip`` times the frame's median, so an object does not hide itself), so vignetted
    corners (more relative noise) and textured ice (platelet ridges) raise the bar where they are."""
    g = gray.astype(np.float32)
    u = None if usable is None else (usable > 0).astype(np.float32)
    # masked pixels (the vehicle's structure) take no part: normalised convolution
    g = cv2.GaussianBlur(g, (0, 0), 1.5) if u is None else \
        cv2.GaussianBlur(g * u, (0, 0), 1.5) / np.maximum(cv2.GaussianBlur(u, (0, 0), 1.5), 1e-3)
    # point-reflected padding continues the lamp's gradient past the frame edge; a mirror would fold it
    # into a ridge and make every border look dark
    pad = int(3 * cfg.contrast_scale) + 1
    if u is None:
        bg = half_res_gaussian(odd_pad(g, pad), cfg.contrast_scale)[pad:-pad, pad:-pad]
    else:
        up = np.pad(u, pad, mode="reflect")
        num = half_res_gaussian(odd_pad(g, pad) * up, cfg.contrast_scale)
        bg = (num / np.maximum(half_res_gaussian(up, cfg.contrast_scale), 1e-3))[pad:-pad, pad:-pad]
    # in place from here on (the same operations, without a fresh array each)
    r = np.maximum(bg, np.float32(1.0))  # contiguous
    np.divide(g, r, out=r)
    r -= np.float32(1.0)
    if u is not None:
        r *= u
    step = max(1, r.size // 20000)
    typical = median(np.abs(r.ravel()[::step] if usable is None else r[usable > 0][::step]))
    cap = np.float32(cfg.noise_clip * typical)
    win = (cfg.noise_window, cfg.noise_window)
    # the Gaussian background misses the curvature of the lamp's falloff (vignetted corners come out
    # dark): remove the residual's own slowly varying part, robustly
    def mean(x):  # local mean over the usable pixels only
        if u is None:
            return cv2.blur(x, win)
        return cv2.blur(x * u, win) / np.maximum(cv2.blur(u, win), 1e-3)

    r -= mean(np.clip(r, -cap, cap))
    t = np.abs(r)
    local = mean(np.minimum(t, cap, out=t))
    np.maximum(local, np.float32(0.5 * typical), out=local)
    local *= np.float32(1.25)
    z = np.divide(r, local, out=r)
    e = cfg.edge_px  # the outermost pixels are noisier (less blur support) and unreliable
    if e > 0:
        z[:e], z[-e:], z[:, :e], z[:, -e:] = 0, 0, 0, 0
    if usable is not None:
        z[usable == 0] = 0
    return z


def shape_of(comp: np.ndarray, bbox: tuple[int, int, int, int], image_shape, cfg) -> str:
    """``blob`` (compact: an animal), ``line`` (long and straight: a crack), ``ring`` (a closed outline
    inside the frame: the rim of a deformation) or ``open`` (a curved edge leaving the frame: the
    topography of the ice itself, e.g. multi-year cell walls), for a component mask over ``bbox``."""
    x, y, w, h = bbox
    if max(w, h) <= cfg.blob_max_px:
        return "blob"
    ys, xs = np.nonzero(comp)
    pts = np.column_stack([xs, ys]).astype(np.float64)
    ev = np.linalg.eigvalsh(np.cov(pts.T))
    if np.sqrt(ev[1] / max(ev[0], 1e-6)) >= cfg.line_elongation:
        return "line"
    H, W = image_shape[:2]
    e = cfg.edge_px + 2
    inside = x > e and y > e and x + w < W - e and y + h < H - e
    hull = cv2.convexHull(pts.astype(np.float32))
    if inside and max(w, h) <= cfg.ring_max_px and len(pts) < 0.5 * cv2.contourArea(hull):
        return "ring"
    return "open"


def brightness_candidates(z: np.ndarray, cfg) -> list[Detection]:
    """Hysteresis on ``|z|`` (components of ``> contrast_k / 2`` holding a pixel ``> contrast_k``), then
    kept when their shape is a blob, a line or a ring (``shape_of``)."""
    out = []
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    half = 0.5 * cfg.contrast_k
    for name, sign in (("bright", 1.0), ("dark", -1.0)):
        above = z > half if sign > 0 else z < -half  # sign * z > half, without the product
        low = cv2.morphologyEx(above.view(np.uint8), cv2.MORPH_OPEN, k)
        if cv2.countNonZero(low) < cfg.contrast_min_area_px:
            continue
        for c in big_components(close(low, 2), cfg.contrast_min_area_px):
            inside = z[c.y:c.y + c.h, c.x:c.x + c.w][c.mask > 0]
            peak = float(inside.max()) if sign > 0 else -float(inside.min())
            if peak <= cfg.contrast_k:
                continue
            shape = shape_of(c.mask, (c.x, c.y, c.w, c.h), z.shape, cfg)
            out.append(Detection("fused", (c.x, c.y, c.w, c.h), c.centroid, float(c.area), c.hull(),
                                 score=peak, evidence=(f"{name}-{shape}",)))
    return out


def _overlaps(a: Detection, b: Detection, pad: int = 2) -> bool:
    ax, ay, aw, ah = a.bbox
    bx, by, bw, bh = b.bbox
    return ax - pad < bx + bw and bx - pad < ax + aw and ay - pad < by + bh and by - pad < ay + ah


def merge_detections(dets: list[Detection], detector: str = "fused") -> list[Detection]:
    """Union of overlapping boxes, evidence pooled."""
    groups: list[list[Detection]] = []
    for d in dets:
        hit = [g for g in groups if any(_overlaps(d, e) for e in g)]
        for g in hit:
            groups.remove(g)
        groups.append(sum(hit, []) + [d])
    out = []
    for g in groups:
        x0 = min(d.bbox[0] for d in g)
        y0 = min(d.bbox[1] for d in g)
        x1 = max(d.bbox[0] + d.bbox[2] for d in g)
        y1 = max(d.bbox[1] + d.bbox[3] for d in g)
        area = sum(d.area for d in g)
        cx = sum(d.centroid[0] * d.area for d in g) / area
        cy = sum(d.centroid[1] * d.area for d in g) / area
        outline = np.vstack([d.outline for d in g])
        ev = tuple(sorted({e for d in g for e in d.evidence}))
        out.append(Detection(detector, (x0, y0, x1 - x0, y1 - y0), (cx, cy), area, outline,
                             score=float(len(ev)), evidence=ev))
    return out


RELIEF_SHAPES = ("line", "ring", "open", "region")


#: the fused detector's parameters in pixels (lengths) and square pixels (areas), rescaled with the frame
_LENGTHS = ("contrast_scale", "noise_window", "edge_px", "blob_max_px", "ring_max_px", "colour_blur")
_AREAS = ("contrast_min_area_px", "edge_blob_min_area_px")


def scaled_config(cfg, f: int):
    """``cfg`` with the fused detector's pixel parameters divided by the downscaling ``f``."""
    if f <= 1:
        return cfg
    up = {k: (max(1, int(round(getattr(cfg, k) / f))) if isinstance(getattr(cfg, k), int) else getattr(cfg, k) / f)
          for k in _LENGTHS}
    up["noise_window"] = up["noise_window"] | 1
    up["edge_px"] = max(1, cfg.edge_px // f)
    up.update({k: max(1, int(round(getattr(cfg, k) / f ** 2))) for k in _AREAS})
    up["morphology"] = max(1, cfg.morphology // f)
    return cfg.model_copy(update=up)


def _upscale(d: Detection, f: int) -> Detection:
    x, y, w, h = d.bbox
    return Detection(d.detector, (x * f, y * f, w * f, h * f), ((d.centroid[0] + 0.5) * f - 0.5, (d.centroid[1] + 0.5) * f - 0.5),
                     d.area * f * f, (d.outline + 0.5) * f - 0.5, d.score, d.evidence)


def fused_candidates(image: np.ndarray | None, gray: np.ndarray, texture_pct: float, clusters: list[Detection],
                     cfg, usable: np.ndarray | None = None, small_cfg=None) -> list[Detection]:
    """Every cue's candidates in one frame, unmerged, in full-resolution pixels.  ``image``: the BGR
    frame, or None for a grayscale camera (no colour cue).  The cues run at ``1/cfg.fused_scale``
    with ``small_cfg`` (``scaled_config``)."""
    f = cfg.fused_scale
    sc = small_cfg or scaled_config(cfg, f)
    if f > 1:
        h, w = gray.shape[:2]
        size = (w // f, h // f)
        gray = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
        image = None if image is None else cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        usable = None if usable is None else cv2.resize(usable, size, interpolation=cv2.INTER_NEAREST)
    cands: list[Detection] = []
    if image is not None:
        m = colour_mask(image, sc, usable)
        cands += components(close(m, sc.morphology), min_area_px(gray.shape, sc), "fused", ("colour",))
    cands += brightness_candidates(brightness_z(gray, sc, usable), sc)
    if f > 1:
        cands = [_upscale(d, f) for d in cands]
    if texture_pct < cfg.texture_smooth:
        cands += clusters
    return cands


def is_relief(d: Detection) -> bool:
    """A bright/dark edge shaped like topography (line, ring or open curve), not a blob."""
    return any(e.split("-")[-1] in RELIEF_SHAPES for e in d.evidence if e.startswith(("bright-", "dark-")))


def at_edge(d: Detection, shape, margin: int) -> bool:
    x, y, w, h = d.bbox
    return x <= margin or y <= margin or x + w >= shape[1] - margin or y + h >= shape[0] - margin


def decide(cands: list[Detection], relief_ice: bool, shape, cfg) -> list[Detection]:
    """The fused detections of a frame from its candidates.  On ice whose own topography is all edges
    (``relief_ice``: multi-year cell walls around most frames) an edge is no anomaly, nor is a blob cut
    by the frame edge (a piece of a wall); elsewhere an open curve is the part of a deformation's rim
    that is in view.  A blob cut by the frame edge must be ``edge_blob_min_area_px`` (the vignetted
    corners are the noisiest pixels)."""
    keep = []
    m = cfg.edge_px + 2
    for d in cands:
        if is_relief(d):
            if relief_ice:
                continue
        elif any(e.endswith("-blob") for e in d.evidence) and at_edge(d, shape, m):
            if relief_ice or d.area < cfg.edge_blob_min_area_px:
                continue
        keep.append(d)
    return merge_detections(keep)


class ReliefContext:
    """Whether the ice around a frame is relief-textured, judged over the ``window / 2`` s before the
    frame or over the ``window / 2`` s after it (so the last frames of a multi-year field are judged by
    the field, not by the smooth ice beyond): more than ``share`` of the frames hold a relief-shaped
    edge *and* the median large-scale relief (``FrameMap.relief_sigma``) exceeds ``sigma``.  The second
    test keeps smooth ice dense with cracks and deformations from passing for multi-year ice.  Frames
    go in with ``push`` and come out, decided, ``window / 2`` s later (or at ``finish``):
    ``(item, relief_ice)``."""

    def __init__(self, window: float, share: float, sigma: float = 0.0):
        self.half, self.share, self.sigma = window / 2.0, share, sigma
        self.buf: list[tuple[float, bool, float, object]] = []  # (t, has relief, relief sigma, item)
        self.next = 0  # index in buf of the first undecided frame

    def push(self, t: float, has_relief: bool, item, relief_sigma: float = float("inf")) -> list[tuple[object, bool]]:
        self.buf.append((t, has_relief, relief_sigma, item))
        return self._decide(final=False)

    def finish(self) -> list[tuple[object, bool]]:
        return self._decide(final=True)

    def _side(self, rows) -> bool:
        if not rows:
            return False
        sig = [s for _, _, s, _ in rows if np.isfinite(s)] or [float("inf")]
        return sum(r for _, r, _, _ in rows) / len(rows) > self.share and float(np.median(sig)) > self.sigma

    def _decide(self, final: bool) -> list[tuple[object, bool]]:
        out = []
        t_last = self.buf[-1][0] if self.buf else 0.0
        while self.next < len(self.buf):
            t = self.buf[self.next][0]
            if not final and t_last < t + self.half:
                break
            past = [b for b in self.buf if t - self.half <= b[0] <= t]
            future = [b for b in self.buf if t <= b[0] <= t + self.half]
            out.append((self.buf[self.next][3], self._side(past) or self._side(future)))
            self.next += 1
        # forget what no undecided frame can still see
        t_first = self.buf[self.next][0] if self.next < len(self.buf) else t_last
        drop = 0
        while drop < self.next and self.buf[drop][0] < t_first - self.half:
            drop += 1
        del self.buf[:drop]
        self.next -= drop
        return out
