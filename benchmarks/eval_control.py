"""Acceptance runs of ``ctendo run-control`` on phantom seeds (issue #7), end to end via the CLI.

For each seed: phantom -> segment-ct -> plan -> simulate markers -> register -> simulate
calib-data -> calibrate -> simulate image-points -> calibrate image-map (the real pipeline,
into ``--work``), then four closed-loop runs:

- ``calibrated``: image feedback, calibration.json loaded (the acceptance run);
- ``faults``: the same with 30 % dropouts, 5 % outliers and 200 ms latency spikes;
- ``uncalibrated``: image feedback, no compensation in the controller's model;
- ``kinematic``: calibrated, open loop on the model (no images).

Prints per-run rows and a summary per configuration beside the paper (81 s to target,
1.48 mm RMSE), and writes ``summary.json`` in ``--work``.

Run: ``.venv/bin/python benchmarks/eval_control.py --seeds 0-9 --jobs 2 --work out/eval_control``
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

CTENDO = str(Path(sys.executable).with_name("ctendo"))
CONFIGS = {
    "calibrated": [],
    "faults": ["--dropout-rate", "0.3", "--outlier-rate", "0.05", "--latency-spike-ms", "200"],
    "uncalibrated": ["--uncalibrated"],
    "kinematic": ["--feedback", "kinematic"],
}


#: ``--config FILE.toml`` passed to every stage (e.g. ``[control]`` or ``[register.simulate]``
#: overrides), or None.
RUN_CONFIG: str | None = None


def sh(args: list[str]) -> None:
    pre = ["--config", RUN_CONFIG] if RUN_CONFIG else []
    r = subprocess.run([CTENDO, "--quiet", *pre, *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(args[:2])}: exit {r.returncode}: {r.stderr.strip()[-400:]}")


def pipeline(d: Path, seed: int) -> None:
    """The stages run-control needs, skipped where their output exists."""
    s = str(seed)
    steps = [
        (d / "phantom/phantom.json", ["phantom", "--seed", s, "--out-dir", str(d / "phantom")]),
        (d / "segment/cavity.npz", ["segment-ct", str(d / "phantom/ct"), "--landmarks",
                                    str(d / "phantom/landmarks.mrk.json"), "--out-dir", str(d / "segment")]),
        (d / "plan/path.json", ["plan", str(d / "segment/cavity.npz"), "--landmarks",
                                str(d / "phantom/landmarks.mrk.json"), "--seed", s, "--out",
                                str(d / "plan/path.json")]),
        (d / "register/markers.json", ["simulate", "markers", "--path", str(d / "plan/path.json"),
                                       "--seed", s, "--out", str(d / "register/markers.json")]),
        (d / "register/frames.json", ["register", str(d / "register/markers.json"), "--path",
                                      str(d / "plan/path.json"), "--out-dir", str(d / "register")]),
        (d / "calib/calib-data.npz", ["simulate", "calib-data", "--seed", s, "--out",
                                      str(d / "calib/calib-data.npz")]),
        (d / "calib/calibration.json", ["calibrate", str(d / "calib/calib-data.npz"), "--out",
                                        str(d / "calib/calibration.json")]),
        (d / "calib/image-points.json", ["simulate", "image-points", "--path",
                                         str(d / "plan/path.json"), "--seed", s, "--out",
                                         str(d / "calib/image-points.json")]),
        (d / "calib/image_map.json", ["calibrate", "image-map", str(d / "calib/image-points.json"),
                                      "--out", str(d / "calib/image_map.json")]),
    ]
    for out, args in steps:
        if not out.exists():
            sh(args)


def run(d: Path, seed: int, name: str, solver: str) -> dict:
    out = d / f"run-{name}"
    if not (out / "run.json").exists():
        sh(["run-control", "--path", str(d / "plan/path.json"), "--cavity", str(d / "segment/cavity.npz"),
            "--ct", str(d / "phantom/ct"), "--frames", str(d / "register/frames.json"),
            "--calibration", str(d / "calib/calibration.json"), "--image-map",
            str(d / "calib/image_map.json"), "--seed", str(seed), "--solver", solver,
            "--out-dir", str(out), *CONFIGS[name]])
    return json.loads((out / "run.json").read_text())


def registration_out_of_plane_mm(run_npz: Path, path_json: Path) -> float:
    """Registration error at the target along gamma_p's normal, mm (truth minus estimate).

    The single C-arm view cannot see this part; the controller's margin must cover it.
    """
    from ctendo_cli.planning.path_io import load_path

    z = np.load(run_npz)
    target = np.r_[np.asarray(load_path(path_json).waypoints_plane)[-1], 0.0, 1.0]
    true_from_est = np.linalg.inv(z["base_from_phantom_true"]) @ z["base_from_phantom_est"]
    return float((true_from_est @ target)[2])


def trial(work: Path, seed: int, names: list[str], solver: str) -> list[dict]:
    d = work / f"seed-{seed}"
    t0 = time.perf_counter()
    try:
        pipeline(d, seed)
    except RuntimeError as exc:
        return [{"seed": seed, "config": n, "error": f"pipeline: {exc}"} for n in names]
    rows = []
    for n in names:
        try:
            s = run(d, seed, n, solver)
        except RuntimeError as exc:
            rows.append({"seed": seed, "config": n, "error": str(exc)})
            continue
        rows.append({"seed": seed, "config": n, "success": s["success"], "reached": s["reached"],
                     "final_status": s["final_status"], "time_to_target_s": s["time_to_target_s"],
                     "final_error_mm": s["final_error_mm"], "waypoint_rmse_mm": s["waypoint_rmse_mm"],
                     "path_rmse_mm": s["path_rmse_mm"], "min_clearance_mm": s["min_clearance_mm"],
                     "clearance_violation_ticks": s["clearance_violation_ticks"],
                     "joint_limit_violation_ticks": s["joint_limit_violation_ticks"],
                     "velocity_limit_violation_ticks": s["velocity_limit_violation_ticks"],
                     "tip_estimate_rmse_mm": s.get("tip_estimate_rmse_phantom_mm"),
                     "outliers_gated": s["detection"]["outliers"],
                     "faults": s["faults_injected"], "wall_s": s["wall_time_s"],
                     "registration_out_of_plane_mm": registration_out_of_plane_mm(
                         d / f"run-{n}" / "run.npz", d / "plan/path.json")})
    print(f"seed {seed}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return rows


def parse_seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def _fmt(v, f="{:.2f}"):
    return "-" if v is None else f.format(v)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--work", type=Path, default=Path("out/eval_control"))
    ap.add_argument("--configs", default=",".join(CONFIGS))
    ap.add_argument("--solver", default="clarabel")
    ap.add_argument("--config", help="TOML config passed to every stage (tables per stage, "
                    "e.g. [control.qp] or [register.simulate])")
    args = ap.parse_args()
    global RUN_CONFIG
    RUN_CONFIG = args.config
    names = args.configs.split(",")
    seeds = parse_seeds(args.seeds)
    args.work.mkdir(parents=True, exist_ok=True)
    with ThreadPoolExecutor(max_workers=args.jobs) as ex:
        rows = [r for rs in ex.map(lambda s: trial(args.work, s, names, args.solver), seeds) for r in rs]
    print(f"{'seed':>4} {'config':<13}{'ok':>3} {'status':<24}{'t (s)':>7}{'final':>7}{'wp RMSE':>8}"
          f"{'min clr':>8}{'clr viol':>9}{'lim viol':>9}{'gated':>6}{'reg z':>7}")
    for r in sorted(rows, key=lambda r: (names.index(r["config"]), r["seed"])):
        if "error" in r:
            print(f"{r['seed']:>4} {r['config']:<13} ERROR {r['error'][:90]}")
            continue
        print(f"{r['seed']:>4} {r['config']:<13}{'y' if r['success'] else 'n':>3} "
              f"{r['final_status']:<24}{_fmt(r['time_to_target_s'], '{:.1f}'):>7}"
              f"{r['final_error_mm']:>7.2f}{r['waypoint_rmse_mm']:>8.2f}"
              f"{_fmt(r['min_clearance_mm']):>8}{r['clearance_violation_ticks']:>9d}"
              f"{r['joint_limit_violation_ticks'] + r['velocity_limit_violation_ticks']:>9d}"
              f"{r['outliers_gated']:>6d}{r['registration_out_of_plane_mm']:>+7.2f}")
    summary = {}
    print(f"\n{'config':<13}{'success':>9}{'wp RMSE':>9}{'final':>7}{'min clr':>9}{'runs clr<d_o':>13}"
          f"{'lim viol':>9}{'t target':>10}   (paper: 81 s, RMSE 1.48 mm)")
    for n in names:
        rs = [r for r in rows if r["config"] == n and "error" not in r]
        if not rs:
            continue
        ok = [r for r in rs if r["success"]]
        wp = np.sqrt(np.mean([r["waypoint_rmse_mm"] ** 2 for r in rs]))
        tt = [r["time_to_target_s"] for r in ok if r["time_to_target_s"] is not None]
        mc = min(r["min_clearance_mm"] for r in rs if r["min_clearance_mm"] is not None)
        nviol = sum(r["clearance_violation_ticks"] > 0 for r in rs)
        lim = sum(r["joint_limit_violation_ticks"] + r["velocity_limit_violation_ticks"] for r in rs)
        fin = float(np.median([r["final_error_mm"] for r in rs]))
        summary[n] = {"runs": len(rs), "success_pct": 100.0 * len(ok) / len(rs),
                      "waypoint_rmse_mm": float(wp), "median_final_error_mm": fin,
                      "min_clearance_mm": float(mc), "runs_with_clearance_violation": nviol,
                      "limit_violation_ticks": int(lim),
                      "mean_time_to_target_s": float(np.mean(tt)) if tt else None}
        print(f"{n:<13}{summary[n]['success_pct']:>8.0f}%{wp:>9.2f}{fin:>7.2f}{mc:>9.2f}"
              f"{nviol:>10d}/{len(rs):<2}{lim:>9d}{_fmt(summary[n]['mean_time_to_target_s'], '{:.1f}'):>10}")
    (args.work / "summary.json").write_text(json.dumps({"rows": rows, "summary": summary}, indent=2))
    print(f"\nrows and summary: {args.work / 'summary.json'}")


if __name__ == "__main__":
    main()
