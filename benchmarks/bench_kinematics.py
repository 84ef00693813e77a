"""Benchmark of the 11-DOF kinematics (issue #4): FK + Jacobians of the tip and 20 body points.

One call = ``tip_position_jacobian(q)`` + ``body_points_jacobians(q, s)`` for 20 arc lengths,
at a new ``q`` each time (no cache hit), with the paper's compensation inside. Printed beside
pinocchio's own ``forwardKinematics`` of the bare 7-DOF arm (the floor of any Python call
into pinocchio) and ``computeJointJacobians`` of the combined model, in the same run.
Times are the minimum over repeats of the mean per call (robust to other load on the
machine). Target: <= 50 us per call.

Also the 20-seed recovery of the compensation terms (acceptance of issue #4) unless --quick.

Run:  .venv/bin/python benchmarks/bench_kinematics.py [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
import timeit

import numpy as np


def _per_call_us(fn, *, number: int, repeat: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def bench_speed(number: int, repeat: int) -> dict:
    import pinocchio as pin

    from ctendo_cli.kinematics.system import Compensation, load_system

    system = load_system(compensation=Compensation.paper())
    rng = np.random.default_rng(0)
    qs = rng.uniform(system.q_min, system.q_max, size=(number, 11)) * 0.8
    s20 = np.linspace(1.0, system.scope_length_mm - 1.0, 20)
    it = {"i": 0}

    def full() -> None:
        q = qs[it["i"] % number]
        it["i"] += 1
        system._state = None  # never reuse the cache between calls
        system.tip_position_jacobian(q)
        system.body_points_jacobians(q, s20)

    arm = system.arm
    qa = qs[:, :7].copy()

    def bare() -> None:
        pin.forwardKinematics(arm.model, arm.data, qa[it["i"] % number])
        it["i"] += 1

    m = system._pin
    qm = qs @ m.q_map.T + m.q_offset

    def combined_jac() -> None:
        pin.computeJointJacobians(m.model, m.data, qm[it["i"] % number])
        it["i"] += 1

    return {
        "fk_tip_20_body_jacobians_us": _per_call_us(full, number=number, repeat=repeat),
        "pinocchio_bare_arm_fk_us": _per_call_us(bare, number=number, repeat=repeat),
        "pinocchio_combined_joint_jacobians_us": _per_call_us(combined_jac, number=number,
                                                              repeat=repeat),
        "model_nv": int(m.model.nv),
    }


def bench_recovery(n_seeds: int) -> dict:
    from ctendo_cli.calibration.config import load_calibrate_config
    from ctendo_cli.calibration.kinematic import (identify_compensation, noise_floor,
                                                  validate_calib_data)
    from ctendo_cli.kinematics.system import Compensation, load_system
    from ctendo_cli.phantom.calib_sim import simulate_calib_data
    from ctendo_cli.phantom.setup import default_setup

    cfg = load_calibrate_config()
    system, setup, truth = load_system(), default_setup(), Compensation.paper()
    errs, rows = [], []
    for seed in range(n_seeds):
        arrays, meta = simulate_calib_data(system, setup.base_from_camera, setup.q_measure[:7],
                                           config=cfg.simulate, seed=seed)
        data = validate_calib_data("sim", arrays, meta)
        r = identify_compensation(data, system.geometry, config=cfg)
        errs.append(np.r_[r.compensation.theta_rz - truth.theta_rz, r.compensation.k_c - truth.k_c])
        fl = noise_floor(data, system.geometry, truth)
        rows.append((r.rmse_tip_before_mm, r.rmse_tip_after_mm, fl["rmse_tip_mm"],
                     r.rmse_wrist_before_mm, r.rmse_wrist_after_mm, fl["rmse_wrist_mm"],
                     r.condition_number))
    e = np.abs(np.array(errs)).max(axis=0)
    rows = np.array(rows)
    return {"max_abs_err": e, "mean_rows": rows.mean(axis=0), "n_poses": len(arrays["q_cmd"])}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="speed only, fewer repeats")
    args = ap.parse_args(argv)
    number, repeat = (500, 5) if args.quick else (2000, 15)
    sp = bench_speed(number, repeat)
    full, bare = sp["fk_tip_20_body_jacobians_us"], sp["pinocchio_bare_arm_fk_us"]
    print("kinematics speed (min over repeats, per call)")
    print(f"  FK + tip J + 20 body-point J (11 DOF) : {full:8.2f} us   target <= 50 us "
          f"-> {'OK' if full <= 50 else 'OVER'}")
    print(f"  pinocchio forwardKinematics, bare arm : {bare:8.2f} us   ratio {full / bare:6.1f} x")
    print(f"  pinocchio computeJointJacobians, combined model (nv={sp['model_nv']}) : "
          f"{sp['pinocchio_combined_joint_jacobians_us']:.2f} us")
    if not args.quick:
        t0 = time.perf_counter()
        rec = bench_recovery(20)
        e = rec["max_abs_err"]
        m = rec["mean_rows"]
        print(f"compensation recovery, 20 seeds, 0.1 mm noise, {rec['n_poses']} poses each "
              f"({time.perf_counter() - t0:.1f} s)")
        print(f"  max |theta_rz err| = {e[0]:.5f} rad (target 0.002)")
        print("  max |K_c err|      = " + ", ".join(f"{v:.4f}" for v in e[1:]) + " (target 0.01)")
        print(f"  mean RMSE tip   before {m[0]:.3f}  after {m[1]:.3f}  with true terms {m[2]:.3f} mm")
        print(f"  mean RMSE wrist before {m[3]:.3f}  after {m[4]:.3f}  with true terms {m[5]:.3f} mm")
        print(f"  mean condition number (scaled Jacobian) {m[6]:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
