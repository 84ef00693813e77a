"""Benchmark of `ctendo register` (issue #5): accuracy of the systems registration vs prediction.

On the default bench (configs/setup.toml, kinematics at q_measure, marker layouts of
configs/register.toml), with a target in the maxillary sinus and a nostril -> target path on
gamma_p (phantom frame):

* noise-free recovery error of every transform (target <= 1e-9 mm / rad);
* FLE 0.25 mm, N Monte-Carlo draws: RMS and mean TRE of base_from_phantom and
  phantom_from_carm at the target and along the path against the prediction (FWM / first-order
  covariance for RMS, E|x| of the predicted Gaussian for the mean; target within 10 %), FRE per
  body against sqrt(1 - 2/N) FLE, the pooled FLE estimate, false rejections;
* one marker per body displaced by 5 mm in a random direction: detection rate (target >= 99 %),
  TRE against the same markers without the bad one, against all-good markers and without
  rejection; and the 4-marker base target, where a single outlier can be ambiguous;
* wall time per full registration (all bodies, leave-one-out).

Run:  .venv/bin/python benchmarks/bench_register.py [--draws 1000] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fle-mm", type=float, default=0.25)
    args = ap.parse_args()

    from ctendo_cli.io.artifacts import to_jsonable
    from ctendo_cli.phantom.marker_sim import simulate_default_bench
    from ctendo_cli.phantom.setup import default_setup
    from ctendo_cli.registration.bench import register_bench
    from ctendo_cli.registration.config import MarkerSimConfig, RegisterConfig
    from ctendo_cli.registration.markers import parse_markers
    from ctendo_cli.registration.montecarlo import monte_carlo, without_markers
    from ctendo_cli.registration.tre import expected_fre_rms_mm

    fle = args.fle_mm
    setup = default_setup()
    payload, base_from_endo = simulate_default_bench(
        config=MarkerSimConfig(fle_mm=0.0, fle_static_mm=0.0, frames=1), seed=0)
    truth = parse_markers({"schema": "ctendo.markers/1", **to_jsonable(payload)}, "bench")
    target = np.array([48.0, 22.0, 0.0])
    path = np.column_stack([np.linspace(0, 48, 25), 22 * np.linspace(0, 1, 25) ** 2, np.zeros(25)])
    pts = np.vstack([target, path])

    print("== noise-free recovery (FLE 0)")
    reg0 = register_bench(truth, base_from_endo, config=RegisterConfig())
    worst_rot = max(e["rotation_rad"] for e in reg0.truth_error.values())
    worst_tr = max(e["translation_mm"] for e in reg0.truth_error.values())
    for name, e in reg0.truth_error.items():
        print(f"  {name:18s} rot {e['rotation_rad']:.2e} rad  trans {e['translation_mm']:.2e} mm")
    print(f"  worst: {worst_rot:.2e} rad, {worst_tr:.2e} mm   (target <= 1e-9)  "
          f"{'PASS' if max(worst_rot, worst_tr) <= 1e-9 else 'FAIL'}")

    cfg = RegisterConfig(fle_mm=fle)
    pred = register_bench(truth, base_from_endo, config=cfg, targets_phantom={"target": target},
                          path_phantom=path)

    def mc(markers=truth, outliers=None, config=cfg, seed=args.seed):
        return monte_carlo(markers, base_from_endo, base_from_phantom=setup.base_from_phantom,
                           phantom_from_carm=setup.phantom_from_carm, points_phantom=pts,
                           config=config, fle_mm=fle, n_draws=args.draws, seed=seed,
                           outliers=outliers)

    t0 = time.perf_counter()
    clean = mc()
    dt = (time.perf_counter() - t0) / args.draws
    print(f"\n== Monte-Carlo, FLE {fle} mm (RMS 3-D per frame), {args.draws} draws, 1 frame")
    print(f"  {'':34s} {'MC':>8s} {'predicted':>10s} {'ratio':>7s}")
    rows = []
    for chain, err in (("base_from_phantom", clean.tre_base_from_phantom_mm),
                       ("phantom_from_carm", clean.tre_phantom_from_carm_mm)):
        p = pred.tre[chain]
        rows += [(f"{chain} target RMS", np.sqrt(np.mean(err[:, 0] ** 2)),
                  p["targets"]["target"]["rms_mm"]),
                 (f"{chain} target mean", np.mean(err[:, 0]), p["targets"]["target"]["mean_mm"]),
                 (f"{chain} path max RMS", np.sqrt(np.mean(err[:, 1:] ** 2, axis=0)).max(),
                  p["path"]["max_rms_mm"])]
    for name, body in truth.bodies.items():
        rows.append((f"FRE RMS {name} (N={len(body.ids)})",
                     np.sqrt(np.mean(clean.fre_rms_mm[name] ** 2)),
                     expected_fre_rms_mm(len(body.ids), fle)))
    rows.append(("FLE estimate (RMS over draws)", np.sqrt(np.mean(clean.fle_estimate_mm ** 2)), fle))
    for name, got, want in rows:
        ok = abs(got / want - 1) < 0.10
        print(f"  {name:34s} {got:8.4f} {want:10.4f} {got / want:7.3f}  {'PASS' if ok else 'FAIL'}")
    false_drops = sum(len(r) for rr in clean.rejected.values() for r in rr)
    print(f"  false rejections: {false_drops} in {args.draws} draws x {len(truth.bodies)} bodies")
    print(f"  time per registration (4 bodies, leave-one-out): {1e3 * dt:.2f} ms")

    outliers = {("endo", "E2"): 5.0, ("phantom", "P3"): 5.0, ("carm", "C4"): 5.0}
    bad = mc(outliers=outliers, seed=args.seed + 1)
    ideal = mc(markers=without_markers(truth, set(outliers)), seed=args.seed + 1)
    spoilt = mc(outliers=outliers, config=RegisterConfig(fle_mm=fle, reject_outliers=False),
                seed=args.seed + 1)
    print("\n== one marker per body displaced by 5 mm (random direction each draw)")
    for (f, mid) in outliers:
        rate = np.mean([r == [mid] for r in bad.rejected[f]])
        print(f"  {f}:{mid} dropped (and only it) in {100 * rate:.1f} % of draws  "
              f"(target >= 99 %)  {'PASS' if rate >= 0.99 else 'FAIL'}")

    def rms(e):
        return float(np.sqrt(np.mean(e[:, 0] ** 2)))

    r_bad, r_ideal, r_clean = (rms(x.tre_base_from_phantom_mm) for x in (bad, ideal, clean))
    r_spoilt = rms(spoilt.tre_base_from_phantom_mm)
    print(f"  TRE base_from_phantom at target, RMS: with outliers + rejection {r_bad:.4f} mm; "
          f"same markers without the bad ones {r_ideal:.4f} mm (ratio {r_bad / r_ideal:.3f}); "
          f"all markers good {r_clean:.4f} mm (ratio {r_bad / r_clean:.3f}); "
          f"no rejection {r_spoilt:.4f} mm (ratio {r_spoilt / r_clean:.2f})")

    four = mc(outliers={("base", "B2"): 5.0}, seed=args.seed + 2)
    rate = np.mean([r == ["B2"] for r in four.rejected["base"]])
    wrong = np.mean([bool(r) and r != ["B2"] for r in four.rejected["base"]])
    print(f"  4-marker base target, B2 displaced 5 mm: dropped {100 * rate:.1f} %, "
          f"wrong marker dropped {100 * wrong:.1f} % (a single outlier among 4 can be ambiguous)")


if __name__ == "__main__":
    main()
