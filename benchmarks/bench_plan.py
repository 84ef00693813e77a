"""Benchmark of `ctendo plan`: success, time to first solution and optimality per planner.

For every phantom seed the cavity is the true air cavity of the seeded phantom
(``ctendo_cli.phantom.anatomy``, label 1) with its signed distance field; the optimum is the
shortest valid path on the same plane by grid search (:mod:`ctendo_cli.planning.reference`,
Dijkstra at 0.1 mm with 32 directions, then string pulling), under the same constraints
(clearance >= d_o + scope radius, via the ostium disc). Per planner and seed:

* time to first solution: both OMPL queries (nostril->ostium, ostium->target) stopped at
  their first exact solution, on a prepared clearance image;
* the full ``plan_path`` with the time budget (image, planning, post-processing, 3-D
  check), its length / optimal length and its wall time;
* an independent dense check of every waypoint and segment on the 3-D field (0.01 mm).

Targets (issue #3): first solution <= 20 ms median; the default planner within 1.03 x
optimal in <= 0.5 s; 100 % success over phantom seeds 0-9 x 20 planner seeds.

Run:  .venv/bin/python benchmarks/bench_plan.py            (10 phantoms x 20 seeds, ~10 min)
      .venv/bin/python benchmarks/bench_plan.py --quick    (3 phantoms x 5 seeds)
      halves in parallel: --first-phantom 0 --phantom-seeds 5 --json a.json (and 5 / b.json),
      then --merge a.json b.json
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np


def phantom_cavity(seed: int, spacing_mm: float):
    from ctendo_cli.phantom.anatomy import CAVITY, build_anatomy
    from ctendo_cli.segmentation.distance import signed_distance_mm
    from ctendo_cli.segmentation.sdf import SignedDistanceField

    a = build_anatomy(seed, spacing_mm=spacing_mm)
    sdf = SignedDistanceField(signed_distance_mm(a.labels == CAVITY, a.spacing_mm), a.ijk_to_lps)
    return sdf, {k: np.asarray(v, float) for k, v in a.landmarks_lps.items()}


def dense_min_clearance(sdf, pts_lps: np.ndarray, step_mm: float = 0.01) -> float:
    segs = []
    for a, b in zip(pts_lps[:-1], pts_lps[1:]):
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / step_mm)) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        segs.append(a + t * (b - a))
    return float(sdf.distance(np.vstack(segs)).min())


def first_solution_times(sdf, lm, cfg, required, planner, seeds):
    """Per seed: (seconds to the first solution of both queries, raw length) or NaN."""
    from ctendo_cli.planning.ompl_plan import PlaneSpace, seed_ompl
    from ctendo_cli.planning.plane import lps_to_plane, make_plane_frame, sample_plane_clearance
    from ctendo_cli.planning.validity import PlaneValidity

    T = make_plane_frame(lm, min_separation_mm=cfg.min_separation_mm,
                         min_offset_mm=cfg.min_offset_mm)
    xy = {k: lps_to_plane(T, v)[0] for k, v in lm.items()}
    image = sample_plane_clearance(sdf, T, np.array(list(xy.values())),
                                   spacing_mm=cfg.image_spacing_mm,
                                   keep_above_mm=required + cfg.margin_mm)
    validity = PlaneValidity(image, required, margin_mm=cfg.margin_mm)
    out = []
    for s in seeds:
        seed_ompl(s)
        space = PlaneSpace(validity)
        total, length = 0.0, 0.0
        for a, b in (("nostril", "ostium"), ("ostium", "target")):
            r = space.solve(xy[a], xy[b], planner=planner, time_budget_s=cfg.time_budget_s,
                            max_iterations=cfg.max_iterations, range_mm=cfg.range_mm,
                            goal_bias=cfg.goal_bias, stop_at_first=True)
            if not r.solved:
                total = float("nan")
                break
            total += r.time_s
            length += r.length_mm
        out.append((total, length))
    return out


def configured(**overrides):
    """The plan config as `ctendo plan` resolves it (configs/plan.toml), with overrides."""
    from ctendo_cli.config import load_section
    from ctendo_cli.planning.planner import PlanConfig

    return load_section("plan", PlanConfig, overrides)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--phantom-seeds", type=int, default=10)
    ap.add_argument("--first-phantom", type=int, default=0)
    ap.add_argument("--json", help="also write the raw figures here (for --merge)")
    ap.add_argument("--merge", nargs="+", help="print the table of several --json files")
    ap.add_argument("--planner-seeds", type=int, default=20)
    ap.add_argument("--budget", type=float, default=0.5, help="plan_path time budget, s")
    ap.add_argument("--planners", default="rrt,rrtconnect,rrtstar,informedrrtstar,bitstar")
    ap.add_argument("--spacing", type=float, default=0.6, help="phantom voxel size, mm")
    ap.add_argument("--quick", action="store_true", help="3 phantoms x 5 seeds")
    args = ap.parse_args()
    if args.quick:
        args.phantom_seeds, args.planner_seeds = 3, 5

    if args.merge:
        import json

        parts = [json.load(open(f)) for f in args.merge]
        stats = parts[0]["stats"]
        for part in parts[1:]:
            for planner, st in part["stats"].items():
                for k, v in st.items():
                    stats[planner][k] = stats[planner][k] + v
        report(stats, parts[0]["budget"])
        return 0
    from ctendo_cli.errors import CtendoError
    from ctendo_cli.kinematics.endoscope_config import load_endoscope_config
    from ctendo_cli.planning.planner import plan_path
    from ctendo_cli.planning.reference import reference_path

    endo = load_endoscope_config()
    d_o, radius = endo.d_o_mm, endo.scope_radius_mm
    required = d_o + radius
    planners = args.planners.split(",")
    seeds = list(range(args.planner_seeds))
    stats = {p: {"first_s": [], "first_ratio": [], "ratio": [], "total_s": [], "ok": 0, "n": 0,
                 "fails": [], "min_clear": []} for p in planners}
    print(f"bench_plan: {args.phantom_seeds} phantoms x {len(seeds)} seeds, budget "
          f"{args.budget} s, required clearance {required:.2f} mm, {os.cpu_count()} CPUs, "
          f"load {os.getloadavg()[0]:.1f}", flush=True)
    for ps in range(args.first_phantom, args.first_phantom + args.phantom_seeds):
        t0 = time.perf_counter()
        sdf, lm = phantom_cavity(ps, args.spacing)
        ref = reference_path(sdf, lm, required_mm=required, spacing_mm=0.1,
                             ostium_tolerance_mm=configured().ostium_tolerance_mm)
        print(f"phantom {ps}: optimum {ref.length_mm:.2f} mm (grid {ref.grid_length_mm:.2f}), "
              f"prepared in {time.perf_counter() - t0:.1f} s", flush=True)
        for planner in planners:
            cfg = configured(planner=planner, time_budget_s=args.budget)
            st = stats[planner]
            for (t_first, l_first) in first_solution_times(sdf, lm, cfg, required, planner, seeds):
                st["first_s"].append(t_first)
                st["first_ratio"].append(l_first / ref.length_mm)
            for s in seeds:
                st["n"] += 1
                try:
                    p = plan_path(sdf, lm, config=cfg, d_o_mm=d_o, scope_radius_mm=radius,
                                  max_curvature_per_mm=endo.max_curvature_per_mm, seed=s)
                except CtendoError as exc:
                    st["fails"].append(f"phantom {ps} seed {s}: {exc}")
                    continue
                c = dense_min_clearance(sdf, p.waypoints_lps)
                st["min_clear"].append(c)
                if c < required - 1e-9:
                    st["fails"].append(f"phantom {ps} seed {s}: dense clearance {c:.3f} mm")
                    continue
                st["ok"] += 1
                st["ratio"].append(p.length_mm / ref.length_mm)
                st["total_s"].append(p.time_s)

    if args.json:
        import json

        with open(args.json, "w") as fh:
            json.dump({"stats": stats, "budget": args.budget}, fh)
    report(stats, args.budget)
    return 0


def report(stats: dict, budget: float) -> None:
    planners = list(stats)
    default = configured().planner
    print()
    print(f"{'planner':16s} {'success':>9s} {'first ms':>9s} {'p90 ms':>8s} {'1st len/opt':>11s} "
          f"{'len/opt':>8s} {'max':>7s} {'total ms':>9s} {'max ms':>7s} {'min clr':>8s}")
    for planner in planners:
        st = stats[planner]
        f = np.array(st["first_s"]) * 1e3
        r = np.array(st["ratio"]) if st["ratio"] else np.array([np.nan])
        t = np.array(st["total_s"]) * 1e3 if st["total_s"] else np.array([np.nan])
        mark = " (default)" if planner == default else ""
        print(f"{planner + mark:16s} {st['ok']:>4d}/{st['n']:<4d} {np.nanmedian(f):9.2f} "
              f"{np.nanpercentile(f, 90):8.2f} {np.nanmedian(st['first_ratio']):11.3f} "
              f"{np.median(r):8.4f} {np.max(r):7.4f} {np.median(t):9.1f} {np.max(t):7.1f} "
              f"{min(st['min_clear'], default=np.nan):8.3f}")
        for msg in st["fails"][:5]:
            print(f"    failed: {msg}")
    st = stats[default]
    r, t = np.array(st["ratio"]), np.array(st["total_s"])
    f = np.array(st["first_s"])
    print()
    print(f"targets: first solution <= 20 ms median ({default}: {np.nanmedian(f) * 1e3:.2f} ms); "
          f"default within 1.03 x optimal in <= {budget} s: median {np.median(r):.4f}, "
          f"max {np.max(r):.4f}, {np.mean((r <= 1.03) & (t <= 0.5)) * 100:.0f} % of runs "
          f"<= 1.03 and <= 0.5 s; success {st['ok']}/{st['n']}")


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    os._exit(code)  # skip nanobind's leak report at interpreter teardown (OMPL bindings)
