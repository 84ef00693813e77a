"""The ``classic`` method: the scope as the cheapest path through a ridge map from the frame's
border, its tip where the ridge ends (:class:`RidgePathDetector`).

Built from library blocks; each constant is a field of ``configs/detect.toml`` with its reason.

1. **Ridge map** (:func:`ridge_map`): the frame resampled so that the scope is
   ``ridge_grid_px`` px wide, then a ridge filter (:mod:`ctendo_cli.vision.ridge`): the
   two-sided, width-selective dark-bar filter (``ridge_filter = "bar"``) or Sato's multi-scale
   tubeness (``"sato"``), in units of the local noise, ramped to a belief in [0, 1] between
   ``ridge_snr_low`` and ``ridge_snr_high``.
2. **Minimal paths from the border** (:func:`border_tree`): Dijkstra
   (``scipy.sparse.csgraph``) from every border pixel at once through costs
   ``ridge_on_cost + 1 - belief``, over the pixels at or above ``ridge_snr_pass`` (the
   line-like few per cent of the grid). The scope reaches into the frame from outside it (the
   robot holds it).
3. **The tip where the ridge ends**: along each minimal path a step gains its length where its
   cost is below ``ridge_mid_cost`` and loses it where above, so the gain ``L - A /
   ridge_mid_cost`` (:func:`path_gain`; L the path's length, A its cost) grows along a line and
   falls past its end. The ``ridge_candidates`` highest ends, each path with its surroundings
   suppressed before the next, are the candidates; each is cut where its ridge fades for good
   (:func:`ridge_end`: a path that runs on from the tip along a fainter contour).
4. **Sub-pixel tip and acceptance**: the path to full resolution, then the shared tests of
   :func:`~ctendo_cli.vision.verify.verify_scope_path` (a tube of the scope's width from the
   border to the tip, darker than both sides; curved shafts allowed, as other renderers draw
   them) and :func:`~ctendo_cli.vision.refine.refine_tip` (the half-contrast end edge on the
   scope's fitted axis, moved back by the end cap). The first candidate that passes is the tip.

One look per frame and at most ``ridge_candidates`` candidates: the cost is bounded (issue #20
item 5). Lengths are in scope widths, so they follow the pixel size (``pixel_mm``).
"""

from __future__ import annotations

import time

import numpy as np

from ctendo_cli.vision.candidates import _whole_frame
from ctendo_cli.vision.config import DetectConfig, load_detect_config
from ctendo_cli.vision.numeric import _segment_lengths
from ctendo_cli.vision.preprocess import smooth_frame
from ctendo_cli.vision.refine import refine_tip
from ctendo_cli.vision.ridge import sato_snr, tube_snr
from ctendo_cli.vision.types import TipDetection
from ctendo_cli.vision.verify import verify_scope_path


