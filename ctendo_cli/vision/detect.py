"""Endoscope tip detection in C-arm frames: the paper's three steps behind one interface.

1. **Segment** the endoscope with a :class:`Segmenter` (``segment(image) -> mask``):
   ``classic`` (a Hessian dark-line filter with hysteresis at reduced scale), ``learned`` (a
   tiny U-Net, :mod:`ctendo_cli.vision.unet`) or a plug-in (e.g. a prompt-driven foundation
   model such as the paper's LISA, see :mod:`ctendo_cli.vision.plugins`). The shape prior of
   the paper's prompt ("a thin, long catheter going from the border to the centre") picks the
   connected component: long, line-like, entering from the image border.
2. **Centerline**: ``skimage.morphology.skeletonize`` of that component; the main branch is
   the geodesic path from the skeleton pixel nearest the border (the entry) to the farthest
   skeleton end.
3. **Endpoint**: the paper's rule (the skeleton end farthest from the entry point, fewest
   neighbours), refined to sub-pixel on the full-resolution image: the scope's axis is fitted
   (a quadratic) through the centres of cross-profiles behind the tip, and the tip is the
   half-contrast crossing of the profile along that axis, moved back by half the measured
   tube width (the end cap is a hemisphere, so the tip point sits one half-width-at-half-
   contrast inside the edge in every direction). The ``learned`` method then asks its tip
   refiner (:mod:`ctendo_cli.vision.tip_refiner`, a small net on a full-resolution patch around
   the path's end), whose confident tip wins where the profile's lies farther than
   :data:`HINT_GUARD_PX` from it; where it is sure, also up to :data:`HINT_AHEAD_PX` ahead of
   a path that stopped short or on the skeleton past the end cut, and a tip it agrees with is
   not rejected for a one-sided end stretch (:func:`verify_scope_path`).

Images: (H, W) arrays, any numeric dtype; the scope is dark (``invert=True`` for bright).
Pixel coordinates are (u, v) = (column, row), full-resolution pixels.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol, runtime_checkable

import numpy as np

from ctendo_cli.config import StrictModel, load_section
from ctendo_cli.errors import CtendoError


class DetectConfig(StrictModel):
    """Tip detection settings (``configs/detect.toml``)."""

    method: str = "learned"
    scope_radius_mm: float = 1.5
    pixel_mm: float = 0.42
    invert: bool = False
    classic_scale: int = 2
    ridge_sigma_px: float = 1.0
    ridge_high: float = 6.0
    ridge_low: float = 3.0
    min_length_px: float = 40.0
    min_whole_path_mm: float = 34.0
    straight_shaft_px: float = 100.0
    alternate_paths: int = 5
    entry_candidates: int = 3
    straight_tol_px: float = 3.5
    bending_length_mm: float = 28.0
    shaft_tol_px: float = 6.0
    max_backtrack_mm: float = 8.0
    width_tolerance: tuple[float, float] = (0.8, 2.0)
    min_contrast_snr: float = 1.2
    min_end_ratio: float = 0.3
    min_confidence: float = 0.3
    min_side_balance: float = 0.6
    min_path_width_ratio: float = 0.9
    second_look_below: float = 0.7
    second_look_sigmas_px: tuple[float, ...] = (1.4,)
    second_look_min_clip: float = 0.1
    learned_weights: str = ""
    learned_threshold: float = 0.2
    learned_refiner: bool = True
    learned_refiner_weights: str = ""
    learned_fallback: bool = True
    refiner_min_peak: float = 0.5
    refiner_sure_peak: float = 0.95
    plugin: str = ""
    plugin_weights: str = ""
    track_accel_px_s2: float = 400.0
    track_meas_px: float = 0.7
    track_gate_chi2: float = 13.8
    track_reacquire: int = 3
    track_max_coast_s: float = 2.0


def load_detect_config(overrides: dict | None = None) -> DetectConfig:
    """``configs/detect.toml``, the user's ``[detect]`` table, then ``overrides``."""
    return load_section("detect", DetectConfig, overrides)


@dataclass
class TipDetection:
    """Result for one frame: ``uv`` (2,) px (NaN if not found), confidence in [0, 1], seconds."""

    found: bool
    uv: np.ndarray
    confidence: float
    time_s: float
    width_px: float = float("nan")
    axis: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))  # unit, toward the tip
    reason: str = ""


@runtime_checkable
class Segmenter(Protocol):
    """Step 1 of the detector: the endoscope's pixels.

    ``segment`` takes a normalised frame (H, W) float32 in [0, 1], scope dark (a buffer the
    detector reuses for the next frame: copy it to keep it), and returns a
    mask (h, w) (bool, or float probabilities thresholded at 0.5) at the same or a reduced
    resolution with the same aspect ratio (``W / w`` is the scale). It may contain several
    components; the detector chooses with the shape prior.

    Optional: ``locate_tip(image, near_uv) -> ((2,) px, peak in [0, 1]) or None``, the
    segmenter's own tip near a path's end and how sure it is (the learned method's refiner,
    :mod:`ctendo_cli.vision.tip_refiner`), and
    ``last_tip_uv``, a whole-frame tip estimate; either is a hint that step 3 follows where its
    profile's tip lies farther than :data:`HINT_GUARD_PX` from it; and
    ``second_looks(image) -> [(segmenter, from_min), ...]``, the views of the raw frame that
    :meth:`TipDetector.detect` tries in turn where this one finds no tip or an unsure one
    (``from_min``: the frame normalised with ``normalise_image(..., from_min=True)``), with
    ``second_look_below``, the confidence below which a tip is unsure (default: the config's
    ``second_look_below``; 0: only where no tip is found).
    """

    name: str

    def segment(self, image: np.ndarray) -> np.ndarray: ...


# --------------------------------------------------------------------------- image handling
def normalise_image(image: np.ndarray, *, invert: bool = False, out: np.ndarray | None = None,
                    from_min: bool = False) -> np.ndarray:
    """(H, W) float32 in [0, 1] (robust 0.1-99.9 percentile stretch), scope dark.

    ``from_min``: stretch from the frame's minimum instead of its 0.1th percentile (with
    ``invert``, to its maximum: the scope's end of the range either way). In a frame that is
    mostly bright air the percentile lies above the dark rims of bone, so the scope over them
    and the rims all clip to black; from the minimum they stay apart (the classic method's
    second look, :meth:`ClassicSegmenter.second_looks`).

    ``out``: an (H, W) float32 array to write into (a detector reuses one per frame size:
    writing a fresh 1 MB array costs more than the arithmetic, in page faults; other dtypes are
    converted into it). Raises :class:`CtendoError` for images that are not 2-D, too small,
    non-finite or constant.
    """
    import cv2

    a = np.asarray(image)
    if a.ndim != 2:
        raise CtendoError(f"expected a 2-D image, got shape {a.shape}")
    if min(a.shape) < 32:
        raise CtendoError(f"image {a.shape[1]}x{a.shape[0]} is too small (at least 32x32)")
    if not np.issubdtype(a.dtype, np.number):
        raise CtendoError(f"image has non-numeric dtype {a.dtype}")
    if out is None or out.shape != a.shape or out.dtype != np.float32:
        out = np.empty(a.shape, dtype=np.float32)
    integer = np.issubdtype(a.dtype, np.integer)
    if a.dtype != np.float32:
        out[...] = a  # the float32 conversion goes into the output buffer, not a fresh copy
        a = out
    # Integers are always finite (also as float32); for floats min and max are two fast passes
    # that propagate NaN and show Inf (half the cost of one pairwise sum).
    if not integer and not (np.isfinite(a.min()) and np.isfinite(a.max())):
        raise CtendoError("image contains NaN or Inf")
    lo, hi = _stretch_limits(a)
    if hi - lo <= 1e-9 * max(abs(hi), 1.0):
        raise CtendoError("image is empty (constant)")
    if from_min and invert:
        hi = float(a.max())
    elif from_min:
        lo = float(a.min())
    # One scaled pass and the clip, with OpenCV's vector loops (60 % of numpy's three passes).
    scale = 1.0 / (hi - lo)
    cv2.addWeighted(a, scale, a, 0.0, -lo * scale, dst=out)
    cv2.min(out, 1.0, dst=out)
    cv2.max(out, 0.0, dst=out)
    if invert:
        np.subtract(np.float32(1.0), out, out=out)
    return out


def _stretch_limits(a: np.ndarray) -> tuple[float, float]:
    """The 0.1th and 99.9th percentiles of a 2-D array (every 4th pixel each way)."""
    sub = a[::4, ::4].ravel()
    k_lo, k_hi = int(0.001 * (sub.size - 1)), int(0.999 * (sub.size - 1))
    # Two single-order partitions: numpy's partition for two orders at once is ~5x slower.
    return float(np.partition(sub, k_lo)[k_lo]), float(np.partition(sub, k_hi)[k_hi])


def dark_clip_depth(image: np.ndarray, *, invert: bool = False) -> float:
    """How far the frame's (H, W) minimum lies below the low end of
    :func:`normalise_image`'s stretch, in units of the stretch's range (0: nothing is clipped
    dark; the stretch from the minimum then differs little). With ``invert`` (scope bright),
    how far its maximum lies above the high end."""
    a = np.asarray(image)  # any numeric dtype: no float copy of the frame for two order statistics
    lo, hi = _stretch_limits(a)
    beyond = float(a.max()) - hi if invert else lo - float(a.min())
    return beyond / max(hi - lo, 1e-12)


