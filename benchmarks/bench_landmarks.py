"""Benchmark of `ctendo landmarks`: time per CT on the demo phantom (issue #24: <= 2 s).

The demo phantom (seed 0) is built and segmented (segment-ct without landmarks) in a
temporary folder, then :func:`ctendo_cli.landmarks.propose.propose_landmarks` is timed over
``--repeats`` runs (the widest-route search over the whole cavity is the cost). Also prints
the proposal's distances to the phantom's own landmarks.

Run:  .venv/bin/python benchmarks/bench_landmarks.py [--repeats 5] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

BUDGET_S = 2.0  # issue #24


def main(argv=None) -> int:
    from ctendo_cli.evaluation.landmarks_eval import phantom_case
    from ctendo_cli.io.artifacts import CAVITY, read_npz
    from ctendo_cli.kinematics.endoscope_config import load_endoscope_config
    from ctendo_cli.landmarks.config import load_landmarks_config
    from ctendo_cli.landmarks.propose import propose_landmarks
    from ctendo_cli.landmarks.stage import read_openings
    from ctendo_cli.planning.landmarks import read_landmarks

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    endo = load_endoscope_config()
    cfg = load_landmarks_config()
    with tempfile.TemporaryDirectory() as tmp:
        case = phantom_case(Path(tmp), a.seed)
        cav = read_npz(case / "segment" / "cavity.npz", CAVITY)
        truth = read_landmarks(case / "phantom" / "landmarks.mrk.json")
        openings = read_openings(cav, case / "segment" / "cavity.npz")
        times = []
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            prop = propose_landmarks(cav["sdf_mm"], cav["ijk_to_lps"], openings, config=cfg,
                                     required_clearance_mm=endo.d_o_mm + endo.scope_radius_mm)
            times.append(time.perf_counter() - t0)
    t = np.array(times)
    grid = "x".join(map(str, cav["sdf_mm"].shape[::-1]))
    print(f"landmarks on phantom seed {a.seed} ({grid} voxels): median {np.median(t):.2f} s, "
          f"max {t.max():.2f} s over {a.repeats} runs; budget {BUDGET_S:g} s "
          f"(ratio {np.median(t) / BUDGET_S:.2f})")
    print("distance to the phantom's landmarks: " + ", ".join(
        f"{k} {np.linalg.norm(prop.points_lps[k] - truth[k]):.2f} mm" for k in truth))
    return 0


if __name__ == "__main__":
    sys.exit(main())
