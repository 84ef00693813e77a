"""Labelled simulated frames for training and evaluating the tip detector.

:func:`simulator_pool` builds X-ray simulators over several random phantoms (the phantom
helper's anatomy generator, :func:`ctendo_cli.phantom.anatomy.build_anatomy`, and the cruder
but more varied synthetic heads of :mod:`ctendo_cli.vision.synth`); :func:`simulated_frames`
draws frames over random scope shapes, imaging parameters and occluders. Training and the
held-out evaluation use disjoint phantom seeds and frame seeds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numpy as np

from ctendo_cli import frames
from ctendo_cli.phantom import xray
from ctendo_cli.phantom.setup import Setup, default_setup


@dataclass
class LabelledFrame:
    """One frame with its truth: ``tip_uv`` (2,) px (NaN without scope), mask (H, W) bool."""

    image: np.ndarray
    tip_uv: np.ndarray
    mask: np.ndarray
    has_scope: bool
    centerline_base: np.ndarray
    phantom: str


def anatomy_simulator(seed: int, setup: Setup, *, spacing_mm: float = 1.0,
                      config: xray.XrayConfig | None = None) -> xray.XraySimulator:
    """Simulator over the anatomy generator's phantom ``seed`` (planning plane from its landmarks)."""
    from ctendo_cli.phantom.anatomy import build_anatomy
    from ctendo_cli.phantom.ct_image import synthesize_hu
    from ctendo_cli.vision.synth import HuVolume

    a = build_anatomy(int(seed), spacing_mm=spacing_mm)
    hu = synthesize_hu(a.labels, np.random.default_rng(int(seed)))
    lm = a.landmarks_lps
    ct_from_phantom = frames.plane_frame(lm["nostril"], lm["ostium"], lm["target"])
    return xray.XraySimulator(HuVolume(hu, a.ijk_to_lps), setup, ct_from_phantom, config=config)


def synthetic_simulator(seed: int, setup: Setup, *, config: xray.XrayConfig | None = None
                        ) -> xray.XraySimulator:
    """Simulator over a synthetic head (:func:`ctendo_cli.vision.synth.synthetic_head_ct`)."""
    from ctendo_cli.vision.synth import synthetic_head_ct

    ct, ct_from_phantom = synthetic_head_ct(np.random.default_rng(int(seed)))
    return xray.XraySimulator(ct, setup, ct_from_phantom, config=config)


def simulator_pool(phantom_seeds: list[int], *, synthetic_seeds: list[int] = (),
                   setup: Setup | None = None, config: xray.XrayConfig | None = None
                   ) -> list[tuple[str, xray.XraySimulator]]:
    """``[(name, simulator)]`` over anatomy phantoms and synthetic heads (DRRs computed here).

    Anatomy seeds for which the generator finds no valid phantom at 1 mm are skipped.
    """
    setup = setup if setup is not None else default_setup()
    from ctendo_cli.errors import CtendoError

    pool = []
    for s in phantom_seeds:
        try:
            pool.append((f"anatomy-{s}", anatomy_simulator(s, setup, config=config)))
        except CtendoError:
            continue  # the generator found no valid anatomy for this seed at this spacing
    pool += [(f"synthetic-{s}", synthetic_simulator(s, setup, config=config)) for s in synthetic_seeds]
    return pool


def simulated_frames(pool: list[tuple[str, xray.XraySimulator]], n: int, seed: int, *,
                     no_scope_fraction: float = 0.1, occlusion: bool = True,
                     radius_mm: float = 1.5) -> Iterator[LabelledFrame]:
    """``n`` frames over the pool: random phantom, scope shape, imaging chain and occluders."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        name, sim = pool[int(rng.integers(len(pool)))]
        has_scope = bool(rng.random() >= no_scope_fraction)
        cl_ph = xray.random_centerline_phantom(rng)
        cl_base = frames.apply(sim.setup.base_from_phantom, cl_ph)
        tip_uv = sim.project_base(cl_base[-1:])[0][0] if has_scope else None
        occ = (xray.random_occlusion(rng, sim.config, tip_uv, sim.size_wh, sim.carm.pixel_mm_at_iso)
               if occlusion else None)
        fr = sim.render(cl_base, radius_mm, rng, occlusion=occ, scope=has_scope)
        yield LabelledFrame(fr.image, fr.tip_uv, fr.mask, has_scope, cl_base, name)


def make_training_set(pool, n: int, seed: int, *, input_px: int = 128, no_scope_fraction: float = 0.1,
                      occlusion: bool = True, with_tips: bool = False):
    """(N, s, s) float32 network inputs (normalised, downsampled) and (N, s, s) uint8 masks;
    with ``with_tips`` also (N, 2) tip positions in input pixels (NaN without a scope)."""
    import cv2

    from ctendo_cli.vision.preprocess import normalise_image

    xs, ys, ts = [], [], []
    for f in simulated_frames(pool, n, seed, no_scope_fraction=no_scope_fraction, occlusion=occlusion):
        img = normalise_image(f.image)
        h, w = img.shape
        s = max(w, h) / input_px
        size = (int(round(w / s)), int(round(h / s)))
        xs.append(cv2.resize(img, size, interpolation=cv2.INTER_AREA))
        m = cv2.resize(f.mask.astype(np.float32), size, interpolation=cv2.INTER_AREA)
        ys.append((m > 0.25).astype(np.uint8))
        ts.append((f.tip_uv + 0.5) / s - 0.5)
    if with_tips:
        return np.stack(xs).astype(np.float32), np.stack(ys), np.stack(ts)
    return np.stack(xs).astype(np.float32), np.stack(ys)



def generator_training_set(n: int, seed: int, *, input_px: int = 128, frame_px: int = 512,
                           n_heads: int = 4, anatomy_seeds=(), ct_paths=(), log=None):
    """``(X, Y, T)`` like :func:`make_training_set` from the randomised generator
    (:mod:`ctendo_cli.phantom.xray_random`): ``n`` frames of ``frame_px`` square, each downsampled
    to ``input_px`` (the learned segmenter's fixed scale, 512 -> 128), at the generator's random
    pixel sizes, backgrounds, distractors and display chains. Backgrounds: ``n_heads``
    procedural heads drawn from ``seed``, the anatomy phantoms of ``anatomy_seeds`` and the CTs
    in ``ct_paths``. Frames the generator draws with the scope bright are flipped back (the
    detector's ``invert`` setting handles polarity), so every input has the scope dark.
    """
    import cv2

    from ctendo_cli.phantom.xray_random import BackgroundBank, RandomXray, default_volumes
    from ctendo_cli.vision.preprocess import normalise_image

    rng = np.random.default_rng(seed)
    gen = RandomXray(BackgroundBank(default_volumes(rng, n_heads=n_heads, anatomy_seeds=anatomy_seeds,
                                                    ct_paths=ct_paths), rng))
    s = frame_px / input_px
    xs, ys, ts = [], [], []
    for k in range(n):
        f = gen.frame(rng, size_wh=(frame_px, frame_px))
        img = normalise_image(1.0 - f.image if f.inverted else f.image)
        xs.append(cv2.resize(img, (input_px, input_px), interpolation=cv2.INTER_AREA))
        m = cv2.resize(f.mask.astype(np.float32), (input_px, input_px), interpolation=cv2.INTER_AREA)
        ys.append((m > 0.25).astype(np.uint8))
        ts.append((f.tip_uv + 0.5) / s - 0.5)
        if log is not None and (k + 1) % 1000 == 0:
            log(f"generator: {k + 1}/{n} frames")
    return np.stack(xs).astype(np.float32), np.stack(ys), np.stack(ts)