# --------------------------------------------------------------------------- classic step 1
class ClassicSegmenter:
    """Dark-line (ridge) filter: largest Hessian eigenvalue at one scale, with hysteresis.

    Runs at ``1/scale`` resolution (the 3 mm scope is ~7 px wide at 0.42 mm/px, ~3.5 px at
    half resolution, which the filter resolves) and returns the mask there. The thresholds are
    in units of the response's robust noise level (its median absolute value), so they adapt
    to noise and contrast.
    """

    name = "classic"
    core_fraction = 0.35

    def __init__(self, config: DetectConfig | None = None) -> None:
        self.config = config if config is not None else load_detect_config()
        self.last_response: np.ndarray | None = None
        self.last_blurred: np.ndarray | None = None
        self._smoother: list[ClassicSegmenter] | None = None  # second_looks' smoother filters

    def segment(self, image: np.ndarray) -> np.ndarray:
        import cv2

        cfg = self.config
        s = max(int(cfg.classic_scale), 1)
        h, w = image.shape
        small = cv2.resize(image, (w // s, h // s), interpolation=cv2.INTER_AREA) if s > 1 else image
        blur1 = cv2.GaussianBlur(small, (0, 0), 1.0)
        g = blur1 if cfg.ridge_sigma_px == 1.0 else cv2.GaussianBlur(small, (0, 0), cfg.ridge_sigma_px)
        # The detector's shape prior reads the frame at the mask's resolution, blurred (sigma 1).
        self.last_blurred = blur1
        resp = bar_response(g, self.bar_offset_px)
        # Noise per 32 x 32 block (quantum noise varies with attenuation): MAD of the
        # high-pass of the unsmoothed image, scaled to the smoothed response.
        noise = _block_noise(cv2.absdiff(small, blur1), 32)
        noise = cv2.resize(noise, (small.shape[1], small.shape[0]), interpolation=cv2.INTER_LINEAR)
        noise *= 0.6 / max(cfg.ridge_sigma_px, 0.5)
        floor = 0.015
        thr = np.multiply(noise, cfg.ridge_low)
        low = resp > np.maximum(thr, floor, out=thr)
        self.last_response = resp
        # BBDT gives the same labels as the default (Spaghetti: both scan 2 x 2 blocks in raster
        # order) at half the cost when statistics are wanted.
        n, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(
            low.view(np.uint8), 8, cv2.CV_32S, cv2.CCL_BBDT)
        if n <= 1:
            return np.zeros_like(low, dtype=bool)
        # From here only the weak (low) pixels are read, a few per cent of the frame, as flat
        # lists (full-resolution lookups cost more than the work). The strong (seed) pixels are
        # among them: with noise > 0 their threshold is at least the weak one.
        idx = np.flatnonzero(low)
        lab, val = labels.ravel()[idx], resp.ravel()[idx]
        high = val > np.maximum(cfg.ridge_high * noise.ravel()[idx], 2 * floor)
        seeded = np.bincount(lab[high], minlength=n) > 0
        seeded[0] = False
        # Drop specks early: the scope's component is long.
        extent = np.maximum(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT])
        seeded &= extent * s >= 0.5 * cfg.min_length_px
        keep = seeded[lab]
        # Second pass per component: keep what is at least half as strong as the component's
        # strong core. The scope's contrast is constant along it (log domain), so this cuts
        # weaker lines (bone walls, the skin) that touch it without breaking the scope.
        sel = high & keep
        if sel.any():
            keep &= val >= self.core_fraction * _label_medians(lab[sel], val[sel], n)[lab]
        mask = np.zeros(low.size, dtype=bool)
        mask[idx[keep]] = True
        return mask.reshape(low.shape)

    def second_looks(self, image: np.ndarray) -> list[tuple["ClassicSegmenter", bool]]:
        """The views :meth:`TipDetector.detect` tries, in turn, where this one finds no tip in
        the frame ``image`` (raw, (H, W)) or an unsure one:

        - the same filter on the frame stretched from its minimum, where that lies at least
          ``second_look_min_clip`` of the stretch's range below its low end
          (:func:`dark_clip_depth`): the rims that the percentile stretch clips to the scope's
          black stay apart;
        - the filter smoothed more (``ridge_sigma_px`` from ``second_look_sigmas_px``, in turn):
          a faint or noisy shaft holds together, a crossing wire or a thin rim weakens.

        None where ``second_look_below`` is 0.
        """
        cfg = self.config
        if cfg.second_look_below <= 0:
            return []
        if self._smoother is None:
            self._smoother = [ClassicSegmenter(cfg.model_copy(update={
                "ridge_sigma_px": float(sig), "second_look_below": 0.0}))
                for sig in cfg.second_look_sigmas_px]
        looks = [(seg, False) for seg in self._smoother]
        if dark_clip_depth(image, invert=cfg.invert) >= cfg.second_look_min_clip:
            looks.insert(0, (self, True))
        return looks

    @property
    def bar_offset_px(self) -> int:
        """Side-sample offset of the bar detector: ~2.2 scope radii (saturated tubes look wider), in analysis pixels."""
        r = self.config.scope_radius_mm / self.config.pixel_mm / max(self.config.classic_scale, 1)
        return max(int(round(2.2 * r)), 2)


def bar_response(g: np.ndarray, d: int) -> np.ndarray:
    """Dark-bar response (H, W): max over 4 directions of min(side_+, side_-) - centre, at least 0.

    The two samples ``d`` px either side of a pixel along a direction must both be brighter
    than it, so step edges (one bright side) give ~0 and only thin dark lines (width < ~2d)
    respond, at any orientation.
    """
    import cv2

    h, w = g.shape
    pad = cv2.copyMakeBorder(g, d, d, d, d, cv2.BORDER_REPLICATE)
    e = int(round(d / np.sqrt(2.0)))
    out = tmp = None  # one temporary for all directions (fresh arrays cost page faults)
    for du, dv in ((d, 0), (0, d), (e, e), (e, -e)):
        a = pad[d + dv:d + dv + h, d + du:d + du + w]
        b = pad[d - dv:d - dv + h, d - du:d - du + w]
        # cv2 reads the strided views of the padded image 3x faster than numpy.
        if out is None:
            out = cv2.min(a, b)
        else:
            tmp = cv2.min(a, b, dst=tmp)
            out = cv2.max(out, tmp, dst=out)
    # The centre is subtracted once, after the max: x - g rounds monotonically in x, so this
    # equals the max of the per-direction differences.
    np.subtract(out, g, out=out)
    return np.maximum(out, 0.0, out=out)


def _label_medians(lab: np.ndarray, val: np.ndarray, n: int) -> np.ndarray:
    """Per-label median (n,) float32 (the upper one for even counts; 0 for absent labels) of
    positive float32 values ``val`` with labels ``lab`` (int, in [0, n)).

    One sort of int64 keys (label, value bits): positive floats order as their bit patterns.
    """
    key = np.sort((lab.astype(np.int64) << 31) | val.astype(np.float32).view(np.int32))
    counts = np.bincount(lab, minlength=n)
    starts = np.cumsum(counts) - counts
    has = counts > 0
    out = np.zeros(n, dtype=np.float32)
    out[has] = (key[starts[has] + counts[has] // 2] & 0x7FFFFFFF).astype(np.int32).view(np.float32)
    return out


def _block_noise(abs_hp: np.ndarray, block: int) -> np.ndarray:
    """Noise std of a high-pass image, from its absolute value ``abs_hp`` (H, W) (a work array:
    overwritten), in ``block`` x ``block`` tiles (H // block, W // block).

    Mean absolute value times sqrt(pi / 2) (the Gaussian relation), in two passes: the second
    clips ``abs_hp`` at twice the first pass's tile value, so the strong edges of a dark scope do
    not inflate the noise (and the threshold) of the tiles it crosses.
    """
    import cv2

    h, w = abs_hp.shape
    hb, wb = max(h // block, 1), max(w // block, 1)
    a = np.ascontiguousarray(abs_hp[: hb * block, : wb * block])
    t = cv2.resize(a, (wb, hb), interpolation=cv2.INTER_AREA)
    # Clipped in place, the cap broadcast over each tile (no full-size cap image).
    tiles = a.reshape(hb, a.shape[0] // hb, wb, a.shape[1] // wb)
    np.minimum(tiles, (2.0 * t)[:, None, :, None], out=tiles)
    t = cv2.resize(a, (wb, hb), interpolation=cv2.INTER_AREA)
    return (1.2533 * 1.1 * t).astype(np.float32) + 1e-4


# --------------------------------------------------------------------------- steps 2 and 3
_NEIGH = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


@dataclass
class _Candidate:
    label: int
    touches_border: bool
    length_px: float  # skeleton length, full-res px
    score: float
    branch: np.ndarray  # (M, 2) (u, v) full-res px, entry -> tip
    alternates: list = field(default_factory=list)  # paths to other skeleton ends


def _skeleton_graph(comp: np.ndarray, min_pixels: int = 3):
    """Skeleton of a component (h, w) bool as a graph: rows vs, columns us (K,), degrees (K,)
    and the 8-neighbour lists (K lists of ascending pixel indices); None for fewer than
    ``min_pixels`` (at least 3) skeleton pixels. (Plain lists: a skeleton has a few hundred
    pixels, for which a Python breadth-first search beats building a sparse matrix for scipy.)"""
    from skimage.morphology import skeletonize

    sk = skeletonize(comp)
    vs, us = np.nonzero(sk)
    if len(vs) < max(min_pixels, 3):
        return None
    nb = np.sort(_neighbour_table(vs, us), axis=1)
    deg = (nb >= 0).sum(axis=1)
    # Sorted, so the -1 (no neighbour) entries come first.
    neighbours = [row[8 - d:] for row, d in zip(nb.tolist(), deg.tolist())]
    return vs, us, deg, neighbours


def _neighbour_table(vs: np.ndarray, us: np.ndarray) -> np.ndarray:
    """(K, 8) indices of each pixel's 8-neighbours among the pixels ``vs``, ``us`` (K,), in
    :data:`_NEIGH` order, -1 where there is none."""
    wp = int(us.max()) + 3  # a padded index grid: the neighbours of every pixel exist
    idx = np.full((int(vs.max()) + 3) * wp, -1, dtype=np.int64)
    flat = (vs + 1) * wp + us + 1
    idx[flat] = np.arange(len(vs))
    return idx.take(flat[:, None] + np.array([dv * wp + du for dv, du in _NEIGH]))


def _bfs(neighbours: list[list[int]], source: int) -> tuple[np.ndarray, np.ndarray]:
    """Unweighted geodesic distances (K,) (-1: unreachable) and parents (K,) (-1: none) from
    ``source`` over neighbour lists (the first-found parent, as scipy's breadth-first search)."""
    n = len(neighbours)
    dist, par = [-1] * n, [-1] * n
    dist[source] = 0
    queue = [source]
    for i in queue:  # the loop also visits what is appended while it runs: a FIFO queue
        d = dist[i] + 1
        for j in neighbours[i]:
            if dist[j] < 0:
                dist[j] = d
                par[j] = i
                queue.append(j)
    return np.array(dist, dtype=float), np.array(par, dtype=np.int64)


def _entries(cost: np.ndarray, us: np.ndarray, vs: np.ndarray, *, slack: float = 2.0,
             spacing: float = 10.0, max_n: int = 3) -> list[int]:
    """Entry candidates among skeleton pixels (K,): least ``cost`` first, then other pixels
    within ``slack`` of it at least ``spacing`` px from those chosen (a contour that also
    reaches the border can hold the least-cost pixel, the scope another)."""
    near = np.flatnonzero(cost <= cost.min() + slack)
    near = near[np.argsort(cost[near], kind="stable")]
    out: list[int] = []
    apart: list[list[bool]] = []  # per chosen pixel: is each of near far enough from it
    for a, i in enumerate(near.tolist()):
        if all(far[a] for far in apart):
            out.append(i)
            if len(out) >= max_n:
                break
            apart.append((np.hypot(us[near] - us[i], vs[near] - vs[i]) > spacing).tolist())
    return out


def _skeleton_branch(comp: np.ndarray, entry_cost: np.ndarray | None, n_paths: int = 1,
                     dark: np.ndarray | None = None, n_entries: int = 1, min_length: float = 0.0):
    """Main branch (M, 2) (u, v), entry -> tip, of one component's skeleton (component pixels).

    Entry: the skeleton pixel of least ``entry_cost`` (per pixel of the crop: the distance to the
    image border, or to the end of another piece the component continues). Tip: among skeleton
    ends (one neighbour), the one geodesically farthest from the entry (ties: fewest neighbours,
    as in the paper). With ``n_paths`` > 1 a list: the main branch, then paths to the darkest
    other ends (grey levels ``dark`` of the crop), then the same from up to ``n_entries - 1``
    other entry candidates (:func:`_entries`).

    ``min_length`` (crop px): None at once when the skeleton has too few pixels for any path
    that long (a path of M pixels is at most (M - 1) sqrt(2) long), for callers that drop
    shorter paths; most small pieces at the border end here, before the graph is built.
    """
    # (1 - 1e-9): a path exactly that long is kept, whatever the rounding.
    reach = np.ceil(min_length / np.sqrt(2.0) * (1.0 - 1e-9)) if min_length > 0 else 0.0
    g = _skeleton_graph(comp, min_pixels=int(reach) + 1)
    if g is None:
        return None
    vs, us, deg, graph = g
    if entry_cost is not None:
        entries = _entries(entry_cost[vs, us], us, vs, max_n=max(n_entries, 1))
    else:
        ends0 = np.flatnonzero(deg <= 1)
        entries = [int(ends0[0]) if len(ends0) else 0]
    routes = (_darkest_routes(entries, vs, us, dark) if dark is not None and _has_loop(vs, us, deg)
              else [None] * len(entries))
    paths = []
    for entry, route in zip(entries, routes):
        paths += _paths_from(entry, vs, us, deg, graph, n_paths, dark, route)
    if not paths:
        return None
    return paths if n_paths > 1 else paths[0]


def _has_loop(vs: np.ndarray, us: np.ndarray, deg: np.ndarray) -> bool:
    """Whether a (connected) skeleton of pixels ``vs``, ``us`` (K,) with 8-neighbour degrees
    ``deg`` (K,) closes a loop larger than the 3-pixel ones of its own junctions.

    The graph's cycle rank is E - V + 1; three mutually adjacent pixels (a 2 x 2 block holding
    three of them) add one small cycle, a full 2 x 2 block three. An error only costs time or
    falls back to the fewest-pixel route (:func:`_paths_from`).
    """
    rank = int(deg.sum()) // 2 - len(vs) + 1
    if rank <= 0:
        return False
    sk = np.zeros((int(vs.max()) + 2, int(us.max()) + 2), np.uint8)
    sk[vs, us] = 1
    block = sk[:-1, :-1] + sk[1:, :-1] + sk[:-1, 1:] + sk[1:, 1:]
    return rank > int((block == 3).sum()) + 3 * int((block == 4).sum())


def _paths_from(entry: int, vs: np.ndarray, us: np.ndarray, deg: np.ndarray, graph, n_paths: int,
                dark: np.ndarray | None, routes: np.ndarray | None = None) -> list[np.ndarray]:
    """Skeleton paths (M, 2) (u, v) from skeleton pixel ``entry``: to the paper's end (the
    farthest, fewest neighbours), then to up to ``n_paths - 1`` other ends, darkest first.

    Ends are ranked by geodesic (pixel-count) distance; the route to each is the fewest-pixel
    one, or the parents ``routes`` (K,) give it (:func:`_darkest_routes`, on a skeleton with
    loops)."""
    dist, parent = _bfs(graph, entry)
    ends = np.flatnonzero((deg <= 1) & (dist >= 0) & (np.arange(len(vs)) != entry))
    pool = ends if len(ends) else np.flatnonzero(dist >= 0)
    far = dist[pool].max()
    cand = pool[dist[pool] >= far - 1.0]
    tip = int(cand[np.argmin(deg[cand])])
    # The paper's rule gives the main end; the next farthest ends are kept as alternatives
    # (a bone wall merged with the scope can be the geodesically longest path).
    rest = pool[pool != tip]
    if dark is not None and len(rest):
        # Alternatives: the darkest ends (the scope's core is the darkest thing), then the farthest.
        order = np.lexsort((-dist[rest], dark[vs[rest], us[rest]]))
    else:
        order = np.argsort(-dist[rest]) if len(rest) else np.array([], dtype=int)
    others = [int(e) for e in rest[order]][: max(n_paths - 1, 0)]
    paths = []
    if routes is not None:
        parent = routes
    par = parent.tolist()
    uv = np.column_stack([us, vs]).astype(np.float64)
    main: list[int] = []
    at: dict[int, int] = {}  # pixel -> its index on the main path (entry first)
    for end in [tip] + others:
        path, j = [end], par[end]
        # The routes form one tree from the entry: another end's path joins the main one at
        # its first pixel on it and shares the rest (the shaft), which is not walked again.
        while j >= 0 and j not in at:
            path.append(j)
            j = par[j]
        path = main[: at[j] + 1] + path[::-1] if j >= 0 else path[::-1]
        if not main:
            main = path
            at = {p: i for i, p in enumerate(main)}
        if len(path) >= 3:
            paths.append(uv[path])
    return paths


def _darkest_routes(entries: list[int], vs: np.ndarray, us: np.ndarray, dark: np.ndarray
                    ) -> np.ndarray:
    """Parents (E, K) of the least-cost routes from each of the skeleton pixels ``entries``
    (pixels ``vs``, ``us`` (K,), 8-neighbours joined): each step costs its length times the
    mean grey level (``dark``, the crop's) of its two pixels plus :data:`ROUTE_GREY_FLOOR`.
    Where a rim or wall merged with the scope closes a loop, the fewest-pixel route can cut
    across on it; the scope is the darkest route."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    n = len(vs)
    nb = _neighbour_table(vs, us)
    step = np.hypot(*np.array(_NEIGH, dtype=float).T)
    ok = nb >= 0
    rows = np.broadcast_to(np.arange(n)[:, None], nb.shape)[ok]
    cols = nb[ok]  # row by row, as CSR wants
    g = dark[vs, us].astype(np.float64) + ROUTE_GREY_FLOOR
    w = np.broadcast_to(step[None, :], nb.shape)[ok] * 0.5 * (g[rows] + g[cols])
    indptr = np.concatenate([[0], np.cumsum(ok.sum(axis=1))])
    # Row-major already, and both directions of every step are in it: directed is the same
    # search without scipy's symmetrising copy.
    _, pred = dijkstra(csr_matrix((w, cols, indptr), shape=(n, n)), directed=True,
                       indices=entries, return_predecessors=True)
    pred = pred.astype(np.int64).reshape(len(entries), n)
    pred[pred < 0] = -1
    return pred


#: Grey level added to every pixel's in :func:`_darkest_routes` (a black-clipped scope would
#: otherwise cost nothing, and any detour on it be free).
ROUTE_GREY_FLOOR = 0.05


def _border_distance(shape: tuple[int, int], box: tuple[int, int, int, int] | None = None
                     ) -> np.ndarray:
    """Distance (h, w) px of each pixel of the mask grid to the image border (0 on it).

    With ``box`` = (x0, y0, width, height) only that box (height, width) (what a component's
    crop reads, without building the whole grid).
    """
    h, w = shape
    x0, y0, bw, bh = box if box is not None else (0, 0, w, h)
    rows, cols = np.arange(y0, y0 + bh), np.arange(x0, x0 + bw)
    dv = np.minimum(rows, h - 1 - rows).astype(float)
    du = np.minimum(cols, w - 1 - cols).astype(float)
    return np.minimum(dv[:, None], du[None, :])


def _saturation_distance(small: np.ndarray, box: tuple[int, int, int, int] | None = None,
                         margin: int = 8) -> np.ndarray:
    """Distance (h, w) px of the mask grid to the image border or to saturated white.

    ``small``: the normalised frame, blurred, at the mask's resolution. Air outside the head is
    often clipped to white, which hides the shaft there, so the visible scope then starts at
    the edge of that region instead of at the border. (Only for pieces that do not reach the
    border: along a shaft visible in the air every pixel is near the white, which would make
    any of them the entry.)

    With ``box`` = (x0, y0, width, height) only that box (bh, bw), computed over the box grown
    by ``margin`` px: exact up to ``margin`` px, which is all the entry test and the entry
    ranking read (distances <= 2 px and within a few px of the least), at a fraction of the cost.
    Without saturated white in that region it is the exact distance to the border
    (:func:`_border_distance`) instead of the chamfer estimate, with no image work.
    """
    import cv2

    H, W = small.shape
    x0, y0, bw, bh = box if box is not None else (0, 0, W, H)
    X0, Y0 = max(x0 - margin, 0), max(y0 - margin, 0)
    X1, Y1 = min(x0 + bw + margin, W), min(y0 + bh + margin, H)
    # The image border, where it lies inside the region.
    rows = [i for i in (0, Y1 - Y0 - 1) if (Y0 + i) in (0, H - 1)]
    cols = [j for j in (0, X1 - X0 - 1) if (X0 + j) in (0, W - 1)]
    sat = small[Y0:Y1, X0:X1] >= SATURATED
    if not sat.any():  # the usual case (and then only the border can be near)
        if not rows and not cols:
            return np.full((bh, bw), float(margin + max(bw, bh)))  # nothing within the margin
        return _border_distance((H, W), (x0, y0, bw, bh))
    free = np.ones((Y1 - Y0, X1 - X0), dtype=np.uint8)
    free[rows, :] = 0
    free[:, cols] = 0
    # Only sizeable white regions (open the small specks that noise leaves at the clip).
    sat = cv2.morphologyEx(sat.view(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    free[sat > 0] = 0
    if free.all():
        return np.full((bh, bw), float(margin + max(bw, bh)))  # nothing within the margin
    dist = cv2.distanceTransform(free, cv2.DIST_L2, 3).astype(float)
    return dist[y0 - Y0:y0 - Y0 + bh, x0 - X0:x0 - X0 + bw]


#: A piece entering from saturated white must reach this far (full-res px) from the white: the
#: scope's shaft can hide in white air and show from where the head begins, but a piece lying
#: in the white (a polyp, a wire in the air) cannot be that scope (what shows against the white
#: there would show the shaft too), and it stays within its own half-width of the white.
WHITE_REACH_PX = 24.0

#: Normalised grey level (after a sigma-1 blur) treated as clipped white: the scope is invisible
#: there, so the edge of such a region counts as the field's border for the entry.
SATURATED = 0.985


def _whole_frame(shape: tuple[int, ...]) -> bool:
    """Whether a frame of ``shape`` is a whole C-arm frame rather than a small region of
    interest around the tip (which may show only the bent end: no rigid shaft from the border,
    and less of the scope than ``min_whole_path_mm``)."""
    return min(shape) >= 256


def _candidates(mask: np.ndarray, scale: float, full_shape: tuple[int, int],
                config: DetectConfig, prior_uv: np.ndarray | None, max_n: int = 3,
                image: np.ndarray | None = None, blurred: np.ndarray | None = None
                ) -> list[_Candidate]:
    """Components of ``mask`` ranked by the shape prior, each with its main branch (full res).

    A component that does not reach the border is joined to a border-reaching one when it
    continues that one's free end (gap <= 30 px, directions within ~40 deg): an occluder or a
    low-contrast stretch (e.g. the skin line) can break the scope's mask in two.
    ``image``: the normalised full frame; ``blurred``: that frame at the mask's resolution
    blurred with sigma 1 (made here from ``image`` when not given).
    """
    import cv2

    m = mask.astype(np.uint8)
    # BBDT: the default's (Spaghetti's) labels at half the cost (see ClassicSegmenter.segment).
    n, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(m, 8, cv2.CV_32S, cv2.CCL_BBDT)
    h, w = m.shape
    small = blurred if blurred is not None and blurred.shape == (h, w) else None
    if small is None and image is not None:
        small = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA) if image.shape != (h, w) else image
        small = cv2.GaussianBlur(small, (0, 0), 1.0)
    pieces = []
    order = np.argsort(-stats[1:, cv2.CC_STAT_AREA]) + 1 if n > 1 else []
    for lab in order[:6]:
        x0, y0, bw, bh, area = stats[lab]
        if max(bw, bh) * scale < 0.3 * config.min_length_px:
            continue
        crop = labels[y0:y0 + bh, x0:x0 + bw] == lab
        # Only a box within 2 px of the border can hold a pixel that is.
        near = min(x0, y0, w - x0 - bw, h - y0 - bh) <= 2
        bdist = _border_distance((h, w), (x0, y0, bw, bh)) if near or small is None else None
        if small is not None and (bdist is None or bdist[crop].min() > 2):
            bdist = _saturation_distance(small, (int(x0), int(y0), int(bw), int(bh)))
            if bdist[crop].max() * scale < WHITE_REACH_PX:
                bdist = np.maximum(bdist, 3.0)  # lies in the white: no entry from it
        pieces.append((int(lab), (x0, y0), crop, bool(bdist[crop].min() <= 2), bdist))
    whole = _whole_frame(full_shape)
    out: list[_Candidate] = []
    border_branches = []
    unlinked = []
    alternates: dict[int, list] = {}
    for lab, (x0, y0), crop, touches, bdist in pieces:
        if not touches:
            continue
        dark = None if small is None else small[y0:y0 + crop.shape[0], x0:x0 + crop.shape[1]]
        paths = _skeleton_branch(crop, bdist, n_paths=1 + config.alternate_paths, dark=dark,
                                 n_entries=config.entry_candidates,
                                 min_length=config.min_length_px / scale if whole else 0.0)
        paths = paths if isinstance(paths, list) or paths is None else [paths]
        if paths is None:
            continue
        paths = [(pth + [x0, y0] + 0.5) * scale - 0.5 for pth in paths]
        if whole:
            # The rigid-shaft prior per path: a contour merged with the scope can own the
            # entry or the farthest end while another path is the scope.
            paths = [pth for pth in paths if _straight_start(pth, config, scale)
                     and _segment_lengths(pth).sum() >= config.min_length_px]
            if not paths:
                continue
        border_branches.append(paths[0])
        alternates[len(border_branches) - 1] = paths[1:]
    # Branches that passed the prior above (those not joined below need no second test).
    tested = list(border_branches) if whole else []
    for lab, (x0, y0), crop, touches, bdist in pieces:
        if touches:
            continue
        for k, bb in enumerate(border_branches):
            end = (bb[-1] + 0.5) / scale - 0.5  # analysis px
            back = bb[max(len(bb) - 8, 0)]
            d_end = bb[-1] - back
            # The distance to the piece's box bounds the distance to its pixels from below:
            # most pieces are far from the end (the margin covers rounding).
            gap_u = max(x0 - end[0], end[0] - (x0 + crop.shape[1] - 1), 0.0)
            gap_v = max(y0 - end[1], end[1] - (y0 + crop.shape[0] - 1), 0.0)
            if float(np.hypot(gap_u, gap_v)) * scale > 30.0 + 1e-6:
                continue
            yy = np.arange(y0, y0 + crop.shape[0])[:, None]
            xx = np.arange(x0, x0 + crop.shape[1])[None, :]
            cost = np.hypot(xx - end[0], yy - end[1])
            if cost[crop].min() * scale > 30.0:
                continue
            br = _skeleton_branch(crop, cost)
            if br is None or len(br) < 3:
                continue
            br = (br + [x0, y0] + 0.5) * scale - 0.5
            d_new = br[min(5, len(br) - 1)] - br[0]
            gap = br[0] - bb[-1]
            cosang = float(d_end @ d_new) / (_norm2(d_end) * _norm2(d_new) + 1e-9)
            gap_ok = _norm2(gap) < 6.0 or float(gap @ d_end) > 0.6 * _norm2(gap) * _norm2(d_end)
            if cosang > 0.75 and gap_ok:
                border_branches[k] = np.vstack([bb, br])
                unlinked.append(bb)  # still a candidate if the joined piece is not the scope
                break
    for ib, br in enumerate(border_branches + unlinked):
        length = float(_segment_lengths(br).sum())
        if length < config.min_length_px or (whole and not any(br is t for t in tested)
                                              and not _straight_start(br, config, scale)):
            continue
        score = length * (0.8 if any(br is u for u in unlinked) else 1.0)
        if prior_uv is not None and np.all(np.isfinite(prior_uv)):
            score /= 1.0 + float(np.linalg.norm(br[-1] - prior_uv)) / 20.0
        alt = alternates.get(ib, []) if ib < len(border_branches) else []
        out.append(_Candidate(0, True, length, score, br, alt))
    out.sort(key=lambda c: -c.score)
    return out[:max_n]


def _side_samples(sm: np.ndarray, pts: np.ndarray, nrm: np.ndarray, off: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Centre values and mean of the two side values ``off`` px along the normals."""
    n = len(pts)
    u = np.concatenate([pts[:, 0], pts[:, 0] + off * nrm[:, 0], pts[:, 0] - off * nrm[:, 0]])
    v = np.concatenate([pts[:, 1], pts[:, 1] + off * nrm[:, 1], pts[:, 1] - off * nrm[:, 1]])
    vals = _bilinear(sm, u, v)  # one call for the three lines: the calls' overhead dominates
    return vals[:n], 0.5 * (vals[n:2 * n] + vals[2 * n:])


def _tangents(pts: np.ndarray) -> np.ndarray:
    """``np.gradient(pts, axis=0)`` of a polyline (M, 2), M >= 2 (the same values: central
    differences inside, one-sided at the ends), without its overhead."""
    g = np.empty_like(pts, dtype=float)
    g[1:-1] = (pts[2:] - pts[:-2]) / 2.0
    g[0] = pts[1] - pts[0]
    g[-1] = pts[-1] - pts[-2]
    return g


def _running_median(x: np.ndarray, win: int) -> np.ndarray:
    """Medians (N - win + 1,) of every ``win`` consecutive values of ``x`` (N,) (``np.median``
    of the sliding windows, the same values, by one sort)."""
    x = np.ascontiguousarray(x)
    # as_strided: sliding_window_view's argument checks cost more than these short sorts.
    view = np.lib.stride_tricks.as_strided(x, (len(x) - win + 1, win), (x.strides[0],) * 2,
                                           writeable=False)
    w = np.sort(view, axis=1)
    k = win // 2
    return w[:, k] if win % 2 else 0.5 * (w[:, k - 1] + w[:, k])


def _segment_lengths(pts: np.ndarray) -> np.ndarray:
    """Segment lengths (M - 1,) of a polyline (M, 2): the values of
    ``np.linalg.norm(np.diff(pts, axis=0), axis=1)`` (the same sum of squares and square root,
    so bit for bit), without its overhead (paths are short and measured often)."""
    du, dv = pts[1:, 0] - pts[:-1, 0], pts[1:, 1] - pts[:-1, 1]
    return np.sqrt(du * du + dv * dv)


def _norm2(d: np.ndarray) -> float:
    """Length of a 2-vector (``np.linalg.norm``, whose overhead is 10x the arithmetic)."""
    return math.hypot(float(d[0]), float(d[1]))


def _row_norms(pts: np.ndarray) -> np.ndarray:
    """Lengths (M, 1) of the rows of (M, 2): ``np.linalg.norm(pts, axis=1, keepdims=True)``'s
    values, without its overhead."""
    return np.sqrt((pts * pts).sum(axis=1, keepdims=True))


def _resample_polyline(pts: np.ndarray, step: float) -> np.ndarray:
    """The polyline (M, 2) resampled every ``step`` px of arc length."""
    seg = _segment_lengths(pts)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] < 2 * step:
        return pts
    t = np.arange(0.0, cum[-1] + 1e-9, step)
    return np.column_stack([np.interp(t, cum, pts[:, 0]), np.interp(t, cum, pts[:, 1])])


def _recentre(sm: np.ndarray, pts: np.ndarray, r_px: float, step: float = 1.0) -> np.ndarray:
    """Move each point of a path (M, 2), ``step`` px apart, across the path to the darkest
    sample within one radius (a coarse mask's skeleton can sit on the tube's edge), then
    smooth along it."""
    import cv2

    k = max(int(round(r_px / step)), 2)
    tang = _tangents(pts)
    tang = cv2.blur(tang[:, None, :].astype(np.float32), (1, 4 * k + 1))[:, 0, :].astype(float)
    tang /= np.maximum(_row_norms(tang), 1e-9)
    nrm = np.column_stack([-tang[:, 1], tang[:, 0]])
    offs = np.arange(-np.ceil(r_px + 1), np.ceil(r_px + 1) + 0.1, 1.0)
    uu = pts[:, 0:1] + offs[None, :] * nrm[:, 0:1]
    vv = pts[:, 1:2] + offs[None, :] * nrm[:, 1:2]
    vals = _bilinear(sm, uu, vv)
    shift = offs[np.argmin(vals, axis=1)]
    shift = cv2.blur(shift[:, None].astype(np.float32), (1, 2 * k + 1))[:, 0].astype(float)
    return pts + shift[:, None] * nrm


def smooth_frame(image: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """The frame (H, W) blurred with a Gaussian of sigma :data:`SMOOTH_SIGMA_PX`, the image the
    path steps sample (:func:`find_scope_end`, :func:`verify_scope_path`).

    The kernel is cut at 2.7 sigma (9 taps instead of OpenCV's default 13 for float images):
    the tails hold under 1 % of the weight and the full-frame blur is the largest single
    cost of those steps.
    """
    import cv2

    return cv2.GaussianBlur(image, (SMOOTH_TAPS, SMOOTH_TAPS), SMOOTH_SIGMA_PX, dst=out)


SMOOTH_SIGMA_PX, SMOOTH_TAPS = 1.5, 9

#: Farthest (px) the path steps sample :func:`smooth_frame` from a path point: the cross-section
#: half-width of :func:`path_sections` (2.2 radii + 3 px) for the 3 mm scope at 0.42 mm/px, and
#: one more pixel for the bilinear neighbours.
SAMPLE_REACH_PX = 12

#: The most :func:`find_scope_end` extends a branch beyond the mask's end, px: a mask can stop
#: where a sharp bend over a dark background loses contrast, several tube diameters short.
MAX_EXTEND_PX = 64.0


def find_scope_end(image: np.ndarray, branch: np.ndarray, config: DetectConfig, *,
                   max_extend_px: float = MAX_EXTEND_PX, smoothed: np.ndarray | None = None,
                   max_eval_px: float = np.inf,
                   extend_box: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """Cut or extend a branch (M, 2) so that it ends where the scope ends (full-res px).

    The scope is the darkest object along its own path: its centre stays at the shaft's level
    (which changes only slowly, e.g. from air into tissue) while its sides are brighter. The
    branch is cut at the first stretch (one tube diameter) where the centre rises above half
    way from the running shaft level to the local background (a fainter line continuing the
    scope: a bone wall, a second instrument), and extended by following the tube (2 px steps,
    re-centred on the cross-section's minimum) when the mask stops short of the tip.
    ``smoothed``: :func:`smooth_frame` of the image, if the caller has it (valid at least
    within :data:`SAMPLE_REACH_PX` of the branch and of ``extend_box``'s inside); the extension
    stays :data:`SAMPLE_REACH_PX` inside ``extend_box`` = (u0, v0, u1, v1) px, end-exclusive
    (default: the whole image).
    """
    return scope_end_cuts(image, branch, config, max_extend_px=max_extend_px, smoothed=smoothed,
                          max_eval_px=max_eval_px, extend_box=extend_box)[0]


def scope_end_cuts(image: np.ndarray, branch: np.ndarray, config: DetectConfig, *,
                   max_extend_px: float = MAX_EXTEND_PX, smoothed: np.ndarray | None = None,
                   max_eval_px: float = np.inf,
                   extend_box: tuple[int, int, int, int] | None = None, rim_exit: bool = False
                   ) -> tuple[np.ndarray, np.ndarray | None]:
    """:func:`find_scope_end`'s path (M', 2), and with ``rim_exit`` the same branch cut as if
    the scope ran along a rim where it was first cut (None where that changes nothing).

    A scope running along a dark rim is darker there (both attenuate), so where it leaves the
    rim it turns lighter, as a fainter line continuing the scope does, and the first path ends
    at the rim's exit. The second does not end where, within :data:`RIM_EXIT_WITHIN_PX`, the
    path regains :data:`RIM_EXIT_DARK` of its median darkness before the cut (the scope's own,
    away from the rim), keeping a tube all along (:func:`_returns_to_shaft`). A rim
    continuing the scope past its tip can do that too: the caller keeps the second path only
    where it passes :func:`verify_scope_path`.
    """
    import cv2

    if len(branch) < 8:
        return branch, None
    r_px = config.scope_radius_mm / config.pixel_mm
    sm = smoothed if smoothed is not None else smooth_frame(image)
    h, w = image.shape
    k = max(int(round(r_px)), 2)
    step = 2.0  # px between evaluated path points
    # Only the far part is examined: the shaft entering from the border is the scope's.
    cum = np.concatenate([[0.0], np.cumsum(_segment_lengths(branch))])
    head = branch[: int(np.searchsorted(cum, cum[-1] - max_eval_px))]
    branch = branch[len(head):]
    if len(head):
        branch = np.vstack([head[-1:], branch])
        head = head[:-1]
    branch = _recentre(sm, _resample_polyline(branch, step), r_px, step)
    kp = max(int(round(k / step)), 2)
    tang = _tangents(branch)
    tang = cv2.blur(tang[:, None, :].astype(np.float32), (1, 2 * kp + 1))[:, 0, :].astype(float)
    tang /= np.maximum(_row_norms(tang), 1e-9)
    nrm = np.column_stack([-tang[:, 1], tang[:, 0]])
    off = 2.2 * r_px
    c, bg = _side_samples(sm, branch, nrm, off)
    margin = off + 1.0
    inside = ((branch[:, 0] > margin) & (branch[:, 0] < w - 1 - margin) & (branch[:, 1] > margin)
              & (branch[:, 1] < h - 1 - margin))
    win = max(int(round(6 * k / step)), 4)
    need = max(int(round(2 * k / step)), 2)
    first = int(np.argmax(inside))
    end = end_exit = len(branch)
    if len(branch) > first + win:
        # Running shaft level: median of the previous ``win`` centre values, at every index.
        levels = _running_median(c[first:len(c) - 1], win)
        ii = np.arange(first + win, len(branch))
        # Running darkness of the shaft against its own sides (bg - c), same windows.
        dark = bg - c
        dlev = _running_median(dark[first:len(c) - 1], win)
        dlev = np.maximum(dlev, 1e-3)
        # A wall or rim that the path runs onto is dark against its own sides too, but its
        # centre is brighter than the scope's and it darkens its surroundings less: the rise
        # of the centre plus the loss of darkness, both in units of the shaft's darkness.
        change = (c[ii] - levels + dlev - dark[ii]) / dlev
        bad = ((c[ii] > levels + 0.5 * (bg[ii] - levels)) | (bg[ii] - c[ii] < 0.25 * (bg[ii] - levels))
               | (change > CUT_CHANGE))
        # A bad stretch after which the path returns to the shaft's level and darkness is a
        # transient (the shaft crossing a bright structure), not the end.
        # Starts (indices into ii) of ``need`` bad samples running, in order.
        starts = np.flatnonzero(np.convolve(bad, np.ones(need), "valid") >= need - 0.5)
        within = int(round(RETURN_WITHIN_PX / step))
        j_end = _first_end(c[ii], bg[ii], dark[ii], bad, levels, dlev, starts, need, within)
        if j_end is not None:
            end = int(ii[j_end])
            if rim_exit:
                exit_dark = (RIM_EXIT_DARK * _median(dark[first:end]),
                             int(round(RIM_EXIT_WITHIN_PX / step)))
                j_exit = _first_end(c[ii], bg[ii], dark[ii], bad, levels, dlev, starts, need,
                                    within, exit_dark)
                end_exit = len(branch) if j_exit is None else int(ii[j_exit])

    def path_to(e: int) -> np.ndarray:
        return _scope_end_path(branch, head, e, c, sm, r_px, win, k, off, margin, max_extend_px,
                               extend_box)

    return path_to(end), (path_to(end_exit) if end_exit != end else None)


def _scope_end_path(branch: np.ndarray, head: np.ndarray, end: int, c: np.ndarray,
                    sm: np.ndarray, r_px: float, win: int, k: int, off: float, margin: float,
                    max_extend_px: float, extend_box: tuple[int, int, int, int] | None
                    ) -> np.ndarray:
    """:func:`scope_end_cuts`' path: ``head`` and the re-centred ``branch`` cut at sample
    ``end``, or extended along the tube past the mask where it was not cut (``c``: the branch's
    centre samples)."""
    h, w = sm.shape
    out = branch[:max(end, 8)]
    if end < len(branch) or len(out) < win:
        return np.vstack([head, out]) if len(head) else out
    # Follow the tube beyond the mask's end while it stays as dark as the shaft.
    level = _median(c[max(len(c) - win, 0):])
    pts = [p for p in out]
    d = out[-1] - out[max(len(out) - 1 - 3 * k, 0)]
    d /= max(_norm2(d), 1e-9)
    misses = 0
    s_lat = np.arange(-(r_px + 2.0), r_px + 2.01, 0.5)
    for _ in range(int(max_extend_px / 2)):
        p = pts[-1] + 2.0 * d
        n = np.array([-d[1], d[0]])
        prof = _bilinear(sm, p[0] + s_lat * n[0], p[1] + s_lat * n[1])
        q = p + s_lat[int(np.argmin(prof))] * n
        if not (margin < q[0] < w - 1 - margin and margin < q[1] < h - 1 - margin):
            break
        if extend_box is not None and not (
                extend_box[0] + SAMPLE_REACH_PX <= q[0] <= extend_box[2] - 1 - SAMPLE_REACH_PX
                and extend_box[1] + SAMPLE_REACH_PX <= q[1] <= extend_box[3] - 1 - SAMPLE_REACH_PX):
            break
        cq, bq = _side_samples(sm, q[None], n[None], off)
        if cq[0] > level + EXTEND_RISE * (bq[0] - level):
            misses += 1
            if misses >= 2:
                break
            continue
        misses = 0
        nd = q - pts[-1]
        nd /= max(_norm2(nd), 1e-9)
        d = 0.7 * d + 0.3 * nd
        d /= _norm2(d)
        pts.append(q)
    return np.vstack([head, np.array(pts)]) if len(head) else np.array(pts)


def _first_end(c: np.ndarray, bg: np.ndarray, dark: np.ndarray, bad: np.ndarray,
               levels: np.ndarray, dlev: np.ndarray, starts: np.ndarray, need: int, within: int,
               rim_exit: tuple[float, int] | None = None) -> int | None:
    """The first of the bad stretches starting at ``starts`` (indices into the (N,) samples of
    :func:`find_scope_end`) that is not a transient (:func:`_returns_to_shaft`), None if all are;
    with ``rim_exit`` = (darkness, within) also not a rim's exit."""
    resume = 0
    for j0 in starts.tolist():
        if j0 < resume:
            continue
        ret = _returns_to_shaft(c, bg, dark, bad, levels[j0], dlev[j0], j0, need, within)
        if ret is None and rim_exit is not None:
            ret = _returns_to_shaft(c, bg, dark, bad, levels[j0], rim_exit[0], j0, need,
                                    rim_exit[1], rim_exit=True)
        if ret is None:
            return j0
        resume = ret + 1
    return None


def _returns_to_shaft(c: np.ndarray, bg: np.ndarray, dark: np.ndarray, bad: np.ndarray,
                      level: float, dlev: float, start: int, need: int, within: int,
                      rim_exit: bool = False) -> int | None:
    """Whether the bad stretch of path samples from ``start`` (the (N,) centre, background,
    darkness and bad flags of :func:`find_scope_end`) is a transient: the index where the path
    is back on the shaft for ``need`` samples running, within ``within`` samples; None if not.

    A transient (the shaft crossing a bright structure) keeps a tube darker than both its sides
    (darkness >= :data:`RETURN_DARK_DURING` of the shaft's ``dlev``) all along the stretch;
    then the centre returns to within :data:`RETURN_RISE` of the way from the shaft's ``level``
    (before the stretch) to the background, with at least :data:`RETURN_DARK` of its darkness.
    A wall or rim past the tip stays fainter than the scope, and a junction with a dark
    structure is not a tube. With ``rim_exit``, back on the shaft means darkness >= ``dlev``
    alone (the scope off a rim it ran along: lighter than over it, as dark as elsewhere).
    """
    stop = start
    while stop < len(bad) and bad[stop]:
        stop += 1
    if dark[start:stop].min() < RETURN_DARK_DURING * dlev:
        return None
    ok = (dark >= dlev if rim_exit else
          (c <= level + RETURN_RISE * (bg - level)) & (dark >= RETURN_DARK * dlev))
    run = 0
    for j in range(stop, min(start + within, len(c))):
        run = run + 1 if ok[j] else 0
        if run >= need:
            return j
    return None


#: :func:`find_scope_end`'s test for the shaft after a bad stretch (see :func:`_returns_to_shaft`).
#: A shaft crossing the bright side of a rim obliquely keeps down to ~0.3 of its darkness there
#: (0.5 cut two such development frames short, 0.2 changes none further).
RETURN_RISE, RETURN_DARK, RETURN_DARK_DURING, RETURN_WITHIN_PX = 0.1, 0.75, 0.3, 80.0

#: :func:`scope_end_cuts`' rim exit: the fraction of the path's median darkness regained, and
#: within how far (px) of the cut (2 of 3 development frames it extends are right; 80 px lets
#: paths run on along rims).
RIM_EXIT_DARK, RIM_EXIT_WITHIN_PX = 0.9, 30.0

#: :func:`find_scope_end` follows the tube past the mask while its centre stays within this
#: fraction of the way from the shaft's level to the background beside it.
EXTEND_RISE = 0.3

#: Cut the branch where the centre's rise plus the darkness lost exceeds this fraction of the
#: shaft's darkness (:func:`find_scope_end`).
CUT_CHANGE = 0.5


def path_sections(sm: np.ndarray, path: np.ndarray, r_px: float, *, step: float = 3.0,
                  skip_tip_px: float = 0.0) -> dict[str, np.ndarray]:
    """Tube cross-sections along a whole path (M, 2) (u, v), entry -> tip, full-res px.

    ``sm``: :func:`smooth_frame` of the frame. Sections every ``step`` px of arc length (those
    within ``skip_tip_px`` of the tip's end and those whose profile leaves the image are
    dropped), each a profile across the path's local normal. Returns arrays (K,): ``t`` (arc
    length from the entry, px), ``dip`` (the darkest sample within one radius + 2 px of the
    path), ``left`` / ``right`` (mean grey level beyond 1.6 radii on either side) and ``width``
    (px below half way from the dip to the darker side, around the dip: the FWHM for a tube).
    """
    import cv2

    pts = _resample_polyline(path, step)
    cum = np.arange(len(pts)) * step
    keep = cum <= cum[-1] - skip_tip_px
    k = max(int(round(2 * r_px / step)), 1)
    tang = _tangents(pts)
    tang = cv2.blur(tang[:, None, :].astype(np.float32), (1, 2 * k + 1))[:, 0, :].astype(float)
    tang /= np.maximum(_row_norms(tang), 1e-9)
    nrm = np.column_stack([-tang[:, 1], tang[:, 0]])
    half = 2.2 * r_px + 3.0
    ds = SECTION_SAMPLE_PX
    s_lat = np.arange(-half, half + 0.01, ds)
    h, w = sm.shape
    reach = pts[:, None, :] + half * np.stack([nrm, -nrm], axis=1)
    inside = np.all((reach >= 0) & (reach <= [w - 1, h - 1]), axis=(1, 2))
    keep &= inside
    pts, nrm, cum = pts[keep], nrm[keep], cum[keep]
    uu = pts[:, 0:1] + s_lat[None] * nrm[:, 0:1]
    vv = pts[:, 1:2] + s_lat[None] * nrm[:, 1:2]
    prof = _bilinear(sm, uu, vv)  # (K, S)
    core = np.abs(s_lat) <= r_px + 2.0
    dip = prof[:, core].min(axis=1)
    left = prof[:, s_lat < -1.6 * r_px].mean(axis=1)
    right = prof[:, s_lat > 1.6 * r_px].mean(axis=1)
    level = dip + 0.5 * (np.minimum(left, right) - dip)
    width = ds * ((prof <= level[:, None]) & (np.abs(s_lat) <= 2.0 * r_px)[None]).sum(axis=1)
    return {"t": cum, "dip": dip, "left": left, "right": right, "width": width}


#: Spacing (px) of the samples across the path in :func:`path_sections`: the width is counted in
#: these steps, fine enough against the 0.9-tube-width test of :func:`verify_scope_path`.
SECTION_SAMPLE_PX = 0.5


def verify_scope_path(sm: np.ndarray, path: np.ndarray, config: DetectConfig, *,
                      end_balance: bool = True) -> str:
    """The whole-path test of an accepted tip: "" if the path (M, 2) (u, v), entry -> tip, full-res
    px, looks like the scope along its length, else the reason.

    A real scope is a uniform tube of known width from the border to the tip, straight but for
    its distal ``bending_length_mm`` (:func:`_shaft_deviation`), darker than the background on
    *both* sides of every cross-section (:func:`path_sections`, on ``sm``, the frame's
    :func:`smooth_frame`). What passes the tip's local checks and fails here: a path that runs
    from the scope onto a contour (it bends too early), the dark rim of a bright structure (an
    edge: one side far brighter than the other, so the median of min(side contrast) /
    max(side contrast) is low, over the whole path or its last :data:`END_STRETCH_PX`), a thin
    wire (the widest tenth of its cross-sections is still narrower than the tube; or its
    median, where it runs onto a wider rim) and a band wider than blur can make the tube
    (:data:`MEDIAN_WIDTH_RATIO`). ``end_balance=False`` leaves out the test of the last
    stretch, for a tip that other evidence confirms (a scope ending beside a dark wall is
    one-sided there too).
    """
    dev = _shaft_deviation(path, config)
    if dev > config.shaft_tol_px:
        return (f"the path bends {dev:.1f} px off a straight shaft more than "
                f"{config.bending_length_mm:g} mm before its end, not the scope")
    back_px = _backtrack(path, config)
    if back_px > config.max_backtrack_mm / config.pixel_mm:
        return (f"the path runs {back_px * config.pixel_mm:.1f} mm back toward its entry (more "
                f"than max_backtrack_mm, {config.max_backtrack_mm:g} mm), not the scope")
    r_px = config.scope_radius_mm / config.pixel_mm
    sec = path_sections(sm, path, r_px, step=5.0, skip_tip_px=2.0 * r_px)
    if len(sec["t"]) < MIN_SECTIONS:
        return ""  # too short a path to judge (a small region of interest): the tip checks decide
    d_l, d_r = sec["left"] - sec["dip"], sec["right"] - sec["dip"]
    ratio = np.minimum(d_l, d_r) / np.maximum(np.maximum(d_l, d_r), 1e-6)  # per section
    balance = _median(ratio)
    if balance < config.min_side_balance:
        return f"one-sided dark line along the path (side balance {balance:.2f}), not a tube"
    # The end of a path that leaves the scope onto a rim: the whole-path median is the shaft's.
    bal_end = _median(ratio[sec["t"] >= sec["t"][-1] - END_STRETCH_PX])
    if end_balance and bal_end < END_BALANCE_FRACTION * config.min_side_balance:
        return f"one-sided dark line at the path's end (side balance {bal_end:.2f}), not a tube"
    w90 = _percentile(sec["width"], 90.0) / (2.0 * 0.866 * r_px)
    if w90 < config.min_path_width_ratio:
        return f"thinner than the scope along its path (width ratio {w90:.2f})"
    # A wire that runs onto a wider rim: the rim's sections make the widest tenth, its own the
    # median.
    w50 = _median(sec["width"]) / (2.0 * 0.866 * r_px)
    if w50 < MEDIAN_WIDTH_RATIO[0]:
        return f"thinner than the scope along most of its path (median width ratio {w50:.2f})"
    if w50 > MEDIAN_WIDTH_RATIO[1]:
        return f"wider than the scope along most of its path (median width ratio {w50:.2f})"
    return ""


#: Bounds of the median cross-section width along a path, over the unblurred tube's FWHM
#: (:func:`verify_scope_path`; widths count in 0.5 px steps). The scope's is 0.73-1.29 on the
#: development sets; blur cannot widen it past ~1.3 (the detector's sigma <= 1.4 px and
#: smooth_frame's 1.5 px on a 7 px tube), and a dark bone slab at the border reads 1.9.
MEDIAN_WIDTH_RATIO = (0.69, 1.45)

#: Fewest cross-sections along a path for :func:`verify_scope_path` to judge it.
MIN_SECTIONS = 8

#: :func:`verify_scope_path` also tests the last ``END_STRETCH_PX`` of a path (before the tip's
#: end cap), with the side balance relaxed to this fraction (a scope may end beside a wall:
#: 0.4 rejected four such tips on the development sets, and since the path tests reject a
#: hairpin (:func:`_backtrack`), 0.15 to 0 change no other frame there).
END_STRETCH_PX, END_BALANCE_FRACTION = 40.0, 0.15


def _chord_deviation(pts: np.ndarray, skip: int = 0) -> float:
    """Largest distance (px) of the points (M, 2) from the chord through the first and last,
    leaving out the ``skip`` farthest."""
    a, d = pts[0], pts[-1] - pts[0]
    L = _norm2(d)
    if L < 1e-6:
        return np.inf
    dev = np.abs((pts[:, 0] - a[0]) * d[1] - (pts[:, 1] - a[1]) * d[0])
    if skip <= 0:
        return float(np.max(dev)) / L
    if len(dev) <= skip:
        return 0.0
    k = len(dev) - 1 - skip
    return float(np.partition(dev, k)[k]) / L


def _straight_start(branch: np.ndarray, config: DetectConfig, scale: float = 1.0) -> bool:
    """The shape prior's rigid shaft: the first ``straight_shaft_px`` of the branch from the
    border deviate at most ``straight_tol_px`` from their chord (a skull contour does not);
    the tolerance grows with the mask's pixel (``scale`` full-res px), whose skeleton is jagged.
    The first ``2 scale`` px are left out: a skeleton hooks where its mask meets the border; so
    are the :data:`STRAIGHT_SKIP` points farthest from the chord (a crossing's jog)."""
    cum = np.concatenate([[0.0], np.cumsum(_segment_lengths(branch))])
    n = int(np.searchsorted(cum, min(config.straight_shaft_px, 0.6 * cum[-1])))
    i0 = min(int(np.searchsorted(cum, 2.0 * scale)), max(n - 2, 0))
    if n - i0 < 2:
        return True
    tol = max(config.straight_tol_px, 1.6 * scale)
    return _chord_deviation(branch[i0:n + 1], STRAIGHT_SKIP) <= tol


#: :func:`_straight_start` leaves out this many skeleton points farthest from the chord: where a
#: wire crosses the shaft, the skeleton's junction jogs the path a few px for a point or two
#: (three development frames had no candidate left; none changed otherwise).
STRAIGHT_SKIP = 2

#: The bending part's length in the image, over ``bending_length_mm / pixel_mm``: magnification
#: (the scope up to ~50 mm nearer the source than gamma_p: 1.09) times the jagged skeleton's
#: arc-length excess (up to ~8 %), rounded up.
BEND_MARGIN = 1.35

#: Shortest stretch of shaft (px) :func:`_shaft_deviation` judges.
MIN_SHAFT_PX = 20.0


def _bending_start(path: np.ndarray, config: DetectConfig) -> tuple[int, int]:
    """Indices (i0, i1) of the path's (M, 2) rigid shaft, ``path[i0:i1]``: from past the
    skeleton's hook at the border to where the distal ``bending_length_mm`` (with
    :data:`BEND_MARGIN`) begins; ``i1 <= i0 + 1`` where the path is shorter than that."""
    cum = np.concatenate([[0.0], np.cumsum(_segment_lengths(path))])
    i0 = int(np.searchsorted(cum, 4.0))  # the skeleton's hook at the border (_straight_start)
    i1 = int(np.searchsorted(cum, cum[-1] - BEND_MARGIN * config.bending_length_mm
                             / config.pixel_mm, side="right"))
    if i1 <= i0 + 1 or cum[i1 - 1] - cum[i0] < MIN_SHAFT_PX:
        return i0, i0
    return i0, i1


def _shaft_deviation(path: np.ndarray, config: DetectConfig) -> float:
    """How far (px) the path (M, 2), entry -> end, strays from a straight line before its
    bending part: 0 if that stretch is too short to judge.

    Only the distal ``bending_length_mm`` of the scope (flexible section and wrist) bends; the
    rest is the rigid shaft, whose projection is a straight line. A path that runs from the
    shaft onto a contour and along it (a sinus rim, a skull edge) bends far from its end.
    """
    i0, i1 = _bending_start(path, config)
    return _chord_deviation(path[i0:i1]) if i1 > i0 + 1 else 0.0


def _backtrack(path: np.ndarray, config: DetectConfig) -> float:
    """How far (px) the path (M, 2), entry -> end, runs back toward its entry along the shaft's
    direction (the largest drop of the projection onto it below its running maximum).

    The shaft's direction is its chord (:func:`_bending_start`), or the path's first
    :data:`MIN_SHAFT_PX` where the path is too short to have one. The scope's bending part
    turns at most ~90-130 deg and its last segment, the wrist, is short, so its projection runs
    back a few mm at most; a path that leaves the scope onto a rim and follows the rim back
    alongside the shaft (a hairpin) runs back far.
    """
    i0, i1 = _bending_start(path, config)
    if i1 <= i0 + 1:
        cum = np.concatenate([[0.0], np.cumsum(_segment_lengths(path))])
        i0, i1 = 0, min(int(np.searchsorted(cum, MIN_SHAFT_PX)) + 1, len(path))
    d = path[i1 - 1] - path[i0]
    if _norm2(d) < 1e-6:
        return 0.0
    s = (path - path[i0]) @ _unit(d)
    return float(np.max(np.maximum.accumulate(s) - s))


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear samples (float64, the shape of ``u``) of img (H, W) at (u, v) px, edge-clamped."""
    import cv2

    u, v = np.asarray(u, dtype=np.float32), np.asarray(v, dtype=np.float32)
    shape = u.shape
    if u.size == 0:
        return np.zeros(shape)  # remap rejects an empty map
    if u.ndim != 2:
        u, v = u.reshape(1, -1), v.reshape(1, -1)
    # OpenCV's remap interpolates float32 images with float weights (within 2e-5 of the textbook
    # formula in float64) at a quarter of numpy's cost for the few hundred samples of a call,
    # which the path steps make ~15 times per frame.
    out = cv2.remap(img, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(shape).astype(np.float64)


def _first_rise(prof: np.ndarray, xs: np.ndarray, i0: np.ndarray, level: np.ndarray, step: int
                ) -> np.ndarray:
    """Per row of ``prof`` (K, S): where it first rises to ``level`` (K,) walking from column
    ``i0`` (K,) by ``step`` (+1 or -1), interpolated linearly in ``xs`` (S,); NaN if never."""
    K, S = prof.shape
    cols = np.arange(S)[None, :]
    ahead = (cols - i0[:, None]) * step > 0
    hit = ahead & (prof >= level[:, None])
    any_hit = hit.any(axis=1)
    # The nearest hit from i0 in the walking direction.
    j = np.where(any_hit, np.argmax(hit, axis=1) if step > 0 else S - 1 - np.argmax(hit[:, ::-1], axis=1), 0)
    i = np.minimum(np.maximum(j - step, 0), S - 1)  # np.clip's wrapper costs 5x this
    rows = np.arange(K)
    pj, pi = prof[rows, j], prof[rows, i]
    f = (level - pi) / (pj - pi + 1e-12)
    x = xs[i] + f * (xs[j] - xs[i])
    return np.where(any_hit, x, np.nan)


def _polyfit(x: np.ndarray, y: np.ndarray, deg: int) -> np.ndarray:
    """Least-squares polynomial (deg + 1,) through points ``x``, ``y`` (N,), N > deg, highest
    power first (``np.polyfit``'s coefficients), by the normal equations: a handful of
    well-spread points, where ``np.polyfit``'s scaling and SVD cost ten times more."""
    a = np.vander(x, deg + 1)
    return np.linalg.solve(a.T @ a, a.T @ y)


def _percentile(x: np.ndarray, q: float) -> float:
    """``np.percentile(x, q)`` (linear interpolation) of a short 1-D array, without its
    overhead."""
    a = np.sort(np.asarray(x, dtype=float).ravel())
    pos = (len(a) - 1) * q / 100.0
    i = int(np.floor(pos))
    j = min(i + 1, len(a) - 1)
    return float(a[i] + (a[j] - a[i]) * (pos - i))


def _median(x) -> float:
    """``np.median`` of a 1-D array or list (the same value), without its overhead: the
    detector takes medians of many small arrays per frame."""
    a = np.asarray(x)
    if a.dtype != np.float32:  # float32 stays: the same order statistics, selected faster
        a = a.astype(float)
    a = a.ravel()
    n = a.size
    if n == 0:
        return float("nan")
    k = n // 2
    part = np.sort(a) if n <= 256 else np.partition(a, [k - 1, k] if n % 2 == 0 else k)
    # The mean of the middle two in float64, as for float64 input (float32 values are exact).
    return float(part[k]) if n % 2 else 0.5 * (float(part[k - 1]) + float(part[k]))


def _patch_noise(patch: np.ndarray) -> float:
    """Image noise std of a raw patch: MAD of the diagonal 2 x 2 difference (robust to edges)."""
    # Every other row: a few thousand differences fix the MAD well enough, at half the cost.
    d = patch[1::2, 1:] - patch[:-1:2, :-1]
    return 1.4826 * _median(np.abs(d - _median(d))) / np.sqrt(2.0) + 1e-4


def _cross_sections(sm: np.ndarray, tip: np.ndarray, axis: np.ndarray, r_px: float,
                    ts: np.ndarray) -> tuple[np.ndarray, list, list]:
    """Tube cross-sections across the axis at ``ts`` px from ``tip`` (patch coordinates).

    Returns (K, 2) rows (t, centre offset along the normal) of the profiles where the tube was
    found (a dip within one radius of the axis with both half-contrast edges), their FWHM
    widths (px) and depths (min side level - dip). The centre is the mean of the edges'
    midpoint and the dip's sub-pixel position.
    """
    nrm = np.array([-axis[1], axis[0]])
    half_span = 2.2 * r_px + 3.0
    s_lat = np.arange(-half_span, half_span + 0.01, 0.5)
    core = np.abs(s_lat) <= r_px + 2.0
    i_core = np.flatnonzero(core)
    cu = tip[0] + ts * axis[0]
    cv = tip[1] + ts * axis[1]
    prof = _bilinear(sm, cu[:, None] + s_lat[None] * nrm[0], cv[:, None] + s_lat[None] * nrm[1])
    rows = np.arange(len(ts))
    i0 = i_core[np.argmin(prof[:, core], axis=1)]
    dip = prof[rows, i0]
    bg_l = prof[:, s_lat < -1.6 * r_px].mean(axis=1)
    bg_r = prof[:, s_lat > 1.6 * r_px].mean(axis=1)
    depth = np.minimum(bg_l, bg_r) - dip
    lft = _first_rise(prof, s_lat, i0, dip + 0.5 * (bg_l - dip), -1)
    rgt = _first_rise(prof, s_lat, i0, dip + 0.5 * (bg_r - dip), +1)
    ok = (depth > 0) & np.isfinite(lft) & np.isfinite(rgt)
    # The centre: the mean of the half-depth edges' midpoint and the darkest point (sub-pixel,
    # a parabola through it and its neighbours). A wall touching one side drags that side's
    # edge outward; the dip moves less, but alone it is noisier (dev classic: 41 misses over
    # five sets with the midpoint, 40 with the dip, 38 with the mean).
    j = np.minimum(np.maximum(i0, 1), len(s_lat) - 2)
    y0, y1, y2 = prof[rows, j - 1], prof[rows, j], prof[rows, j + 1]
    curv = y0 - 2.0 * y1 + y2
    shift = np.minimum(np.maximum(0.5 * (y0 - y2) / np.maximum(curv, 1e-9), -1.0), 1.0)
    dip_at = s_lat[j] + np.where(curv > 1e-9, shift, 0.0) * (s_lat[1] - s_lat[0])
    centres = np.column_stack([ts[ok], 0.5 * (0.5 * (lft[ok] + rgt[ok]) + dip_at[ok])])
    return centres, (rgt - lft)[ok].tolist(), depth[ok].tolist()


def _axis_profiles(sm: np.ndarray, tip: np.ndarray, axis: np.ndarray, coef: np.ndarray,
                   ta: np.ndarray, side_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Grey levels along the scope's (curved) axis and beside it: (centre, side), each (T,).

    The centre is the mean of three lines 1 px apart along the fitted axis (``tip + t axis +
    polyval(coef, t) normal``, ``t`` in ``ta`` px); the side level at each ``t`` is the mean of
    the two samples ``side_px`` either side, the background the scope covers there.
    """
    nrm = np.array([-axis[1], axis[0]])
    off = np.polyval(coef, ta)
    lines = np.array([-1.0, 0.0, 1.0, side_px, -side_px])[:, None] + off[None, :]  # (5, T)
    vals = _bilinear(sm, tip[0] + ta[None] * axis[0] + lines * nrm[0],
                     tip[1] + ta[None] * axis[1] + lines * nrm[1])
    centre = (vals[0] + vals[1] + vals[2]) / 3.0
    side = 0.5 * (vals[3] + vals[4])
    return centre, side


def _end_edge(ta: np.ndarray, centre: np.ndarray, side: np.ndarray, shaft: np.ndarray,
              r_px: float, clipped: bool = False) -> tuple[float, float, float]:
    """The end edge along the axis: (t_edge px, shaft darkness, fraction of it lost at the end).

    The profile ``f`` is 0 on the shaft and 1 on plain background (``shaft``: (T,) bool, the
    samples on the shaft):

    - the fraction of the way from the shaft's level (its darkest centre, ``c_in``) to the local
      background beside the axis, ``(centre - c_in) / (side - c_in)``: a dark background that
      clips the scope to black does not raise it, and a wall or rim crossing past the tip
      darkens centre and sides alike;
    - unless the shaft's end is ``clipped`` (black: its darkness against its sides is then only
      a lower bound), at most the fraction of the shaft's darkness (``d_in``, the median of
      side - centre over the shaft) that is lost, ``1 - (side - centre) / d_in``: a shaft that
      runs from a dark background onto a bright one turns lighter but stays as dark against its
      sides, and does not raise it.

    The edge is where ``f`` first crosses :data:`EDGE_LEVEL` of its level past the end
    (``f_out``, the third value; below 1 where a fainter line continues the scope). A low level
    holds the edge near the end cap where a partial cover at the tip, as dark as a clipped
    scope, makes the rise to the background gradual. t_edge is NaN when ``f`` never rises to it.
    """
    i_in = int(np.flatnonzero(shaft)[np.argmin(centre[shaft])])
    c_in = float(centre[i_in])
    d_in = _median(side[shaft] - centre[shaft])
    f = (centre - c_in) / np.maximum(side - c_in, 1e-6)
    if not clipped:
        f = np.minimum(f, 1.0 - (side - centre) / max(d_in, 1e-6))
    f_out = 1.0
    t_edge = np.nan
    for _ in range(2):  # the level, then once more with the level measured past that edge
        level = EDGE_LEVEL * f_out
        up = np.flatnonzero((f[i_in:-1] < level) & (f[i_in + 1:] >= level))
        if not len(up):
            t_edge = np.nan
            break
        i = i_in + int(up[0])
        t_edge = ta[i] + (level - f[i]) / (f[i + 1] - f[i] + 1e-12) * (ta[i + 1] - ta[i])
        past = (ta >= t_edge + r_px) & (ta <= t_edge + r_px + 8.0)
        if not past.any():
            break
        f_out = min(max(_median(f[past]), 0.2), 1.0)
    return t_edge, d_in, f_out


def _clipped_before(patch: np.ndarray, tip: np.ndarray, axis: np.ndarray, nrm: np.ndarray) -> bool:
    """Whether the scope is clipped to black just behind ``tip`` (patch px): at least half of
    the samples 2-6 px behind it, on the axis and 1 px either side, are 0 (bilinear: all four
    pixels around a sample are)."""
    t = np.array([-6.0, -5.0, -4.0, -3.0, -2.0])[:, None]
    lat = np.array([-1.0, 0.0, 1.0])[None, :]
    vals = _bilinear(patch, tip[0] + t * axis[0] + lat * nrm[0], tip[1] + t * axis[1] + lat * nrm[1])
    return bool(np.mean(vals <= 1e-6) >= 0.5)


def refine_tip(image: np.ndarray, branch: np.ndarray, config: DetectConfig
               ) -> tuple[np.ndarray, float, float, np.ndarray, str]:
    """Sub-pixel tip (2,), confidence, measured width (px), axis (2,), reason ("" if accepted).

    ``image``: normalised full-resolution frame, scope dark; ``branch`` (M, 2) the main branch,
    entry -> coarse tip, full-resolution px. The axis is a quadratic through the centres of
    cross-sections behind the tip (or through the branch itself where walls beside the tube
    spoil the cross-sections); the end is the crossing at :data:`EDGE_LEVEL` of the way from the
    shaft to the background beside the axis (:func:`_end_edge`), moved back by
    :data:`END_OFFSET` times the tube's width.
    """
    import cv2

    r_px = config.scope_radius_mm / config.pixel_mm
    k_r = r_px / 3.57  # lengths below were set for the 3 mm scope at 0.42 mm/px
    tip0 = branch[-1]
    # Axis direction from the branch's last ~10 px.
    cum = np.concatenate([[0.0], np.cumsum(_segment_lengths(branch[::-1]))])
    back = branch[::-1][np.searchsorted(cum, min(10.0, cum[-1]))]
    axis = tip0 - back
    if _norm2(axis) < 1e-6:
        return tip0, 0.0, np.nan, np.full(2, np.nan), "degenerate skeleton"
    axis /= _norm2(axis)
    h, w = image.shape
    R = int(np.ceil(6 * r_px + 20))
    u0, v0 = int(max(tip0[0] - R, 0)), int(max(tip0[1] - R, 0))
    u1, v1 = int(min(tip0[0] + R + 1, w)), int(min(tip0[1] + R + 1, h))
    patch = image[v0:v1, u0:u1]
    sm = cv2.GaussianBlur(patch, (0, 0), 1.0)
    noise_sm = _patch_noise(patch) / (2.0 * np.sqrt(np.pi))  # after the sigma = 1 blur
    org = np.array([u0, v0], dtype=float)
    tip = tip0 - org  # patch coordinates from here on
    br = branch - org
    exp_w = 2.0 * 0.866 * r_px  # FWHM of an unblurred tube
    ts = np.array([-13.0, -10.5, -8.0, -5.5, -3.0]) * k_r
    ta = np.arange(-13.0 * k_r, 4.0 * r_px + 8.0, 0.25)
    width, conf, reason = np.nan, 0.0, ""
    for _ in range(4):  # re-centre while the tip moves (a coarse tip short of a bend)
        nrm = np.array([-axis[1], axis[0]])
        ct, widths, depths = _cross_sections(sm, tip, axis, r_px, ts)
        if len(ct) < 3:
            # Walls beside the tube hide most of its edges: the branch (re-centred on the
            # tube) gives the axis.
            rel = br - tip
            t_b, o_b = rel @ axis, rel @ nrm
            sel = (t_b >= ts[0] - 1.0) & (t_b <= 0.5)
            if sel.sum() < 4 or not widths:
                return tip + org, 0.0, np.nan, axis, "no tube cross-section behind the tip"
            ct = np.column_stack([t_b[sel], o_b[sel]])
            # The width check still needs a measured cross-section (a thin wire is not the scope).
            width, depth = _median(widths), _median(depths)
        else:
            width, depth = _median(widths), _median(depths)
        coef = _polyfit(ct[:, 0], ct[:, 1], 2 if len(ct) >= 4 else 1)
        centre, side = _axis_profiles(sm, tip, axis, coef, ta, 2.2 * r_px)
        shaft = (ta >= ts[0]) & (ta <= ts[-1])
        t_edge, d_in, f_out = _end_edge(ta, centre, side, shaft, r_px,
                                        _clipped_before(patch, tip, axis, nrm))
        if not np.isfinite(t_edge) or d_in <= 0:
            return tip + org, 0.0, width, axis, "no end edge along the axis"
        # The tube's width is known; a measured width far from it means a neighbour touched the
        # cross-sections, so the offset uses the measurement only within a plausible band. Its
        # top is wide: a scope clipped black over a dark background reads up to twice as wide,
        # and its end cap spreads as far past the edge level (1.35, the top before, left such
        # tips 1-3 px long).
        t_tip = t_edge - END_OFFSET * min(max(float(width), 0.9 * exp_w), 2.0 * exp_w)
        new_tip = tip + t_tip * axis + np.polyval(coef, t_tip) * nrm
        tan = axis + np.polyval(np.polyder(coef), t_tip) * nrm
        moved = _norm2(new_tip - tip)
        tip = new_tip
        axis = tan / _norm2(tan)
        conf, reason = _acceptance(depth / noise_sm, width / exp_w, f_out, config)
        if moved < 2.0:
            break
    return tip + org, conf, width, axis, reason


def _acceptance(snr: float, width_ratio: float, end_ratio: float, config: DetectConfig
                ) -> tuple[float, str]:
    """Confidence in [0, 1] and the reason for rejection ("" if accepted) of a refined tip.

    ``snr``: shaft contrast over the smoothed image's noise; ``width_ratio``: measured over
    expected tube width; ``end_ratio``: the darkness lost at the end over the shaft's darkness.
    """
    lo, hi = config.width_tolerance
    width_ok = lo <= width_ratio <= hi
    conf = min(max(float(min(snr / (2 * config.min_contrast_snr), 1.0) * min(end_ratio, 1.0)
                         * (1.0 if width_ok else 0.0)), 0.0), 1.0)
    if snr < config.min_contrast_snr:
        return conf, f"low contrast (snr {snr:.1f})"
    if not width_ok:
        return conf, f"width ratio {width_ratio:.2f} is not the scope's"
    if end_ratio < config.min_end_ratio:
        return conf, f"no clear end (end/shaft contrast {end_ratio:.2f})"
    return conf, ""


#: Tip = end edge (:data:`EDGE_LEVEL` of the way to the background) minus this fraction of the
#: measured FWHM width. About 0.5 for the half-way edge of an unblurred hemispherical cap (both
#: are 0.866 r from the axis), less for a lower level (the edge lies nearer the tip); blur widens
#: the cross-section more than it moves the edge. 0.35 removes the bias measured on simulated
#: frames (the development set, not the held-out one; benchmarks/eval_detect.py reports the
#: residual along-axis bias).
END_OFFSET = 0.35

#: :func:`_end_edge`'s level: the fraction of the way to the background past the end.
EDGE_LEVEL = 0.3

#: Paths this much shorter (px) than the best cut path are not cut (:meth:`TipDetector._scope_paths`).
PRUNE_EXTEND_PX = 16.0

#: Other paths of a candidate :meth:`TipDetector._scope_paths` offers when the best one's tip
#: is rejected.
RETRY_PATHS = 2

#: A refined tip farther than this from a segmenter's own tip estimate (px) is re-examined.
HINT_GUARD_PX = 3.0
#: A segmenter's tip up to this far ahead of a path's end is taken as the tip (px; the tip
#: refiner's patch reaches half its side from the point it is centred on).
HINT_AHEAD_PX = 32.0


def _unit(v: np.ndarray) -> np.ndarray:
    """``v`` (2,) scaled to length 1 (a zero vector stays zero)."""
    return v / max(_norm2(v), 1e-9)


def _ahead_of_path(path: np.ndarray, point: np.ndarray) -> bool:
    """Whether ``point`` (2,) px lies ahead of the end of ``path`` (M, 2): within
    :data:`HINT_AHEAD_PX` along the direction of the path's last 8 px, and off that line by at
    most 2 :data:`HINT_GUARD_PX` plus half the distance along it (the tip may bend on)."""
    if len(path) < 2:
        return False
    d = _unit(path[-1] - path[max(len(path) - 9, 0)])
    rel = np.asarray(point, dtype=float) - path[-1]
    along = float(rel @ d)
    off = abs(float(rel[0] * d[1] - rel[1] * d[0]))
    return 0.0 < along <= HINT_AHEAD_PX and off <= 2 * HINT_GUARD_PX + 0.5 * along

# --------------------------------------------------------------------------- the detector
SEGMENTERS: dict[str, Callable[[DetectConfig], Segmenter]] = {}


def register_segmenter(name: str, factory: Callable[[DetectConfig], Segmenter]) -> None:
    """Add a segmenter factory under ``name`` (``detect_tip(method=name)``)."""
    SEGMENTERS[name] = factory


def _learned_factory(config: DetectConfig) -> Segmenter:
    from ctendo_cli.vision.tip_refiner import TipRefiner
    from ctendo_cli.vision.unet import LearnedSegmenter

    refiner = TipRefiner.load(config.learned_refiner_weights or None) if config.learned_refiner else None
    seg = LearnedSegmenter.load(config.learned_weights or None, threshold=config.learned_threshold,
                                refiner=refiner)
    if config.learned_fallback:
        seg.fallback = ClassicSegmenter(config)
    return seg


def _plugin_factory(config: DetectConfig) -> Segmenter:
    from ctendo_cli.vision.plugins import load_plugin

    return load_plugin(config.plugin, config.plugin_weights or None)


register_segmenter("classic", ClassicSegmenter)
register_segmenter("learned", _learned_factory)
register_segmenter("plugin", _plugin_factory)


class TipDetector:
    """Steps 1-3 with one segmenter; build once, call :meth:`detect` per frame."""

    def __init__(self, method: str | Segmenter = "classic", *, config: DetectConfig | None = None
                 ) -> None:
        self.config = config if config is not None else load_detect_config()
        if isinstance(method, str):
            if method not in SEGMENTERS:
                raise CtendoError(f"unknown segmentation method {method!r}; "
                                  f"choose from {sorted(SEGMENTERS)}")
            self.segmenter = SEGMENTERS[method](self.config)
        else:
            self.segmenter = method
        self.method = getattr(self.segmenter, "name", type(self.segmenter).__name__)
        self._buffers: dict[tuple, np.ndarray] = {}  # work arrays kept between frames (_buffer)

    def _buffer(self, name: str, shape: tuple) -> np.ndarray | None:
        """A float32 work array of ``shape`` kept between frames (None for non-2-D shapes).

        Full-resolution arrays are reused because writing fresh memory (page faults) costs
        about as much as the filters themselves; the normalised frame handed to the segmenter
        is therefore overwritten by the next frame (a segmenter that keeps it must copy).
        """
        if len(shape) != 2:
            return None
        key = (name, tuple(shape))  # per shape: the closed loop alternates frames and crops
        b = self._buffers.get(key)
        if b is None:
            if len(self._buffers) >= 8:
                self._buffers.clear()
            b = self._buffers[key] = np.empty(shape, dtype=np.float32)
        return b

    def _scope_paths(self, img: np.ndarray, cand: _Candidate):
        """The candidate's skeleton paths after the end cut, best first (a generator of
        ``(cut path, skeleton path)``).

        First the path that stays on the scope longest, preferring paths that pass
        :func:`verify_scope_path` (a contour merged with the scope can be the longest path: it
        continues a faint shaft in air as a dark line does); then, for a caller whose tip
        checks rejected that one, up to :data:`RETRY_PATHS` of the others that did not fail the
        path test, longest first.
        """
        paths = [cand.branch, *cand.alternates]
        box = self._smooth_around(img, paths)
        raw = [float(_segment_lengths(p).sum()) for p in paths]
        order = sorted(range(len(paths)), key=lambda i: -raw[i])  # ties: the paper's branch first
        cuts: dict[int, np.ndarray] = {}
        passed: set[int] = set()  # cut paths already known to pass verify_scope_path

        def cut(i: int) -> np.ndarray:
            if i not in cuts:
                cuts[i], past_rim = scope_end_cuts(img, paths[i], self.config,
                                                   smoothed=self._smoothed, extend_box=box,
                                                   rim_exit=True)
                # The path past a rim's exit where it passes the path test (see scope_end_cuts).
                if past_rim is not None and not verify_scope_path(self._smoothed, past_rim,
                                                                  self.config):
                    cuts[i] = past_rim
                    passed.add(i)
            return cuts[i]

        rejected: list[int] = []  # failed verify_scope_path
        chosen = None  # (path, index): the first verified path, else the longest
        while True:
            best, best_i, best_len = None, -1, -1.0
            # Longest first. The end cut only shortens a path; one shorter than the best by more
            # than PRUNE_EXTEND_PX is not tried (a longer extension is rare, and it would end
            # on the same tube the best path follows).
            for i in order:
                if i in rejected:
                    continue
                if raw[i] + PRUNE_EXTEND_PX <= best_len + 2.0:
                    break
                length = float(_segment_lengths(cut(i)).sum())
                if length > best_len + 2.0:
                    best, best_i, best_len = cuts[i], i, length
            if best is None:
                break
            chosen = chosen or (best, best_i)
            reason = "" if best_i in passed else verify_scope_path(self._smoothed, best, self.config)
            self._verified = (best, reason)
            if not reason:
                chosen = (best, best_i)
                break
            rejected.append(best_i)
        if chosen is None:
            return
        yield chosen[0], paths[chosen[1]]
        # Paths that failed the path test would fail it again after the tip checks.
        for i in [i for i in order if i != chosen[1] and i not in rejected][:RETRY_PATHS]:
            yield cut(i), paths[i]

    def _smooth_around(self, img: np.ndarray, paths: list[np.ndarray]) -> tuple[int, int, int, int]:
        """Make ``self._smoothed`` (:func:`smooth_frame` of ``img``) valid in the box (u0, v0,
        u1, v1) around ``paths`` that :func:`find_scope_end` and :func:`verify_scope_path` may
        read (the extension is held inside it), and return that box.

        Only that region is blurred: the scope's paths cover a fraction of the frame, and the
        full-frame blur was the largest single cost of the path steps. The region is blurred
        with :data:`SMOOTH_TAPS` // 2 px more on each side, so its values are the full frame's.
        """
        h, w = img.shape
        pts = np.vstack(paths)
        grow = MAX_EXTEND_PX + 2 * SAMPLE_REACH_PX
        u0, v0 = (max(int(np.floor(x - grow)), 0) for x in pts.min(axis=0))
        u1, v1 = int(min(np.ceil(pts[:, 0].max() + grow) + 1, w)), int(min(np.ceil(pts[:, 1].max() + grow) + 1, h))
        if self._smoothed is None:
            self._smoothed = self._buffer("smoothed", img.shape)
        k = SMOOTH_TAPS // 2
        U0, V0, U1, V1 = max(u0 - k, 0), max(v0 - k, 0), min(u1 + k, w), min(v1 + k, h)
        self._smoothed[v0:v1, u0:u1] = smooth_frame(img[V0:V1, U0:U1])[v0 - V0:v1 - V0, u0 - U0:u1 - U0]
        return u0, v0, u1, v1

    def _tip_on(self, img: np.ndarray, path: np.ndarray, hint: np.ndarray | None,
                skeleton_path: np.ndarray | None = None, locate=None) -> TipDetection:
        """Steps 3 and the checks on one path (M, 2) after the end cut (``skeleton_path``: the
        same before it; ``locate``: the segmenter's ``locate_tip``, if it has one): the refined
        tip, accepted or not."""
        uv, conf, width, axis, reason = refine_tip(img, path, self.config)
        # A segmenter that finds the tip near this path's end (the learned method's refiner)
        # gives this path's hint; else the segmenter's whole-frame one, if any.
        near = locate(img, uv if np.all(np.isfinite(uv)) else path[-1]) if locate is not None else None
        sure = False  # the refiner alone is evidence enough
        if near is not None and near[1] >= self.config.refiner_min_peak:
            hint = np.asarray(near[0], dtype=float)
            sure = near[1] >= self.config.refiner_sure_peak
        past = (self._tip_past_cut(img, path, skeleton_path, locate)
                if locate is not None and skeleton_path is not None and not sure else None)
        if past is not None:
            # The end cut stopped where the shaft crosses a bright band; the skeleton runs on to
            # a tip the refiner is sure of.
            hint, axis = past
            uv, conf, reason, sure = hint.copy(), 0.5, "", True
        elif hint is not None and (reason or np.linalg.norm(uv - hint) > HINT_GUARD_PX):
            dist = np.linalg.norm(path - hint, axis=1)
            j = int(np.argmin(dist))
            if dist[j] <= 2 * HINT_GUARD_PX and j >= 8:
                uv2, conf2, width2, axis2, reason2 = refine_tip(img, path[: j + 1], self.config)
                if not reason2 and np.linalg.norm(uv2 - hint) <= HINT_GUARD_PX:
                    uv, conf, width, axis, reason = uv2, conf2, width2, axis2, reason2
                else:
                    # Trust the segmenter's tip, on the scope's path, with less confidence.
                    uv, conf, reason = hint.copy(), 0.5, ""
                    if not np.all(np.isfinite(axis)):
                        axis = _unit(path[j] - path[max(j - 8, 0)])
            elif sure and ((ahead := _ahead_of_path(path, hint))
                           or (reason and np.linalg.norm(uv - hint) <= 2 * HINT_GUARD_PX)):
                # A tip the refiner is sure of that the path did not reach: ahead of a path that
                # stopped short (a faint tip over a dark background, a bright band it crosses),
                # or beside a profile end past the path that the contrast checks found too faint.
                if ahead or not np.all(np.isfinite(axis)):
                    axis = _unit(hint - path[-1])
                uv, conf, reason = hint.copy(), 0.5, ""
        found = reason == "" and conf >= self.config.min_confidence
        min_whole_px = self.config.min_whole_path_mm / self.config.pixel_mm
        if found and _whole_frame(img.shape) and _segment_lengths(path).sum() < min_whole_px:
            # Less of the line than a scope shows in a whole frame (a blob's short skeleton, a
            # contour's fragment; too short for the path test to judge).
            found, reason = False, (f"path shorter than min_whole_path_mm "
                                    f"({self.config.min_whole_path_mm:g} mm) to its end")
            conf = min(conf, 0.5 * self.config.min_confidence)
        if found:
            v_path, v_reason = self._verified
            reason = v_reason if v_path is path else verify_scope_path(self._smoothed, path, self.config)
            if reason and sure and np.linalg.norm(uv - hint) <= HINT_GUARD_PX:
                # The refiner is sure of this tip: a scope ending beside a dark wall is one-sided
                # over its last stretch as a rim is.
                reason = verify_scope_path(self._smoothed, path, self.config, end_balance=False)
            found = reason == ""
            conf = conf if found else min(conf, 0.5 * self.config.min_confidence)
        return TipDetection(found, uv, conf, 0.0, width, axis, reason)

    def _tip_past_cut(self, img: np.ndarray, path: np.ndarray, skeleton_path: np.ndarray, locate
                      ) -> tuple[np.ndarray, np.ndarray] | None:
        """A tip the segmenter is sure of (peak >= ``refiner_sure_peak``) on the skeleton path
        past the end of the cut ``path``: its (2,) px and the skeleton's direction (2,) there;
        None where the skeleton does not run on past the cut or no such tip is found."""
        reach = 2 * HINT_GUARD_PX
        if np.min(np.linalg.norm(path - skeleton_path[-1], axis=1)) <= reach:
            return None
        res = locate(img, skeleton_path[-1])
        if res is None or res[1] < self.config.refiner_sure_peak:
            return None
        uv = np.asarray(res[0], dtype=float)
        d = np.linalg.norm(skeleton_path - uv, axis=1)
        j = int(np.argmin(d))
        if d[j] > reach or np.min(np.linalg.norm(path - uv, axis=1)) <= reach:
            return None
        return uv, _unit(skeleton_path[j] - skeleton_path[max(j - 8, 0)])

    def detect(self, image: np.ndarray, *, prior_uv: np.ndarray | None = None) -> TipDetection:
        """The tip in one frame (H, W), any numeric dtype, scope dark unless ``invert``;
        ``prior_uv`` (2,) px: where the tip is expected (a tracker's prediction), which ranks
        the candidates.

        Where the segmenter finds no tip, or one less confident than ``second_look_below``
        (the segmenter's own, else the config's), its ``second_looks`` (if any: the classic
        detector's other views of the frame, the learned one's classic fallback) are tried in
        turn; a later look's tip replaces the one so far only when found and, against a found
        one, more confident by :data:`SECOND_LOOK_MARGIN`. The reported time covers every look.
        """
        t0 = time.perf_counter()
        best = self._look(image, prior_uv, self.segmenter, from_min=False)
        looks = getattr(self.segmenter, "second_looks", None)
        below = getattr(self.segmenter, "second_look_below", self.config.second_look_below)
        if looks is not None and (not best.found or best.confidence < below):
            for segmenter, from_min in looks(image):
                det = self._look(image, prior_uv, segmenter, from_min=from_min)
                if det.found and (not best.found
                                  or det.confidence > best.confidence + SECOND_LOOK_MARGIN):
                    best = det
        best.time_s = time.perf_counter() - t0
        return best

    def _look(self, image: np.ndarray, prior_uv: np.ndarray | None, segmenter: Segmenter, *,
              from_min: bool) -> TipDetection:
        """Steps 1-3 on one view of the frame: ``segmenter`` on it normalised with
        ``from_min`` (see :func:`normalise_image`)."""
        img = normalise_image(image, invert=self.config.invert,
                              out=self._buffer("frame", np.shape(image)), from_min=from_min)
        self._smoothed = None  # blurred frame, made on first use by _scope_paths
        self._verified: tuple = (None, "")  # (path, verify_scope_path's reason) of the last check
        mask = np.asarray(segmenter.segment(img))
        if mask.dtype != bool:
            mask = mask > 0.5
        if mask.ndim != 2 or mask.shape[0] == 0:
            name = getattr(segmenter, "name", type(segmenter).__name__)
            raise CtendoError(f"segmenter {name!r} returned a mask of shape {mask.shape}")
        scale = img.shape[1] / mask.shape[1]
        # A segmenter may also point at the tip (the learned net's heat map): it ranks the
        # candidates and guards the sub-pixel step against walking onto a touching wall.
        hint = getattr(segmenter, "last_tip_uv", None)
        if hint is not None and not np.all(np.isfinite(hint)):
            hint = None
        locate = getattr(segmenter, "locate_tip", None)
        best: TipDetection | None = None
        blurred = getattr(segmenter, "last_blurred", None)
        for cand in _candidates(mask, scale, img.shape, self.config,
                                prior_uv if prior_uv is not None else hint, image=img,
                                blurred=blurred):
            for path, skeleton_path in self._scope_paths(img, cand):
                det = self._tip_on(img, path, hint, skeleton_path, locate)
                if best is None or det.found or det.confidence > best.confidence:
                    best = det
                if det.found:
                    break
            if best is not None and best.found:
                break
        if best is None:
            best = TipDetection(False, np.full(2, np.nan), 0.0, 0.0, reason="no line-like object")
        if not best.found:
            best.uv = np.full(2, np.nan) if not np.all(np.isfinite(best.uv)) else best.uv
        return best


#: How much more confident a second look's tip must be to replace a found one
#: (:meth:`TipDetector.detect`).
SECOND_LOOK_MARGIN = 0.2

_DETECTORS: dict[str, TipDetector] = {}


def detect_tip(image: np.ndarray, *, method: str = "classic", prior_uv: np.ndarray | None = None,
               config: DetectConfig | None = None) -> TipDetection:
    """Detect the endoscope tip in one frame (H, W); the detector is cached per method.

    Returns a :class:`TipDetection`; ``found`` is False (and ``uv`` the best guess or NaN)
    when no object passes the shape prior and the contrast/width/end checks.
    """
    if config is not None:
        return TipDetector(method, config=config).detect(image, prior_uv=prior_uv)
    if method not in _DETECTORS:
        _DETECTORS[method] = TipDetector(method)
    return _DETECTORS[method].detect(image, prior_uv=prior_uv)


# --------------------------------------------------------------------------- video mode
@dataclass
class TrackedTip:
    """Tracker output for one frame.

    ``predicted``: no measurement was used (tip hidden, not found, or gated out) and ``uv`` is
    the constant-velocity prediction. ``gated``: a detection existed but was rejected as an
    outlier. ``valid``: the track is initialised (else ``uv`` is NaN). ``sigma_px``: 1-sigma
    position uncertainty.
    """

    uv: np.ndarray
    predicted: bool
    gated: bool
    valid: bool
    sigma_px: float
    velocity_px_s: np.ndarray


class TipTracker:
    """Constant-velocity Kalman filter on (u, v, du/dt, dv/dt) with Mahalanobis gating.

    A detection whose squared Mahalanobis distance to the prediction exceeds ``gate_chi2`` is
    rejected (the tip jumped: a false detection or a hidden tip); ``reacquire`` consecutive
    rejected detections that agree with each other restart the track there, so a wrong lock
    does not persist. After ``max_coast_s`` without measurements the track is dropped.
    """

    def __init__(self, *, accel_px_s2: float = 400.0, meas_px: float = 0.7, gate_chi2: float = 13.8,
                 reacquire: int = 3, max_coast_s: float = 2.0) -> None:
        self.q = accel_px_s2 ** 2
        self.r = meas_px ** 2
        self.gate = gate_chi2
        self.reacquire = reacquire
        self.max_coast_s = max_coast_s
        self.x: np.ndarray | None = None
        self.P = np.eye(4)
        self.t: float | None = None
        self.t_meas: float | None = None
        self._rejected: list[np.ndarray] = []

    @classmethod
    def from_config(cls, config: DetectConfig) -> "TipTracker":
        return cls(accel_px_s2=config.track_accel_px_s2, meas_px=config.track_meas_px,
                   gate_chi2=config.track_gate_chi2, reacquire=config.track_reacquire,
                   max_coast_s=config.track_max_coast_s)

    def _init(self, uv: np.ndarray, t_s: float) -> None:
        self.x = np.array([uv[0], uv[1], 0.0, 0.0])
        self.P = np.diag([self.r, self.r, 50.0 ** 2, 50.0 ** 2])
        self.t = self.t_meas = t_s
        self._rejected = []

    def _predict(self, t_s: float) -> None:
        dt = max(t_s - (self.t if self.t is not None else t_s), 0.0)
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        G = np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]]) * self.q
        Q = np.zeros((4, 4))
        Q[np.ix_([0, 2], [0, 2])] = G
        Q[np.ix_([1, 3], [1, 3])] = G
        self.x = F @ self.x
        self.P = F @ self.P @ F.T + Q
        self.t = t_s

    def _out(self, predicted: bool, gated: bool) -> TrackedTip:
        if self.x is None:
            return TrackedTip(np.full(2, np.nan), True, gated, False, float("inf"), np.zeros(2))
        return TrackedTip(self.x[:2].copy(), predicted, gated, True,
                          float(np.sqrt(max(self.P[0, 0], self.P[1, 1]))), self.x[2:].copy())

    def update(self, det: TipDetection | None, t_s: float) -> TrackedTip:
        """Advance to time ``t_s`` (s) and fuse ``det`` (None or not found: predict only)."""
        z = None if det is None or not det.found or not np.all(np.isfinite(det.uv)) else \
            np.asarray(det.uv, dtype=float)
        if self.x is None:
            if z is None:
                return self._out(True, False)
            self._init(z, t_s)
            return self._out(False, False)
        self._predict(t_s)
        if z is None:
            if self.t_meas is not None and t_s - self.t_meas > self.max_coast_s:
                self.x = None
            return self._out(True, False)
        S = self.P[:2, :2] + self.r * np.eye(2)
        y = z - self.x[:2]
        d2 = float(y @ np.linalg.solve(S, y))
        if d2 > self.gate:
            self._rejected.append(z)
            recent = self._rejected[-self.reacquire:]
            if (len(recent) >= self.reacquire
                    and np.max(np.linalg.norm(np.array(recent) - recent[-1], axis=1)) < 10.0):
                self._init(z, t_s)
                return self._out(False, True)
            return self._out(True, True)
        self._rejected = []
        K = self.P[:, :2] @ np.linalg.inv(S)
        self.x = self.x + K @ y
        self.P = (np.eye(4) - K[:, :2] @ np.eye(2, 4)) @ self.P
        self.t_meas = t_s
        return self._out(False, False)


def overlay(image: np.ndarray, det: TipDetection, *, config: DetectConfig | None = None,
            tracked: tuple | None = None) -> np.ndarray:
    """BGR uint8 overlay (H, W, 3): the frame, the detected tip (green cross; red if not found)
    with its axis, and the tracked position (yellow circle) in video mode."""
    import cv2

    cfg = config if config is not None else load_detect_config()
    g = (normalise_image(image, invert=cfg.invert) * 255).astype(np.uint8)
    vis = cv2.cvtColor(g, cv2.COLOR_GRAY2BGR)
    if np.all(np.isfinite(det.uv)):
        col = (0, 200, 0) if det.found else (0, 0, 255)
        c = tuple(int(round(x * 16)) for x in det.uv)
        cv2.drawMarker(vis, (c[0] >> 4, c[1] >> 4), col, cv2.MARKER_CROSS, 14, 1)
        if np.all(np.isfinite(det.axis)):
            p1 = det.uv - 25 * det.axis
            cv2.line(vis, c, tuple(int(round(x * 16)) for x in p1), col, 1, cv2.LINE_AA, shift=4)
    if tracked is not None and tracked[0] is not None:
        cv2.circle(vis, (int(round(tracked[0])), int(round(tracked[1]))), 8, (0, 220, 220), 1)
    cv2.putText(vis, f"conf {det.confidence:.2f}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                (255, 255, 255), 1, cv2.LINE_AA)
    return vis
