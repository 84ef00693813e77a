"""The closed-loop study (issue #7 acceptance runs, issue #22 sweeps): what each case runs and
the figures it yields.

A phantom case runs the stages run-control needs (phantom -> segment-ct -> plan -> simulate
markers -> register -> simulate calib-data -> calibrate -> simulate image-points -> calibrate
image-map) into its folder; a run case runs ``run-control`` with one named configuration of
:data:`CONFIGS` and one noise seed into ``run-<config>-seed-<n>/`` beside them. Stages are
given as the argument lists of the ``ctendo`` commands, so a case folder is exactly what a
user running the commands by hand gets, and any case can be re-run by hand. The runner of
those argument lists is passed in (the CLI passes its own in-process entry).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np

from ctendo_cli.evaluation.stats import wilson

#: Named run-control configurations: extra flags.
CONFIGS: dict[str, list[str]] = {
    "calibrated": [],
    "faults": ["--dropout-rate", "0.3", "--outlier-rate", "0.05", "--latency-spike-ms", "200"],
    "uncalibrated": ["--uncalibrated"],
    "kinematic": ["--feedback", "kinematic"],
}

#: A stage runner: ``ctendo`` arguments -> (exit code, its stderr).
StageRunner = Callable[[list[str]], tuple[int, str]]


class StageFailed(RuntimeError):
    """A stage exited non-zero; the message is the command and its error line."""


def pipeline_steps(d: Path, seed: int, *, phantom_args: list[str] = ()) -> list[tuple[Path, list[str]]]:
    """``(output, ctendo arguments)`` of the stages run-control needs, in order, for a phantom
    of ``seed`` in folder ``d``."""
    s = str(seed)
    return [
        (d / "phantom/phantom.json", ["phantom", "--seed", s, *phantom_args, "--out-dir", str(d / "phantom")]),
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


def run_name(config: str, detector: str | None = None) -> str:
    """A run's name: its configuration, and its detector where the study varies it."""
    return config if detector is None else f"{config}-{detector}"


def run_folder(d: Path, name: str, noise_seed: int) -> Path:
    return d / f"run-{name}-seed-{noise_seed}"


def run_args(d: Path, name: str, noise_seed: int, flags: list[str], *, detector: str | None = None,
             solver: str | None = None, extra: list[str] = ()) -> list[str]:
    """``ctendo run-control`` arguments of run ``name`` (configuration ``flags``, e.g.
    ``CONFIGS["faults"]``) of phantom folder ``d``."""
    args = ["run-control", "--path", str(d / "plan/path.json"), "--cavity", str(d / "segment/cavity.npz"),
            "--ct", str(d / "phantom/ct"), "--frames", str(d / "register/frames.json"),
            "--calibration", str(d / "calib/calibration.json"), "--image-map",
            str(d / "calib/image_map.json"), "--seed", str(noise_seed),
            "--out-dir", str(run_folder(d, name, noise_seed)), *flags, *extra]
    return (args + (["--detector", detector] if detector else [])
            + (["--solver", solver] if solver else []))


def run_stages(steps: list[tuple[Path, list[str]]], runner: StageRunner, *, pre: list[str] = ()) -> None:
    """Run each step whose output is missing; :class:`StageFailed` at the first failure."""
    for out, args in steps:
        if Path(out).exists():
            continue
        rc, err = runner([*pre, *args])
        if rc != 0:
            lines = [ln for ln in err.strip().splitlines() if ln.startswith("ctendo: error: ")]
            line = (lines[-1][len("ctendo: error: "):] if lines else
                    err.strip().splitlines()[-1] if err.strip() else "no message")
            raise StageFailed(f"{' '.join(args[:2])}: exit {rc}: {line[-400:]}")


def registration_out_of_plane_mm(run_npz: Path, path_json: Path) -> float:
    """Registration error at the target along gamma_p's normal, mm (truth minus estimate).

    The single C-arm view cannot see this part; the controller's margin must cover it.
    """
    from ctendo_cli.planning.path_io import load_path

    with np.load(run_npz) as z:
        true_from_est = np.linalg.inv(z["base_from_phantom_true"]) @ z["base_from_phantom_est"]
    target = np.r_[np.asarray(load_path(path_json).waypoints_plane)[-1], 0.0, 1.0]
    return float((true_from_est @ target)[2])


