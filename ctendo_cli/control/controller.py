"""The per-tick optimal control problem (paper eq. 7), as a QP over the joint velocities.

Variables ``x = [q_dot (n), s (3)]``: the ``n = 11`` joint velocities (7 arm, 4 endoscope;
rad/s) and a task slack ``s`` (mm/s, base frame). The problem solved every tick::

    min   1/2 q_dot' A q_dot + w/2 |s|^2 + mu/2 |q_dot - q_dot_prev|^2      JointEffort, TipTask
          + w_f/(2f) sum_k |P_k J_k q_dot - k_f e_k|^2                       FollowTheLeader
          + w_b/(2K) sum_k |J_k q_dot|^2                                     BodyMotion
    s.t.  J q_dot - s = x_dot                                                TipTask (eq. 7)
          -grad(d_j)' J_j q_dot <= xi (d_j - d_s,j) / d_i   (active j)       DistanceDampers (eq. 7)
          N J q_dot <= v_max / r * speed_scale                               TipSpeedPolytope
          lb(q, q_dot_prev) <= q_dot <= ub(q, q_dot_prev)                    JointLimits (eq. 7)

with ``J`` the tip's position Jacobian, ``J_j`` those of the ``delta`` constrained body
points (the lowest local minima of the clearance along the scope, one of them the entry
crossing), ``J_k`` those of the ``K`` follow points (``f`` of them inserted and pulled
onto the path, ``P_k`` the projection across the path, ``e_k`` the cross-track error),
``d_s,j = d_o + radius + margin_j``. Each line is a term object of
:mod:`ctendo_cli.control.qp_terms`, whose docstrings give the reasons; the geometry they
read comes from :mod:`ctendo_cli.control.screen`. A tick is ``assemble -> solve ->
recover``:

- **Lag compensation.** The servo is still executing part of the last command, so the
  terms are set up at ``q + lag_compensation_s * q_dot_prev``.
- **Infeasible ticks.** The acceleration limits and the dampers can contradict each other:
  a joint moving fast cannot brake, within one tick, to the approach speed a damper allows
  once a wall comes within ``d_s + d_i`` (why every solver failed on the same 3 of 1371
  benchmark states). Such a tick is solved again with the acceleration window
  ``accel_retry_scale`` times wider, dampers and safety bounds kept: braking harder than
  the limit for one tick beats holding (q_dot = 0, the hardest braking of all). A tick still
  infeasible is retried with the dampers at "no closer", and then with the window stretched
  to reach zero: the joints may brake toward rest as hard as needed but none may speed up,
  so the tick takes the best motion between the previous one and a hold instead of holding
  (the study's remaining holds, about one per run, were of this kind: in the final bend the
  arm pivots the scope about a point near the tip, joints turning at up to 0.8 rad/s while
  the tip creeps, too fast for the widened window to reach any motion the dampers allow). ``q_dot = 0`` satisfies the relaxed dampers, so only a joint the safety
  bounds push away from zero (outside its limit margin) can still make a tick hold.
  (Giving way on the dampers instead, with a slack, was tried: it let one of 40 study runs
  come within 0.40 mm of the wall, below d_o.)
- **Margin where the plan has room.** The model's body points differ from the true scope
  by the registration error out of the image plane (about 0.2 mm per axis with the default
  tracker capture; ``run-control`` warns when the registration predicts more than the
  margin covers) and the bending model's error, which the images cannot correct. A body
  point's damper therefore keeps up to ``slack_margin_mm`` more than ``d_s``, but never
  more than the planned path's own clearance (SDF at the nearest path segment) minus
  ``d_s`` minus ``slack_keep_mm``: the margin only uses room the plan leaves, so the path
  stays feasible at its tight spots.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ctendo_cli.control.config import QpConfig
from ctendo_cli.control.qp_backends import QpBackend, make_backend
from ctendo_cli.control.qp_terms import (BodyMotion, DistanceDampers, FollowTheLeader,
                                         JointEffort, JointLimits, QpProblem, TickState,
                                         TipSpeedPolytope, TipTask, speed_polytope)
from ctendo_cli.control.screen import ClearanceScreen, Entry, body_offsets
from ctendo_cli.devices import ClearanceField, KinematicModel

__all__ = ["Entry", "QpController", "TickResult", "speed_polytope"]


@dataclass
class TickResult:
    """One controller tick.

    Attributes
    ----------
    q_dot : (n,) rad/s
        The command; zeros when ``ok`` is False (a failed solve never moves the robot).
    ok : bool
    status : str
        Solver status text (prefixed "braked" or "recovered" after a retry).
    solve_time_s : float
        Wall time of the solver calls alone.
    tick_time_s : float
        Wall time of the whole tick (kinematics + screen + assembly + QP).
    min_clearance_mm : float
        Smallest model clearance (SDF minus scope radius) along the inserted scope (inf when
        nothing is inserted or there is no field).
    n_active_dampers : int
    slack_norm_mm_s : float
        |s|: how much of the requested tip velocity the constraints refused.
    """

    q_dot: np.ndarray
    ok: bool
    status: str
    solve_time_s: float
    tick_time_s: float
    min_clearance_mm: float
    n_active_dampers: int
    slack_norm_mm_s: float = 0.0


class QpController:
    """Builds the QP's terms once for a model, field and entry; :meth:`tick` solves one tick.

    Parameters
    ----------
    model
        Kinematic model of the controller (possibly uncalibrated).
    field
        Clearance of the cavity in the base frame (``None``: no distance constraints).
    entry
        The nostril and the insertion direction.
    config
        The ``[qp]`` table; its ``dt_s`` is the control tick of the whole run (``dt_s``).
    d_o_mm
        Obstacle distance tolerance (paper's d_o; from ``path.json``).
    s_from_tip_mm : (K,) optional
        Arc lengths of the follow points, which also set the screen's reach (default:
        ``n_body_points`` evenly over ``[0, body_span_mm]``).
    path_base : (N, 3), optional
        The planned path in the base frame (follow-the-leader, margin where it has room).
    """

    def __init__(self, model: KinematicModel, field: ClearanceField | None, entry: Entry | None,
                 *, config: QpConfig, d_o_mm: float, s_from_tip_mm: np.ndarray | None = None,
                 body_span_mm: float = 100.0, path_base: np.ndarray | None = None):
        self.model = model
        self.cfg = config
        self.dt_s = float(config.dt_s)
        self.n = n = int(model.n)
        self.d_o_mm = float(d_o_mm)
        self.d_safe_mm = self.d_o_mm + float(model.scope_radius_mm) + config.margin_mm
        span = config.body_span_mm if config.body_span_mm is not None else body_span_mm
        s_follow = (np.asarray(s_from_tip_mm, dtype=float) if s_from_tip_mm is not None
                    else np.linspace(0.0, span, config.n_body_points))
        m_body = config.n_body_points if field is not None else 0
        self.screen = (ClearanceScreen(model, field, entry, config=config, d_safe_mm=self.d_safe_mm,
                                       s_from_tip_mm=s_follow, path_base=path_base)
                       if field is not None else None)
        n_dirs = len(speed_polytope()[0])
        self.problem = qp = QpProblem(n, 3, 3, m_body + n_dirs)
        self.backend: QpBackend = make_backend(config.solver, n + 3, 3, m_body + n_dirs)
        self.task = TipTask(qp, config)
        self.dampers = (DistanceDampers(qp, m_body, d_safe_mm=self.d_safe_mm, config=config)
                        if m_body else None)
        self.limits = JointLimits(qp, model.q_min, model.q_max, model.qd_max, model.n_arm,
                                  dt_s=self.dt_s, config=config)
        terms = [JointEffort(qp, model.n_arm, config), self.task, TipSpeedPolytope(qp, config),
                 self.limits]
        if self.dampers is not None:
            terms.append(self.dampers)
            if config.body_motion_weight > 0:
                terms.append(BodyMotion(config))
            if path_base is not None and config.follow_weight > 0:
                terms.append(FollowTheLeader(config))
        self.terms = terms
        self.q_dot_prev = np.zeros(n)

    @property
    def locked(self) -> np.ndarray:
        """(n,) bool: joints held at zero (the supervisor's stuck joints)."""
        return self.limits.locked

    @locked.setter
    def locked(self, value: np.ndarray) -> None:
        self.limits.locked[:] = value

    def _retries(self, tick: TickState):
        """The changes an infeasible tick is solved again with, in order (module docstring)."""
        if self.dampers is None:
            return
        wide = self.cfg.accel_retry_scale
        yield "braked", lambda: self.limits.add(self.problem, tick, accel_scale=wide)
        yield "recovered", lambda: self.dampers.relax(self.problem)
        yield "braked to rest", lambda: self.limits.add(self.problem, tick, accel_scale=wide,
                                                        to_rest=True)

    def tick(self, q: np.ndarray, x_dot_base: np.ndarray, *, speed_scale: float = 1.0,
             body_offset_base: np.ndarray | None = None) -> TickResult:
        """Solve one tick.

        Parameters
        ----------
        q : (n,) rad
            Measured joints.
        x_dot_base : (3,) mm/s
            Desired tip velocity, base frame.
        speed_scale
            Fraction of the joint velocity limits the supervisor allows now (0 holds).
        body_offset_base : (3,) or pair of (3,), optional
            Correction added to the model's body points before the distance query: one
            offset for every point, or ``(offset_shaft, offset_tip)``, blended linearly
            from the tip (``offset_tip``) to ``offset_fade_mm`` behind it and beyond
            (``offset_shaft``). The image-model offset measured while the scope was straight
            is registration error, a rigid shift of the whole scope; what it grows by when
            the scope bends is bending error, which only the distal section has.
        """
        t0 = time.perf_counter()
        q_eval = np.asarray(q, dtype=float) + self.cfg.lag_compensation_s * self.q_dot_prev
        _, J_tip = self.model.tip_position_jacobian(q_eval)
        body = (self.screen.measure(q_eval, body_offsets(body_offset_base, self.cfg.offset_fade_mm))
                if self.screen is not None else None)
        tick = TickState(q_eval, self.q_dot_prev, np.asarray(x_dot_base, dtype=float),
                         float(speed_scale), J_tip, body)
        qp = self.problem
        qp.reset()
        for term in self.terms:
            term.add(qp, tick)
        sol = qp.solve(self.backend)
        for label, change in self._retries(tick):
            if sol.ok:
                break
            change()
            t_before = sol.solve_time_s
            sol = qp.solve(self.backend)
            sol.solve_time_s += t_before
            if sol.ok:
                sol.status = f"{label} ({sol.status})"
        n = self.n
        if sol.ok:
            q_dot = sol.x[:n].copy()
            q_dot[self.limits.locked] = 0.0  # exactly: solvers return ~1e-20 on fixed variables
            slack = self.task.slack_norm(sol.x)
        else:
            q_dot = np.zeros(n)
            slack = float("nan")
        self.q_dot_prev = q_dot
        return TickResult(q_dot, sol.ok, sol.status, sol.solve_time_s, time.perf_counter() - t0,
                          body.min_clearance_mm if body is not None else np.inf,
                          self.dampers.n_active if self.dampers is not None else 0, slack)
