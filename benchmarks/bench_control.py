"""Time of one control tick without imaging, per QP solver (issue #7).

A tick = kinematics (tip + body-point Jacobians of the 11-DOF model), the dense clearance
screen and the 20 distance constraints (velocity dampers) on the cavity SDF, the soft
follow-the-leader and body-motion terms, and the QP solve. States come from one closed-loop
run in a synthetic corridor (kinematic feedback, so dampers become active at the bend);
every solver then replays the same states. The Rizon 4 real-time interface runs at 1 kHz:
the target (issue #21) is a tick p99 <= 0.5 ms (best of 3) and <= 1 ms (raw) for the default
solver; the QP's share and the rest (kinematics, clearance screen, assembly) are shown apart.

Each solver replays the states three times with a fresh controller; the table gives each
state's best of the three (the computation itself: on a shared virtual machine the host's
interruptions add up to several hundred microseconds to single ticks) and, beside it, the
raw figures of one replay.

Also timed: clarabel through ``qpsolvers.solve_qp`` (dense matrices converted on every
call) beside clarabel called directly with a fixed sparsity pattern and ``update``.

Run: ``.venv/bin/python benchmarks/bench_control.py [--ticks N]``
"""

from __future__ import annotations

import argparse
import gc
import time

import numpy as np


def _setup(solver: str):
    from ctendo_cli import frames
    from ctendo_cli.control.config import load_control_config
    from ctendo_cli.control.controller import Entry, QpController
    from ctendo_cli.segmentation.sdf import SdfInBase
    from ctendo_cli.control.corridor import corridor_path, corridor_sdf, default_ct_from_phantom
    from ctendo_cli.control.tracking import start_pose
    from ctendo_cli.kinematics.system import Compensation, load_system, solve_ik
    from ctendo_cli.phantom.setup import default_setup

    cfg = load_control_config({"qp": {"solver": solver, "n_body_points": 20}})
    setup = default_setup()
    ctp = default_ct_from_phantom()
    wp = corridor_path()
    sdf = corridor_sdf(wp, ctp, tube_mm=3.0)
    bfp = setup.base_from_phantom
    path = frames.apply(bfp, np.column_stack([wp, np.zeros(len(wp))]))
    model = load_system(compensation=Compensation.paper())
    p0, t0 = start_pose(path, cfg.tracking.start_offset_mm)
    q0 = solve_ik(model, p0, t0, setup.q_measure, endo_q=np.zeros(4))
    span = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))) + 30.0
    ctrl = QpController(model, SdfInBase(sdf, ctp @ frames.invert(bfp)), Entry(path[0], t0),
                        config=cfg.qp, d_o_mm=0.5, s_from_tip_mm=np.linspace(0, span, 20),
                        path_base=path)
    return cfg, model, ctrl, path, q0


def record_states(n_ticks: int):
    """(q, x_dot) pairs of a closed-loop run (daqp, ideal plant)."""
    from ctendo_cli.control.tracking import WaypointTracker
    from ctendo_cli.control.controller import speed_polytope

    cfg, model, ctrl, path, q0 = _setup("daqp")
    trk = WaypointTracker(path, config=cfg.tracking, v_max_mm_s=cfg.qp.v_max_mm_s / speed_polytope()[1])
    q = q0.copy()
    states = []
    for k in range(n_ticks):
        p = model.tip_position_jacobian(q)[0]
        v = trk.update(p, k * ctrl.dt_s)
        states.append((q.copy(), v.copy()))
        res = ctrl.tick(q, v)
        q = q + res.q_dot * ctrl.dt_s
        if trk.reached:
            break
    return states


def _replay(solver: str, states, *, via_qpsolvers: bool = False):
    """Tick and QP times (s) of every state, and failures, with a fresh controller."""
    cfg, model, ctrl, path, q0 = _setup(solver)
    if via_qpsolvers:
        from ctendo_cli.control.qp_backends import QpsolversBackend

        ctrl.backend = QpsolversBackend(ctrl.n + 3, 3, len(ctrl.problem.h), solver)
    tick, solve, fails, active = [], [], 0, []
    gc.disable()
    try:
        for q, v in states:
            t0 = time.perf_counter()
            res = ctrl.tick(q, v)
            tick.append(time.perf_counter() - t0)
            solve.append(res.solve_time_s)
            fails += not res.ok
            active.append(res.n_active_dampers)
    finally:
        gc.enable()
    return np.asarray(tick), np.asarray(solve), fails, int(max(active))


