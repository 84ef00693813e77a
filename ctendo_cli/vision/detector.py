"""Endoscope tip detection in C-arm frames: the paper's three steps behind one interface.

1. **Segment** the endoscope with a :class:`~ctendo_cli.vision.types.Segmenter`
   (``segment(image) -> mask``): ``skeleton`` (a dark-line filter with hysteresis at reduced
   scale, :mod:`ctendo_cli.vision.classic`: the paper's steps with a classic segmenter),
   ``learned`` (a tiny U-Net, :mod:`ctendo_cli.vision.learned`) or a plug-in (e.g. a
   prompt-driven foundation model such as the paper's LISA, see
   :mod:`ctendo_cli.vision.plugins`). A segmenter with a ``find_tip(image) -> TipDetection``
   finds the tip itself and skips steps 2-3: ``heatmap`` (:mod:`ctendo_cli.vision.heatmap`: the
   tip from two nets' heat maps) and ``classic`` (:mod:`ctendo_cli.vision.ridge_path`: the
   cheapest path through a ridge map from the border, the tip where the ridge ends). For a
   mask, the shape prior of the paper's prompt ("a thin, long catheter going from the border
   to the centre") picks the connected component: long, line-like, entering from the image
   border (:mod:`ctendo_cli.vision.candidates`).
2. **Centerline**: ``skimage.morphology.skeletonize`` of that component; the main branch is
   the geodesic path from the skeleton pixel nearest the border (the entry) to the farthest
   skeleton end (:mod:`ctendo_cli.vision.skeleton`), cut or extended to where the scope ends
   (:mod:`ctendo_cli.vision.scope_end`).
3. **Endpoint**: the paper's rule (the skeleton end farthest from the entry point, fewest
   neighbours), refined to sub-pixel on the full-resolution image
   (:mod:`ctendo_cli.vision.refine`): the scope's axis is fitted (a quadratic) through the
   centres of cross-profiles behind the tip, and the tip is the half-contrast crossing of the
   profile along that axis, moved back by half the measured tube width (the end cap is a
   hemisphere, so the tip point sits one half-width-at-half-contrast inside the edge in every
   direction). The ``learned`` method then asks its tip refiner
   (:mod:`ctendo_cli.vision.tip_refiner`, a small net on a full-resolution patch around the
   path's end), whose confident tip wins where the profile's lies farther than
   :data:`HINT_GUARD_PX` from it; where it is sure, also up to :data:`HINT_AHEAD_PX` ahead of
   a path that stopped short or on the skeleton past the end cut, and a tip it agrees with is
   not rejected for a one-sided end stretch
   (:func:`~ctendo_cli.vision.verify.verify_scope_path`).

Images: (H, W) arrays, any numeric dtype; the scope is dark (``invert=True`` for bright).
Pixel coordinates are (u, v) = (column, row), full-resolution pixels. Settings:
:mod:`ctendo_cli.vision.config`; frame handling: :mod:`ctendo_cli.vision.preprocess`; video
mode: :mod:`ctendo_cli.vision.tracking`; drawing: :mod:`ctendo_cli.vision.overlay`.
"""

from __future__ import annotations

import inspect
import time
from typing import Callable

import numpy as np

from ctendo_cli.errors import CtendoError
from ctendo_cli.vision.candidates import _Candidate, _candidates, _whole_frame
from ctendo_cli.vision.classic import ClassicSegmenter
from ctendo_cli.vision.config import DetectConfig, load_detect_config
from ctendo_cli.vision.numeric import _segment_lengths, _unit
from ctendo_cli.vision.preprocess import SMOOTH_TAPS, normalise_image, smooth_frame
from ctendo_cli.vision.refine import refine_tip
from ctendo_cli.vision.scope_end import MAX_EXTEND_PX, SAMPLE_REACH_PX, scope_end_cuts
from ctendo_cli.vision.types import Segmenter, TipDetection
from ctendo_cli.vision.verify import verify_scope_path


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


SEGMENTERS: dict[str, Callable[[DetectConfig], Segmenter]] = {}


