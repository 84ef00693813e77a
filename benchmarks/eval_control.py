"""Acceptance runs of ``ctendo run-control`` on phantom seeds (issue #7), end to end.

A thin call of ``ctendo sweep`` (the engine in ``ctendo_cli/sweep/``, the logic in
``ctendo_cli/evaluation/control_eval.py``): for each seed the real pipeline (phantom ->
segment-ct -> plan -> simulate markers -> register -> simulate calib-data -> calibrate ->
simulate image-points -> calibrate image-map) into ``--work/cases/phantom-N/``, then one
closed-loop run per configuration (noise seed = the phantom's seed):

- ``calibrated``: image feedback, calibration.json loaded (the acceptance run);
- ``faults``: the same with 30 % dropouts, 5 % outliers and 200 ms latency spikes;
- ``uncalibrated``: image feedback, no compensation in the controller's model;
- ``kinematic``: calibrated, open loop on the model (no images).

Prints per-run rows and a summary per configuration beside the paper (81 s to target,
1.48 mm RMSE); ``--work`` gets summary.json / summary.md as ``ctendo sweep`` writes them.
The same study as a sweep file: ``configs/sweeps/closed-loop.toml`` (``make sweep``).

Run: ``.venv/bin/python benchmarks/eval_control.py --seeds 0-9 --jobs 2 --work out/eval_control``
(``--jobs 1``: serial, in this process).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from ctendo_cli.evaluation.control_eval import CONFIGS, format_rows


def _toml_list(items: list[str]) -> str:
    return "[" + ", ".join(json.dumps(x) for x in items) + "]"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--work", type=Path, default=Path("out/eval_control"))
    ap.add_argument("--configs", default=",".join(CONFIGS))
    ap.add_argument("--solver", default=None)
    ap.add_argument("--config", help="TOML config passed to every stage (tables per stage, "
                    "e.g. [control.qp] or [register.simulate])")
    args = ap.parse_args()
    configs = args.configs.split(",")
    lines = ['name = "eval-control"', 'kind = "closed-loop"', f"phantom_seeds = {json.dumps(args.seeds)}",
             f"configs = {_toml_list(configs)}"]
    if args.solver:
        lines.append(f"solver = {json.dumps(args.solver)}")
    if args.config:
        lines.append(f"config = {json.dumps(str(Path(args.config).resolve()))}")
    with tempfile.TemporaryDirectory() as tmp:
        sweep = Path(tmp) / "eval-control.toml"
        sweep.write_text("\n".join(lines) + "\n")
        # the study is `ctendo sweep` itself, run as a user runs it
        cmd = [sys.executable, "-m", "ctendo_cli.cli.main", "sweep", str(sweep), "--out-dir",
               str(args.work), *(["--scheduler", "none"] if args.jobs == 1 else ["--workers", str(args.jobs)])]
        rc = subprocess.run(cmd).returncode
    if rc != 0:
        sys.exit(rc)
    s = json.loads((args.work / "summary.json").read_text())
    print(format_rows(sorted(s["rows"], key=lambda r: (configs.index(r["config"]), r["seed"]))))
    print(f"\n{'config':<13}{'success':>9}{'wp RMSE':>9}{'final':>7}{'min clr':>9}{'runs clr<d_o':>13}"
          f"{'lim viol':>9}{'t target':>10}   (paper: 81 s, RMSE 1.48 mm)")
    for name, f in s["by"]["config"].items():
        if not f["runs"]:
            print(f"{name:<13} no finished runs ({f['failed_cases']} failed)")
            continue
        tt = f["mean_time_to_target_s"]
        mc = f["min_clearance_mm"]
        print(f"{name:<13}{f['success_pct']:>8.0f}%{f['waypoint_rmse_mm']:>9.2f}"
              f"{f['median_final_error_mm']:>7.2f}{'-' if mc is None else f'{mc:.2f}':>9}"
              f"{f['runs_with_clearance_violation']:>10d}/{f['runs']:<2}{f['limit_violation_ticks']:>9d}"
              f"{'-' if tt is None else f'{tt:.1f}':>10}")
    print(f"\nrows and summary: {args.work / 'summary.json'} ({s['wall_s']:.0f} s on {s['scheduler']})")


if __name__ == "__main__":
    main()
