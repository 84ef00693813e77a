"""The detected tip's along-axis bias per distal end shape (issue #20, item 4).

    .venv/bin/python benchmarks/eval_tip_offset.py [--n 200]

Per shape of the scope's end (a hemispherical cap, a flat face): the skeleton detector's bias
along the axis on the phantoms the offset was set on (dev) and on held-out ones, and on the
held-out ones with the other shape's setting (what a wrong ``distal_end`` costs). The logic
is :mod:`ctendo_cli.evaluation.tip_offset`.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    from ctendo_cli.evaluation.tip_offset import DEV, HELD_OUT, tip_bias
    from ctendo_cli.vision.refine import END_OFFSET

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="frames per row")
    a = ap.parse_args()
    print(f"{'scope end':<11}{'detected as':<13}{'set':<10}{'bias median':>12}{'bias mean':>10}"
          f"{'error median':>13}{'within 3 px':>12}  (px; END_OFFSET {END_OFFSET})")
    for shape in ("hemisphere", "flat"):
        other = "flat" if shape == "hemisphere" else "hemisphere"
        for as_, name, seeds in ((shape, "dev", DEV), (shape, "held-out", HELD_OUT),
                                 (other, "held-out", HELD_OUT)):
            r = tip_bias(shape, as_, seeds=seeds, n=a.n)
            print(f"{shape:<11}{as_:<13}{name:<10}{r['bias_median_px']:>+12.3f}{r['bias_mean_px']:>+10.3f}"
                  f"{r['error_median_px']:>13.3f}{100 * r['within_tolerance']:>11.1f}%", flush=True)


if __name__ == "__main__":
    main()