def time_solver(solver: str, states, *, via_qpsolvers: bool = False, repeats: int = 3) -> dict:
    """Median and p99 (ms) of one replay (``raw``) and of each state's best of ``repeats``
    replays (``best``: the computation without the host's interruptions, which on a shared
    virtual machine reach several hundred microseconds)."""
    runs = [_replay(solver, states, via_qpsolvers=via_qpsolvers) for _ in range(repeats)]
    tick = np.stack([r[0] for r in runs]) * 1e3
    solve = np.stack([r[1] for r in runs]) * 1e3
    best_tick, best_solve = tick.min(axis=0), solve.min(axis=0)
    best_rest = (tick - solve).min(axis=0)   # kinematics, screen, assembly: all but the solver
    return {"median": float(np.median(best_tick)), "p99": float(np.percentile(best_tick, 99)),
            "raw_median": float(np.median(tick[0])), "raw_p99": float(np.percentile(tick[0], 99)),
            "solve_median": float(np.median(best_solve)),
            "solve_p99": float(np.percentile(best_solve, 99)),
            "rest_median": float(np.median(best_rest)), "rest_p99": float(np.percentile(best_rest, 99)),
            "fails": runs[0][2], "active_max": runs[0][3], "n": tick.shape[1]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=1500)
    args = ap.parse_args()
    from ctendo_cli.control.qp_backends import available_solvers

    states = record_states(args.ticks)
    print(f"control tick without imaging: 11 joints, 20 body points, {len(states)} states "
          "from a closed-loop corridor run (dampers active at the bend)")
    rows = [(s, False) for s in available_solvers()] + [("clarabel", True)]
    results = {}
    for solver, via in rows:
        name = f"{solver} (qpsolvers)" if via else solver
        results[name] = time_solver(solver, states, via_qpsolvers=via)
    print("per state, the best of 3 replays (the raw figures are one replay, host noise included)")
    print(f"{'solver':<22}{'tick median':>12}{'tick p99':>10}{'QP median':>11}{'QP p99':>9}"
          f"{'rest median':>12}{'rest p99':>10}{'failed':>8}{'raw median':>12}{'raw p99':>9}  (ms)")
    for name, r in results.items():
        print(f"{name:<22}{r['median']:>12.3f}{r['p99']:>10.3f}{r['solve_median']:>11.3f}"
              f"{r['solve_p99']:>9.3f}{r['rest_median']:>12.3f}{r['rest_p99']:>10.3f}"
              f"{r['fails']:>8d}{r['raw_median']:>12.3f}{r['raw_p99']:>9.3f}")
    from ctendo_cli.control.config import QpConfig

    default = QpConfig().solver
    d = results[default]
    met = d["p99"] <= 0.5 and d["raw_p99"] <= 1.0
    print(f"default solver {default}: tick p99 {d['p99']:.3f} ms best of 3, {d['raw_p99']:.3f} ms raw "
          f"(targets <= 0.5 and <= 1 ms: {'met' if met else 'NOT met'}), {d['fails']} failed states")
    direct = {k: v for k, v in results.items() if "qpsolvers" not in k}
    best = min(direct, key=lambda k: direct[k]["p99"])
    b, c = direct[best], results["clarabel"]
    print(f"fastest: {best}, p99 {b['p99']:.3f} ms; clarabel direct p99 {c['p99']:.3f} ms "
          f"= {c['p99'] / b['p99']:.1f}x; clarabel via qpsolvers QP median "
          f"{results['clarabel (qpsolvers)']['solve_median']:.3f} ms vs direct "
          f"{c['solve_median']:.3f} ms ({results['clarabel (qpsolvers)']['solve_median'] / c['solve_median']:.1f}x)")


if __name__ == "__main__":
    main()