def register_segmenter(name: str, factory: Callable[[DetectConfig], Segmenter]) -> None:
    """Add a segmenter factory under ``name`` (``detect_tip(method=name)``)."""
    SEGMENTERS[name] = factory


def _learned_factory(config: DetectConfig) -> Segmenter:
    from ctendo_cli.vision.tip_refiner import TipRefiner
    from ctendo_cli.vision.learned import LearnedSegmenter

    refiner = TipRefiner.load(config.learned_refiner_weights or None) if config.learned_refiner else None
    if refiner is not None and refiner.distal_end != config.distal_end:
        # It learned where the tip sits behind a cap of the other shape (one radius apart):
        # the profile alone places the tip (train-tip-refiner on frames of this shape fixes it).
        refiner = None
    seg = LearnedSegmenter.load(config.learned_weights or None, threshold=config.learned_threshold,
                                refiner=refiner)
    if config.learned_fallback:
        seg.fallback = _ridge_path_factory(config)
    return seg


def _plugin_factory(config: DetectConfig) -> Segmenter:
    from ctendo_cli.vision.plugins import load_plugin

    return load_plugin(config.plugin, config.plugin_weights or None)


def _ridge_path_factory(config: DetectConfig) -> Segmenter:
    from ctendo_cli.vision.ridge_path import RidgePathDetector

    return RidgePathDetector(config)


def _heatmap_factory(config: DetectConfig) -> Segmenter:
    from ctendo_cli.vision.heatmap import HeatmapSegmenter

    return HeatmapSegmenter.from_config(config)


register_segmenter("classic", _ridge_path_factory)
register_segmenter("skeleton", ClassicSegmenter)
register_segmenter("learned", _learned_factory)
register_segmenter("plugin", _plugin_factory)
register_segmenter("heatmap", _heatmap_factory)


class TipDetector:
    """Steps 1-3 with one segmenter (``method``: a registered name or a segmenter; default:
    ``config``'s ``method``); build once, call :meth:`detect` per frame."""

    def __init__(self, method: str | Segmenter | None = None, *, config: DetectConfig | None = None
                 ) -> None:
        self.config = config if config is not None else load_detect_config()
        if method is None:
            method = self.config.method
        if isinstance(method, str):
            if method not in SEGMENTERS:
                raise CtendoError(f"unknown segmentation method {method!r}; "
                                  f"choose from {sorted(SEGMENTERS)}")
            self.segmenter = SEGMENTERS[method](self.config)
        else:
            self.segmenter = method
        self.method = getattr(self.segmenter, "name", type(self.segmenter).__name__)
        find_tip = getattr(self.segmenter, "find_tip", None)
        # A segmenter's find_tip may take the expected tip (prior_uv) to rank its candidates.
        self._prior_to_find_tip = (find_tip is not None
                                   and "prior_uv" in inspect.signature(find_tip).parameters)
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
        (the segmenter's own, else the config's), its ``second_looks`` (if any: the skeleton
        method's other views of the frame, the learned one's classic fallback) are tried in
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
        find_tip = getattr(segmenter, "find_tip", None)
        if find_tip is not None:
            # a segmenter that finds the tip itself (the heatmap and classic methods)
            if prior_uv is not None and segmenter is self.segmenter and self._prior_to_find_tip:
                return find_tip(img, prior_uv=prior_uv)
            return find_tip(img)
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

_DETECTORS: dict[str | None, TipDetector] = {}


def detect_tip(image: np.ndarray, *, method: str | None = None, prior_uv: np.ndarray | None = None,
               config: DetectConfig | None = None) -> TipDetection:
    """Detect the endoscope tip in one frame (H, W) with ``method`` (default: ``config``'s, or
    the shipped ``configs/detect.toml``'s); the detector is cached per method.

    Returns a :class:`TipDetection`; ``found`` is False (and ``uv`` the best guess or NaN)
    when no object passes the shape prior and the contrast/width/end checks.
    """
    if config is not None:
        return TipDetector(method, config=config).detect(image, prior_uv=prior_uv)
    if method not in _DETECTORS:  # None: the shipped config's method, read once
        _DETECTORS[method] = TipDetector(method)
    return _DETECTORS[method].detect(image, prior_uv=prior_uv)