def ridge_map(image: np.ndarray, config: DetectConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Step 1 on a normalised frame (H, W) float32 in [0, 1], scope dark: on a grid where the
    scope is ``ridge_grid_px`` px wide (never finer than the frame), the belief (h, w) in
    [0, 1], the filter's response in noise units (h, w) and in intensity units (h, w), and the
    grid's scale, grid px per frame px."""
    import cv2

    h, w = image.shape
    width_px = config.scope_width_px
    s = min(config.ridge_grid_px / width_px, 1.0)
    size = (max(int(round(w * s)), 16), max(int(round(h * s)), 16))
    small = cv2.resize(image, size, interpolation=cv2.INTER_AREA) if s < 1.0 else image
    s = size[0] / w  # the grid's own scale (rounding the size changes it slightly)
    if config.ridge_filter == "sato":
        snr, resp = sato_snr(small, width_px * s, config.ridge_sigmas, config.ridge_edge_weight)
    else:
        snr, resp = tube_snr(small, width_px * s)
    lo, hi = config.ridge_snr_low, config.ridge_snr_high
    belief = np.clip((snr - lo) / (hi - lo), 0.0, 1.0).astype(np.float32)
    return belief, snr, resp, s


def border_tree(belief: np.ndarray, passable: np.ndarray, on_cost: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Step 2: minimal paths from the border through ``belief`` (h, w) over the ``passable``
    (h, w) pixels, 8-connected, a step costing its length times the mean of its two pixels'
    costs ``on_cost + 1 - belief`` (``skimage.graph.MCP_Geometric``'s metric).

    Returns, over the P passable pixels in raster order: their flat indices (P,), cumulative
    costs (P,) (inf where unreachable), each one's predecessor (P,) as an index into these
    arrays (itself for a border pixel or an unreachable one) and the step's length to it (P,),
    grid px. ``scipy.sparse.csgraph.dijkstra`` runs on the graph of the passable pixels alone;
    ``MCP_Geometric`` allocates and scans the whole grid (its search alone took 1.5x as long on
    the classic method's grid, ``benchmarks/bench_ridge.py``, and its traceback is per grid
    pixel, not per passable one).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    h, w = belief.shape
    flat = np.flatnonzero(passable)
    n = len(flat)
    lookup = np.full(h * w, -1, dtype=np.int64)
    lookup[flat] = np.arange(n)
    cost = (on_cost + 1.0) - belief.ravel()[flat]
    r, c = flat // w, flat % w
    rows, cols, vals = [], [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):  # each undirected edge once
        rr, cc = r + dr, c + dc
        j = np.full(n, -1, dtype=np.int64)
        inside = (rr < h) & (cc >= 0) & (cc < w)
        j[inside] = lookup[rr[inside] * w + cc[inside]]
        i = np.flatnonzero(j >= 0)
        rows.append(i)
        cols.append(j[i])
        vals.append(0.5 * (cost[i] + cost[j[i]]) * np.hypot(dr, dc))
    # Node n stands for "outside": a near-free edge to every border pixel (explicit zeros would
    # be dropped from the sparse graph).
    border = np.flatnonzero((r == 0) | (r == h - 1) | (c == 0) | (c == w - 1))
    rows.append(border)
    cols.append(np.full(len(border), n))
    vals.append(np.full(len(border), 1e-9))
    graph = coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(n + 1, n + 1)).tocsr()
    dist, pred = dijkstra(graph, directed=False, indices=n, return_predecessors=True)
    own = np.arange(n)
    pred = pred[:n]
    parent = np.where((pred >= 0) & (pred < n), pred, own)
    return flat, dist[:n], parent, np.hypot(r - r[parent], c - c[parent])


def path_gain(cum: np.ndarray, parent: np.ndarray, step: np.ndarray, mid_cost: float) -> np.ndarray:
    """Step 3's gain (P,) from :func:`border_tree`'s arrays: each pixel's minimal-path length
    from the border, grid px, less its cost over ``mid_cost`` (-inf where unreachable). The
    lengths are summed along the predecessor tree by pointer jumping (log2 of the deepest
    path's steps, vectorised)."""
    length = step.copy()
    anc = parent.copy()
    # Invariant: length[p] is the path's length from anc[p] to p; a root is its own ancestor.
    for _ in range(64):
        nxt = anc[anc]
        if np.array_equal(nxt, anc):
            break
        length += length[anc]
        anc = nxt
    return length - cum / mid_cost


def trace_path(parent: np.ndarray, flat: np.ndarray, end: int, w: int) -> np.ndarray:
    """The grid path (M, 2) (u, v), border -> ``end`` (an index into :func:`border_tree`'s
    arrays), along the predecessor tree."""
    out = [end]
    while parent[out[-1]] != out[-1] and len(out) < parent.size:
        out.append(int(parent[out[-1]]))
    f = flat[np.asarray(out[::-1])]
    return np.column_stack([f % w, f // w]).astype(float)


def ridge_end(response: np.ndarray, fraction: float, window: int, min_index: int) -> int:
    """Where the scope's ridge ends along a path: the first index ``i`` into ``response`` (M,)
    (the filter's response along the path, border -> end, intensity units: the scope's
    contrast, not its noise), at least ``min_index``, past which the response (averaged over
    ``window`` samples) drops below ``fraction`` of its mean up to ``i`` and stays there on
    average over the rest of the path (a path that runs on from the tip along a fainter
    contour; a gap the scope's ridge comes back after does not end it); the last index where
    there is none."""
    m = len(response)
    if m <= min_index + 1:
        return m - 1
    k = max(int(window), 1)
    sm = np.convolve(response, np.ones(k) / k, mode="same")
    mean_so_far = np.cumsum(sm) / np.arange(1, m + 1)
    rest = np.cumsum(sm[::-1])[::-1] / np.arange(m, 0, -1)  # rest[j]: the mean of sm[j:]
    level = fraction * mean_so_far[:-1]
    weak = np.flatnonzero((sm[1:] < level) & (rest[1:] < level))
    weak = weak[weak >= min_index]
    return int(weak[0]) if len(weak) else m - 1


def candidate_paths(image: np.ndarray, config: DetectConfig):
    """Steps 1-3 on a normalised frame (H, W): the candidates' paths (M, 2) full-res px, border
    -> tip, highest gain first, at most ``ridge_candidates`` (a generator: each is traced when
    asked for)."""
    import cv2

    cfg = config
    belief, snr, resp, s = ridge_map(image, cfg)
    h, w = belief.shape
    flat, cum, parent, step = border_tree(belief, snr >= cfg.ridge_snr_pass, cfg.ridge_on_cost)
    gain = path_gain(cum, parent, step, cfg.ridge_mid_cost)
    width_grid = cfg.scope_width_px * s
    min_len = cfg.ridge_min_length_widths * width_grid
    r = max(int(round(cfg.ridge_suppress_widths * width_grid)), 1)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    taken = np.zeros(len(flat), dtype=bool)
    for _ in range(cfg.ridge_candidates):
        g = np.where(taken, -np.inf, gain)
        end = int(np.argmax(g)) if len(g) else -1
        if end < 0 or not g[end] >= min_len:
            return
        grid_path = trace_path(parent, flat, end, w)
        cols, rows = grid_path[:, 0].astype(int), grid_path[:, 1].astype(int)
        # This path and its surroundings hold no other candidate's end (dilated within the
        # path's box grown by r: the same pixels as over the whole grid, at a fraction of its
        # cost where the grid is large, bench_detect's scale-0.8 at its pixel size).
        r0, c0 = max(int(rows.min()) - r, 0), max(int(cols.min()) - r, 0)
        r1, c1 = min(int(rows.max()) + r + 1, h), min(int(cols.max()) + r + 1, w)
        m = np.zeros((r1 - r0, c1 - c0), np.uint8)
        m[rows - r0, cols - c0] = 1
        near = np.zeros((h, w), bool)
        near[r0:r1, c0:c1] = cv2.dilate(m, disc).astype(bool)
        taken |= near.ravel()[flat]
        cut = ridge_end(resp[rows, cols], cfg.ridge_end_fraction, int(round(width_grid)), int(min_len))
        yield (grid_path[: cut + 1] + 0.5) / s - 0.5


class RidgePathDetector:
    """The ``classic`` method (module docstring): a segmenter that finds the tip itself
    (``find_tip``; :class:`~ctendo_cli.vision.detector.TipDetector` then runs none of its own
    steps)."""

    name = "classic"

    def __init__(self, config: DetectConfig | None = None) -> None:
        self.config = config if config is not None else load_detect_config()

    def segment(self, image: np.ndarray) -> np.ndarray:
        """The ridge map's line pixels (h, w) bool (belief >= 0.5), at the grid's scale."""
        return ridge_map(image, self.config)[0] >= 0.5

    def find_tip(self, image: np.ndarray, prior_uv: np.ndarray | None = None) -> TipDetection:
        """The tip in a normalised frame (H, W) float32 in [0, 1], scope dark; full-res px.
        ``prior_uv`` (2,) px: where the tip is expected (a tracker's prediction): the candidates
        are then judged nearest first, not highest gain first."""
        t0 = time.perf_counter()
        cfg = self.config
        paths = candidate_paths(image, cfg)
        if prior_uv is not None and np.all(np.isfinite(prior_uv)):
            prior = np.asarray(prior_uv, float)
            paths = sorted(paths, key=lambda p: float(np.linalg.norm(p[-1] - prior)))
        smoothed = None
        best = TipDetection(False, np.full(2, np.nan), 0.0, 0.0,
                            reason=f"no ridge from the border longer than "
                                   f"{cfg.ridge_min_length_widths:g} scope widths")
        for path in paths:
            if smoothed is None:
                smoothed = smooth_frame(image)
            det = self._accept(image, smoothed, path)
            if det.found:
                best = det
                break
            if det.confidence > best.confidence or not np.all(np.isfinite(best.uv)):
                best = det
        best.time_s = time.perf_counter() - t0
        return best

    def _accept(self, image: np.ndarray, smoothed: np.ndarray, path: np.ndarray) -> TipDetection:
        """Step 4 on one candidate path (M, 2) full-res px, border -> tip: in a whole frame (not
        a region of interest around the tip) at least ``min_whole_path_mm`` of it, then the path
        test (cheaper than the refinement, and most rejections are its), then the tip's."""
        cfg = self.config
        if (_whole_frame(image.shape)
                and _segment_lengths(path).sum() < cfg.min_whole_path_mm / cfg.pixel_mm):
            return TipDetection(False, path[-1].copy(), 0.0, 0.0, reason=(
                f"path shorter than min_whole_path_mm ({cfg.min_whole_path_mm:g} mm)"))
        reason = verify_scope_path(smoothed, path, cfg, straight_shaft=False)
        if reason:
            return TipDetection(False, path[-1].copy(), 0.0, 0.0, reason=reason)
        uv, conf, width, axis, reason = refine_tip(image, path, cfg)
        found = reason == "" and conf >= cfg.min_confidence
        if not found:
            conf = min(conf, 0.5 * cfg.min_confidence)
        return TipDetection(found, np.asarray(uv, float), float(conf), 0.0, width, axis, reason)
