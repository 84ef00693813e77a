"""Speed of tip detection on ONE CPU core, per family of 512 x 512 frames, beside the paper's
1.16 s (LISA).

    .venv/bin/python benchmarks/bench_detect.py [--n 200]

Targets (issue #20): learned p99 <= 30 ms, classic p99 <= 10 ms on every family, hard ones
included. Frames come from :func:`ctendo_cli.evaluation.detect_eval.family_frames`.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

PAPER_S = 1.16
TARGET_P99_MS = {"learned": 30.0, "classic": 10.0}
FAMILIES = ("own-renderer", "rings", "wires", "no-scope")  # all 512 x 512


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200)
    a = ap.parse_args()
    import cv2

    cv2.setNumThreads(1)
    from ctendo_cli.evaluation.detect_eval import family_frames
    from ctendo_cli.vision.detector import TipDetector

    print(f"one CPU core; {a.n} frames per family; load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} cores")
    frames = {f: [x.image for x in family_frames(f, a.n, seed=5)] for f in FAMILIES}
    for method, target in TARGET_P99_MS.items():
        det = TipDetector(method)
        for fam, imgs in frames.items():
            det.detect(imgs[0])  # warm-up: first-call allocations
            t = np.array([det.detect(im).time_s for im in imgs]) * 1e3
            p99 = float(np.percentile(t, 99))
            print(f"{method:<8} {fam:<13} {imgs[0].shape[1]}x{imgs[0].shape[0]}: median {np.median(t):6.2f} ms"
                  f"  p99 {p99:6.2f} ms (target <= {target:.0f} ms: {'ok' if p99 <= target else 'MISSED'})"
                  f"  paper {PAPER_S * 1e3:.0f} ms: {PAPER_S * 1e3 / np.median(t):.0f}x faster")


if __name__ == "__main__":
    main()
