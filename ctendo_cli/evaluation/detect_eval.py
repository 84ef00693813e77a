"""Tip detection figures per family of frames (``make eval-detect``, ``benchmarks/eval_detect.py``).

A *family* is a source of labelled frames. Those whose code no detector was trained or tuned
on are the ones that judge generalisation:

- the independent renderer's families (:mod:`ctendo_cli.evaluation.xray_families`: ``rings``,
  ``wires``, ``ct-drr`` (DRRs of the real CT in ``shared/data``), ``scale-0.25``,
  ``scale-0.8``, ``no-scope``), written without reading the project's renderers, and
  ``head-drr``, its lateral DRRs of procedural head CTs of :data:`HELD_OUT_HEAD_SEEDS`;
- ``generator``: the randomised generator (:mod:`ctendo_cli.phantom.xray_random`) on its
  held-out stream :data:`GENERATOR_SEED`, with the pixel size not given; the ``heatmap`` nets
  train on other streams of it, so its figure is a claim on a seen generator.

``own-renderer`` is the project's C-arm simulator (:mod:`ctendo_cli.phantom.xray`, which the
closed loop uses and the shipped detectors were trained on, anatomy seeds 100-105, synthetic
heads 200-205) over :data:`OWN_RENDERER_SEEDS`: the issue-6 held-out set's phantoms, which
earlier sessions reported on repeatedly, so its figure is a claim on a seen renderer.

Per family and method: success (tip within :data:`TOLERANCE_PX` of the truth) over frames
with a scope, with a 95 % Wilson interval; the median and 90th percentile error of the
successes; false "found" over frames without a scope; time per frame, median and p99 (ms);
for a method that reports the places it judged (``heatmap``: its coarse peaks), the fraction of
frames whose tip was among them (*candidate recall*: a miss the judging could not have avoided).
The detector is given the frame's pixel size only where the family says a user would know it
(``scale-*``: the acceptance asks for the same success at 0.25 and 0.8 mm/px); elsewhere it
assumes ``detect.toml: pixel_mm`` as a user with the shipped defaults does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ctendo_cli.evaluation.stats import wilson

TOLERANCE_PX = 3.0
# A method's candidate this near the truth (scope widths) holds it: the heatmap method's fine
# patch is trained on the coarse peak displaced up to 2 widths from the tip (heatmap_train)
CANDIDATE_NEAR_WIDTHS = 1.5
OWN_RENDERER_SEEDS = ((300, 301, 302), (400, 401))  # anatomy, synthetic heads: outside training
GENERATOR_SEED = 990_001  # the training generator's held-out stream
HELD_OUT_HEAD_SEEDS = (880_001, 880_002, 880_003)  # procedural heads training never draws


@dataclass
class EvalFrame:
    """``image`` (H, W), ``tip_uv`` (2,) px (NaN: no scope), ``has_scope``, ``pixel_mm``."""

    image: np.ndarray
    tip_uv: np.ndarray
    has_scope: bool
    pixel_mm: float


def family_names() -> list[str]:
    from ctendo_cli.evaluation.xray_families import FAMILIES

    return ["own-renderer", "generator", *FAMILIES]


PIXEL_KNOWN = ("scale-0.25", "scale-0.8")


def family_frames(name: str, n: int, seed: int = 0) -> list[EvalFrame]:
    """``n`` labelled frames of family ``name`` (deterministic for ``seed``)."""
    if name == "own-renderer":
        from ctendo_cli.vision.training import simulated_frames, simulator_pool

        from ctendo_cli.phantom.setup import default_setup

        setup = default_setup()
        pool = simulator_pool(list(OWN_RENDERER_SEEDS[0]), synthetic_seeds=list(OWN_RENDERER_SEEDS[1]),
                              setup=setup)
        return [EvalFrame(f.image, f.tip_uv, f.has_scope, setup.carm.pixel_mm_at_iso)
                for f in simulated_frames(pool, n, seed + 17, no_scope_fraction=0.1)]
    if name == "generator":
        from ctendo_cli.phantom.xray_random import BackgroundBank, RandomXray, default_volumes

        rng = np.random.default_rng(GENERATOR_SEED + seed)
        gen = RandomXray(BackgroundBank(default_volumes(rng, n_heads=2), rng))
        return [EvalFrame(f.image, f.tip_uv, f.has_scope, f.pixel_mm)
                for f in (gen.frame(rng) for _ in range(n))]
    from ctendo_cli.evaluation.xray_families import render_family

    volumes = None
    if name == "head-drr":
        from ctendo_cli.phantom.head import procedural_head

        volumes = [procedural_head(np.random.default_rng(s)) for s in HELD_OUT_HEAD_SEEDS]
    return [EvalFrame(f.image, f.tip_uv, f.has_scope, f.pixel_mm)
            for f in render_family(name, n, seed, volumes=volumes)]


def labelled_frames(path, *, truth=None, pixel_mm: float | None = None) -> tuple[list[EvalFrame], bool]:
    """A user's labelled frames, to evaluate a detector on them (``eval_detect.py --frames``):
    ``(frames, pixel_known)``.

    ``path``: anything ``detect-tip`` reads (:func:`~ctendo_cli.vision.frames_io.read_frames`).
    The truth: :func:`~ctendo_cli.vision.frames_io.read_labelled` (``truth``, a tips JSON as
    ``detect-tip`` writes it, corrected by hand, else the frames ``.npz``'s own). The pixel size
    per frame: ``pixel_mm``, else the file's own (DICOM spacing, the ``.npz``'s metadata), else
    none (NaN: the detector assumes ``detect.toml``'s there, as on any frame); ``pixel_known``:
    any frame has one.
    """
    from ctendo_cli.vision.frames_io import read_labelled

    frames, tips, has = read_labelled(path, truth, pixel_sizes=pixel_mm is None)
    if pixel_mm is not None:
        sizes = [float(pixel_mm)] * len(frames)
    else:
        sizes = [fr.pixel.mm if fr.pixel is not None else math.nan for fr in frames]
    known = any(math.isfinite(x) for x in sizes)
    return [EvalFrame(fr.image, np.asarray(tip, float), bool(h), x)
            for fr, tip, h, x in zip(frames, tips, has, sizes)], known


class Detectors:
    """The detector of ``method`` at a frame's pixel size (one per pixel size, cached), or at
    ``detect.toml: pixel_mm`` where ``pixel_mm`` is None."""

    def __init__(self, method: str, config=None) -> None:
        from ctendo_cli.vision.config import load_detect_config
        from ctendo_cli.vision.detector import TipDetector

        self.method = method
        self._make = lambda px: TipDetector(method, config=config if px is None else
                                            load_detect_config({**(config.model_dump() if config else {}),
                                                                "pixel_mm": px}))
        self._cache: dict = {}

    def detect(self, image: np.ndarray, *, pixel_mm: float | None = None):
        if pixel_mm not in self._cache:
            self._cache[pixel_mm] = self._make(pixel_mm)
        return self._cache[pixel_mm].detect(image)


def run_family(detector: Detectors, frames: list[EvalFrame], *, pixel_known: bool) -> list[dict]:
    """One row per frame: truth, answer, error (px), time (s)."""
    rows = []
    for k, f in enumerate(frames):
        det = detector.detect(f.image, pixel_mm=f.pixel_mm if pixel_known and math.isfinite(f.pixel_mm) else None)
        err = (float(np.linalg.norm(det.uv - f.tip_uv)) if f.has_scope and np.all(np.isfinite(det.uv))
               else math.inf)
        row = {"index": k, "has_scope": bool(f.has_scope), "found": bool(det.found),
               "error_px": err, "confidence": float(det.confidence), "time_s": float(det.time_s),
               "truth": [float(x) for x in f.tip_uv], "uv": [float(x) for x in det.uv]}
        if det.candidates_uv is not None and len(det.candidates_uv) and f.has_scope:
            d = np.linalg.norm(np.asarray(det.candidates_uv, float) - f.tip_uv, axis=1)
            row["in_candidates"] = bool(d.min() <= CANDIDATE_NEAR_WIDTHS * det.width_px)
        rows.append(row)
    return rows


def figures(rows: list[dict]) -> dict:
    """Success, errors, false finds and times of :func:`run_family`'s rows."""
    scope = [r for r in rows if r["has_scope"]]
    empty = [r for r in rows if not r["has_scope"]]
    ok = [r for r in scope if r["found"] and r["error_px"] <= TOLERANCE_PX]
    errs = np.array([r["error_px"] for r in ok])
    t = np.array([r["time_s"] for r in rows]) * 1e3
    n_ff = sum(r["found"] for r in empty)
    judged = [r["in_candidates"] for r in scope if "in_candidates" in r]
    return {
        "n_scope": len(scope), "n_success": len(ok),
        "success": len(ok) / len(scope) if scope else math.nan,
        "success_interval": wilson(len(ok), len(scope)),
        "median_error_px": float(np.median(errs)) if len(errs) else math.nan,
        "p90_error_px": float(np.percentile(errs, 90)) if len(errs) else math.nan,
        "n_empty": len(empty), "n_false_found": int(n_ff),
        "false_found": n_ff / len(empty) if empty else math.nan,
        # where the method reports what it judged: the frames whose tip was among it
        "candidate_recall": float(np.mean(judged)) if judged else math.nan,
        "median_ms": float(np.median(t)) if len(t) else math.nan,
        "p99_ms": float(np.percentile(t, 99)) if len(t) else math.nan,
    }


def evaluate_detection(families: list[str], methods: list[str], *, n: int, seed: int = 0,
                       config=None, log=None, labelled: dict | None = None) -> dict:
    """``{family: {method: figures + rows}}`` over ``n`` frames per family, then over each of
    ``labelled``'s ``{name: (frames, pixel_known)}`` (:func:`labelled_frames`), all of them."""
    dets = {m: Detectors(m, config=config) for m in methods}
    sources = [(fam, None, fam in PIXEL_KNOWN) for fam in families]
    sources += [(name, frames, known) for name, (frames, known) in (labelled or {}).items()]
    out: dict = {}
    for fam, given, known in sources:
        frames = given if given is not None else family_frames(fam, n, seed)
        out[fam] = {}
        for m, det in dets.items():
            rows = run_family(det, frames, pixel_known=known)
            out[fam][m] = {**figures(rows), "rows": rows}
            if log:
                log(format_row(fam, m, out[fam][m]))
    return out


def at_threshold(rows: list[dict], threshold: float) -> tuple[float, int, int]:
    """:func:`run_family`'s rows re-judged as if ``found`` were ``confidence >= threshold``:
    (success over frames with a scope, false found, frames without a scope)."""
    scope = [r for r in rows if r["has_scope"]]
    ok = sum(r["confidence"] >= threshold and r["error_px"] <= TOLERANCE_PX for r in scope)
    ff = sum(r["confidence"] >= threshold for r in rows if not r["has_scope"])
    return (ok / len(scope) if scope else math.nan), int(ff), len(rows) - len(scope)


def threshold_for_false_finds(res: dict, method: str, k: int) -> float:
    """The lowest confidence threshold at which ``method`` reports a tip on at most ``k`` of
    all of ``res``'s frames without a scope (:func:`evaluate_detection`'s): to compare
    detectors, or calibrations, at the same false-find rate rather than at the same number."""
    conf = sorted((r["confidence"] for by in res.values() for r in by[method]["rows"] if not r["has_scope"]),
                  reverse=True)
    return float(np.nextafter(conf[k], np.inf)) if k < len(conf) else 0.0


def totals(res: dict, method: str, threshold: float | None = None) -> dict:
    """Over every family of ``res`` (:func:`evaluate_detection`'s) for ``method``, found as
    each row says or as ``confidence >= threshold``: ``false_found`` / ``n_empty`` over all
    frames without a scope, the lowest success among the independent renderer's families
    (``worst_unseen``: (family, success), None where none was run) and their successes summed
    (``unseen_points``, percentage points, over ``unseen_families`` of them)."""
    from ctendo_cli.evaluation.xray_families import FAMILIES

    ff = n_empty = n_unseen = 0
    worst, points = None, 0.0
    for fam, by in res.items():
        rows = by[method]["rows"]
        if threshold is None:
            ok, f, e = by[method]["success"], by[method]["n_false_found"], by[method]["n_empty"]
        else:
            ok, f, e = at_threshold(rows, threshold)
        ff, n_empty = ff + f, n_empty + e
        if fam in FAMILIES and not math.isnan(ok):
            points, n_unseen = points + 100.0 * ok, n_unseen + 1
            if worst is None or ok < worst[1]:
                worst = (fam, ok)
    return {"false_found": ff, "n_empty": n_empty, "worst_unseen": worst, "unseen_points": points,
            "unseen_families": n_unseen}


def format_totals(method: str, t: dict, threshold: float | None = None) -> str:
    """One line of :func:`totals` beside the acceptance targets."""
    at = "" if threshold is None else f" at confidence >= {threshold:g}"
    line = (f"{method}{at}, all families: false found {t['false_found']}/{t['n_empty']} "
            f"({100 * t['false_found'] / max(t['n_empty'], 1):.1f} %, target <= 1 %)")
    if t["worst_unseen"] is not None:
        fam, ok = t["worst_unseen"]
        line += (f"; lowest success unseen {100 * ok:.1f} % ({fam}, target >= 97 %); the unseen families "
                 f"summed {t['unseen_points']:.1f} of {100 * t['unseen_families']} points")
    return line


def format_row(family: str, method: str, f: dict) -> str:
    lo, hi = f["success_interval"]
    return (f"{family:<13} {method:<8} success {100 * f['success']:6.2f} % ({f['n_success']}/{f['n_scope']}, "
            f"95 % {100 * lo:.1f}-{100 * hi:.1f})  median {f['median_error_px']:.2f} px  "
            f"false found {f['n_false_found']}/{f['n_empty']}  time median {f['median_ms']:.1f} / "
            f"p99 {f['p99_ms']:.1f} ms"
            + (f"  tip among candidates {100 * f['candidate_recall']:.1f} %"
               if math.isfinite(f.get("candidate_recall", math.nan)) else ""))
