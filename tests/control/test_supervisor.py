"""Supervisor: offset fusion with latency, gating, re-acquisition, degradation, stuck joints."""

from __future__ import annotations

import numpy as np

from ctendo_cli import frames
from ctendo_cli.control.config import SupervisorConfig
from ctendo_cli.control.status import Status
from ctendo_cli.control.supervisor import JointHistory, Measurement, Supervisor

BFP = frames.trans(500.0, 20.0, 100.0) @ frames.rot_z(0.4)
TRUE_OFFSET_PLANE = np.array([0.8, -0.6])  # what the model is off by, in the plane


def tip_model(q):
    """A model whose tip moves with q[0], q[1] in the phantom plane (z = 0.3 mm above)."""
    return frames.apply(BFP, np.array([[10.0 * q[0], 10.0 * q[1], 0.3]]))[0]


def true_plane_xy(q):
    return np.array([10.0 * q[0], 10.0 * q[1]]) + TRUE_OFFSET_PLANE


def meas(t, xy, digest=None, found=True):
    return Measurement(t, found, None if xy is None else np.asarray(xy, float), None,
                       digest if digest is not None else str(t).encode())


def make(**kw):
    return Supervisor(tip_model, BFP, config=SupervisorConfig(**kw), nominal_age_s=0.25)


def test_joint_history_interpolates_and_clamps():
    h = JointHistory()
    h.append(0.0, np.zeros(2))
    h.append(1.0, np.array([2.0, 4.0]))
    assert np.allclose(h.at(0.25), [0.5, 1.0])
    assert np.allclose(h.at(-1.0), [0.0, 0.0]) and np.allclose(h.at(5.0), [2.0, 4.0])


def test_offset_uses_joints_at_acquisition_time_and_predicts_between_images():
    sup = make(bias_alpha=1.0)
    q_at = lambda t: np.array([0.1 * t, 0.05 * t])  # noqa: E731  the robot moves
    for k in range(30):
        sup.record_joints(0.01 * k, q_at(0.01 * k))
    # two frames exposed at 0.05 and 0.12 s, arriving 0.1 s later (latency)
    for ta in (0.05, 0.12):
        ev, _ = sup.on_measurement(meas(ta, true_plane_xy(q_at(ta))), ta + 0.1)
    assert ev is None
    # prediction now (t = 0.29) = model(q now) + offset: equals the truth in the plane
    est = sup.tip_estimate(q_at(0.29))
    est_plane = frames.apply(frames.invert(BFP), est[None])[0]
    assert np.allclose(est_plane[:2], true_plane_xy(q_at(0.29)), atol=1e-9)
    assert abs(est_plane[2] - 0.3) < 1e-9  # out of plane: the model's


def test_gate_rejects_outliers_and_reacquires_a_consistent_jump():
    sup = make(bias_alpha=1.0, max_consecutive_outliers=4)
    q = np.zeros(2)
    sup.record_joints(0.0, q)
    for k, t in enumerate((0.1, 0.2)):
        sup.on_measurement(meas(t, true_plane_xy(q)), t)
    b0 = sup.bias_base.copy()
    ev, _ = sup.on_measurement(meas(0.3, true_plane_xy(q) + [8.0, 0.0]), 0.3)
    assert ev == Status.GATED_OUTLIER and np.allclose(sup.bias_base, b0)
    ev, _ = sup.on_measurement(meas(0.35, true_plane_xy(q) + [0.5, 0.0]), 0.35)  # small: fused
    assert ev is None
    # a false structure at a fixed place while the scope stands still: consistent, but
    # never re-acquired (the scope did not move)
    for k in range(6):
        ev, _ = sup.on_measurement(meas(0.4 + 0.05 * k, true_plane_xy(q) + [4.0, 0.0]), 0.4 + 0.05 * k)
    assert ev == Status.GATED_OUTLIER and sup.counts["reacquired"] == 0
    # the scope really slipped 4 mm and keeps moving: the offsets agree, so it re-acquires
    for k in range(4):
        t = 0.8 + 0.05 * k
        q = np.array([0.05 * (k + 1), 0.0])
        sup.record_joints(t, q)
        ev, _ = sup.on_measurement(meas(t, true_plane_xy(q) + [4.0, 0.0]), t)
    assert ev is None and sup.counts["reacquired"] == 1
    p = frames.apply(frames.invert(BFP), sup.tip_estimate(q)[None])[0]
    assert np.allclose(p[:2], true_plane_xy(q) + [4.0, 0.0], atol=1e-9)


