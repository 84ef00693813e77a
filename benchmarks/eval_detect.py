"""Tip detection per family of frames (issue #20), beside the acceptance figures.

    .venv/bin/python benchmarks/eval_detect.py [--families all] [--methods learned,classic]
        [--n 300] [--seed 0] [--json out/eval/detect.json] [--config my.toml] [--thresholds 0.5,0.75]
        [--false-finds 5,10]
        [--frames my_frames.tif --truth my_tips.json [--pixel-mm 0.3]]

``--frames`` (repeatable; alone, it replaces the generated families) evaluates the detectors on
your own labelled frames, any file ``detect-tip`` reads, as one family named after the file:
the truth from ``--truth`` (a tips JSON as ``detect-tip`` writes it, corrected by hand where
needed: ``found`` false on frames without a scope; one per ``--frames``, in order), or from
the file itself where it is an X-ray frames ``.npz`` (``ctendo simulate xray``); the pixel size
from ``--pixel-mm``, else the file's own, else ``detect.toml``'s.

``--config`` takes a TOML file with a ``[detect]`` table, as every ``ctendo`` command's
``--config`` does (e.g. ``learned_weights = "unet.pt"`` to evaluate weights of your own).

The logic lives in :mod:`ctendo_cli.evaluation.detect_eval` (families, figures); this script
prints its table and writes the JSON (figures and, per frame, truth, answer and error).
Targets: on every family kept out of training >= 97 % within 3 px and median error <= 0.5 px;
on the project's own renderer >= 99.5 %; false found <= 1 %; classic aim >= 90 % unseen.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")


def _print_at(res: dict, method: str, thr: float, label: str) -> None:
    """Each family's success and false finds of ``method`` as if found were confidence >= ``thr``."""
    from ctendo_cli.evaluation.detect_eval import at_threshold, format_totals, totals

    cells = []
    for fam, by in res.items():
        ok, ff, n_empty = at_threshold(by[method]["rows"], thr)
        cells.append(f"{fam} {'-' if math.isnan(ok) else f'{100 * ok:.1f} %'}, ff {ff}/{n_empty}")
    print(f"{method} {label}: " + "; ".join(cells))
    print("  " + format_totals(method, totals(res, method, thr), thr))


def _clean(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def main() -> None:
    from ctendo_cli.evaluation.detect_eval import (evaluate_detection, family_names, format_totals,
                                                   threshold_for_false_finds, totals)

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--families", default=None, help=f"comma-separated of {', '.join(family_names())} or all "
                    "(default: all, none where --frames is given)")
    ap.add_argument("--frames", action="append", default=[], help="your own labelled frames (repeatable)")
    ap.add_argument("--truth", action="append", default=[], help="tips JSON of the true tips, one per --frames")
    ap.add_argument("--pixel-mm", type=float, default=None, help="pixel size of --frames, mm/px")
    ap.add_argument("--methods", default="heatmap,learned,classic")
    ap.add_argument("--n", type=int, default=300, help="frames per family")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--config", default=None, help="TOML with a [detect] table (overrides configs/detect.toml)")
    ap.add_argument("--thresholds", default="", help="comma-separated confidences: also print each family's "
                    "success and false found as if found were confidence >= each (a method's trade-off)")
    ap.add_argument("--false-finds", default="", help="comma-separated counts k: also print each family's success "
                    "at the lowest confidence threshold that leaves at most k false finds over all frames without "
                    "a scope (two detectors or calibrations compared at the same false-find rate)")
    a = ap.parse_args()
    if a.config:
        from ctendo_cli.config import set_user_config

        set_user_config(a.config)
    families = a.families if a.families is not None else ("" if a.frames else "all")
    fams = family_names() if families == "all" else [f for f in families.split(",") if f]
    unknown = sorted(set(fams) - set(family_names()))
    if unknown:
        sys.exit(f"unknown families {unknown}; choose from {family_names()}")
    if a.truth and len(a.truth) != len(a.frames):
        sys.exit(f"give one --truth per --frames ({len(a.truth)} for {len(a.frames)})")
    if a.pixel_mm is not None and not a.pixel_mm > 0:
        sys.exit("--pixel-mm must be > 0")
    from ctendo_cli.errors import CtendoError
    from ctendo_cli.evaluation.detect_eval import labelled_frames

    labelled = {}
    for k, path in enumerate(a.frames):
        try:
            labelled[f"file:{os.path.basename(path)}"] = labelled_frames(
                path, truth=a.truth[k] if a.truth else None, pixel_mm=a.pixel_mm)
        except CtendoError as exc:
            sys.exit(f"eval_detect: {exc}")
    if not fams and not labelled:
        sys.exit("nothing to evaluate: give --families or --frames")
    import cv2

    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    sizes = ([f"{a.n} frames per family"] if fams else []) + [f"{name}: {len(fr)} frames" for name, (fr, _) in labelled.items()]
    print(f"one CPU core; {'; '.join(sizes)}; load average {os.getloadavg()[0]:.1f}")
    res = evaluate_detection(fams, a.methods.split(","), n=a.n, seed=a.seed, log=print, labelled=labelled)
    print(f"done in {time.perf_counter() - t0:.0f} s; paper (LISA): 1.16 s per frame")
    for m in a.methods.split(","):
        print(format_totals(m, totals(res, m)))
    for m in a.methods.split(","):
        for thr in (float(x) for x in a.thresholds.split(",") if x):
            _print_at(res, m, thr, f"confidence >= {thr:g}")
        for k in (int(x) for x in a.false_finds.split(",") if x):
            thr = threshold_for_false_finds(res, m, k)
            _print_at(res, m, thr, f"at most {k} false found (confidence >= {thr:.3f})")
    if a.json:
        os.makedirs(os.path.dirname(a.json) or ".", exist_ok=True)
        with open(a.json, "w") as fh:
            json.dump(_clean(res), fh, indent=1)
        print(a.json)


if __name__ == "__main__":
    main()
