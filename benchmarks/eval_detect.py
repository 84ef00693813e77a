"""Acceptance of issue #6 on a held-out simulated set: success, median error, false "found".

The set is drawn from phantoms and frame seeds disjoint from training (``ctendo train-tip``
uses anatomy seeds 100-105, synthetic heads 200-205, frame seed 100): anatomy seeds 300-305,
synthetic heads 400-405, frame seed 7, with noise, blur, contrast, gamma and occluders varied
per frame and a fraction of frames without a scope.

    .venv/bin/python benchmarks/eval_detect.py --n 600 [--methods classic,learned,learned-profile]

(``learned-profile``: the learned method without its tip refiner, ``learned-alone``: without
its classic fallback, for comparison.)

The development set the detector was tuned on (never the held-out one) is the same script with
``--phantom-seeds 500,501,502,503,504,505 --synthetic-seeds 600,601,602,603,604,605 --seed 11``;
many frames without a scope: ``--no-scope-fraction 1 --n 400 --seed 13`` over those seeds.
More development sets (600 frames each): phantoms 510-515 / heads 610-615 seed 12 ("dev2"),
520-525 / 620-625 seed 15 ("dev3"), 310-315 / 410-415 seed 8 ("dev4"), 340-345 / 440-445
seed 19 ("dev5"); without a scope (``--no-scope-fraction 1``): 510-515 /
610-615 seed 14 (400 frames), 530-535 / 630-635 seed 16, 540-545 / 640-645 seed 17, 550-555 /
650-655 seed 18. ``--failures FILE`` lists every miss and false find, ``--save-set FILE`` keeps
the frames, for diagnosis (on development sets). Sets kept out of all tuning, as checks
beside the held-out one (they only confirm a change chosen on the development sets): 320-325 /
420-425 seed 9, 330-335 / 430-435 seed 10, 350-355 / 450-455 seed 20, 360-365 / 460-465
seed 21. Fresh sets, first run once on the final code of the second looks (2026-12-15):
370-375 / 470-475 seed 22, 380-385 / 480-485 seed 23, 390-395 / 490-495 seed 24, 560-565 /
660-665 seed 25. These eight then served, with 570-575 / 670-675 seed 26, 580-585 / 680-685
seed 27, 590-595 / 690-695 seed 28 and 700-705 / 800-805 seed 29, to try changes to the
classic end cut and the vote of its looks (not kept: no gain on the last four) and to choose
the learned method's classic fallback; the four sets first run on the final code of that:
710-715 / 810-815 seed 30, 720-725 / 820-825 seed 31, 730-735 / 830-835 seed 32, 740-745 /
840-845 seed 33. Any of them: ``--n 600 --phantom-seeds A,...,F --synthetic-seeds G,...,L
--seed S``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _finite_or_none_list(v) -> list:
    return [_finite_or_none(float(x)) for x in np.asarray(v, dtype=float)]


def _px(x: float | None) -> str:
    return "miss" if x is None else f"{x:.2f} px"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=600, help="frames in the held-out set")
    ap.add_argument("--methods", default="classic,learned")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--no-scope-fraction", type=float, default=0.15)
    ap.add_argument("--phantom-seeds", default="300,301,302,303,304,305")
    ap.add_argument("--synthetic-seeds", default="400,401,402,403,404,405")
    ap.add_argument("--learned-weights", default="", help="weights for the learned method "
                    "(default: the shipped ones)")
    ap.add_argument("--json", default=None, help="write the figures here too")
    ap.add_argument("--failures", default=None, help="write every miss and false find here "
                    "(JSON: method, frame index, phantom, truth, detection, error, reason), for "
                    "diagnosis on development sets")
    ap.add_argument("--save-set", default=None, help="write the simulated set here (NPZ: images, "
                    "tips, has, phantom) to study its frames without simulating them again")
    a = ap.parse_args()

    import cv2
    import torch

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    from ctendo_cli.vision import detect, training

    t0 = time.perf_counter()
    pool = training.simulator_pool([int(s) for s in a.phantom_seeds.split(",") if s],
                                   synthetic_seeds=[int(s) for s in a.synthetic_seeds.split(",") if s])
    frames = list(training.simulated_frames(pool, a.n, a.seed, no_scope_fraction=a.no_scope_fraction))
    held_out = (a.phantom_seeds, a.synthetic_seeds, a.seed) == (
        ap.get_default("phantom_seeds"), ap.get_default("synthetic_seeds"), ap.get_default("seed"))
    print(f"{'held-out' if held_out else 'custom'} set: {len(frames)} frames over {len(pool)} phantoms "
          f"({sum(f.has_scope for f in frames)} with a scope), simulated in {time.perf_counter() - t0:.0f} s")
    if a.save_set:
        np.savez_compressed(a.save_set, images=np.stack([f.image for f in frames]),
                            tips=np.stack([f.tip_uv for f in frames]),
                            has=np.array([f.has_scope for f in frames]),
                            phantom=np.array([f.phantom for f in frames]))
    results = {}
    failures = []
    for method in a.methods.split(","):
        overrides = {"learned_weights": a.learned_weights} if a.learned_weights else {}
        if method == "learned-profile":  # the learned method without its tip refiner
            overrides["learned_refiner"] = False
        if method == "learned-alone":  # the learned method without its classic fallback
            overrides["learned_fallback"] = False
        cfg = detect.load_detect_config(overrides)
        det = detect.TipDetector(method.removesuffix("-profile").removesuffix("-alone"), config=cfg)
        errs, along, false_found, times = [], [], 0, []
        for k, f in enumerate(frames):
            d = det.detect(f.image)
            times.append(d.time_s)
            e = None
            if f.has_scope:
                e = float(np.linalg.norm(d.uv - f.tip_uv)) if d.found else float("inf")
                errs.append(e)
                if d.found and e <= 3:
                    along.append(float((d.uv - f.tip_uv) @ d.axis))
            elif d.found:
                false_found += 1
            if (e is not None and not e <= 3) or (e is None and d.found):
                failures.append({"method": method, "frame": k, "phantom": f.phantom,
                                 "truth_uv": _finite_or_none_list(f.tip_uv),
                                 "found": bool(d.found), "uv": _finite_or_none_list(d.uv),
                                 "error_px": None if e is None else _finite_or_none(e),
                                 "reason": d.reason or ("false found" if not f.has_scope else "")})
        errs_a = np.array(errs) if errs else np.array([np.nan])  # a set without a scope
        n_none = sum(not f.has_scope for f in frames)
        r = {"frames_with_scope": len(errs), "success_rate": float(np.mean(errs_a <= 3.0)),
             "median_error_px": float(np.median(errs_a)),
             # a miss counts as an infinite error: p95 is None (a miss) when more than 5 % are missed
             "p95_error_px": _finite_or_none(np.percentile(errs_a, 95, method="higher")),
             "not_found_rate": float(np.mean(np.isinf(errs_a))),
             "frames_without_scope": n_none,
             "false_found_rate": false_found / max(n_none, 1),
             "along_axis_bias_px": float(np.median(along)) if along else float("nan"),
             "median_time_ms": 1e3 * float(np.median(times))}
        results[method] = r
        if not errs:  # frames without a scope only: false found is the one figure
            print(f"{method:8s} false found {100 * r['false_found_rate']:.2f}% of {n_none} (<= 1%)  "
                  f"-> {'PASS' if r['false_found_rate'] <= 0.01 else 'FAIL'}")
            continue
        ok = r["success_rate"] >= 0.99 and r["median_error_px"] <= 0.5 and r["false_found_rate"] <= 0.01
        print(f"{method:8s} success {100 * r['success_rate']:.1f}% (>= 99%)  median {r['median_error_px']:.3f} px "
              f"(<= 0.5)  p95 {_px(r['p95_error_px'])}  not found {100 * r['not_found_rate']:.1f}%  "
              f"false found {100 * r['false_found_rate']:.1f}% (<= 1%)  bias {r['along_axis_bias_px']:+.3f} px  "
              f"-> {'PASS' if ok else 'FAIL'}")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(results, fh, indent=2)
    if a.failures:
        with open(a.failures, "w") as fh:
            json.dump(failures, fh, indent=1)
        print(f"{len(failures)} misses and false finds: {a.failures}")


if __name__ == "__main__":
    main()