def run_row(d: Path, name: str, noise_seed: int) -> dict:
    """The figures of one finished run case (from its run.json and run.npz)."""
    out = run_folder(d, name, noise_seed)
    s = json.loads((out / "run.json").read_text())
    return {"success": s["success"], "reached": s["reached"],
            "final_status": s["final_status"], "time_to_target_s": s["time_to_target_s"],
            "final_error_mm": s["final_error_mm"], "waypoint_rmse_mm": s["waypoint_rmse_mm"],
            "path_rmse_mm": s["path_rmse_mm"], "min_clearance_mm": s["min_clearance_mm"],
            "clearance_violation_ticks": s["clearance_violation_ticks"],
            "joint_limit_violation_ticks": s["joint_limit_violation_ticks"],
            "velocity_limit_violation_ticks": s["velocity_limit_violation_ticks"],
            "tip_estimate_rmse_mm": s.get("tip_estimate_rmse_phantom_mm"),
            "outliers_gated": s["detection"]["outliers"], "faults": s["faults_injected"],
            "registration_out_of_plane_mm": registration_out_of_plane_mm(
                out / "run.npz", d / "plan/path.json")}


def summarise(rows: list[dict], key: str = "config") -> dict:
    """Per value of ``key``: success with its 95 % Wilson interval, waypoint RMSE and the tip
    estimate's RMSE (RMS over runs; the latter None without image feedback), final error,
    minimum clearance, runs below d_o, limit violations, time to target."""
    out = {}
    for name in dict.fromkeys(r[key] for r in rows):
        rs = [r for r in rows if r[key] == name and "error" not in r]
        n_err = sum(1 for r in rows if r[key] == name and "error" in r)
        if not rs:
            out[name] = {"runs": 0, "failed_cases": n_err}
            continue
        ok = [r for r in rs if r["success"]]
        tt = [r["time_to_target_s"] for r in ok if r["time_to_target_s"] is not None]
        clr = [r["min_clearance_mm"] for r in rs if r["min_clearance_mm"] is not None]
        tip = [r["tip_estimate_rmse_mm"] for r in rs if r.get("tip_estimate_rmse_mm") is not None]
        out[name] = {
            "runs": len(rs), "failed_cases": n_err, "success": len(ok),
            "success_pct": 100.0 * len(ok) / len(rs),
            "success_interval_pct": [100.0 * v for v in wilson(len(ok), len(rs))],
            "waypoint_rmse_mm": float(np.sqrt(np.mean([r["waypoint_rmse_mm"] ** 2 for r in rs]))),
            "tip_estimate_rmse_mm": float(np.sqrt(np.mean(np.square(tip)))) if tip else None,
            "median_final_error_mm": float(np.median([r["final_error_mm"] for r in rs])),
            "min_clearance_mm": float(min(clr)) if clr else None,
            "runs_with_clearance_violation": sum(r["clearance_violation_ticks"] > 0 for r in rs),
            "limit_violation_ticks": int(sum(r["joint_limit_violation_ticks"]
                                             + r["velocity_limit_violation_ticks"] for r in rs)),
            "mean_time_to_target_s": float(np.mean(tt)) if tt else None,
        }
    return out


def _fmt(v, f="{:.2f}"):
    return "-" if v is None else f.format(v)


def format_rows(rows: list[dict]) -> str:
    """A text table of run rows (``seed``, ``noise_seed``, ``config`` and :func:`run_row`)."""
    lines = [f"{'seed':>4} {'noise':>5} {'config':<13}{'ok':>3} {'status':<24}{'t (s)':>7}{'final':>7}"
             f"{'wp RMSE':>8}{'min clr':>8}{'clr viol':>9}{'lim viol':>9}{'gated':>6}{'reg z':>7}"]
    for r in rows:
        if "error" in r:
            lines.append(f"{r['seed']:>4} {r['noise_seed']:>5} {r['config']:<13} ERROR {r['error'][:90]}")
            continue
        lines.append(
            f"{r['seed']:>4} {r['noise_seed']:>5} {r['config']:<13}{'y' if r['success'] else 'n':>3} "
            f"{r['final_status']:<24}{_fmt(r['time_to_target_s'], '{:.1f}'):>7}"
            f"{r['final_error_mm']:>7.2f}{r['waypoint_rmse_mm']:>8.2f}"
            f"{_fmt(r['min_clearance_mm']):>8}{r['clearance_violation_ticks']:>9d}"
            f"{r['joint_limit_violation_ticks'] + r['velocity_limit_violation_ticks']:>9d}"
            f"{r['outliers_gated']:>6d}{r['registration_out_of_plane_mm']:>+7.2f}")
    return "\n".join(lines)
