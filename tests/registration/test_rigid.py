"""Point-set registration: exact recovery, reflection guard, weights, outlier rejection."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from ctendo_cli import frames
from ctendo_cli.registration.rigid import (check_marker_geometry, fit_rigid, fit_rigid_robust,
                                           transform_error)

seeds = st.integers(min_value=0, max_value=2**32 - 1)


@settings(max_examples=60, deadline=None)
@given(seed=seeds, n=st.integers(min_value=3, max_value=12))
def test_random_rigid_motion_is_recovered(seed, n):
    rng = np.random.default_rng(seed)
    P = rng.uniform(-80, 80, size=(n, 3))
    T = frames.random_rigid(rng, max_translation_mm=1000.0)
    fit = fit_rigid(P, frames.apply(T, P))
    rot, tr = transform_error(fit.ref_from_body, T)
    assert rot < 1e-9 and tr < 1e-9
    assert fit.residuals_mm.max() < 1e-9
    assert frames.is_rigid(fit.ref_from_body, tol=1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=seeds)
def test_transform_composed_with_its_inverse_is_identity(seed):
    T = frames.random_rigid(np.random.default_rng(seed), max_translation_mm=1000.0)
    for M in (T @ frames.invert(T), frames.invert(T) @ T):
        rot, tr = transform_error(M, np.eye(4))
        assert rot < 1e-12 and tr < 1e-9


def test_reflection_guard_returns_a_proper_rotation():
    rng = np.random.default_rng(1)
    # A flat marker set measured mirrored: the unconstrained least-squares optimum is a
    # reflection; the guard must still return det +1.
    P = np.column_stack([rng.uniform(-50, 50, (6, 2)), rng.normal(0, 0.05, 6)])
    Q = P * np.array([1.0, 1.0, -1.0])
    fit = fit_rigid(P, Q)
    assert np.linalg.det(fit.ref_from_body[:3, :3]) > 0.999
    assert frames.is_rigid(fit.ref_from_body)


def test_zero_weight_ignores_a_marker():
    rng = np.random.default_rng(2)
    P = rng.uniform(-50, 50, (6, 3))
    T = frames.random_rigid(rng)
    Q = frames.apply(T, P)
    Q[2] += [7.0, -3.0, 2.0]
    w = np.ones(6)
    w[2] = 0.0
    rot, tr = transform_error(fit_rigid(P, Q, weights=w).ref_from_body, T)
    assert rot < 1e-12 and tr < 1e-9
    rot_u, tr_u = transform_error(fit_rigid(P, Q).ref_from_body, T)
    assert tr_u > 0.1  # unweighted, the displaced marker does pull the fit


def test_transform_error_is_accurate_for_tiny_angles():
    rot, _ = transform_error(np.eye(4), frames.rot_z(3e-11))
    assert abs(rot - 3e-11) < 1e-15


def test_collinear_and_too_few_markers_are_refused():
    line = np.column_stack([np.linspace(0, 100, 5), np.zeros(5), np.zeros(5)])
    assert "collinear" in check_marker_geometry(line + [0, 0.01, 0], collinear_tol_mm=1.0)
    assert "at least 3" in check_marker_geometry(line[:2], collinear_tol_mm=1.0)
    tri = np.array([[0, 0, 0], [100, 0, 0], [0, 50, 0.0]])
    assert check_marker_geometry(tri, collinear_tol_mm=1.0) is None


def test_leave_one_out_drops_only_the_displaced_marker():
    rng = np.random.default_rng(3)
    hits = 0
    for _ in range(200):
        P = rng.uniform(-60, 60, (5, 3))
        T = frames.random_rigid(rng)
        Q = frames.apply(T, P) + rng.normal(0, 0.25 / np.sqrt(3), (5, 3))
        k = int(rng.integers(5))
        v = rng.normal(size=3)
        Q[k] += 5.0 * v / np.linalg.norm(v)
        r = fit_rigid_robust(P, Q, threshold_mm=1.0, collinear_tol_mm=1.0, fle_mm=0.25)
        hits += [x.index for x in r.rejected] == [k]
    assert hits >= 198


def test_leave_one_out_keeps_clean_markers():
    rng = np.random.default_rng(4)
    dropped = 0
    for _ in range(300):
        P = rng.uniform(-60, 60, (5, 3))
        Q = frames.apply(frames.random_rigid(rng), P) + rng.normal(0, 0.25 / np.sqrt(3), (5, 3))
        dropped += len(fit_rigid_robust(P, Q, threshold_mm=1.0, collinear_tol_mm=1.0, fle_mm=0.25).rejected)
    assert dropped == 0


def test_four_markers_displaced_normal_to_a_triangle_is_flagged_ambiguous():
    P = np.array([[0.0, 0, 0], [80, 0, 0], [0, 70, 0], [30, 30, 60]])
    Q = P.copy()
    # Marker 3 moves normal to the plane of markers 0, 1, 3: to first order only its distance
    # to marker 2 changes, so dropping marker 2 explains the data about as well.
    n = np.cross(P[1] - P[0], P[3] - P[0])
    Q[3] += 5.0 * n / np.linalg.norm(n)
    r = fit_rigid_robust(P, Q, threshold_mm=1.0, collinear_tol_mm=1.0, fle_mm=0.25)
    assert len(r.rejected) == 1 and r.rejected[0].ambiguous
    Q = P.copy()
    Q[3] += [3.0, -3.0, 3.0]  # a generic direction is not ambiguous
    r = fit_rigid_robust(P, Q, threshold_mm=1.0, collinear_tol_mm=1.0, fle_mm=0.25)
    assert [x.index for x in r.rejected] == [3] and not r.rejected[0].ambiguous
