"""Acceptance of issue #6 on held-out simulated sets: success, median error, false "found".

The held-out set is drawn from phantoms and frame seeds disjoint from training (``ctendo
train-tip`` uses anatomy seeds 100-105, synthetic heads 200-205, frame seed 100): anatomy seeds
300-305, synthetic heads 400-405, frame seed 7, with noise, blur, contrast, gamma and occluders
varied per frame and a fraction of frames without a scope.

    .venv/bin/python benchmarks/eval_detect.py --n 600 [--methods classic,learned,learned-profile]
    .venv/bin/python benchmarks/eval_detect.py --sets outside-dev --methods classic,learned

(``learned-profile``: the learned method without its tip refiner, ``learned-alone``: without
its classic fallback, for comparison.)

``--sets`` runs named sets of 600 frames (:data:`SETS`; a group name runs its members) and
adds the pooled figure over them with a 95 % interval from a bootstrap over phantoms (frames
of one phantom are not independent draws; over ``outside-dev`` the interval came out as wide
as the binomial one, the misses spread over 91 of 203 phantoms). One set's 500 frames resolve
a success rate near 99 % to about +-0.9 % only: the held-out set reads 99.6 % for both
methods, the 16 sets ``A``-``P`` 98.6 % for ``classic``. A set takes about 20 s to simulate; ``outside-dev`` (17 sets, 10 200
frames) ran in 8.5 minutes for ``classic,learned`` on one core of a 2-core VM.

What each set served for: the development sets (``dev``-``dev5``) tuned the detector; the
check sets ``A``-``D`` only confirmed changes chosen on them; ``E``-``H`` were first run once
on the final code of the classic second looks (2026-12-15); ``A``-``L`` then served to try
changes to the classic end cut and the vote of its looks (not kept: no gain on ``I``-``L``)
and to choose the learned method's classic fallback; ``M``-``P`` were first run on the final
code of that. Since then all sixteen have served to try changes to the classic detector (none
kept), so a change chosen on them needs new seeds to be judged. Frames without a scope, for
false finds (``--no-scope-fraction 1``): the ``dev`` seeds with ``--n 400 --seed 13``;
510-515 / 610-615 seed 14 (400 frames), 530-535 / 630-635 seed 16, 540-545 / 640-645 seed 17,
550-555 / 650-655 seed 18. ``--failures FILE`` lists
every miss and false find, ``--save-set FILE`` keeps the frames (one set), for diagnosis on
development sets.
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


#: Named sets: (first anatomy seed, first synthetic head seed, frame seed); six of each, 600
#: frames, 15 % without a scope. See the module docstring for what each served for.
SETS: dict[str, tuple[int, int, int]] = {
    "held-out": (300, 400, 7),
    "dev": (500, 600, 11), "dev2": (510, 610, 12), "dev3": (520, 620, 15), "dev4": (310, 410, 8),
    "dev5": (340, 440, 19),
    "A": (320, 420, 9), "B": (330, 430, 10), "C": (350, 450, 20), "D": (360, 460, 21),
    "E": (370, 470, 22), "F": (380, 480, 23), "G": (390, 490, 24), "H": (560, 660, 25),
    "I": (570, 670, 26), "J": (580, 680, 27), "K": (590, 690, 28), "L": (700, 800, 29),
    "M": (710, 810, 30), "N": (720, 820, 31), "O": (730, 830, 32), "P": (740, 840, 33),
}
GROUPS = {
    "development": ["dev", "dev2", "dev3", "dev4", "dev5"],
    "checks": list("ABCD"),
    "fresh": list("EFGHIJKLMNOP"),
    "outside-dev": ["held-out", *"ABCDEFGHIJKLMNOP"],
}


def set_names(spec: str) -> list[str]:
    """Set names of a comma list of names and group names (:data:`SETS`, :data:`GROUPS`)."""
    names: list[str] = []
    for tok in (t.strip() for t in spec.split(",") if t.strip()):
        members = GROUPS.get(tok, [tok])
        for m in members:
            if m not in SETS:
                raise SystemExit(f"unknown set {m!r}; choose from {', '.join([*SETS, *GROUPS])}")
            if m not in names:
                names.append(m)
    return names


def seeds_of(name: str) -> tuple[list[int], list[int], int]:
    """Anatomy seeds, synthetic head seeds and frame seed of a named set."""
    a0, s0, seed = SETS[name]
    return list(range(a0, a0 + 6)), list(range(s0, s0 + 6)), seed


def simulate_set(phantom_seeds: list[int], synthetic_seeds: list[int], n: int, seed: int,
                 no_scope_fraction: float) -> tuple[list, int]:
    """``n`` labelled frames (training.LabelledFrame) over the phantoms, and the pool's size."""
    from ctendo_cli.vision import training

    pool = training.simulator_pool(phantom_seeds, synthetic_seeds=synthetic_seeds)
    return list(training.simulated_frames(pool, n, seed, no_scope_fraction=no_scope_fraction)), len(pool)


