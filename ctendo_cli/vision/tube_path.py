"""Tube evidence behind a tip: the cheapest path through a dark-tube map from the tip to the
border of the frame (or of a window around the tip), and what it looks like (the ``heatmap``
method's presence evidence, :meth:`~ctendo_cli.vision.heatmap.HeatmapLocator.locate`).

The scope is a tube of known width that reaches into the frame from outside it (the robot
holds it), so a real tip has a tube behind it that runs to the border; the ends of arcs,
screws and plates that a local look takes for a tip mostly do not. :func:`tube_map` cuts a
window :data:`WINDOW_WIDTHS` scope widths around the tip out of the frame (beyond that more
tube is no more evidence, and the window bounds the time whatever the frame's size),
resamples it so that the scope is :data:`TUBE_SCOPE_PX` px wide and scores every pixel with a
width-selective dark-bar response in units of the local noise (a belief in [0, 1]);
:func:`border_path` runs ``skimage.graph.MCP_Geometric`` from the tip to the nearest edge of
the window through costs that are low on the tube; :func:`path_features` measures the path (its gaps,
shape, cross-sections and, where given, how much of it the coarse net's scope mask covers).
Lengths are in scope widths throughout, so nothing here assumes a pixel size. How much each
measure counts is not set by hand: ``ctendo calibrate-tip-heatmap`` fits a logistic model of
P(tip correct) on labelled frames (:func:`feature_vector`, :func:`logistic`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ctendo_cli.vision.ridge import tube_snr
from ctendo_cli.vision.numeric import _median, _segment_lengths, sigmoid, tube_fwhm_px

TUBE_SCOPE_PX = 4.0       # analysis px per scope width (3 was worse and 2 much worse on the dev sets)
SNR_LOW, SNR_HIGH = 2.0, 6.0  # the belief ramps from 0 to 1 between these response / noise ratios
ON_COST = 0.05            # path cost per px on a sure tube pixel (1.05 off it: 1 px of gap = 20 px of tube)
WEAK_BELIEF = 0.5         # a path pixel below this belief is part of a gap
LENGTH_CAP = 20.0         # path lengths count up to this many scope widths (longer is no more evidence)
END_STRETCH = 10.0        # the path's last this many widths, for the mask cover at the end
WINDOW_WIDTHS = 24.0      # the window's half side, scope widths (a 192 px square grid at most)

#: The measures of :func:`path_features`, in the order :func:`feature_vector` stacks them after
#: the heat map's own calibrated confidence (as a logit).
FEATURES = ("gap", "max_gap", "backtrack", "imbalance", "width_error", "length", "shaft_bend",
            "mask_cover", "mask_cover_end")


@dataclass
class TubeMap:
    """``belief`` (h, w) in [0, 1] on the analysis grid, ``scale`` (2,) grid px per frame px
    along u and v, ``origin`` (2,) the frame pixel (u, v) the window starts at (its first
    column and row)."""

    belief: np.ndarray
    scale: np.ndarray
    origin: np.ndarray

    def to_grid(self, uv: np.ndarray) -> np.ndarray:
        """Frame px (..., 2) (u, v) to grid px (u, v) (pixel centres at integers in both)."""
        return (np.asarray(uv, float) - self.origin + 0.5) * self.scale - 0.5

    def to_frame(self, uv: np.ndarray) -> np.ndarray:
        """Grid px (..., 2) (u, v) to frame px."""
        return (np.asarray(uv, float) + 0.5) / self.scale - 0.5 + self.origin


def tube_map(image: np.ndarray, scope_width_px: float, centre_uv: np.ndarray | None = None) -> TubeMap:
    """The dark-tube belief of a normalised frame (H, W) float32 in [0, 1], scope dark, whose
    scope is ``scope_width_px`` frame px wide: over the window :data:`WINDOW_WIDTHS` widths
    around ``centre_uv`` (2,) frame px (cut by the frame), or the whole frame where None."""
    import cv2

    h, w = image.shape
    u0, v0, u1, v1 = 0, 0, w, h
    if centre_uv is not None:
        half = WINDOW_WIDTHS * float(scope_width_px)
        cu, cv = float(centre_uv[0]), float(centre_uv[1])
        u0, v0 = max(int(np.floor(cu - half)), 0), max(int(np.floor(cv - half)), 0)
        u1, v1 = min(int(np.ceil(cu + half)) + 1, w), min(int(np.ceil(cv + half)) + 1, h)
        if u1 - u0 < 8 or v1 - v0 < 8:  # a centre outside the frame: the whole frame
            u0, v0, u1, v1 = 0, 0, w, h
    crop = image[v0:v1, u0:u1]
    s = TUBE_SCOPE_PX / float(scope_width_px)
    size = (max(int(round((u1 - u0) * s)), 8), max(int(round((v1 - v0) * s)), 8))
    small = cv2.resize(crop, size, interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    snr, _ = tube_snr(small, TUBE_SCOPE_PX)
    belief = np.clip((snr - SNR_LOW) / (SNR_HIGH - SNR_LOW), 0.0, 1.0)
    # the grid's own scale each way (rounding the size changes it slightly)
    return TubeMap(belief.astype(np.float32), np.array([size[0] / (u1 - u0), size[1] / (v1 - v0)]),
                   np.array([u0, v0], float))


def border_path(tube: TubeMap, tip_uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cheapest path from the edge of ``tube``'s window (the frame's border where the
    window reaches it) to ``tip_uv`` (2,) frame px: ``(path (M, 2) (u, v) frame px,
    entry -> tip; belief along it (M,))``."""
    from skimage.graph import MCP_Geometric

    b = tube.belief
    h, w = b.shape
    c, r = np.clip(np.round(tube.to_grid(tip_uv)).astype(int), 0, [w - 1, h - 1])
    # A free ring around the window stands for "outside". The search starts at the tip and
    # stops at one ring pixel: the ring's zero cost reaches all of it at once, so the search
    # ends as soon as the cheapest way out is found, and covers only what lies nearer the tip
    # than that (the same path as searching from the ring, up to ties; searching from the ring
    # covered a band around the whole window first, and all of it where no tube leads out:
    # benchmarks/bench_detect.py, frames without a scope). One start and one end: MCP's
    # per-point checks on a list of every edge pixel cost more than the search.
    cost = np.zeros((h + 2, w + 2))
    cost[1:-1, 1:-1] = ON_COST + (1.0 - b)
    mcp = MCP_Geometric(cost)
    cum, _ = mcp.find_costs([(int(r) + 1, int(c) + 1)], ends=[(0, 0)], find_all_ends=False)
    if not np.isfinite(cum[0, 0]):
        return np.array([[tip_uv[0], tip_uv[1]]], float), np.zeros(1)
    rc = np.asarray(mcp.traceback((0, 0)), float)[::-1]   # ring -> tip
    inside = (rc[:, 0] >= 1) & (rc[:, 0] <= h) & (rc[:, 1] >= 1) & (rc[:, 1] <= w)
    rc = rc[inside] - 1.0   # the ring left out
    belief = b[rc[:, 0].astype(int), rc[:, 1].astype(int)]
    return tube.to_frame(rc[:, ::-1]), belief


