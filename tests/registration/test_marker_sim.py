"""The marker simulator's error model: a static error per marker plus jitter per frame."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli.phantom.marker_sim import simulate_default_bench
from ctendo_cli.registration.config import MarkerSimConfig


def _measured(config: MarkerSimConfig, seed: int) -> list[np.ndarray]:
    """Every marker's (frames, 3) camera-frame measurements, in a fixed order."""
    payload, _ = simulate_default_bench(config=config, seed=seed)
    return [np.asarray(m["measured_mm"], dtype=float)
            for body in payload["bodies"].values() for m in body["markers"]]


@pytest.mark.parametrize("jitter, static, n_frames", [(0.5, 0.0, 25), (0.0, 0.3, 25), (0.4, 0.2, 16)])
def test_averaging_removes_the_jitter_but_not_the_static_error(jitter, static, n_frames):
    cfg = MarkerSimConfig(fle_mm=jitter, fle_static_mm=static, frames=n_frames)
    clean = MarkerSimConfig(fle_mm=0.0, fle_static_mm=0.0, frames=1)
    errs = [np.linalg.norm(m.mean(axis=0) - c[0])
            for seed in range(12)
            for m, c in zip(_measured(cfg, seed), _measured(clean, seed))]
    expected = np.sqrt(static ** 2 + jitter ** 2 / n_frames)
    assert abs(np.sqrt(np.mean(np.square(errs))) / expected - 1) < 0.12


def test_static_error_is_shared_by_the_frames_of_a_marker():
    cfg = MarkerSimConfig(fle_mm=0.0, fle_static_mm=0.5, frames=5)
    for m in _measured(cfg, 3):
        assert np.ptp(m, axis=0).max() < 1e-9        # no jitter: every frame the same
    payload, _ = simulate_default_bench(config=cfg, seed=3)
    assert payload["truth"]["fle_static_mm"] == 0.5 and payload["truth"]["frames"] == 5