def make_detector(method: str, learned_weights: str = ""):
    """The detector of a method name (``learned-profile``, ``learned-alone``: the learned
    method without its tip refiner, without its classic fallback)."""
    from ctendo_cli.vision import detect

    overrides = {"learned_weights": learned_weights} if learned_weights else {}
    if method == "learned-profile":
        overrides["learned_refiner"] = False
    if method == "learned-alone":
        overrides["learned_fallback"] = False
    cfg = detect.load_detect_config(overrides)
    return detect.TipDetector(method.removesuffix("-profile").removesuffix("-alone"), config=cfg)


def run_frames(det, frames: list) -> list[dict]:
    """Per frame: phantom, has_scope, found, uv, error_px (inf for a miss, None without a
    scope), along-axis error (px, found tips within 3 px), time_s, reason."""
    out = []
    for f in frames:
        d = det.detect(f.image)
        e = along = None
        if f.has_scope:
            e = float(np.linalg.norm(d.uv - f.tip_uv)) if d.found else float("inf")
            if d.found and e <= 3:
                along = float((d.uv - f.tip_uv) @ d.axis)
        out.append({"phantom": f.phantom, "has_scope": bool(f.has_scope), "found": bool(d.found),
                    "truth_uv": f.tip_uv, "uv": d.uv, "error_px": e, "along_px": along,
                    "time_s": d.time_s, "reason": d.reason})
    return out


def figures(rows: list[dict]) -> dict:
    """Acceptance figures of per-frame rows (:func:`run_frames`)."""
    errs_a = np.array([r["error_px"] for r in rows if r["has_scope"]] or [np.nan])
    along = [r["along_px"] for r in rows if r["along_px"] is not None]
    n_none = sum(not r["has_scope"] for r in rows)
    false_found = sum(r["found"] and not r["has_scope"] for r in rows)
    n_scope = sum(r["has_scope"] for r in rows)
    return {"frames_with_scope": n_scope, "success_rate": float(np.mean(errs_a <= 3.0)),
            "misses": int(np.sum(~(errs_a <= 3.0))) if n_scope else 0,
            "median_error_px": float(np.median(errs_a)),
            # a miss counts as an infinite error: p95 is None (a miss) when more than 5 % are missed
            "p95_error_px": _finite_or_none(np.percentile(errs_a, 95, method="higher")),
            "not_found_rate": float(np.mean(np.isinf(errs_a))),
            "frames_without_scope": n_none, "false_found": int(false_found),
            "false_found_rate": false_found / max(n_none, 1),
            "along_axis_bias_px": float(np.median(along)) if along else float("nan"),
            "median_time_ms": 1e3 * float(np.median([r["time_s"] for r in rows]))}


def phantom_interval(rows: list[dict], *, n_boot: int = 2000, seed: int = 0
                     ) -> tuple[float, float]:
    """95 % interval of the success rate by a bootstrap over phantoms (frames of one phantom
    are drawn together: their misses are not independent)."""
    by: dict[str, list[int]] = {}
    for r in rows:
        if r["has_scope"]:
            ok = by.setdefault(r["phantom"], [0, 0])
            ok[0] += r["error_px"] <= 3.0
            ok[1] += 1
    counts = np.array(list(by.values()), dtype=float)
    if len(counts) == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, len(counts), size=(n_boot, len(counts)))
    rates = counts[pick, 0].sum(axis=1) / counts[pick, 1].sum(axis=1)
    lo, hi = np.percentile(rates, [2.5, 97.5])
    return float(lo), float(hi)