def path_features(smoothed: np.ndarray, path: np.ndarray, belief: np.ndarray, config,
                  *, mask: np.ndarray | None = None, mask_px: float = 1.0) -> dict[str, float]:
    """The :data:`FEATURES` of a path (M, 2) (u, v) frame px, entry -> tip, with its tube
    ``belief`` (M,) (:func:`border_path`), on ``smoothed`` (the frame's
    :func:`~ctendo_cli.vision.preprocess.smooth_frame`). ``config``: a
    :class:`~ctendo_cli.vision.config.DetectConfig` at the frame's pixel size (the scope's
    width and bending length in px). ``mask`` (h, w) bool: a scope mask at ``mask_px`` frame px
    per pixel (the coarse net's), for the cover features (0 without one).

    Lengths are in scope widths: ``gap`` (the path's length through weak belief), ``max_gap``
    (its longest such stretch), ``backtrack`` and ``shaft_bend`` (how far the path runs back
    toward its entry, and strays from a straight shaft before the bending part:
    :mod:`ctendo_cli.vision.verify`'s tests), ``length`` (up to :data:`LENGTH_CAP`, over the
    cap); ``imbalance`` (1 - the median side balance of the cross-sections), ``width_error``
    (|log| of their median width over the tube's), ``mask_cover`` / ``mask_cover_end`` (the
    fraction of the path, and of its last :data:`END_STRETCH` widths, on the mask).
    """
    from ctendo_cli.vision.verify import _backtrack, _shaft_deviation, path_sections

    width_px = config.scope_width_px
    seg = _segment_lengths(path) if len(path) > 1 else np.zeros(0)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    weak = belief[1:] < WEAK_BELIEF
    run, longest = 0.0, 0.0
    for step, is_weak in zip(seg, weak):
        run = run + step if is_weak else 0.0
        longest = max(longest, run)
    f = {"gap": float(seg[weak].sum()) / width_px, "max_gap": longest / width_px,
         "length": min(cum[-1] / width_px, LENGTH_CAP) / LENGTH_CAP,
         "backtrack": 0.0, "shaft_bend": 0.0, "imbalance": 0.0, "width_error": 0.0,
         "mask_cover": 0.0, "mask_cover_end": 0.0}
    if len(path) >= 4:
        f["backtrack"] = _backtrack(path, config) / width_px
        f["shaft_bend"] = _shaft_deviation(path, config) / width_px
        r_px = 0.5 * width_px
        sec = path_sections(smoothed, path, r_px, step=5.0, skip_tip_px=2.0 * r_px)
        if len(sec["t"]) >= 3:
            d_l, d_r = sec["left"] - sec["dip"], sec["right"] - sec["dip"]
            ratio = np.minimum(d_l, d_r) / np.maximum(np.maximum(d_l, d_r), 1e-6)
            f["imbalance"] = 1.0 - _median(ratio)
            f["width_error"] = abs(float(np.log(max(_median(sec["width"]) / tube_fwhm_px(r_px), 1e-3))))
    if mask is not None and len(path):
        import cv2

        m = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        q = np.clip(np.round((path + 0.5) / mask_px - 0.5).astype(int), 0, [m.shape[1] - 1, m.shape[0] - 1])
        on = m[q[:, 1], q[:, 0]]
        f["mask_cover"] = float(on.mean())
        f["mask_cover_end"] = float(on[cum >= cum[-1] - END_STRETCH * width_px].mean())
    return f


def feature_vector(confidence: float, feats: dict[str, float]) -> np.ndarray:
    """The logistic model's inputs (1 + len(FEATURES),): the logit of the heat map's own
    calibrated confidence, then the gap, backtrack and bend measures as log(1 + x) (their tails
    are long), the rest as they are."""
    c = min(max(float(confidence), 1e-3), 1.0 - 1e-3)
    logs = {"gap", "max_gap", "backtrack", "shaft_bend"}
    return np.array([np.log(c / (1.0 - c))] + [np.log1p(feats[k]) if k in logs else feats[k] for k in FEATURES])


def logistic(weights: np.ndarray, x: np.ndarray) -> float:
    """sigmoid(weights[:-1] . x + weights[-1]), computed without overflow."""
    return float(sigmoid(float(np.dot(weights[:-1], x) + weights[-1])))
