"""Landmark proposal on phantom seeds against their truth (issue #24): `make eval-landmarks`.

Thin: the logic is ctendo_cli/evaluation/landmarks_eval.py. Prints one line per phantom and
the figures with 95 % intervals; --json writes rows and summary.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ctendo_cli.evaluation.landmarks_eval import evaluate_landmarks
from ctendo_cli.landmarks.config import load_landmarks_config
from ctendo_cli.sweep.spec import parse_seeds


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", default="0-19")
    ap.add_argument("--blocked-seeds", default="0-2")
    ap.add_argument("--side", default=None)
    ap.add_argument("--target-rule", default=None)
    ap.add_argument("--work", default="out/eval/landmarks")
    ap.add_argument("--no-plan", action="store_true")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    cfg = load_landmarks_config({"side": a.side, "target_rule": a.target_rule})
    res = evaluate_landmarks(parse_seeds(a.seeds, "--seeds"), Path(a.work), config=cfg,
                             blocked_seeds=parse_seeds(a.blocked_seeds, "--blocked-seeds") if a.blocked_seeds else (),
                             plan=not a.no_plan, log=print)
    s = res["summary"]
    for key in ("proposed", "nostril_within_3mm", "ostium_within_2mm", "target_in_sinus_3mm", "plan_ok"):
        f = s[key]
        print(f"{key:>22}: {f['k']}/{f['n']} ({100 * f['rate']:.0f} %, 95 % CI "
              f"{100 * f['interval'][0]:.0f}-{100 * f['interval'][1]:.0f} %)")
    print(f"{'median error mm':>22}: {s['median_error_mm']}; max {s['max_error_mm']}")
    print(f"{'time per CT':>22}: median {s['time_s_median']:.2f} s, max {s['time_s_max']:.2f} s "
          "(the issue's budget: 2 s)")
    b = s["blocked_refused"]
    print(f"{'blocked ostium':>22}: {b['k']}/{b['n']} refused with a reason")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(res, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