def print_figures(label: str, r: dict) -> None:
    if not r["frames_with_scope"]:  # frames without a scope only: false found is the one figure
        print(f"{label:8s} false found {100 * r['false_found_rate']:.2f}% of {r['frames_without_scope']} "
              f"(<= 1%)  -> {'PASS' if r['false_found_rate'] <= 0.01 else 'FAIL'}")
        return
    ok = r["success_rate"] >= 0.99 and r["median_error_px"] <= 0.5 and r["false_found_rate"] <= 0.01
    print(f"{label:8s} success {100 * r['success_rate']:.1f}% (>= 99%)  median {r['median_error_px']:.3f} px "
          f"(<= 0.5)  p95 {_px(r['p95_error_px'])}  not found {100 * r['not_found_rate']:.1f}%  "
          f"false found {100 * r['false_found_rate']:.1f}% (<= 1%)  bias {r['along_axis_bias_px']:+.3f} px  "
          f"-> {'PASS' if ok else 'FAIL'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=600, help="frames per set")
    ap.add_argument("--methods", default="classic,learned")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--no-scope-fraction", type=float, default=0.15)
    ap.add_argument("--phantom-seeds", default="300,301,302,303,304,305")
    ap.add_argument("--synthetic-seeds", default="400,401,402,403,404,405")
    ap.add_argument("--sets", default=None, help="named sets instead of the seeds above (comma "
                    f"list; groups: {', '.join(GROUPS)}; names: {', '.join(SETS)}), 600 frames "
                    "each, and the pooled figure over them")
    ap.add_argument("--learned-weights", default="", help="weights for the learned method "
                    "(default: the shipped ones)")
    ap.add_argument("--json", default=None, help="write the figures here too")
    ap.add_argument("--failures", default=None, help="write every miss and false find here "
                    "(JSON: method, set, frame index, phantom, truth, detection, error, reason), "
                    "for diagnosis on development sets")
    ap.add_argument("--save-set", default=None, help="write the simulated set here (NPZ: images, "
                    "tips, has, phantom) to study its frames without simulating them again; one "
                    "set only")
    a = ap.parse_args()

    import cv2
    import torch

    cv2.setNumThreads(1)
    torch.set_num_threads(1)

    if a.sets:
        runs = [(name, *seeds_of(name)) for name in set_names(a.sets)]
        if a.save_set and len(runs) > 1:
            raise SystemExit("--save-set keeps one set: name one in --sets")
    else:
        held_out = (a.phantom_seeds, a.synthetic_seeds, a.seed) == (
            ap.get_default("phantom_seeds"), ap.get_default("synthetic_seeds"), ap.get_default("seed"))
        runs = [("held-out" if held_out else "custom",
                 [int(s) for s in a.phantom_seeds.split(",") if s],
                 [int(s) for s in a.synthetic_seeds.split(",") if s], a.seed)]
    n, no_scope = a.n, a.no_scope_fraction  # the named sets are these at their defaults
    methods = a.methods.split(",")
    detectors = {m: make_detector(m, a.learned_weights) for m in methods}
    rows: dict[str, list[dict]] = {m: [] for m in methods}
    results: dict = {}
    failures = []
    for name, ph, syn, seed in runs:
        t0 = time.perf_counter()
        frames, n_pool = simulate_set(ph, syn, n, seed, no_scope)
        print(f"{name} set: {len(frames)} frames over {n_pool} phantoms "
              f"({sum(f.has_scope for f in frames)} with a scope), simulated in {time.perf_counter() - t0:.0f} s")
        if a.save_set:
            np.savez_compressed(a.save_set, images=np.stack([f.image for f in frames]),
                                tips=np.stack([f.tip_uv for f in frames]),
                                has=np.array([f.has_scope for f in frames]),
                                phantom=np.array([f.phantom for f in frames]))
        for method in methods:
            set_rows = run_frames(detectors[method], frames)
            rows[method] += set_rows
            r = figures(set_rows)
            results.setdefault(name, {})[method] = r
            print_figures(method, r)
            for k, row in enumerate(set_rows):
                e = row["error_px"]
                if (e is not None and not e <= 3) or (e is None and row["found"]):
                    failures.append({"method": method, "set": name, "frame": k, "phantom": row["phantom"],
                                     "truth_uv": _finite_or_none_list(row["truth_uv"]),
                                     "found": row["found"], "uv": _finite_or_none_list(row["uv"]),
                                     "error_px": None if e is None else _finite_or_none(e),
                                     "reason": row["reason"] or ("false found" if not row["has_scope"] else "")})
        del frames
    if len(runs) > 1:
        print(f"pooled over {len(runs)} sets ({', '.join(r[0] for r in runs)}), 95 % interval of the "
              "success rate by a bootstrap over phantoms:")
        for method in methods:
            r = figures(rows[method])
            r["success_interval"] = phantom_interval(rows[method])
            results.setdefault("pooled", {})[method] = r
            lo, hi = r["success_interval"]
            print_figures(method, r)
            print(f"{'':8s} {r['misses']} misses of {r['frames_with_scope']} frames with a scope "
                  f"(95 % interval {100 * lo:.2f}-{100 * hi:.2f} %), {r['false_found']} false finds of "
                  f"{r['frames_without_scope']} without")
    if len(runs) == 1:
        results = results[runs[0][0]]  # the single-set layout of earlier versions
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(results, fh, indent=2)
    if a.failures:
        with open(a.failures, "w") as fh:
            json.dump(failures, fh, indent=1)
        print(f"{len(failures)} misses and false finds: {a.failures}")


if __name__ == "__main__":
    main()
