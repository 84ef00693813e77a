"""TRE/FRE/FLE formulas: FWM against the linearised covariance, and against Monte-Carlo."""

from __future__ import annotations

import numpy as np

from ctendo_cli import frames
from ctendo_cli.registration.rigid import fit_rigid
from ctendo_cli.registration.tre import (estimate_fle_mm, expected_fre_rms_mm, expected_norm_mm,
                                         fwm_tre_sq, tre_covariance)


def test_fwm_equals_trace_of_linearised_covariance():
    rng = np.random.default_rng(0)
    P = rng.uniform(-50, 50, (6, 3)) * [1.0, 0.6, 0.3]
    targets = rng.uniform(-300, 300, (10, 3))
    fwm = fwm_tre_sq(P, targets, 0.25)
    lin = np.trace(tre_covariance(P, targets, 0.25), axis1=1, axis2=2)
    np.testing.assert_allclose(lin, fwm, rtol=1e-10)


def test_expected_norm_of_isotropic_gaussian():
    # E|x| = sqrt(8 / (3 pi)) * RMS for an isotropic 3-D Gaussian.
    got = expected_norm_mm(np.eye(3) * 0.04)
    assert abs(got - np.sqrt(8 / (3 * np.pi)) * np.sqrt(0.12)) < 1e-8
    # Degenerate (1-D) case: E|x| = sqrt(2/pi) sigma.
    got = expected_norm_mm(np.diag([0.09, 0.0, 0.0]))
    assert abs(got - np.sqrt(2 / np.pi) * 0.3) < 1e-8


def test_single_body_monte_carlo_matches_fwm_and_fre():
    rng = np.random.default_rng(1)
    P = np.array([[-40, -60, -50], [80, -65, -40], [85, 60, -55], [-45, 55, -45], [20, 0, -90.0]])
    T = frames.random_rigid(rng, max_translation_mm=800.0)
    target = np.array([[150.0, 40.0, 200.0]])
    fle = 0.25
    err_sq, fre_sq, fle_sq = [], [], []
    for _ in range(2000):
        Q = frames.apply(T, P) + rng.normal(0, fle / np.sqrt(3), P.shape)
        fit = fit_rigid(P, Q)
        err_sq.append(np.sum((frames.apply(fit.ref_from_body, target) - frames.apply(T, target)) ** 2))
        fre_sq.append(fit.fre_rms_mm ** 2)
        fle_sq.append(estimate_fle_mm([fit.residuals_mm])[0] ** 2)
    tre_rms = np.sqrt(np.mean(err_sq))
    assert abs(tre_rms / np.sqrt(fwm_tre_sq(P, target, fle)[0]) - 1) < 0.05
    assert abs(np.sqrt(np.mean(fre_sq)) / expected_fre_rms_mm(len(P), fle) - 1) < 0.03
    assert abs(np.mean(fle_sq) / fle ** 2 - 1) < 0.05
