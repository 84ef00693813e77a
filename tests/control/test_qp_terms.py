"""Each QP term's rows and costs against a case computed by hand (3 joints: 2 arm, 1 endoscope)."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli.control.config import QpConfig
from ctendo_cli.control.qp_backends import INF
from ctendo_cli.control.qp_terms import (BodyMotion, DistanceDampers, FollowTheLeader,
                                         JointEffort, JointLimits, QpProblem, TickState,
                                         TipSpeedPolytope, TipTask, speed_polytope)
from ctendo_cli.control.screen import BodyGeometry

J_TIP = np.array([[1.0, 2.0, 3.0],
                  [0.0, 1.0, 0.0],
                  [0.0, 0.0, 1.0]])


def _body(**kw) -> BodyGeometry:
    m = len(kw.get("d_mm", []))
    base = dict(d_mm=np.zeros(m), grad=np.zeros((m, 3)), J_body=np.zeros((m, 3, 3)),
                constrained=np.ones(m, bool), margin_mm=np.zeros(m), min_clearance_mm=np.inf,
                J_follow=np.zeros((0, 3, 3)), follow=np.zeros(0, bool),
                follow_error_mm=np.zeros((0, 3)), follow_tangent=np.zeros((0, 3)))
    base.update(kw)
    return BodyGeometry(**base)


def _tick(body=None, *, q=None, q_dot_prev=None, x_dot=(1.0, 2.0, 3.0), speed_scale=1.0):
    return TickState(np.zeros(3) if q is None else np.asarray(q, float),
                     np.zeros(3) if q_dot_prev is None else np.asarray(q_dot_prev, float),
                     np.asarray(x_dot, float), speed_scale, J_TIP, body)


def test_problem_rows_are_claimed_once_and_reset_restores_the_constant_part():
    qp = QpProblem(3, 3, 3, 4)
    assert qp.in_rows(3) == slice(0, 3) and qp.in_rows(1) == slice(3, 4)
    with pytest.raises(ValueError, match="4 in rows; 5 claimed"):
        qp.in_rows(1)
    qp.H_const[0, 0] = 2.0
    qp.H[:] = 7.0
    qp.f[:] = 7.0
    qp.reset()
    assert qp.H[0, 0] == 2.0 and qp.H.sum() == 2.0 and not qp.f.any()


def test_joint_effort_is_eq7_cost_with_arm_and_endoscope_weights_and_smoothing():
    qp = QpProblem(3, 3, 3, 0)
    cfg = QpConfig(arm_weight=1.0, endo_weight=0.02, smooth_weight=0.5)
    term = JointEffort(qp, 2, cfg)
    qp.reset()
    term.add(qp, _tick(q_dot_prev=[0.2, -0.4, 1.0]))
    np.testing.assert_allclose(qp.H[:3, :3], np.diag([1.5, 1.5, 0.52]))
    np.testing.assert_allclose(qp.f, [-0.1, 0.2, -0.5, 0, 0, 0])


def test_tip_task_is_the_soft_equality_with_a_scaled_slack():
    qp = QpProblem(3, 3, 3, 0)
    task = TipTask(qp, QpConfig(slack_weight=100.0))     # c = 1/sqrt(100) = 0.1
    qp.reset()
    task.add(qp, _tick(x_dot=[1.0, 2.0, 3.0]))
    np.testing.assert_allclose(qp.A_eq, np.hstack([J_TIP, -0.1 * np.eye(3)]))
    np.testing.assert_allclose(qp.b_eq, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(qp.H[3:, 3:], np.eye(3))
    # s = c s~: a solved s~ of (3, 4, 0) is |s| = 0.1 * 5 mm/s
    assert task.slack_norm(np.array([0, 0, 0, 3.0, 4.0, 0.0])) == pytest.approx(0.5)


def test_distance_dampers_rows_by_hand():
    """d_s = 2, xi = 2, d_i = 2, push back <= 1 mm/s; five points."""
    cfg = QpConfig(damper_gain_mm_s=2.0, influence_mm=2.0, recover_mm_s=1.0)
    qp = QpProblem(3, 3, 3, 5)
    dampers = DistanceDampers(qp, 5, d_safe_mm=2.0, config=cfg)
    grad = np.tile([0.0, -1.0, 0.0], (5, 1))        # the wall at +y
    grad[4] = 0.0                                   # off the grid: no gradient
    J = np.stack([J_TIP * (k + 1) for k in range(5)])
    body = _body(d_mm=np.array([3.0, 5.0, 1.0, 3.0, 3.0]), grad=grad, J_body=J,
                 constrained=np.array([True, True, True, False, True]),
                 margin_mm=np.array([0.5, 0.0, 0.0, 0.0, 0.0]))
    qp.reset()
    dampers.add(qp, _tick(body))
    # point 0: d_s = 2.5 (margin), 3 < 2.5 + 2 -> -grad'J q_dot = (row y of J) <= 2 (3 - 2.5)/2
    np.testing.assert_allclose(qp.G[0, :3], J[0][1])
    assert qp.h[0] == pytest.approx(0.5)
    # point 1: 5 >= 2 + 2, out of reach; point 3 not inserted; point 4 no gradient
    for k in (1, 3, 4):
        assert qp.h[k] == INF and not qp.G[k].any()
    # point 2: inside d_s: 2 (1 - 2)/2 = -1, capped at the push-back speed -1
    np.testing.assert_allclose(qp.G[2, :3], J[2][1])
    assert qp.h[2] == pytest.approx(-1.0)
    assert dampers.n_active == 2
    dampers.relax(qp)                               # "no closer": -1 -> 0, 0.5 kept
    np.testing.assert_allclose(qp.h, [0.5, INF, 0.0, INF, INF])


def test_follow_the_leader_pulls_across_the_path_only():
    cfg = QpConfig(follow_weight=50.0, follow_gain_per_s=2.0)
    qp = QpProblem(3, 3, 3, 0)
    J1 = np.array([[1.0, 0.0, 2.0], [0.0, 1.0, 1.0], [1.0, 1.0, 0.0]])
    J0 = np.eye(3)                                   # a point near the tip: not pulled
    body = _body(J_follow=np.stack([J0, J1]), follow=np.array([False, True]),
                 follow_error_mm=np.array([[0.0, 0.5, 0.0]]),
                 follow_tangent=np.array([[1.0, 0.0, 0.0]]))
    qp.reset()
    FollowTheLeader(cfg).add(qp, _tick(body))
    P = np.diag([0.0, 1.0, 1.0])                    # across the tangent x
    np.testing.assert_allclose(qp.H[:3, :3], 50.0 * (P @ J1).T @ (P @ J1))
    np.testing.assert_allclose(qp.f[:3], -50.0 * (P @ J1).T @ (2.0 * np.array([0.0, 0.5, 0.0])))
    # a joint motion that moves the point along the path costs nothing
    along = np.linalg.solve(J1, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(qp.H[:3, :3] @ along, 0.0, atol=1e-12)


def test_body_motion_is_the_mean_squared_point_speed():
    cfg = QpConfig(body_motion_weight=3.0)
    qp = QpProblem(3, 3, 3, 0)
    J1, J2 = J_TIP, np.arange(9.0).reshape(3, 3)
    qp.reset()
    BodyMotion(cfg).add(qp, _tick(_body(J_follow=np.stack([J1, J2]))))
    np.testing.assert_allclose(qp.H[:3, :3], 3.0 / 2 * (J1.T @ J1 + J2.T @ J2))


def test_tip_speed_polytope_rows_lie_inside_the_ball_and_hold_0_886_v_max():
    cfg = QpConfig(v_max_mm_s=5.0)
    qp = QpProblem(3, 3, 3, 26)
    TipSpeedPolytope(qp, cfg).add(qp, _tick(speed_scale=0.5))
    dirs, r = speed_polytope()
    assert r == pytest.approx(1.1281, abs=1e-4)
    np.testing.assert_allclose(qp.G[:, :3], dirs @ J_TIP)
    np.testing.assert_allclose(qp.h, 5.0 / r * 0.5 + 1e-9)
    u = np.random.default_rng(0).normal(size=(2000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    assert np.all(dirs @ (0.886 * 5.0 * u).T <= 5.0 / r + 1e-9)       # allowed everywhere
    assert np.all(np.max(dirs @ (1.0001 * 5.0 * u).T, axis=0) > 5.0 / r)  # nothing beyond v_max


def test_joint_limits_by_hand():
    """q in [-1, 1], margin 0.02, k = 2/s, qd_max 0.5 (x 0.95), accel 2 (arm) and 5 rad/s^2
    (endoscope) at dt 0.01."""
    cfg = QpConfig(joint_limit_gain_per_s=2.0, joint_limit_margin_rad=0.02, velocity_scale=0.95,
                   arm_accel_rad_s2=2.0, endo_accel_rad_s2=5.0)
    qp = QpProblem(3, 3, 3, 0)
    lim = JointLimits(qp, -np.ones(3), np.ones(3), np.full(3, 0.5), 2, dt_s=0.01, config=cfg)
    # joint 0 near its upper limit, at rest: ub = 2 (0.98 - 0.97) = 0.02; window +-0.02
    # joint 1 beyond the margin (q = 1.0): must move back: ub = 2 (0.98 - 1.0) = -0.04; the
    #   window around 0 misses it, so [ub - step, ub] = [-0.06, -0.04]
    # joint 2 (endoscope) moving at 0.3: window 0.3 +- 0.05, velocity 0.475 * 0.5 = 0.2375
    #   below the window: [0.2375 - 0.05, 0.2375]
    lb, ub = lim.bounds(np.array([0.97, 1.0, 0.0]), np.array([0.0, 0.0, 0.3]), 0.5)
    np.testing.assert_allclose(lb, [-0.02, -0.06, 0.1875])
    np.testing.assert_allclose(ub, [0.02, -0.04, 0.2375])
    lb, ub = lim.bounds(np.zeros(3), np.zeros(3), accel_scale=4.0)   # a retry's wider window
    np.testing.assert_allclose(ub, [0.08, 0.08, 0.2])
    # to rest: joint 2's window [0.25, 0.35] stretched to 0, within the safe [-0.475, 0.475]
    lb, ub = lim.bounds(np.zeros(3), np.array([0.0, 0.0, 0.3]), to_rest=True)
    np.testing.assert_allclose(lb, [-0.02, -0.02, 0.0])
    np.testing.assert_allclose(ub, [0.02, 0.02, 0.35])
    lim.locked[1] = True
    lim.add(qp, _tick(q=np.zeros(3)))
    np.testing.assert_allclose(qp.lb[:3], [-0.02, 0.0, -0.05])
    np.testing.assert_allclose(qp.ub[:3], [0.02, 0.0, 0.05])
    assert np.all(qp.lb[3:] == -INF)                # the slack is free
