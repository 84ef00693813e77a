"""The 11-DOF system: FK, Jacobians against finite differences, body points, compensation, IK."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.kinematics.endoscope import tip_and_wrist
from ctendo_cli.kinematics.system import Compensation, load_compensation, solve_ik


def _numeric(f, q, eps=1e-6):
    cols = []
    for i in range(len(q)):
        d = np.zeros_like(q)
        d[i] = eps
        cols.append((f(q + d) - f(q - d)) / (2 * eps))
    return np.stack(cols, axis=-1)


def _independent_tip(system, q):
    """Tip by a plain product of every transform of eq. 1-4 (one 4x4 per notch)."""
    e = system.endoscope
    c = system.compensation
    qe = q[7:] * (1 + c.k_c)
    T = system.arm.base_from_flange(q[:7]) @ frames.trans(0, 0, e.shaft_length_mm)
    T = T @ frames.rot_z(c.theta_rz)
    h = e.flexible_length_mm / e.n_notch_pairs
    for _ in range(e.n_notch_pairs):
        T = T @ frames.rot_y(qe[0] / e.n_notch_pairs) @ frames.trans(0, 0, h / 2)
        T = T @ frames.rot_x(qe[1] / e.n_notch_pairs) @ frames.trans(0, 0, h / 2)
    T = T @ frames.trans(0, 0, e.wrist_d_c_mm) @ frames.rot_x(qe[2]) @ frames.rot_y(qe[3])
    return T @ frames.trans(0, 0, e.wrist_d_f_mm)


@pytest.mark.parametrize("which", ["system", "system_comp"])
def test_fk_matches_product_of_transforms(which, request, random_q):
    system = request.getfixturevalue(which)
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = random_q(system, rng)
        np.testing.assert_allclose(system.base_from_tip(q), _independent_tip(system, q), atol=1e-8)
        assert frames.is_rigid(system.base_from_tip(q))


@pytest.mark.parametrize("which", ["system", "system_comp"])
def test_jacobians_match_finite_differences(which, request, random_q):
    system = request.getfixturevalue(which)
    rng = np.random.default_rng(2)
    s = np.concatenate([[0.0, 2.5, 5.0, 6.5, 8.0], np.linspace(8.0, 28.0, 17),
                        [40.0, 120.0, system.scope_length_mm]])
    for _ in range(8):
        q = random_q(system, rng)
        p, J = system.body_points_jacobians(q, s)
        Jn = _numeric(lambda x: system.body_points(x, s), q)
        np.testing.assert_allclose(J, Jn, atol=1e-5 * max(1.0, np.abs(J).max()))
        pt, Jt = system.tip_position_jacobian(q)
        np.testing.assert_allclose(pt, p[0], atol=1e-12)
        np.testing.assert_allclose(Jt, _numeric(lambda x: system.base_from_tip(x)[:3, 3], q),
                                   atol=1e-5 * np.abs(Jt).max())
        # Angular Jacobian of the tip: d(tip z axis)/dq = omega x z.
        T, _, Jw = system.tip_jacobian(q)
        Jz = _numeric(lambda x: system.base_from_tip(x)[:3, 2], q)
        np.testing.assert_allclose(np.cross(Jw.T, T[:3, 2]).T, Jz, atol=1e-6)


def test_body_points_follow_the_centreline(system, random_q):
    rng = np.random.default_rng(3)
    q = random_q(system, rng, 0.8)
    e = system.endoscope
    L = system.scope_length_mm
    assert L == pytest.approx(e.shaft_length_mm + e.flexible_length_mm + e.wrist_d_c_mm
                              + e.wrist_d_f_mm)
    line = system.centerline(q, n=2001)
    # Sampled at the joints (segment ends), the polyline's length is the scope length.
    ends = L - np.concatenate([[0.0], np.cumsum(system.geometry.segment_lengths)])
    joints = system.body_points(q, np.clip(ends, 0.0, L))
    assert np.sum(np.linalg.norm(np.diff(joints, axis=0), axis=1)) == pytest.approx(L, rel=1e-9)
    assert np.linalg.norm(np.diff(line, axis=0), axis=1).max() < 1.01 * L / 2000
    np.testing.assert_allclose(line[0], system.base_from_flange(q)[:3, 3], atol=1e-9)
    np.testing.assert_allclose(line[-1], system.base_from_tip(q)[:3, 3], atol=1e-9)
    np.testing.assert_allclose(system.body_points(q, [e.wrist_d_f_mm])[0], system.wrist_point(q),
                               atol=1e-9)
    flex_base = system.body_points(q, [L - e.shaft_length_mm])[0]
    np.testing.assert_allclose(flex_base, system.base_from_endo(q)[:3, 3], atol=1e-9)
    # Shaft points depend on the arm joints only.
    s_shaft = np.linspace(L - e.shaft_length_mm, L, 7)
    _, J = system.body_points_jacobians(q, s_shaft)
    assert np.abs(J[:, :, 7:]).max() < 1e-12 and np.abs(J[:, :, :7]).max() > 1.0
    with pytest.raises(ValueError):
        system.body_points(q, [L + 1.0])


def test_straight_scope_points_along_flange_z(system):
    q = np.zeros(11)
    q[:7] = [0.1, -0.4, 0.2, 1.2, 0.0, 0.6, 0.3]
    T = system.base_from_flange(q)
    tip = system.base_from_tip(q)
    np.testing.assert_allclose(tip[:3, 3], T[:3, 3] + system.scope_length_mm * T[:3, 2], atol=1e-9)
    np.testing.assert_allclose(tip[:3, 2], T[:3, 2], atol=1e-12)


def test_compensation_semantics(system, random_q):
    comp = Compensation.paper()
    np.testing.assert_allclose(comp.k_c, [0.7255, 0.7255, 0.3435, 0.7793])
    assert comp.theta_rz == 0.0597
    plant = system.with_compensation(comp)
    rng = np.random.default_rng(4)
    q = random_q(system, rng, 0.5)
    # Commanding q_e' on the compensated plant == commanding q_e' (1 + k_c) with theta_rz
    # on the nominal one; the marker frame {O_E} does not move with the compensation.
    q_geo = q.copy()
    q_geo[7:] *= 1 + comp.k_c
    rolled = system.with_compensation(Compensation(comp.theta_rz, np.zeros(4)))
    np.testing.assert_allclose(plant.base_from_tip(q), rolled.base_from_tip(q_geo), atol=1e-9)
    np.testing.assert_allclose(plant.base_from_endo(q), system.base_from_endo(q), atol=1e-12)
    # The roll moves the tip (it is identifiable from a tip marker) ...
    q_bent = np.zeros(11)
    q_bent[7] = 0.8
    d = np.linalg.norm(rolled.base_from_tip(q_bent)[:3, 3] - system.base_from_tip(q_bent)[:3, 3])
    assert d > 0.5
    # ... and the batched marker-frame model agrees with the system.
    E = plant.base_from_endo(q)
    tip_e, wrist_e = tip_and_wrist(system.geometry, (q[7:] * comp.gains)[None], comp.theta_rz)
    np.testing.assert_allclose(frames.apply(E, tip_e[0]), plant.base_from_tip(q)[:3, 3], atol=1e-9)
    np.testing.assert_allclose(frames.apply(E, wrist_e[0]), plant.wrist_point(q), atol=1e-9)


def test_load_compensation_roundtrip_and_errors(tmp_path):
    from ctendo_cli.io.artifacts import CALIBRATION, write_json

    p = tmp_path / "calibration.json"
    write_json(p, CALIBRATION, {"theta_rz": 0.05, "k_c": [0.1, 0.2, 0.3, 0.4], "std_error": {},
                                "condition_number": 1.0, "rmse_tip_after_mm": 0.2, "n_poses": 20})
    c = load_compensation(p)
    assert c.theta_rz == 0.05 and c.k_c.tolist() == [0.1, 0.2, 0.3, 0.4]
    write_json(p, CALIBRATION, {"theta_rz": 0.05, "k_c": [0.1, 0.2, 0.3], "std_error": {},
                                "condition_number": 1.0, "rmse_tip_after_mm": 0.2, "n_poses": 20})
    with pytest.raises(CtendoError, match="k_c"):
        load_compensation(p)


def test_limits_and_scope_figures(system):
    assert system.n == 11
    assert system.q_min.shape == system.q_max.shape == system.qd_max.shape == (11,)
    assert np.all(system.q_min < system.q_max) and np.all(system.qd_max > 0)
    assert system.scope_radius_mm == 1.5
    e = system.endoscope
    assert e.max_curvature_per_mm == pytest.approx(np.deg2rad(90.0) / 20.0)
    assert e.d_o_mm == 0.5 and e.scope_diameter_mm == 3.0


def test_solve_ik_reaches_pose_within_limits(system):
    q0 = np.array([0.0, -0.4, 0.0, 1.2, 0.0, 0.6, 0.0, 0, 0, 0, 0])
    p = np.array([560.0, 0.0, 260.0])
    for axis, endo in (([1.0, 0.0, 0.0], np.zeros(4)), ([1.0, 0.2, -0.5], None)):
        a = np.asarray(axis) / np.linalg.norm(axis)
        q = solve_ik(system, p, a, q0, endo_q=endo)
        T = system.base_from_tip(q)
        assert np.linalg.norm(T[:3, 3] - p) < 1e-3
        assert np.arccos(np.clip(T[:3, 2] @ a, -1, 1)) < 1e-3
        assert np.all(q >= system.q_min) and np.all(q <= system.q_max)
        if endo is not None:
            np.testing.assert_array_equal(q[7:], endo)
    with pytest.raises(CtendoError, match="IK did not reach"):
        solve_ik(system, np.array([5000.0, 0, 0]), np.array([1.0, 0, 0]), q0, restarts=1,
                 max_iter=50)
