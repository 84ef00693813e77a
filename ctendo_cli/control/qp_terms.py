"""The terms of the per-tick QP, each adding its rows or costs to one preallocated problem.

The problem (:class:`QpProblem`) is in the back ends' form (:mod:`.qp_backends`)::

    min  1/2 x' H x + f' x   s.t.  A_eq x = b_eq,  G x <= h,  lb <= x <= ub

over ``x = [q_dot (n) rad/s, s~ (3)]``. Its arrays are allocated once; each tick
:meth:`QpProblem.reset` restores the constant part and every term writes its share:

- :class:`JointEffort` (eq. 7's cost): ``q_dot' A q_dot / 2`` (+ ``mu |q_dot - q_dot_prev|^2 / 2``);
- :class:`TipTask` (eq. 7's task, soft): ``J q_dot - c s~ = x_dot`` and ``|s~|^2 / 2``;
- :class:`DistanceDampers` (eq. 7's ``> d_o``): ``-grad_j' J_j q_dot <= xi (d_j - d_s) / d_i``;
- :class:`FollowTheLeader`: ``w/f sum_k |P_k J_k q_dot - k_f e_k|^2 / 2``;
- :class:`BodyMotion`: ``w/k sum_k |J_k q_dot|^2 / 2``;
- :class:`TipSpeedPolytope`: ``N J q_dot <= v_max / r``;
- :class:`JointLimits` (eq. 7's bounds): ``lb <= q_dot <= ub`` from the position, velocity
  and acceleration limits.

A term reads the tick's state (:class:`TickState`) and nothing else, so each can be checked
row by row against a hand-computed case (``tests/control/test_qp_terms.py``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ctendo_cli.control.config import QpConfig
from ctendo_cli.control.qp_backends import INF, QpBackend, QpSolution
from ctendo_cli.control.screen import BodyGeometry


@dataclass
class TickState:
    """What the terms read in one tick (base frame, mm, rad, s).

    Attributes
    ----------
    q : (n,) rad
        The joints the constraints are set up at (measured + lag compensation).
    q_dot_prev : (n,) rad/s
        The previous command.
    x_dot : (3,) mm/s
        Requested tip velocity.
    speed_scale : float
        Fraction of the speed limits the supervisor allows now.
    J_tip : (3, n) mm/rad
        Tip position Jacobian.
    body : BodyGeometry or None
        The clearance screen (None without a clearance field).
    """

    q: np.ndarray
    q_dot_prev: np.ndarray
    x_dot: np.ndarray
    speed_scale: float
    J_tip: np.ndarray
    body: BodyGeometry | None


class QpProblem:
    """The arrays of one QP of fixed size, allocated once and refilled every tick.

    Parameters
    ----------
    n : int
        Joint velocities (the first ``n`` variables).
    n_slack, m_eq, m_in : int
        Slack variables after them, equality rows, inequality rows. Terms claim their rows
        with :meth:`eq_rows` / :meth:`in_rows` when they are built.
    """

    def __init__(self, n: int, n_slack: int, m_eq: int, m_in: int):
        nx = n + n_slack
        self.n = n
        self.H_const = np.zeros((nx, nx))
        self.H = np.zeros((nx, nx))
        self.f = np.zeros(nx)
        self.A_eq = np.zeros((m_eq, nx))
        self.b_eq = np.zeros(m_eq)
        self.G = np.zeros((m_in, nx))
        self.h = np.full(m_in, INF)
        self.lb = np.full(nx, -INF)
        self.ub = np.full(nx, INF)
        self._next = {"eq": 0, "in": 0}
        self._size = {"eq": m_eq, "in": m_in}

    def _rows(self, kind: str, m: int) -> slice:
        start = self._next[kind]
        if start + m > self._size[kind]:
            raise ValueError(f"the QP has {self._size[kind]} {kind} rows; {start + m} claimed")
        self._next[kind] = start + m
        return slice(start, start + m)

    def eq_rows(self, m: int) -> slice:
        """Claim ``m`` equality rows."""
        return self._rows("eq", m)

    def in_rows(self, m: int) -> slice:
        """Claim ``m`` inequality rows."""
        return self._rows("in", m)

    def reset(self) -> None:
        """Back to the constant part: the costs that change per tick are added again."""
        np.copyto(self.H, self.H_const)
        self.f.fill(0.0)

    def solve(self, backend: QpBackend) -> QpSolution:
        return backend.solve(self.H, self.f, self.A_eq, self.b_eq, self.G, self.h, self.lb, self.ub)


def _joint_split(n: int, n_arm: int, arm: float, endo: float) -> np.ndarray:
    """(n,) ``arm`` for the arm joints, ``endo`` for the endoscope joints after them."""
    out = np.full(n, float(endo))
    out[:n_arm] = arm
    return out


class JointEffort:
    """Eq. 7's cost ``q_dot' A q_dot / 2``, ``A = diag(arm_weight x n_arm, endo_weight x ...)``,
    plus ``smooth_weight |q_dot - q_dot_prev|^2 / 2``.

    Per radian an arm joint moves the tip a lever of hundreds of mm and an endoscope joint
    tens of mm, so a small endoscope weight lets bending take its share.
    """

    def __init__(self, qp: QpProblem, n_arm: int, config: QpConfig):
        n = qp.n
        self.mu = config.smooth_weight
        qp.H_const[:n, :n] += np.diag(_joint_split(n, n_arm, config.arm_weight, config.endo_weight))
        qp.H_const[:n, :n] += self.mu * np.eye(n)

    def add(self, qp: QpProblem, tick: TickState) -> None:
        if self.mu > 0:
            qp.f[: qp.n] -= self.mu * tick.q_dot_prev


class TipTask:
    """Eq. 7's ``J q_dot = x_dot``, kept feasible with a slack ``s`` weighted ``w |s|^2 / 2``.

    The slack is solved for scaled, ``s = c s~`` with ``c = 1/sqrt(w)``, so its Hessian block
    is the identity: the same optimum, far better conditioned for first-order solvers (osqp).
    When the inequalities forbid the requested tip motion the tip moves as close to it as
    they allow, and ``q_dot = 0`` is always feasible from a safe state. ``x_dot`` is
    ``gain (x_target - x_actual)`` (:mod:`.tracking`): the paper's sign would drive the tip
    away from its target.
    """

    def __init__(self, qp: QpProblem, config: QpConfig):
        self.rows = qp.eq_rows(3)
        self.c = 1.0 / np.sqrt(config.slack_weight)
        self.slack = slice(qp.n, qp.n + 3)
        qp.H_const[self.slack, self.slack] = np.eye(3)
        qp.A_eq[self.rows, self.slack] = -self.c * np.eye(3)

    def add(self, qp: QpProblem, tick: TickState) -> None:
        qp.A_eq[self.rows, : qp.n] = tick.J_tip
        qp.b_eq[self.rows] = tick.x_dot

    def slack_norm(self, x: np.ndarray) -> float:
        """|s| mm/s: how much of the requested tip velocity the constraints refused."""
        return float(np.linalg.norm(x[self.slack])) * self.c


class DistanceDampers:
    """Eq. 7's ``||p_obstacle - g^j(q)|| > d_o``, ``j = 1..delta``, as velocity dampers.

    With ``d_j`` the clearance of body point ``j`` (SDF of the centreline), ``d_s = d_o +
    radius + margin_j`` and influence distance ``d_i``, the row
    ``-grad(d_j)' J_j q_dot <= xi (d_j - d_s) / d_i`` is added when ``d_j < d_s + d_i``; in
    discrete time, with ``xi dt / d_i < 1``, the first-order distance never drops below
    ``d_s``. Inside ``d_s`` (only after a model error) the row asks for a push back of at
    most ``recover_mm_s``. A point off the CT grid reads as deep in the wall with no
    gradient: its row would be ``0 <= negative``, so it gets none.
    """

    def __init__(self, qp: QpProblem, m: int, *, d_safe_mm: float, config: QpConfig):
        self.rows = qp.in_rows(m)
        self.d_safe_mm = float(d_safe_mm)
        self.xi = config.damper_gain_mm_s
        self.d_i = config.influence_mm
        self.recover = config.recover_mm_s
        self.n_active = 0

    def add(self, qp: QpProblem, tick: TickState) -> None:
        b = tick.body
        d_s = self.d_safe_mm + b.margin_mm
        has_grad = np.einsum("mk,mk->m", b.grad, b.grad) > 1e-12
        active = b.constrained & has_grad & (b.d_mm < d_s + self.d_i)
        rhs = np.maximum(self.xi * (b.d_mm - d_s) / self.d_i, -self.recover)
        rows = -np.einsum("mk,mkj->mj", b.grad, b.J_body)
        qp.G[self.rows, : qp.n] = np.where(active[:, None], rows, 0.0)
        qp.h[self.rows] = np.where(active, rhs, INF)
        self.n_active = int(active.sum())

    def relax(self, qp: QpProblem) -> None:
        """Every active damper at "no closer" (a push-back request can be infeasible after a
        model error)."""
        h = qp.h[self.rows]
        np.maximum(h, 0.0, out=h, where=h < INF)


class FollowTheLeader:
    """Inserted body points behind the tip pulled onto the planned path, across it only:
    ``w / f sum_k |P_k J_k q_dot - k_f e_k|^2 / 2`` with ``P_k = I - t_k t_k'`` (``t_k`` the
    path's tangent, ``e_k`` the cross-track error), so insertion along the path is free.

    Without it the minimum-norm solution pivots the scope about the tip until a damper
    stops it at a wall.
    """

    def __init__(self, config: QpConfig):
        self.w = config.follow_weight
        self.gain = config.follow_gain_per_s

    def add(self, qp: QpProblem, tick: TickState) -> None:
        b = tick.body
        k = len(b.follow_tangent)
        if k == 0:
            return
        n = qp.n
        J = b.J_follow[b.follow]
        t = b.follow_tangent
        PJ = J - t[:, :, None] * np.einsum("ka,kai->ki", t, J)[:, None, :]   # (k, 3, n)
        PJ = PJ.reshape(-1, n)
        w = self.w / k
        qp.H[:n, :n] += w * (PJ.T @ PJ)
        qp.f[:n] -= w * (PJ.T @ (self.gain * b.follow_error_mm).ravel())


class BodyMotion:
    """The mean squared speed of the follow points in the cost,
    ``w / k sum_k |J_k q_dot|^2 / 2``: the redundancy is spent moving as little of the
    scope as possible (bend the tip rather than sweep the shaft; no rolling a bent scope)."""

    def __init__(self, config: QpConfig):
        self.w = config.body_motion_weight

    def add(self, qp: QpProblem, tick: TickState) -> None:
        n = qp.n
        J = tick.body.J_follow
        Jr = J.reshape(-1, n)
        qp.H[:n, :n] += (self.w / len(J)) * (Jr.T @ Jr)


@lru_cache(maxsize=1)
def speed_polytope() -> tuple[np.ndarray, float]:
    """Unit directions (26, 3) and the circumradius factor ``r`` of ``{v : N v <= 1}``."""
    dirs = np.array([v for v in itertools.product((-1, 0, 1), repeat=3) if any(v)], dtype=float)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    from scipy.spatial import HalfspaceIntersection

    hs = HalfspaceIntersection(np.hstack([dirs, -np.ones((len(dirs), 1))]), np.zeros(3))
    return dirs, float(np.linalg.norm(hs.intersections, axis=1).max())


class TipSpeedPolytope:
    """``|J q_dot| <= v_max`` as a polytope a linear solver takes: ``N J q_dot <= v_max / r``
    over 26 directions ``N`` (axes, face and body diagonals). ``r`` = 1.128 is the polytope's
    circumradius, so it lies inside the ball of radius ``v_max`` and holds at least
    ``0.886 v_max`` in every direction. Scaled by the supervisor's ``speed_scale``.
    """

    def __init__(self, qp: QpProblem, config: QpConfig):
        self.dirs, r = speed_polytope()
        self.rows = qp.in_rows(len(self.dirs))
        self.v_rows = config.v_max_mm_s / r

    def add(self, qp: QpProblem, tick: TickState) -> None:
        qp.G[self.rows, : qp.n] = self.dirs @ tick.J_tip
        qp.h[self.rows] = self.v_rows * max(tick.speed_scale, 0.0) + 1e-9


class JointLimits:
    """Eq. 7's joint position limits, with the velocity and acceleration limits, as bounds.

    - position: a joint-space damper ``k (q_min + m - q) <= q_dot <= k (q_max - m - q)``
      (gain ``k`` 1/s, margin ``m``), which a lagging servo (``k * lag < 1``) never
      overshoots; a joint outside the margin may only move back inside;
    - velocity: ``|q_dot| <= velocity_scale * qd_max * speed_scale``;
    - acceleration: ``|q_dot - q_dot_prev| <= a_max dt`` (times ``accel_scale`` on a retry);
      where that window misses the safe range (a limit damper closing in faster than the
      joint may decelerate), the part of the safe range next to it, one step wide: the
      safety bounds always win, and the command still changes by about one step;
    - joints the supervisor locked (stuck) are held at zero.
    """

    def __init__(self, qp: QpProblem, q_min, q_max, qd_max, n_arm: int, *, dt_s: float,
                 config: QpConfig):
        self.q_lo = np.asarray(q_min, dtype=float) + config.joint_limit_margin_rad
        self.q_hi = np.asarray(q_max, dtype=float) - config.joint_limit_margin_rad
        self.v_max = config.velocity_scale * np.asarray(qd_max, dtype=float)
        self.k = config.joint_limit_gain_per_s
        self.step = _joint_split(qp.n, n_arm, config.arm_accel_rad_s2, config.endo_accel_rad_s2) * dt_s
        self.locked = np.zeros(qp.n, dtype=bool)

    def bounds(self, q: np.ndarray, q_dot_prev: np.ndarray, speed_scale: float = 1.0, *,
               accel_scale: float = 1.0, to_rest: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Velocity bounds ``(lb, ub)`` (n,) rad/s at joints ``q`` (n,) rad.

        ``to_rest``: the acceleration window is stretched to reach zero, so that any braking
        toward rest is allowed (but no joint speeds up beyond the window): the last retry of
        an infeasible tick, in place of holding (zero), the hardest braking of all.
        """
        vmax = self.v_max * max(speed_scale, 0.0)
        lb = np.maximum(-vmax, self.k * (self.q_lo - q))
        ub = np.minimum(vmax, self.k * (self.q_hi - q))
        # Outside the margin already (e.g. started there): allow only motion back inside.
        lb = np.minimum(lb, np.maximum(ub, 0.0))
        ub = np.maximum(ub, np.minimum(lb, 0.0))
        step = self.step * accel_scale
        lo_a, hi_a = q_dot_prev - step, q_dot_prev + step
        lb2, ub2 = np.maximum(lb, lo_a), np.minimum(ub, hi_a)
        below, above = hi_a < lb, lo_a > ub
        if below.any() or above.any():
            lb2[below], ub2[below] = lb[below], np.minimum(ub[below], lb[below] + step[below])
            lb2[above], ub2[above] = np.maximum(lb[above], ub[above] - step[above]), ub[above]
        if to_rest:
            lb2 = np.maximum(np.minimum(lb2, 0.0), lb)
            ub2 = np.minimum(np.maximum(ub2, 0.0), ub)
        lb2[self.locked] = 0.0
        ub2[self.locked] = 0.0
        return lb2, ub2

    def add(self, qp: QpProblem, tick: TickState, *, accel_scale: float = 1.0,
            to_rest: bool = False) -> None:
        n = qp.n
        qp.lb[:n], qp.ub[:n] = self.bounds(tick.q, tick.q_dot_prev, tick.speed_scale,
                                           accel_scale=accel_scale, to_rest=to_rest)
