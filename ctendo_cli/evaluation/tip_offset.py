"""Where the detector puts the tip along the scope's axis, per distal end shape
(``configs/endoscope.toml: distal_end``): the check of :data:`ctendo_cli.vision.refine.END_OFFSET`
(``benchmarks/eval_tip_offset.py``).

The project's C-arm renderer draws the scope with the shape asked for; the skeleton detector
(the offset was set with it; its sub-pixel step, :func:`~ctendo_cli.vision.refine.refine_tip`,
is the classic and learned methods' too) runs with the same or the other setting. The
offsets were set on :data:`DEV` (training phantoms); :data:`HELD_OUT` are the phantoms of
``eval-detect``'s own-renderer family, which the offsets never saw.
"""

from __future__ import annotations

import numpy as np

from ctendo_cli.evaluation.detect_eval import OWN_RENDERER_SEEDS, TOLERANCE_PX

#: (anatomy seeds, synthetic head seeds, frame seed): where END_OFFSET was set
DEV = ((100, 101, 102), (200, 201), 7)
#: the own-renderer family's phantoms (outside training and tuning), another frame seed
HELD_OUT = (OWN_RENDERER_SEEDS[0], OWN_RENDERER_SEEDS[1], 17)
#: detections farther than this from the truth are wrong finds, left out of the bias
BIAS_GATE_PX = 6.0


def tip_bias(rendered: str, detected_as: str, *, seeds, n: int) -> dict:
    """Along-axis bias of the skeleton detector's tip, px (+: past the truth, toward the tip's
    direction), over ``n`` frames of scopes ending in ``rendered`` ("hemisphere" | "flat"),
    detected with ``distal_end = detected_as``; ``seeds`` as :data:`DEV`."""
    from ctendo_cli.vision import training
    from ctendo_cli.vision.config import load_detect_config
    from ctendo_cli.vision.detector import TipDetector

    anatomy, synthetic, frame_seed = seeds
    pool = training.simulator_pool(list(anatomy), synthetic_seeds=list(synthetic))
    for _, sim in pool:
        sim.distal_end = rendered
    det = TipDetector("skeleton", config=load_detect_config({"distal_end": detected_as}))
    along, err = [], []
    for f in training.simulated_frames(pool, n, frame_seed, no_scope_fraction=0.0, occlusion=False):
        d = det.detect(f.image)
        e = d.uv - f.tip_uv if d.found else np.full(2, np.inf)
        err.append(float(np.linalg.norm(e)))
        if err[-1] <= BIAS_GATE_PX and np.all(np.isfinite(d.axis)):
            along.append(float(e @ d.axis))
    along, err = np.array(along), np.array(err)
    return {"rendered": rendered, "detected_as": detected_as, "n": n,
            "bias_median_px": float(np.median(along)) if len(along) else float("nan"),
            "bias_mean_px": float(np.mean(along)) if len(along) else float("nan"),
            "error_median_px": float(np.median(err)),
            "within_tolerance": float(np.mean(err <= TOLERANCE_PX))}
