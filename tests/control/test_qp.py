"""QP controller: back ends agree, constraints hold, dampers never let a body point cross d_safe."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli.control.config import QpConfig
from ctendo_cli.control.controller import Entry, QpController, speed_polytope
from ctendo_cli.control.qp_backends import INF, available_solvers, make_backend


class LinearScope:
    """An 11-joint test model: the tip is ``p0 + M q``; body points trail it along -x.

    Body point at arc length s: ``p0 + J(s) q - s x``, where J(s) equals the tip's M for the
    arm part (joints 0..6) and fades with s for the endoscope part (joints 7..10), like a
    scope whose distal joints move only the distal points.
    """

    n = 11
    n_arm = 7

    def __init__(self, seed: int = 0):
        rng = np.random.default_rng(seed)
        self.M = rng.normal(size=(3, 11)) * np.r_[np.full(7, 50.0), np.full(4, 10.0)]
        self.p0 = np.zeros(3)
        self.q_min = np.full(11, -1.0)
        self.q_max = np.full(11, 1.0)
        self.qd_max = np.full(11, 0.5)
        self.scope_radius_mm = 1.5
        self.scope_length_mm = 200.0

    def tip_position_jacobian(self, q):
        return self.p0 + self.M @ q, self.M.copy()

    def _jac(self, s):
        J = np.repeat(self.M[None], len(s), axis=0)
        fade = np.clip(1.0 - np.asarray(s) / 20.0, 0.0, 1.0)
        J[:, :, 7:] *= fade[:, None, None]
        return J

    def body_points(self, q, s):
        s = np.asarray(s, dtype=float)
        return self.p0 + self._jac(s) @ np.asarray(q) - s[:, None] * np.array([1.0, 0.0, 0.0])

    def body_points_jacobians(self, q, s):
        return self.body_points(q, s), self._jac(s)


class Slab:
    """Corridor |y| < half_mm along x (SDF = half - |y|), base frame."""

    def __init__(self, half_mm: float):
        self.half = half_mm

    def distance(self, p):
        return self.half - np.abs(np.asarray(p)[:, 1])

    def distance_and_gradient(self, p):
        p = np.asarray(p)
        g = np.zeros_like(p)
        g[:, 1] = -np.sign(p[:, 1])
        g[p[:, 1] == 0, 1] = -1.0
        return self.distance(p), g


def _random_qp(rng, n=14, m_in=30):
    H = np.diag(rng.uniform(0.5, 2.0, n))
    f = rng.normal(size=n)
    A = rng.normal(size=(3, n))
    b = rng.normal(size=3)
    G = rng.normal(size=(m_in, n))
    h = rng.uniform(0.5, 2.0, m_in)
    h[::5] = INF  # inactive rows
    lb, ub = np.full(n, -1.0), np.full(n, 1.0)
    lb[-2:], ub[-2:] = -INF, INF
    return H, f, A, b, G, h, lb, ub


def test_backends_agree_on_random_qps():
    rng = np.random.default_rng(3)
    solvers = available_solvers()
    assert "clarabel" in solvers and "daqp" in solvers
    for trial in range(5):
        prob = _random_qp(rng)
        xs = {}
        for name in solvers:
            be = make_backend(name, 14, 3, 30)
            sol = be.solve(*prob)
            assert sol.ok, (name, sol.status)
            xs[name] = sol.x
            # a second solve on the same back end (the update path) gives the same answer
            sol2 = be.solve(*prob)
            assert sol2.ok and np.allclose(sol2.x, sol.x, atol=1e-5)
        ref = xs["daqp"]
        for name, x in xs.items():
            assert np.allclose(x, ref, atol=2e-4), name


def test_infeasible_qp_is_reported_not_returned():
    H, f, A, b, G, h, lb, ub = _random_qp(np.random.default_rng(0))
    G[0] = 0.0
    G[0, 0] = 1.0
    h[0] = -5.0  # x0 <= -5 with lb[0] = -1: infeasible
    for name in available_solvers():
        sol = make_backend(name, 14, 3, 30).solve(H, f, A, b, G, h, lb, ub)
        assert not sol.ok and sol.x is None, name


@pytest.mark.parametrize("solver", ["clarabel", "daqp"])
def test_task_tracked_and_limits_respected(solver):
    model = LinearScope()
    cfg = QpConfig(solver=solver, n_body_points=5)
    ctrl = QpController(model, None, None, config=cfg, d_o_mm=0.5)
    q = np.zeros(11)
    v = np.array([1.0, -0.5, 0.3])
    res = ctrl.tick(q, v)
    assert res.ok
    assert np.allclose(model.M @ res.q_dot, v, atol=1e-3)
    # a request beyond the speed limit is capped by the polytope, inside the 5 mm/s ball
    for _ in range(200):
        res = ctrl.tick(q, np.array([50.0, 0.0, 0.0]))
    tip_v = model.M @ res.q_dot
    assert np.linalg.norm(tip_v) <= cfg.v_max_mm_s + 1e-6
    assert np.linalg.norm(tip_v) >= cfg.v_max_mm_s / speed_polytope()[1] - 1e-3
    assert np.all(np.abs(res.q_dot) <= cfg.velocity_scale * model.qd_max + 1e-9)


def test_joint_limit_damper_never_crosses_a_limit():
    model = LinearScope()
    cfg = QpConfig(solver="daqp")
    ctrl = QpController(model, None, None, config=cfg, d_o_mm=0.5)
    q = np.zeros(11)
    direction = model.M[:, 0] / np.linalg.norm(model.M[:, 0])
    for _ in range(3000):  # push the tip where joint 0 wants to go, for 30 s
        res = ctrl.tick(q, 5.0 * direction)
        assert res.ok
        q = q + res.q_dot * cfg.dt_s
        assert np.all(q <= model.q_max) and np.all(q >= model.q_min)


@pytest.mark.parametrize("solver", ["clarabel", "daqp", "quadprog"])
def test_dampers_keep_body_points_out_of_the_walls(solver):
    """Drive the tip into the wall of a slab corridor: no body point ever gets below d_o."""
    model = LinearScope(seed=1)
    field = Slab(half_mm=3.0)
    cfg = QpConfig(solver=solver, n_body_points=8, follow_weight=0.0, body_motion_weight=0.0,
                   lag_compensation_s=0.0)
    entry = Entry(np.array([-1000.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    ctrl = QpController(model, field, entry, config=cfg, d_o_mm=0.5, s_from_tip_mm=np.linspace(0, 30, 8))
    q = np.zeros(11)
    d_safe = 0.5 + model.scope_radius_mm
    worst = np.inf
    slack_seen = 0.0
    for _ in range(1500):
        res = ctrl.tick(q, np.array([0.5, 3.0, 0.0]))  # toward the +y wall
        assert res.ok, res.status
        q = q + res.q_dot * cfg.dt_s
        pts = model.body_points(q, np.linspace(0, 30, 61))
        worst = min(worst, float(np.min(field.distance(pts))))
        slack_seen = max(slack_seen, res.slack_norm_mm_s)
    assert worst >= d_safe - 1e-3, worst          # never crossed d_o
    assert worst < d_safe + 0.3                    # ... and it really went to the wall
    assert slack_seen > 1.0                        # the task was refused, not the constraint


@pytest.mark.parametrize("slack_margin, margin", [(0.5, 0.5), (2.0, 0.9)])
def test_slack_margin_uses_only_the_room_the_plan_leaves(slack_margin, margin):
    """Path on the slab's centre line (clearance 3): the dampers keep d_safe + the margin,
    capped at the path's clearance - d_safe - slack_keep (0.9 here), so the path stays free."""
    model = LinearScope(seed=1)
    field = Slab(half_mm=3.0)
    cfg = QpConfig(solver="clarabel", n_body_points=8, follow_weight=0.0, body_motion_weight=0.0,
                   lag_compensation_s=0.0, slack_margin_mm=slack_margin, slack_keep_mm=0.1)
    entry = Entry(np.array([-1000.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    path = np.column_stack([np.linspace(-100.0, 100.0, 21), np.zeros(21), np.zeros(21)])
    ctrl = QpController(model, field, entry, config=cfg, d_o_mm=0.5,
                        s_from_tip_mm=np.linspace(0, 30, 8), path_base=path)
    np.testing.assert_allclose(ctrl.screen.slack_margin(path[:3] + [0.0, 1.0, 0.0]), margin)
    q = np.zeros(11)
    d_keep = 0.5 + model.scope_radius_mm + margin
    worst = np.inf
    for _ in range(1500):
        res = ctrl.tick(q, np.array([0.5, 3.0, 0.0]))  # toward the +y wall
        assert res.ok, res.status
        q = q + res.q_dot * cfg.dt_s
        worst = min(worst, float(np.min(field.distance(model.body_points(q, np.linspace(0, 30, 61))))))
    assert d_keep - 1e-3 <= worst < d_keep + 0.3, worst


def test_solver_failure_holds_the_robot():
    model = LinearScope()
    ctrl = QpController(model, None, None, config=QpConfig(solver="daqp"), d_o_mm=0.5)

    class Broken:
        name = "broken"

        def solve(self, *a):
            from ctendo_cli.control.qp_backends import QpSolution

            return QpSolution(False, None, "broken", 0.0)

    ctrl.backend = Broken()
    res = ctrl.tick(np.zeros(11), np.array([1.0, 0.0, 0.0]))
    assert not res.ok and np.all(res.q_dot == 0.0)


class Funnel:
    """Cavity past the entry plane x = 0, widening inward: SDF = 3 + 0.1 x - |y| (base frame)."""

    def distance(self, p):
        p = np.asarray(p)
        return 3.0 + 0.1 * np.maximum(p[:, 0], 0.0) - np.abs(p[:, 1])

    def distance_and_gradient(self, p):
        p = np.asarray(p)
        g = np.zeros_like(p)
        g[:, 0] = np.where(p[:, 0] > 0, 0.1, 0.0)
        g[:, 1] = np.where(p[:, 1] >= 0, -1.0, 1.0)
        return self.distance(p), g


def test_the_entry_rim_is_kept_while_new_shaft_slides_in():
    """Insert along +x while pushing toward +y: the tightest spot is the rim at the entry,
    which every new shaft point passes. A damper on the material point there is satisfied
    by moving inward (where the funnel widens) and lets the next point enter closer; the
    crossing-point damper keeps the rim at d_safe."""
    model = LinearScope(seed=2)
    cfg = QpConfig(solver="clarabel", n_body_points=6, follow_weight=0.0, body_motion_weight=0.0,
                   lag_compensation_s=0.0)
    entry = Entry(np.zeros(3), np.array([1.0, 0.0, 0.0]))
    ctrl = QpController(model, Funnel(), entry, config=cfg, d_o_mm=0.5,
                        s_from_tip_mm=np.linspace(0, 60, 6))
    model.p0 = np.array([5.0, 0.0, 0.0])   # the tip 5 mm past the entry
    q = np.zeros(11)
    d_safe = 0.5 + model.scope_radius_mm
    worst = np.inf
    s = np.linspace(0, 60, 241)
    for _ in range(1000):
        res = ctrl.tick(q, np.array([3.0, 1.0, 0.0]))
        assert res.ok, res.status
        q = q + res.q_dot * cfg.dt_s
        pts = model.body_points(q, s)
        inside = pts[:, 0] >= 0.0
        worst = min(worst, float(np.min(Funnel().distance(pts[inside]))))
    assert model.body_points(q, [0.0])[0, 0] > 25.0   # it did insert
    assert worst >= d_safe - 0.02, worst
    assert worst < d_safe + 0.3, worst                 # ... pressed against the rim


def test_recovery_after_an_infeasible_solve_keeps_a_bounded_acceleration_window():
    """A failed first solve is retried with the acceleration window ``accel_retry_scale``
    times wider, never with the acceleration limits dropped (that made the whole arm swing
    in one tick)."""
    model = LinearScope(seed=1)
    cfg = QpConfig(solver="clarabel", n_body_points=8, follow_weight=0.0, body_motion_weight=0.0)
    entry = Entry(np.array([-1000.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    ctrl = QpController(model, Slab(half_mm=3.0), entry, config=cfg, d_o_mm=0.5,
                        s_from_tip_mm=np.linspace(0, 30, 8))
    real = ctrl.backend
    calls = []

    class FailFirst:
        name = "fail-first"

        def solve(self, H, f, A, b, G, h, lb, ub):
            from ctendo_cli.control.qp_backends import QpSolution

            calls.append((lb.copy(), ub.copy()))
            if len(calls) % 2 == 1:
                return QpSolution(False, None, "infeasible (test)", 0.0)
            return real.solve(H, f, A, b, G, h, lb, ub)

    q = np.zeros(11)
    prev = np.zeros(11)
    ctrl.backend = FailFirst()
    step = np.r_[np.full(7, cfg.arm_accel_rad_s2), np.full(4, cfg.endo_accel_rad_s2)] * cfg.dt_s
    for _ in range(20):
        res = ctrl.tick(q, np.array([5.0, 0.0, 0.0]))
        assert res.ok and res.status.startswith("braked")
        assert np.all(np.abs(res.q_dot - prev) <= cfg.accel_retry_scale * step + 1e-9)
        prev = res.q_dot
        q = q + res.q_dot * cfg.dt_s
    assert len(calls) == 40


def test_acceleration_window_outside_the_safety_bounds_moves_one_step():
    """A joint whose previous command the limit damper now forbids gets the part of the
    safe range next to it, one step wide (not the whole velocity range)."""
    model = LinearScope()
    cfg = QpConfig(solver="daqp")
    ctrl = QpController(model, None, None, config=cfg, d_o_mm=0.5)
    q = np.zeros(11)
    q[0] = model.q_max[0] - cfg.joint_limit_margin_rad - 0.01   # ub = k * 0.01 = 0.02 rad/s
    q_dot_prev = np.zeros(11)
    q_dot_prev[0] = 0.4                                          # far above it
    lb, ub = ctrl.limits.bounds(q, q_dot_prev)
    step = cfg.arm_accel_rad_s2 * cfg.dt_s
    ub_safe = cfg.joint_limit_gain_per_s * 0.01
    assert ub[0] == pytest.approx(ub_safe)
    assert lb[0] == pytest.approx(ub_safe - step)


def test_polyline_index_nearest_sample_is_within_half_a_step_of_the_foot():
    """exact <= |sample - p| <= sqrt(exact^2 + step^2/4), and the tangent is its segment's."""
    from ctendo_cli.control.screen import PolylineIndex
    from ctendo_cli.control.session import distance_to_polyline

    rng = np.random.default_rng(4)
    poly = np.cumsum(rng.normal(size=(40, 3)) * [3.0, 2.0, 0.5], axis=0)
    poly = np.vstack([poly[0] - 500.0 * (poly[1] - poly[0]) / np.linalg.norm(poly[1] - poly[0]), poly])
    pts = poly[rng.integers(1, len(poly), 300)] + rng.normal(scale=2.0, size=(300, 3))
    step = 0.5
    foot, tang, j = PolylineIndex(poly, step_mm=step).closest(pts)
    exact = distance_to_polyline(pts, poly)
    got = np.linalg.norm(pts - foot, axis=1)
    assert np.all(got >= exact - 1e-9)
    assert np.all(got <= np.sqrt(exact ** 2 + step ** 2 / 4) + 1e-9)
    seg = poly[j + 1] - poly[j]
    np.testing.assert_allclose(tang, seg / np.linalg.norm(seg, axis=1, keepdims=True))
    # the foot lies on its segment
    t = np.einsum("mk,mk->m", foot - poly[j], seg) / np.einsum("mk,mk->m", seg, seg)
    np.testing.assert_allclose(poly[j] + t[:, None] * seg, foot, atol=1e-9)
    assert np.all((t >= -1e-9) & (t <= 1 + 1e-9))


def test_a_tick_that_cannot_brake_in_time_brakes_harder_instead_of_holding():
    """A tip moving at 5 mm/s toward a wall that enters the dampers' reach: the acceleration
    limits cannot brake it within one tick to the approach speed the damper allows, so the
    problem is infeasible as posed (every solver failed on such states, and the tick held).
    The retry widens the acceleration window: the damper holds, and the command stays within
    the wider window."""
    model = LinearScope(3)
    cfg = QpConfig(solver="daqp", n_body_points=4, follow_weight=0.0, body_motion_weight=0.0,
                   smooth_weight=0.0, lag_compensation_s=0.0)
    ctrl = QpController(model, Slab(10.0), None, config=cfg, d_o_mm=0.5,
                        s_from_tip_mm=np.array([0.0, 5.0, 10.0, 15.0]))
    v_toward = np.array([0.0, 5.0, 0.0])
    ctrl.q_dot_prev = np.linalg.lstsq(model.M, v_toward, rcond=None)[0]
    gap = 0.1  # mm inside the influence distance's start: the damper allows xi * gap / d_i
    model.p0 = np.array([0.0, 10.0 - (ctrl.d_safe_mm + gap), 0.0])
    allowed = cfg.damper_gain_mm_s * gap / cfg.influence_mm
    lb, ub = ctrl.limits.bounds(np.zeros(11), ctrl.q_dot_prev)
    forced = float(np.sum(np.where(model.M[1] > 0, model.M[1] * lb, model.M[1] * ub)))
    assert forced > allowed + 0.05  # the slowest approach the window permits beats the damper
    lb_w, ub_w = ctrl.limits.bounds(np.zeros(11), ctrl.q_dot_prev, accel_scale=cfg.accel_retry_scale)
    res = ctrl.tick(np.zeros(11), v_toward)
    assert res.ok and res.status.startswith("braked") and res.n_active_dampers >= 1
    assert np.all(res.q_dot >= lb_w - 1e-7) and np.all(res.q_dot <= ub_w + 1e-7)
    assert float(model.M[1] @ res.q_dot) <= allowed + 1e-6       # the damper held


def test_a_tick_too_fast_for_the_widened_window_brakes_toward_rest_instead_of_holding():
    """With an acceleration window too narrow even when widened, no motion near the previous
    one keeps the damper, not even at "no closer": the last retry stretches the window to
    zero, so the joints brake as hard as needed (none speeds up) and the tick does not hold."""
    model = LinearScope(3)
    cfg = QpConfig(solver="daqp", n_body_points=4, follow_weight=0.0, body_motion_weight=0.0,
                   smooth_weight=0.0, lag_compensation_s=0.0, arm_accel_rad_s2=0.01,
                   endo_accel_rad_s2=0.01, accel_retry_scale=1.0)
    ctrl = QpController(model, Slab(10.0), None, config=cfg, d_o_mm=0.5,
                        s_from_tip_mm=np.array([0.0, 5.0, 10.0, 15.0]))
    v_toward = np.array([0.0, 5.0, 0.0])
    prev = np.linalg.lstsq(model.M, v_toward, rcond=None)[0]
    ctrl.q_dot_prev = prev.copy()
    model.p0 = np.array([0.0, 10.0 - (ctrl.d_safe_mm - 0.05), 0.0])   # just inside d_safe
    res = ctrl.tick(np.zeros(11), v_toward)
    assert res.ok and res.status.startswith("braked to rest"), res.status
    assert float(model.M[1] @ res.q_dot) <= 1e-6                      # no closer to the wall
    step = 0.01 * cfg.dt_s
    lo, hi = np.minimum(prev - step, 0.0), np.maximum(prev + step, 0.0)
    assert np.all(res.q_dot >= lo - 1e-7) and np.all(res.q_dot <= hi + 1e-7)  # none sped up


def test_a_short_screen_still_constrains_n_body_points():
    """A scope span shorter than n_body_points screen steps: the screen holds at least as many
    samples as points to constrain (each tick constrains exactly n_body_points)."""
    model = LinearScope(1)
    cfg = QpConfig(solver="daqp", n_body_points=12, follow_weight=0.0, lag_compensation_s=0.0)
    ctrl = QpController(model, Slab(3.0), None, config=cfg, d_o_mm=0.5,
                        s_from_tip_mm=np.array([0.0, 1.0, 2.0]))
    assert len(ctrl.screen.s_dense) >= 12
    res = ctrl.tick(np.zeros(11), np.array([0.5, 3.0, 0.0]))
    assert res.ok
