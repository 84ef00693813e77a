"""The whole bench: exact recovery without noise; predicted TRE/FRE against 1000 Monte-Carlo draws;
a 5 mm displaced marker found and dropped."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli import frames
from ctendo_cli.registration.bench import register_bench
from ctendo_cli.registration.config import RegisterConfig
from ctendo_cli.registration.montecarlo import monte_carlo, without_markers
from ctendo_cli.registration.rigid import transform_error
from ctendo_cli.registration.tre import expected_fre_rms_mm

# A target in the maxillary sinus and a nostril -> ostium -> target path on gamma_p (phantom
# frame, mm), shaped like the planner's output for the default phantom.
TARGET_PHANTOM = np.array([48.0, 22.0, 0.0])
PATH_PHANTOM = np.column_stack([np.linspace(0.0, 48.0, 25),
                                22.0 * np.linspace(0.0, 1.0, 25) ** 2, np.zeros(25)])

FLE = 0.25
N_DRAWS = 1000
OUTLIERS = {("endo", "E2"): 5.0, ("phantom", "P3"): 5.0, ("carm", "C4"): 5.0}


def _mc(bench, config, *, markers=None, outliers=None, seed=0):
    pts = np.vstack([TARGET_PHANTOM, PATH_PHANTOM])
    return monte_carlo(markers or bench.markers, bench.base_from_endo,
                       base_from_phantom=bench.setup.base_from_phantom,
                       phantom_from_carm=bench.setup.phantom_from_carm, points_phantom=pts,
                       config=config, fle_mm=FLE, n_draws=N_DRAWS, seed=seed, outliers=outliers)


@pytest.fixture(scope="module")
def predicted(bench):
    return register_bench(bench.markers, bench.base_from_endo, config=RegisterConfig(fle_mm=FLE),
                          targets_phantom={"target": TARGET_PHANTOM}, path_phantom=PATH_PHANTOM)


@pytest.fixture(scope="module")
def clean_mc(bench):
    return _mc(bench, RegisterConfig(fle_mm=FLE))


def test_noise_free_recovers_every_transform(bench):
    reg = register_bench(bench.markers, bench.base_from_endo, config=RegisterConfig())
    s = bench.setup
    truth = {("base", "phantom"): s.base_from_phantom, ("phantom", "carm"): s.phantom_from_carm,
             ("base", "carm"): s.base_from_carm, ("base", "camera"): s.base_from_camera,
             ("base", "endo"): bench.base_from_endo,
             ("endo", "phantom"): frames.invert(bench.base_from_endo) @ s.base_from_phantom}
    for (a, b), T in truth.items():
        rot, tr = transform_error(reg.graph.get(a, b), T)
        assert rot < 1e-9 and tr < 1e-9, (a, b, rot, tr)
    assert len(reg.truth_error) == 6
    assert all(e["rotation_rad"] < 1e-9 and e["translation_mm"] < 1e-9
               for e in reg.truth_error.values())
    z = s.phantom_from_carm[:3, 2]
    assert abs(reg.plane["image_plane_angle_deg"] - np.degrees(np.arccos(z[2]))) < 1e-9
    assert reg.rejected() == []
    assert reg.cross_check["rms_at_markers_mm"] < 1e-9


def test_monte_carlo_tre_matches_prediction(predicted, clean_mc):
    for chain, errors in (("base_from_phantom", clean_mc.tre_base_from_phantom_mm),
                          ("phantom_from_carm", clean_mc.tre_phantom_from_carm_mm)):
        pred = predicted.tre[chain]["targets"]["target"]
        mc_rms = np.sqrt(np.mean(errors[:, 0] ** 2))
        mc_mean = np.mean(errors[:, 0])
        assert abs(mc_rms / pred["rms_mm"] - 1) < 0.10, (chain, mc_rms, pred)
        assert abs(mc_mean / pred["mean_mm"] - 1) < 0.10, (chain, mc_mean, pred)
        path_rms = np.sqrt(np.mean(errors[:, 1:] ** 2, axis=0))
        assert abs(path_rms.max() / predicted.tre[chain]["path"]["max_rms_mm"] - 1) < 0.10


def test_monte_carlo_fre_and_fle_match_expectation(bench, clean_mc):
    for f, body in bench.markers.bodies.items():
        fre_rms = np.sqrt(np.mean(clean_mc.fre_rms_mm[f] ** 2))
        assert abs(fre_rms / expected_fre_rms_mm(len(body.ids), FLE) - 1) < 0.10, f
    assert abs(np.sqrt(np.mean(clean_mc.fle_estimate_mm ** 2)) / FLE - 1) < 0.05
    false_drops = sum(len(r) for rr in clean_mc.rejected.values() for r in rr)
    assert false_drops <= 0.005 * N_DRAWS


def test_displaced_marker_is_dropped_and_result_unharmed(bench, clean_mc):
    cfg = RegisterConfig(fle_mm=FLE)
    bad = _mc(bench, cfg, outliers=OUTLIERS, seed=1)
    for (f, mid) in OUTLIERS:
        rate = np.mean([r == [mid] for r in bad.rejected[f]])
        assert rate >= 0.99, (f, rate)
    ideal = _mc(bench, cfg, markers=without_markers(bench.markers, set(OUTLIERS)), seed=1)
    rms = lambda e: float(np.sqrt(np.mean(e[:, 0] ** 2)))  # noqa: E731
    assert abs(rms(bad.tre_base_from_phantom_mm) / rms(ideal.tre_base_from_phantom_mm) - 1) < 0.05
    # ... and close to all markers being good (one fewer marker per body costs a little).
    assert rms(bad.tre_base_from_phantom_mm) < 1.25 * rms(clean_mc.tre_base_from_phantom_mm)
    # Without rejection the displaced markers do spoil it.
    kept = _mc(bench, RegisterConfig(fle_mm=FLE, reject_outliers=False), outliers=OUTLIERS, seed=1)
    assert rms(kept.tre_base_from_phantom_mm) > 2 * rms(clean_mc.tre_base_from_phantom_mm)


def test_wrong_body_model_and_cross_check_are_warned(bench):
    from dataclasses import replace

    p = bench.markers.bodies["phantom"]
    scaled = replace(bench.markers, bodies={**bench.markers.bodies,
                                            "phantom": replace(p, body_mm=p.body_mm * 1.03)})
    reg = register_bench(scaled, bench.base_from_endo,
                         config=RegisterConfig(fle_mm=FLE, reject_outliers=False))
    assert any(w.startswith("phantom: FRE") for w in reg.extra["warnings"])
    # A base_from_endo 10 mm off (wrong q or kinematics) shows in the base-target cross-check
    # (noise alone gives ~1.6 mm RMS there: the endoscope markers are far from the base target).
    reg = register_bench(bench.markers, frames.trans(10.0, 0, 0) @ bench.base_from_endo,
                         config=RegisterConfig(fle_mm=FLE))
    assert abs(reg.cross_check["rms_at_markers_mm"] - 10.0) < 1e-6
    assert any(w.startswith("cross-check") for w in reg.extra["warnings"])
    clean = register_bench(bench.markers, bench.base_from_endo, config=RegisterConfig(fle_mm=FLE))
    assert clean.extra["warnings"] == []