def test_initial_offset_needs_agreement_and_plausibility():
    sup = make()
    q = np.zeros(2)
    sup.record_joints(0.0, q)
    far = true_plane_xy(q) + [20.0, 0.0]   # a false detection (anatomy), twice
    assert sup.on_measurement(meas(0.1, far), 0.1)[0] == Status.GATED_OUTLIER
    assert sup.on_measurement(meas(0.2, far), 0.2)[0] == Status.GATED_OUTLIER
    assert sup.bias_base is None
    assert sup.speed(0.2) == (0.0, Status.HOLD_NO_MEASUREMENT)  # never moves without one
    sup.on_measurement(meas(0.3, true_plane_xy(q)), 0.3)
    sup.on_measurement(meas(0.4, true_plane_xy(q)), 0.4)
    assert sup.bias_base is not None


def test_frozen_stale_and_missing_frames_are_dropped():
    sup = make(max_image_age_s=0.5)
    sup.record_joints(0.0, np.zeros(2))
    assert sup.on_measurement(meas(0.1, [0, 0], digest=b"a"), 0.1)[0] is not Status.FROZEN_FRAME
    assert sup.on_measurement(meas(0.2, [0, 0], digest=b"a"), 0.2)[0] == Status.FROZEN_FRAME
    assert sup.on_measurement(meas(0.3, [0, 0], digest=b"b"), 1.0)[0] == Status.STALE_FRAME
    assert sup.on_measurement(meas(0.4, None, digest=b"c", found=False), 0.45)[0] == Status.NO_DETECTION
    assert sup.counts["frozen"] == 1 and sup.counts["stale"] == 1 and sup.counts["not_found"] == 1


def test_degrades_slow_hold_creep_then_stop_without_images():
    sup = make(slow_after_s=0.5, hold_after_s=2.0, stop_after_s=10.0, creep_scale=0.1,
               creep_s=0.5, creep_period_s=2.0)
    q = np.zeros(2)
    sup.record_joints(0.0, q)
    sup.on_measurement(meas(0.0, true_plane_xy(q)), 0.0)
    sup.on_measurement(meas(0.05, true_plane_xy(q)), 0.05)
    assert sup.speed(0.2) == (1.0, Status.OK)
    assert sup.speed(0.4) == (1.0, Status.PREDICTED)
    scale, st = sup.speed(1.0)
    assert st == Status.SLOWED and scale == sup.cfg.slow_scale
    assert sup.speed(2.5) == (0.0, Status.HOLD_NO_MEASUREMENT)
    assert sup.speed(3.8) == (0.1, Status.SLOWED)     # creeping phase of the recovery
    assert sup.speed(10.5) == (0.0, Status.STOPPED_NO_MEASUREMENT)


def test_solver_failures_hold_then_stop():
    sup = make(max_solver_failures=3)
    assert sup.on_solve(False) == Status.HOLD_SOLVER_FAILED
    assert sup.on_solve(True) is None
    assert [sup.on_solve(False) for _ in range(3)][-1] == Status.STOPPED_SOLVER


def test_stuck_joint_detected_after_it_persists():
    sup = Supervisor(tip_model, BFP, config=SupervisorConfig(stuck_window_s=0.5, stuck_persist_s=0.2),
                     n_joints=2, dt_s=0.01)
    q = np.zeros(2)
    found = None
    for k in range(150):
        t = 0.01 * k
        sup.record_joints(t, q)
        new = sup.check_stuck(t, q)
        if new.any() and found is None:
            found = (t, np.flatnonzero(new).tolist())
        cmd = np.array([0.2, 0.2])
        sup.record_command(t, cmd, 0.01)
        q = q + np.array([0.2, 0.0]) * 0.01  # joint 1 does not move
    assert found is not None and found[1] == [1]
    assert 0.5 <= found[0] <= 1.0
    assert sup.stuck.tolist() == [False, True]
