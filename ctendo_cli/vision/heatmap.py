"""The ``heatmap`` method: the tip straight from two small nets' tip heat maps, at a scale set by
the scope's width in pixels (issue #20, items 2, 4 and 5).

1. **Coarse**: the normalised frame, resampled so that the scope is :data:`COARSE_SCOPE_PX`
   pixels wide (its diameter, ``configs/endoscope.toml``, over the frame's pixel size), goes
   through the tiny U-Net of :mod:`ctendo_cli.vision.unet` (outputs: the scope mask and a tip
   heat map). Its highest local peaks (``candidates`` of them, 4 for the shipped weights) are
   the places a tip may be.
2. **Fine**: around each, a :data:`FINE_PATCH_PX` square patch resampled so that the scope is
   :data:`FINE_SCOPE_PX` wide goes through a second net of the same build, trained on the
   coarse net's peaks (at tips and at the distractors it mistakes for one). The candidate
   whose fine heat map peaks highest wins; the centroid around that peak is the sub-pixel tip,
   and the peak, through the weights' calibration table (the fraction of tips found within
   3 px at that peak on labelled frames, :mod:`ctendo_cli.vision.heatmap_calibrate`), the
   confidence. Under ``heatmap_min_confidence`` (a probability whatever the weights) the frame
   has no tip.
3. **Tube behind the tip** (weights calibrated with a path model): the cheapest path through
   a dark-tube map from the tip to the edge of a window around it (the frame's border where
   the window reaches it; :mod:`ctendo_cli.vision.tube_path`) is measured (gaps, shape,
   cross-sections, the coarse mask's cover), and a logistic model of those measures and the
   heat map's confidence, fitted on labelled frames, gives the confidence instead: the ends of
   arcs, screws and plates have no tube to the border behind them, a scope does.

The coarse net runs once and the fine one ``candidates`` times per frame whatever the frame
holds: the cost is bounded by the frame's area in scope widths, not by how hard the frame is
(no fallback cascade). Pixel lengths all
derive from the scope's width in pixels; the scales the weights were trained at are stored
in them and used here. The nets run on ONNX Runtime where the weights file carries their
graphs (:mod:`ctendo_cli.vision.net_runtime`, ``detect.toml: heatmap_engine``), else in torch.
Training: :mod:`ctendo_cli.vision.heatmap_train`.

Coordinates: (u column, v row) pixels of the frame, pixel centres at integers; the tip is the
centre of the scope's distal end as :mod:`ctendo_cli.phantom.xray` documents.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ctendo_cli.vision.numeric import bounded_scale, peak_centroid, sigmoid
from ctendo_cli.vision.unet import WEIGHTS_DIR, load_checkpoint

HEATMAP_FORMAT = "ctendo.tip_heatmap/1"
NET_KEYS = ("coarse", "fine")  # the weights file's nets (their ONNX graphs under "onnx", same keys)
DEFAULT_HEATMAP_WEIGHTS = WEIGHTS_DIR / "tip_heatmap.pt"
COARSE_SCOPE_PX = 2.0     # the scope's width at the coarse net's input: enough to see a tube, small enough for ~10 ms
FINE_SCOPE_PX = 6.0       # ... at the fine net's input: its end cap spans several pixels
FINE_PATCH_PX = 48        # the fine patch, px at the fine scale: 8 widths, the coarse tip's error is < 2 widths
# the centroid's half window around the heat map's peak, input px; on the dev sets (eval seed 1)
# 2 -> 3 took the median error from 0.40-0.60 to 0.30-0.41 px on own-renderer, rings, ct-drr,
# head-drr and scale-0.25 (with the fine net of this stop); 4 and 5: no better
PEAK_WINDOW_PX = 3
CANDIDATE_FLOOR = 0.05    # coarse peaks below this are no candidates
FINE_FLOOR = 0.05         # a fine peak below this places no tip: the coarse peak's place stands


@dataclass
class HeatmapTip:
    """``tip_uv`` (2,) frame px, ``confidence`` (the calibrated score, [0, 1]), ``peak`` (the
    raw score: the winning fine peak, or the coarse peak for one-candidate weights), the
    winning candidate's ``coarse_uv`` (2,) frame px, the coarse net's ``mask`` (h, w) at its
    input scale and that scale (frame px per input px); with a path model, the ``path``
    (M, 2) frame px from the window's edge to the tip
    (:func:`~ctendo_cli.vision.tube_path.border_path`) and its ``features``
    (:data:`~ctendo_cli.vision.tube_path.FEATURES`); ``candidates_uv`` (K, 2) frame px, the
    coarse peaks the fine net judged, highest first."""

    tip_uv: np.ndarray
    confidence: float
    peak: float
    coarse_uv: np.ndarray
    mask: np.ndarray
    coarse_px: float
    path: np.ndarray | None = None
    features: dict | None = None
    candidates_uv: np.ndarray | None = None


def local_peaks(heat: np.ndarray, k: int, *, floor: float = CANDIDATE_FLOOR, sep_px: int = 3) -> list[tuple[int, int]]:
    """Up to ``k`` local maxima ``(v, u)`` of the heat map (h, w), highest first: maxima of a
    ``2 sep_px + 1`` window at or above ``floor``; the global maximum always."""
    from scipy.ndimage import maximum_filter

    top = maximum_filter(heat, size=2 * sep_px + 1, mode="nearest")
    vv, uu = np.nonzero((heat >= top) & (heat >= floor))
    order = np.argsort(-heat[vv, uu], kind="stable")[:k]
    peaks = [(int(vv[i]), int(uu[i])) for i in order]
    return peaks or [tuple(int(x) for x in np.unravel_index(int(np.argmax(heat)), heat.shape))]


def resample(image: np.ndarray, scale: float) -> np.ndarray:
    """The (H, W) frame at ``1/scale`` of its size (``scale`` frame px per output px; area
    averaging when shrinking). Output pixel ``(j, i)`` is centred at frame
    ``((i + 0.5) scale - 0.5, (j + 0.5) scale - 0.5)``."""
    import cv2

    h, w = image.shape
    size = (max(int(round(w / scale)), 8), max(int(round(h / scale)), 8))
    interp = cv2.INTER_AREA if scale > 1 else cv2.INTER_LINEAR
    return cv2.resize(image, size, interpolation=interp)


def prefilter(image: np.ndarray, scale: float) -> np.ndarray:
    """The frame blurred for sampling at ``scale`` frame px per sample where that shrinks it
    (so a sampled patch is area-like), else the frame itself."""
    import cv2

    return cv2.GaussianBlur(image, (0, 0), 0.45 * scale) if scale > 1.2 else image


def patch_at(image: np.ndarray, centre_uv: np.ndarray, scale: float, size: int, *,
             filtered: bool = False) -> np.ndarray:
    """A ``size`` square patch of the frame around ``centre_uv`` (frame px), ``scale`` frame px
    per patch px (the frame :func:`prefilter` ed first, unless ``filtered`` says it is); patch
    pixel ``(j, i)`` lies at ``centre + (i - (size - 1) / 2, j - (size - 1) / 2) scale``;
    outside the frame: its border replicated."""
    import cv2

    src = image if filtered else prefilter(image, scale)
    c = (size - 1) / 2.0
    m = np.array([[scale, 0.0, centre_uv[0] - c * scale], [0.0, scale, centre_uv[1] - c * scale]])
    return cv2.warpAffine(src, m, (size, size), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


class HeatmapLocator:
    """The two nets and the scales they were trained at; :meth:`locate` per frame."""

    def __init__(self, coarse, fine, *, coarse_scope_px: float = COARSE_SCOPE_PX,
                 fine_scope_px: float = FINE_SCOPE_PX, fine_patch_px: int = FINE_PATCH_PX,
                 meta: dict | None = None, calibration: tuple | None = None, candidates: int = 1,
                 path_model: np.ndarray | None = None, coarse_max_px: float | None = None) -> None:
        from ctendo_cli.vision.net_runtime import TorchNet

        # the nets as numpy functions (net_runtime): a torch module given here runs in torch
        self.coarse, self.fine = (TorchNet(n) if hasattr(n, "state_dict") else n for n in (coarse, fine))
        # coarse peaks the fine net judges (1: the highest only; more where it was trained on
        # the coarse net's other peaks as negatives)
        self.candidates = int(candidates)
        # (peaks (K,), P(within tolerance) (K,)), increasing; None: the raw peak is the confidence
        self.calibration = calibration
        # logistic weights over tube_path.feature_vector; None: the table's confidence stands
        self.path_model = path_model
        self.coarse_scope_px = float(coarse_scope_px)
        # the coarse input at most this many px squared (None or 0: unbounded; coarse_scale)
        self.coarse_max_px = float(coarse_max_px) if coarse_max_px else None
        self.fine_scope_px = float(fine_scope_px)
        self.fine_patch_px = int(fine_patch_px)
        self.meta = meta or {}
        self._shipped_config = None  # the DetectConfig read once where locate gets none

    @classmethod
    def load(cls, path: str | Path | None = None, *, engine: str = "auto",
             calibrated: bool = True, coarse_max_px: float | None = None) -> "HeatmapLocator":
        """Both nets from one weights file (default: the shipped ``tip_heatmap.pt``), run on
        ``engine`` (:func:`~ctendo_cli.vision.net_runtime.runtime_net`: ONNX Runtime where the
        file carries the nets' graphs); ``calibrated=False`` leaves the file's calibration out
        (to calibrate again, also where it was fitted over other measures); ``coarse_max_px``:
        :meth:`coarse_scale`'s bound."""
        from ctendo_cli.errors import CtendoError
        from ctendo_cli.vision.net_runtime import runtime_net

        p = Path(path) if path else DEFAULT_HEATMAP_WEIGHTS
        ck, nets = load_checkpoint(p, HEATMAP_FORMAT, what="tip heat-map", train_hint="ctendo train-tip-heatmap",
                                   key=NET_KEYS)
        try:
            scales = ck["scales"]
            graphs = ck.get("onnx") or {}
            coarse, fine = (runtime_net(net, _stored_graph(graphs, k), engine) for k, net in zip(NET_KEYS, nets))
            return cls(coarse, fine, coarse_scope_px=float(scales["coarse_scope_px"]),
                       fine_scope_px=float(scales["fine_scope_px"]),
                       fine_patch_px=int(scales["fine_patch_px"]), meta=ck.get("meta", {}),
                       calibration=_calibration(ck.get("calibration")) if calibrated else None,
                       candidates=int(scales.get("candidates", 1)),
                       path_model=_path_model(ck.get("calibration")) if calibrated else None,
                       coarse_max_px=coarse_max_px)
        except (KeyError, TypeError, ValueError) as exc:
            raise CtendoError(f"cannot load tip heat-map weights ({exc})", p) from None

    def coarse_scale(self, shape: tuple[int, int], scope_width_px: float) -> float:
        """Frame px per coarse input px for a frame of ``shape`` (H, W) whose scope is
        ``scope_width_px`` wide: the scope ``coarse_scope_px`` wide at the input, or narrower
        where that input would exceed ``coarse_max_px`` squared (a frame that is wide in
        scope widths: a large pixel size's, 0.8 mm/px makes the scope 3.75 px, or a large detector's)."""
        return 1.0 / bounded_scale(shape, self.coarse_scope_px / float(scope_width_px), self.coarse_max_px)

    def coarse_maps(self, image: np.ndarray, scope_width_px: float):
        """The coarse net on the frame: ``(heat (h, w), mask logits > 0 (h, w), (s_u, s_v)
        frame px per input px)``."""
        small = resample(image, self.coarse_scale(image.shape, scope_width_px))
        out = self.coarse(small[None, None])
        s = (image.shape[1] / small.shape[1], image.shape[0] / small.shape[0])
        return sigmoid(out[0, 1]), out[0, 0] > 0, s

    def fine_tips(self, image: np.ndarray, centres_uv: list[np.ndarray], scope_width_px: float, *,
                  filtered: bool = False) -> list[tuple[np.ndarray, float]]:
        """The fine net on the patch around each of ``centres_uv`` (2,) frame px, in one batch
        (one call's overhead for all: the net itself is tiny): [(tip (2,) frame px, its peak)];
        ``filtered``: ``image`` is already :func:`prefilter` ed for the fine scale."""
        f = float(scope_width_px) / self.fine_scope_px
        patches = np.stack([patch_at(image, c, f, self.fine_patch_px, filtered=filtered) for c in centres_uv])
        heats = sigmoid(self.fine(patches[:, None])[:, 1])
        out = []
        for c, heat in zip(centres_uv, heats):
            uv, peak = peak_centroid(heat, PEAK_WINDOW_PX)
            out.append((c + (uv - (self.fine_patch_px - 1) / 2.0) * f, peak))
        return out

    def locate(self, image: np.ndarray, scope_width_px: float, *, config=None,
               path_model: bool = True) -> HeatmapTip:
        """The tip in a normalised frame (H, W) float32 in [0, 1], scope dark, whose scope is
        ``scope_width_px`` frame px wide: the coarse peak (of the ``candidates`` highest) whose
        fine patch holds the highest fine peak; its score is that fine peak (the coarse one
        where the weights judge one candidate only). Where the weights hold a path model (and
        ``path_model``), the tube behind the tip is measured and the model gives the confidence;
        ``config``: the :class:`~ctendo_cli.vision.config.DetectConfig` whose scope and bending
        length it uses (default: the shipped one), at this frame's pixel size."""
        heat, mask, (s_u, s_v) = self.coarse_maps(image, scope_width_px)
        src = prefilter(image, float(scope_width_px) / self.fine_scope_px)  # once for every patch
        coarse = []
        for v, u in local_peaks(heat, self.candidates):
            c_uv, c_peak = peak_centroid(heat, PEAK_WINDOW_PX, at=(v, u))
            coarse.append((np.array([(c_uv[0] + 0.5) * s_u - 0.5, (c_uv[1] + 0.5) * s_v - 0.5]), c_peak))
        fine = self.fine_tips(src, [c for c, _ in coarse], scope_width_px, filtered=True)
        best = None
        for (coarse_uv, c_peak), (tip, f_peak) in zip(coarse, fine):
            score = c_peak if self.candidates == 1 else f_peak
            if best is None or score > best[0]:
                best = (score, tip if f_peak >= FINE_FLOOR else coarse_uv, coarse_uv)
        score, tip, coarse_uv = best
        out = HeatmapTip(tip, self.confidence(score), score, coarse_uv, mask, 0.5 * (s_u + s_v),
                         candidates_uv=np.array([c for c, _ in coarse]))
        if self.path_model is not None and path_model:
            self._judge_path(image, scope_width_px, out, config)
        return out

    def _judge_path(self, image: np.ndarray, scope_width_px: float, tip: HeatmapTip, config) -> None:
        """Fill ``tip``'s path and features and replace its confidence by the path model's."""
        from ctendo_cli.vision.tube_path import feature_vector, logistic

        if config is None:
            if self._shipped_config is None:
                from ctendo_cli.vision.config import load_detect_config

                self._shipped_config = load_detect_config()
            config = self._shipped_config
        tip.path, tip.features = measure_path(image, scope_width_px, tip, config)
        tip.confidence = logistic(self.path_model, feature_vector(tip.confidence, tip.features))

    def confidence(self, peak: float) -> float:
        """The calibrated confidence of a raw score (the score itself without a table)."""
        if self.calibration is None:
            return float(peak)
        return float(np.interp(peak, *self.calibration))


def measure_path(image: np.ndarray, scope_width_px: float, tip: HeatmapTip, config
                 ) -> tuple[np.ndarray, dict]:
    """The tube path from the window's edge to ``tip`` in the normalised frame ``image`` and its
    :func:`~ctendo_cli.vision.tube_path.path_features` (with the coarse mask's cover), the
    scope and bending length from ``config`` (a
    :class:`~ctendo_cli.vision.config.DetectConfig`) at the pixel size that makes the scope
    ``scope_width_px`` wide."""
    from ctendo_cli.vision.preprocess import smooth_frame
    from ctendo_cli.vision.tube_path import border_path, path_features, tube_map

    mm = 2.0 * config.scope_radius_mm / float(scope_width_px)
    cfg = config if abs(mm - config.pixel_mm) <= 1e-9 * mm else config.model_copy(update={"pixel_mm": mm})
    path, belief = border_path(tube_map(image, scope_width_px, tip.tip_uv), tip.tip_uv)
    return path, path_features(smooth_frame(image), path, belief, cfg, mask=tip.mask, mask_px=tip.coarse_px)


def onnx_graphs(checkpoint: dict) -> dict:
    """The ONNX graphs of the two nets of a weights file's ``checkpoint`` dict (batch norms
    folded, as :meth:`HeatmapLocator.load` runs them;
    :func:`~ctendo_cli.vision.net_runtime.onnx_graph`), to store in it under ``"onnx"``: uint8
    tensors (torch's pickle would store bytes as text, half as large again)."""
    import torch

    from ctendo_cli.vision.net_runtime import onnx_graph
    from ctendo_cli.vision.unet import model_from_state

    return {k: torch.frombuffer(bytearray(onnx_graph(model_from_state(checkpoint[k]))), dtype=torch.uint8)
            for k in NET_KEYS}


def _stored_graph(graphs: dict, key: str) -> bytes | None:
    """The serialised ONNX graph stored under ``key`` by :func:`onnx_graphs`, or None."""
    g = graphs.get(key)
    return None if g is None else g.numpy().tobytes()


def _calibration(table) -> tuple | None:
    """A stored calibration table ``{"peak": [...], "p": [...]}`` as arrays, checked."""
    if table is None:
        return None
    x, y = np.asarray(table["peak"], float), np.asarray(table["p"], float)
    if x.ndim != 1 or x.shape != y.shape or len(x) < 1 or np.any(np.diff(x) < 0) or np.any((y < 0) | (y > 1)):
        raise ValueError("calibration table is not increasing peaks with probabilities in [0, 1]")
    return x, y


def _path_model(table) -> np.ndarray | None:
    """A stored path model ``{"features": [...], "weights": [...]}`` as weights, checked
    against :data:`~ctendo_cli.vision.tube_path.FEATURES` (None where the table has none)."""
    from ctendo_cli.vision.tube_path import FEATURES

    model = (table or {}).get("path_model")
    if model is None:
        return None
    if tuple(model["features"]) != FEATURES:
        raise ValueError(f"path model over features {model['features']}, this version measures {list(FEATURES)}: "
                         "recalibrate with ctendo calibrate-tip-heatmap")
    w = np.asarray(model["weights"], float)
    if w.shape != (len(FEATURES) + 2,) or not np.all(np.isfinite(w)):
        raise ValueError("path model weights are not finite or not one per feature (+ confidence, bias)")
    return w


def axis_from_mask(mask: np.ndarray, tip_rc: np.ndarray, reach_px: float) -> np.ndarray:
    """Unit (2,) (u, v) from the centroid of the ``mask`` (h, w) pixels within ``reach_px`` of
    ``tip_rc`` (u, v, the mask's px) toward the tip; NaN where too few pixels lie there."""
    vv, uu = np.nonzero(mask)
    d = np.hypot(uu - tip_rc[0], vv - tip_rc[1])
    near = d <= reach_px
    if near.sum() < 3:
        return np.full(2, np.nan)
    a = tip_rc - np.array([uu[near].mean(), vv[near].mean()])
    n = float(np.linalg.norm(a))
    return a / n if n > 1e-6 else np.full(2, np.nan)


class HeatmapSegmenter:
    """The ``heatmap`` method as a :class:`~ctendo_cli.vision.types.Segmenter`: ``segment``
    gives the coarse net's mask (for a caller that wants the scope's pixels), ``find_tip`` the
    whole detection (the detector's path steps are not used)."""

    name = "heatmap"

    def __init__(self, locator: HeatmapLocator, *, scope_width_px: float, min_confidence: float,
                 config=None) -> None:
        self.locator = locator
        self.config = config  # the DetectConfig of the tube path's scope and bending length
        self.scope_width_px = float(scope_width_px)
        self.min_confidence = float(min_confidence)

    @classmethod
    def from_config(cls, config) -> "HeatmapSegmenter":
        """From a :class:`~ctendo_cli.vision.config.DetectConfig`: its weights, its pixel size
        and the scope's diameter (the scope's width in px), its peak threshold."""
        return cls(HeatmapLocator.load(config.heatmap_weights or None, engine=config.heatmap_engine,
                                       coarse_max_px=config.heatmap_coarse_max_px),
                   scope_width_px=config.scope_width_px,
                   min_confidence=config.heatmap_min_confidence, config=config)

    def segment(self, image: np.ndarray) -> np.ndarray:
        return self.locator.locate(image, self.scope_width_px, path_model=False).mask

    def find_tip(self, image: np.ndarray):
        """The :class:`~ctendo_cli.vision.types.TipDetection` in a normalised frame (time 0:
        the detector times it)."""
        from ctendo_cli.vision.types import TipDetection

        t = self.locator.locate(image, self.scope_width_px, config=self.config)
        found = bool(t.confidence >= self.min_confidence)
        tip_small = (t.tip_uv + 0.5) / t.coarse_px - 0.5
        axis = axis_from_mask(t.mask, tip_small, 3.0 * self.scope_width_px / t.coarse_px)
        reason = ""
        if not found:
            reason = f"heat-map confidence {t.confidence:.2f} below heatmap_min_confidence"
            if t.features is not None:  # what the tube behind the candidate looked like
                f = t.features
                reason += (f" (tube behind it: {f['gap']:.1f} scope widths of gap, mask cover "
                           f"{f['mask_cover']:.2f}, heat map alone {self.locator.confidence(t.peak):.2f})")
        return TipDetection(found, t.tip_uv.copy(), t.confidence, 0.0, self.scope_width_px, axis, reason,
                            candidates_uv=t.candidates_uv)
