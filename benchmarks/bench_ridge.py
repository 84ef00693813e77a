"""The classic method's library blocks against the library calls they stand in for, ONE CPU core.

    .venv/bin/python benchmarks/bench_ridge.py [--n 20]

On the project's renderer's 512 x 512 frames, at the classic method's grid (the scope
``ridge_grid_px`` px wide): Sato's tubeness from OpenCV's separable filters
(:func:`ctendo_cli.vision.ridge.hessian_tubeness`) beside ``skimage.filters.sato`` at the same
scales, and the minimal paths from the border over the line-like pixels
(:func:`ctendo_cli.vision.ridge_path.border_tree`, scipy's Dijkstra) beside
``skimage.graph.MCP_Geometric`` over the same grid. Prints the medians and their ratios.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def _median_ms(fn, reps: int = 3) -> float:
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ts))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20)
    a = ap.parse_args()
    import cv2
    from skimage.filters import sato
    from skimage.graph import MCP_Geometric

    cv2.setNumThreads(1)
    from ctendo_cli import frames
    from ctendo_cli.phantom import xray
    from ctendo_cli.phantom.setup import default_setup
    from ctendo_cli.vision import ridge, ridge_path
    from ctendo_cli.vision.config import load_detect_config
    from ctendo_cli.vision.preprocess import normalise_image
    from ctendo_cli.vision.training import anatomy_simulator

    cfg = load_detect_config()
    setup = default_setup()
    sim = anatomy_simulator(301, setup)
    rng = np.random.default_rng(3)
    t_ours, t_sato, t_tree, t_mcp, share = [], [], [], [], []
    for _ in range(a.n):
        cl = frames.apply(setup.base_from_phantom, xray.random_centerline_phantom(rng))
        img = normalise_image(sim.render(cl, 1.5, rng).image)
        belief, snr, _, s = ridge_path.ridge_map(img, cfg)
        small = cv2.resize(img, belief.shape[::-1], interpolation=cv2.INTER_AREA)
        sigmas = [max(k * cfg.scope_width_px * s, 0.5) for k in cfg.ridge_sigmas]
        t_ours.append(_median_ms(lambda: [ridge.hessian_tubeness(small, sg) for sg in sigmas]))
        t_sato.append(_median_ms(lambda: sato(small, sigmas, black_ridges=True)))
        passable = snr >= cfg.ridge_snr_pass
        share.append(float(passable.mean()))
        t_tree.append(_median_ms(lambda: ridge_path.border_tree(belief, passable, cfg.ridge_on_cost)))
        cost = np.where(passable, cfg.ridge_on_cost + 1.0 - belief.astype(float), -1.0)
        h, w = cost.shape
        ring = np.full((h + 2, w + 2), 0.0)  # the same free ring for "outside"
        ring[1:-1, 1:-1] = cost
        t_mcp.append(_median_ms(lambda: MCP_Geometric(ring).find_costs([(0, 0)])))
    print(f"one CPU core, {a.n} frames of {img.shape[1]} x {img.shape[0]}, grid {belief.shape[1]} x "
          f"{belief.shape[0]}; load average {os.getloadavg()[0]:.1f}")
    for label, ours, ref in (("Sato tubeness, OpenCV vs skimage.filters.sato", t_ours, t_sato),
                             ("border paths, scipy Dijkstra vs skimage MCP_Geometric", t_tree, t_mcp)):
        print(f"{label}: {np.median(ours):.2f} vs {np.median(ref):.2f} ms per frame (medians), "
              f"{np.median(ref) / np.median(ours):.1f}x")
    print(f"passable pixels: median {100 * np.median(share):.1f} % of the grid")


if __name__ == "__main__":
    main()
