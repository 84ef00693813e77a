"""The per-tick optimal control problem (paper eq. 7), as a QP over the joint velocities.

Variables ``x = [q_dot (n), s (3)]``: the ``n = 11`` joint velocities (7 arm, 4 endoscope;
rad/s) and a task slack ``s`` (mm/s, base frame)::

    min   1/2 q_dot' A q_dot + 1/2 w |s|^2 (+ 1/2 mu |q_dot - q_dot_prev|^2)
    s.t.  J q_dot - s = x_dot                        soft tip task (always feasible)
          n_j' J_j q_dot >= -xi (d_j - d_s)/d_i      velocity damper per constrained body point
          N_k' J q_dot <= v_max / r                  tip-speed polytope (26 directions)
          lb <= q_dot <= ub                          joint velocity + position limits

Design choices (the paper leaves them open):

- **Task sign.** The paper writes ``x_dot = (x_actual - x_target)/dt``; that drives the tip
  away from the target. We use ``x_dot = x_target - x_actual`` scaled by a gain (see
  :mod:`ctendo_cli.control.tracking`), which converges.
- **Soft task.** The equality is kept feasible with the slack ``s`` weighted by ``w``
  (``slack_weight``): when the inequalities forbid the requested tip motion, the tip moves
  as close to it as they allow, and q_dot = 0 is always feasible from a safe state.
- **Distance constraints** ``||p_obstacle - g^j(q)|| > d_o`` become velocity dampers on the
  signed distance field of the cavity: with ``d_j`` the SDF at body point ``j`` (distance
  from the scope's centreline to the wall) and ``d_s = d_o + scope radius``, the row
  ``grad(d_j)' J_j q_dot >= -xi (d_j - d_s) / d_i`` is added when ``d_j < d_s + d_i``. In
  discrete time, with ``xi dt / d_i < 1``, the first-order distance never drops below
  ``d_s``. Inside ``d_s`` (possible only after a model error) the row asks for a push back
  of at most ``recover_mm_s``.
- **The entry rim.** Material points slide through the entry (the nostril) as the scope
  advances, so the body point there is the *crossing point* of the scope with the entry
  plane, whose velocity is the body velocity projected along the scope onto that plane; a
  damper on the material point would be satisfied by inserting (moving inward, where the
  cavity widens) while each newly entering point comes closer to the rim.
- **Infeasible ticks.** The acceleration limits (the bounds around the previous command) and
  the dampers can contradict each other: a joint moving fast cannot brake, within one tick,
  to the approach speed a damper allows once a wall comes within ``d_s + d_i`` (why every
  solver failed on the same 3 of 1371 benchmark states). Such a tick is solved again with the
  acceleration window ``accel_retry_scale`` times wider, dampers and safety bounds kept:
  braking harder than the limit for one tick, where the tick used to hold (q_dot = 0, the
  hardest braking of all). A tick still infeasible is retried with the dampers at "no
  closer"; if that fails too, it holds. (Giving way on the dampers instead, with a slack,
  was tried: it let one of 40 study runs come within 0.40 mm of the wall, below d_o.)
- **Margin where the plan has room.** The model's body points differ from the true scope
  by the registration error out of the image plane (about 0.2 mm per axis with the default
  tracker capture; ``run-control`` warns when the registration predicts more than the margin
  covers) and the bending model's error, which the images cannot correct. A body point's
  damper therefore keeps up to ``slack_margin_mm`` more than ``d_s``, but never more than the
  planned path's own
  clearance (SDF at the nearest path segment) minus ``d_s`` minus ``slack_keep_mm``: the
  margin only uses room the plan leaves, so the path stays feasible at its tight spots.
- **Joint position limits** are a joint-space damper: ``q_dot <= k (q_max - m - q)`` and
  ``q_dot >= k (q_min + m - q)`` with gain ``k`` (1/s) and margin ``m``, which a lagging
  servo (``k * lag < 1``) never overshoots; intersected with ``|q_dot| <= qd_max``.
- **Tip speed** ``|J q_dot| <= v_max`` is a polytope (linear solvers): 26 directions
  (axes, face and body diagonals) at ``v_max / 1.128``, so the polytope lies inside the
  ball of radius ``v_max`` and holds at least 0.886 v_max in every direction.
- **A** is diagonal: ``arm_weight`` for the arm joints and ``endo_weight`` for the
  endoscope joints. Per radian an arm joint moves the tip a lever of hundreds of mm and an
  endoscope joint tens of mm, so a small endoscope weight lets bending take its share.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ctendo_cli.control.config import QpConfig
from ctendo_cli.control.qp_backends import INF, QpBackend, make_backend
from ctendo_cli.devices import ClearanceField, KinematicModel


@dataclass(frozen=True)
class Entry:
    """Where the scope enters the body: a body point is constrained once it is past here.

    Points in front of the entry plane are in the air outside the face, where the cavity's
    SDF is negative and no wall exists; they must not be constrained.

    Attributes
    ----------
    point_base : (3,)
        The nostril (path start), base frame, mm.
    direction_base : (3,)
        Unit insertion direction (the path's initial tangent).
    """

    point_base: np.ndarray
    direction_base: np.ndarray

    def inserted(self, points_base: np.ndarray) -> np.ndarray:
        """(M,) bool: points past the entry plane."""
        return (np.asarray(points_base) - self.point_base) @ self.direction_base >= 0.0


class PolylineIndex:
    """Closest points on a fixed polyline (N, 3), fast enough for every control tick.

    A k-d tree over samples every ``step_mm`` along the polyline picks each query's segment;
    the exact projection is then taken on it and its two neighbours. Where two far parts of
    the polyline are nearly equidistant the pick may be the farther one by at most
    ``step_mm / 2``.
    """

    def __init__(self, points: np.ndarray, step_mm: float = 0.5):
        from scipy.spatial import cKDTree

        p = np.asarray(points, dtype=float)
        self.a = p[:-1]
        self.ab = np.diff(p, axis=0)
        self.L2 = np.maximum(np.sum(self.ab ** 2, axis=1), 1e-12)
        n_per = np.maximum(np.ceil(np.sqrt(self.L2) / step_mm).astype(int), 1)
        seg = np.repeat(np.arange(len(self.ab)), n_per)
        frac = np.concatenate([np.arange(k) / k for k in n_per])
        samples = self.a[seg] + frac[:, None] * self.ab[seg]
        self._tree = cKDTree(np.vstack([samples, p[-1:]]))
        self._seg = np.concatenate([seg, [len(self.ab) - 1]])

    def closest(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Feet (M, 3), unit tangents (M, 3) and segment indices (M,) of points (M, 3)."""
        pts = np.asarray(pts, dtype=float)
        _, i = self._tree.query(pts)
        cand = np.clip(self._seg[i][:, None] + np.array([-1, 0, 1]), 0, len(self.ab) - 1)
        a, ab = self.a[cand], self.ab[cand]
        t = np.clip(np.einsum("mck,mck->mc", pts[:, None, :] - a, ab) / self.L2[cand], 0.0, 1.0)
        proj = a + t[..., None] * ab
        k = np.argmin(np.sum((pts[:, None, :] - proj) ** 2, axis=2), axis=1)
        m = np.arange(len(pts))
        j = cand[m, k]
        return proj[m, k], self.ab[j] / np.sqrt(self.L2[j])[:, None], j


@lru_cache(maxsize=1)
def speed_polytope() -> tuple[np.ndarray, float]:
    """Unit directions (26, 3) and the circumradius factor of ``{v : N v <= 1}``."""
    dirs = np.array([v for v in itertools.product((-1, 0, 1), repeat=3) if any(v)], dtype=float)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    from scipy.spatial import HalfspaceIntersection

    hs = HalfspaceIntersection(np.hstack([dirs, -np.ones((len(dirs), 1))]), np.zeros(3))
    return dirs, float(np.linalg.norm(hs.intersections, axis=1).max())


@dataclass
class TickResult:
    """One controller tick.

    Attributes
    ----------
    q_dot : (n,) rad/s
        The command; zeros when ``ok`` is False (a failed solve never moves the robot).
    ok : bool
    status : str
        Solver status text.
    solve_time_s : float
        Wall time of the solver call alone.
    tick_time_s : float
        Wall time of the whole tick (kinematics + constraints + QP).
    min_clearance_mm : float
        Smallest model clearance (SDF minus scope radius) of the constrained body points
        (inf when none is constrained).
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
    body_points_base: np.ndarray | None = field(default=None, repr=False)


class QpController:
    """Builds the QP once for a model, field and entry; :meth:`tick` updates and solves it.

    Parameters
    ----------
    model
        Kinematic model of the controller (possibly uncalibrated).
    field
        Clearance of the cavity in the base frame (``None``: no distance constraints).
    entry
        The nostril and the insertion direction.
    config
        The ``[qp]`` table.
    d_o_mm
        Obstacle distance tolerance (paper's d_o; from ``path.json``).
    s_from_tip_mm : (M,) optional
        Arc lengths of the body points from the tip (default: ``n_body_points`` evenly over
        ``[0, body_span_mm]``).
    """

    def __init__(self, model: KinematicModel, field: ClearanceField | None, entry: Entry | None,
                 *, config: QpConfig, d_o_mm: float, s_from_tip_mm: np.ndarray | None = None,
                 body_span_mm: float = 100.0, path_base: np.ndarray | None = None):
        self.model = model
        self.field = field
        self.entry = entry
        self.cfg = config
        self.n = int(model.n)
        self.d_safe_mm = float(d_o_mm) + float(model.scope_radius_mm) + config.margin_mm
        self.d_o_mm = float(d_o_mm)
        span = config.body_span_mm if config.body_span_mm is not None else body_span_mm
        self.s_from_tip_mm = (np.asarray(s_from_tip_mm, dtype=float) if s_from_tip_mm is not None
                              else np.linspace(0.0, span, config.n_body_points))
        self.m_body = len(self.s_from_tip_mm) if field is not None else 0
        self._dirs, r = speed_polytope()
        self._v_rows = config.v_max_mm_s / r
        self.m_in = self.m_body + len(self._dirs)
        nx = self.n + 3
        self.backend: QpBackend = make_backend(config.solver, nx, 3, self.m_in)
        w = np.full(self.n, config.arm_weight)
        w[7:] = config.endo_weight
        self._H = np.zeros((nx, nx))
        self._H[: self.n, : self.n] = np.diag(w) + config.smooth_weight * np.eye(self.n)
        # The slack is solved for scaled, s = c s~ with c = 1/sqrt(w), so its Hessian block is
        # the identity: same optimum, far better conditioning for first-order solvers (osqp).
        self._slack_scale = 1.0 / np.sqrt(config.slack_weight)
        self._H[self.n:, self.n:] = np.eye(3)
        self._A_eq = np.zeros((3, nx))
        self._A_eq[:, self.n:] = -self._slack_scale * np.eye(3)
        self._G = np.zeros((self.m_in, nx))
        self._h = np.full(self.m_in, INF)
        self._lb = np.full(nx, -INF)
        self._ub = np.full(nx, INF)
        self._q_dot_prev = np.zeros(self.n)
        self.locked = np.zeros(self.n, dtype=bool)
        span_max = float(np.max(self.s_from_tip_mm)) if len(self.s_from_tip_mm) else 0.0
        self._s_dense = np.linspace(0.0, span_max,
                                    max(2, int(np.ceil(span_max / config.screen_step_mm)) + 1))
        self._path = None
        self._path_room = None
        if path_base is not None:
            pb = np.asarray(path_base, dtype=float)
            # extend the path backward along its start (the shaft outside the nostril)
            t0 = pb[1] - pb[0]
            t0 /= np.linalg.norm(t0)
            self._path = np.vstack([pb[0] - 500.0 * t0, pb])
            self._path_index = PolylineIndex(self._path)
            if field is not None and config.slack_margin_mm > 0:
                c = field.distance(pb)
                c = np.concatenate([c[:1], c])
                # room of each segment: the lower clearance of its ends beyond d_s
                room = np.minimum(c[:-1], c[1:]) - self.d_safe_mm - config.slack_keep_mm
                self._path_room = np.clip(room, 0.0, config.slack_margin_mm)

    def _offsets(self, body_offset):
        """``s (M,) -> (M, 3)`` offsets of the body points (see :meth:`tick`)."""
        if body_offset is None:
            return lambda s_: np.zeros((len(s_), 3))
        if isinstance(body_offset, tuple):
            shaft, tip = (np.asarray(b, dtype=float) for b in body_offset)
            fade = self.cfg.offset_fade_mm
            return lambda s_: shaft + np.clip(1.0 - np.asarray(s_) / fade, 0.0, 1.0)[:, None] * (tip - shaft)
        b = np.asarray(body_offset, dtype=float)
        return lambda s_: np.broadcast_to(b, (len(s_), 3))

    def _select_points(self, d: np.ndarray, inserted: np.ndarray) -> np.ndarray:
        """Arc lengths (m_body,) of the points to constrain from the dense screen ``d``.

        The local minima of the clearance along the inserted scope, lowest first; then the
        lowest remaining inserted samples; then (nothing inserted yet) evenly spread ones.
        """
        m = self.m_body
        s = self._s_dense
        big = np.where(inserted, d, np.inf)
        left = np.concatenate([[np.inf], big[:-1]])
        right = np.concatenate([big[1:], [np.inf]])
        minima = np.flatnonzero(inserted & (big <= left) & (big <= right))
        chosen = minima[np.argsort(big[minima])][:m]
        if len(chosen) < m:
            taken = np.zeros(len(s), dtype=bool)
            taken[chosen] = True
            rest = np.flatnonzero(inserted & ~taken)
            chosen = np.concatenate([chosen, rest[np.argsort(big[rest])][: m - len(chosen)]])
            if len(chosen) < m:
                taken[chosen] = True
                others = np.flatnonzero(~taken)
                pick = others[np.linspace(0, len(others) - 1, m - len(chosen)).astype(int)]
                chosen = np.concatenate([chosen, pick])
        return np.sort(s[chosen[:m].astype(int)])

    def _entry_crossing(self, pd: np.ndarray, ins: np.ndarray):
        """Where the scope crosses the entry plane: ``(s_c, P)`` or None.

        ``pd`` (S, 3) are the dense screen's points (tip first), ``ins`` (S,) which are
        inserted. As the scope advances, material points pass through the entry, so the
        clearance there is that of the *crossing point*, which slides along the scope:
        ``x_c' = P J(s_c) q_dot`` with ``P = I - x_s n' / (n' x_s)`` (``x_s`` the scope's
        tangent, ``n`` the entry normal). A damper on the material point there misses the
        sliding term and lets the rim come closer each tick as new shaft enters. P is None
        when the scope runs nearly parallel to the entry plane (the projection is ill-posed).
        """
        if self.entry is None:
            return None
        edge = np.flatnonzero(ins[:-1] & ~ins[1:])
        if len(edge) == 0:
            return None
        b = int(edge[-1])
        n = self.entry.direction_base
        h0 = float((pd[b] - self.entry.point_base) @ n)
        h1 = float((pd[b + 1] - self.entry.point_base) @ n)
        if not h0 > h1:
            return None
        a = h0 / (h0 - h1)
        s = self._s_dense
        s_c = float(s[b] + a * (s[b + 1] - s[b]))
        x_s = (pd[b + 1] - pd[b]) / max(s[b + 1] - s[b], 1e-9)
        denom = float(n @ x_s)
        if abs(denom) < 0.3 * max(np.linalg.norm(x_s), 1e-9):
            return None
        return s_c, np.eye(3) - np.outer(x_s, n) / denom

    def slack_margin(self, points_base: np.ndarray) -> np.ndarray:
        """(M,) extra damper margin, mm, of body points (M, 3): the plan's room near each."""
        if self._path_room is None:
            return np.zeros(len(points_base))
        _, _, j = self._path_index.closest(np.asarray(points_base, dtype=float))
        return self._path_room[j]

    # ------------------------------------------------------------------ constraints
    def joint_bounds(self, q: np.ndarray, speed_scale: float = 1.0, *,
                     accel_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Velocity bounds (n,) from the velocity and acceleration limits (times
        ``accel_scale``) and the joint-space limit damper."""
        c = self.cfg
        m = self.model
        vmax = c.velocity_scale * np.asarray(m.qd_max) * max(speed_scale, 0.0)
        k = c.joint_limit_gain_per_s
        lb = np.maximum(-vmax, k * (np.asarray(m.q_min) + c.joint_limit_margin_rad - q))
        ub = np.minimum(vmax, k * (np.asarray(m.q_max) - c.joint_limit_margin_rad - q))
        # Outside the margin already (e.g. started there): allow only motion back inside.
        lb = np.minimum(lb, np.maximum(ub, 0.0))
        ub = np.maximum(ub, np.minimum(lb, 0.0))
        # Acceleration limit around the previous command; the safety bounds (position and
        # velocity) always win.
        acc = np.full(self.n, c.arm_accel_rad_s2)
        acc[7:] = c.endo_accel_rad_s2
        step = acc * c.dt_s * accel_scale
        lo_a, hi_a = self._q_dot_prev - step, self._q_dot_prev + step
        lb2, ub2 = np.maximum(lb, lo_a), np.minimum(ub, hi_a)
        # Where the window misses the safety range (a limit damper closing in faster than
        # the joint may decelerate), take the part of the safety range next to the window,
        # one step wide: the safety bound wins, and the command still changes by about one
        # step, not by the whole velocity range.
        below = hi_a < lb
        above = lo_a > ub
        lb2[below], ub2[below] = lb[below], np.minimum(ub[below], lb[below] + step[below])
        lb2[above], ub2[above] = np.maximum(lb[above], ub[above] - step[above]), ub[above]
        lb, ub = lb2, ub2
        lb[self.locked] = 0.0
        ub[self.locked] = 0.0
        return lb, ub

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
        import time

        t0 = time.perf_counter()
        n = self.n
        q = np.asarray(q, dtype=float)
        # Lag compensation: the servo is still executing part of the last command, so the
        # constraints are set up where the robot is about to be.
        q_eval = q + self.cfg.lag_compensation_s * self._q_dot_prev
        p_tip, J = self.model.tip_position_jacobian(q_eval)
        self._A_eq[:, :n] = J
        b_eq = np.asarray(x_dot_base, dtype=float)
        G, h = self._G, self._h
        min_clear = np.inf
        n_active = 0
        pts = None
        H_f = f_f = H_b = None
        if self.m_body:
            off = self._offsets(body_offset_base)
            # Screen the whole inserted scope densely, then constrain the m_body local minima
            # of the clearance along it: between sparse fixed points a wall edge (the ostium
            # rim) could touch the scope unseen.
            s_dense = self._s_dense
            pd = self.model.body_points(q_eval, s_dense) + off(s_dense)
            dd = self.field.distance(pd)
            ins = self.entry.inserted(pd) if self.entry is not None else np.ones(len(dd), bool)
            s_sel = self._select_points(dd, ins)
            crossing = self._entry_crossing(pd, ins)
            k_cross = None
            if crossing is not None:
                # The sample at the entry is a minimum only because the screen stops there:
                # constrain the crossing point itself (see _entry_crossing).
                k_cross = int(np.argmin(np.abs(s_sel - crossing[0])))
                if abs(s_sel[k_cross] - crossing[0]) > 2.0 * self.cfg.screen_step_mm:
                    k_cross = None
                else:
                    s_sel = s_sel.copy()
                    s_sel[k_cross] = crossing[0]
            pts, Js = self.model.body_points_jacobians(q_eval, s_sel)
            pq = pts + off(s_sel)
            d, grad = self.field.distance_and_gradient(pq)
            constrained = self.entry.inserted(pq) if self.entry is not None else np.ones(len(d), bool)
            if k_cross is not None:
                Js = Js.copy()
                Js[k_cross] = crossing[1] @ Js[k_cross]
                constrained[k_cross] = True
            # The follow-the-leader points (below) and the margin lookup share one query of
            # the path (one k-d tree search per tick).
            pf, Jf = self.model.body_points_jacobians(q_eval, self.s_from_tip_mm)
            pf = pf + off(self.s_from_tip_mm)
            follow = None
            if self._path is not None and self.cfg.follow_weight > 0:
                follow = (self.entry.inserted(pf) if self.entry is not None
                          else np.ones(len(pf), bool))
                follow &= self.s_from_tip_mm >= self.cfg.follow_from_mm
                if not np.any(follow):
                    follow = None
            margin = np.zeros(len(pq))
            if self._path_room is not None or follow is not None:
                lookup = [pq] if self._path_room is not None else []
                lookup += [pf[follow]] if follow is not None else []
                feet, tangents, seg = self._path_index.closest(np.vstack(lookup))
                if self._path_room is not None:
                    margin = self._path_room[seg[: len(pq)]]
            di = self.cfg.influence_mm
            # A point off the CT grid reads as deep in the wall with no gradient: no usable
            # constraint (its row would be 0 <= negative); the dense screen still counts it.
            has_grad = np.linalg.norm(grad, axis=1) > 1e-6
            d_s = self.d_safe_mm + margin
            active = constrained & has_grad & (d < d_s + di)
            # -grad' J q_dot <= xi (d - d_s)/d_i ; inside d_s: a bounded push back.
            rhs = self.cfg.damper_gain_mm_s * (d - d_s) / di
            rhs = np.maximum(rhs, -self.cfg.recover_mm_s)
            rows = -np.einsum("mk,mkj->mj", grad, Js)
            G[: self.m_body, :n] = np.where(active[:, None], rows, 0.0)
            h[: self.m_body] = np.where(active, rhs, INF)
            n_active = int(active.sum())
            if np.any(ins):
                min_clear = float(np.min(dd[ins]) - self.model.scope_radius_mm)
            # Follow the leader: a soft task pulling inserted body points (the tip excluded:
            # it has its own task) toward the planned path, across the path only
            # (P = I - t t'), so insertion along the path is free. Without it the minimum-norm
            # solution pivots the scope about the tip until a damper stops it at a wall.
            # Minimum body motion: the mean squared velocity of the body points joins the
            # joint-space cost, so the redundancy is spent moving as little of the scope as
            # possible (bend the tip rather than sweep the shaft; no rolling a bent scope).
            if self.cfg.body_motion_weight > 0:
                H_b = (self.cfg.body_motion_weight / len(Jf)) * np.einsum("mai,maj->ij", Jf, Jf)
            if follow is not None:
                nk = int(follow.sum())
                foot, tang = feet[-nk:], tangents[-nk:]
                e = foot - pf[follow]
                e -= np.sum(e * tang, axis=1, keepdims=True) * tang
                P = np.eye(3)[None] - tang[:, :, None] * tang[:, None, :]   # (k, 3, 3)
                PJ = P @ Jf[follow]                                          # (k, 3, n)
                v = self.cfg.follow_gain_per_s * e                           # (k, 3) mm/s
                w = self.cfg.follow_weight / nk
                H_f = w * np.einsum("kai,kaj->ij", PJ, PJ)
                f_f = -w * np.einsum("kai,ka->i", PJ, v)
        G[self.m_body:, :n] = self._dirs @ J
        h[self.m_body:] = self._v_rows * max(speed_scale, 0.0) + 1e-9
        lb, ub = self.joint_bounds(q_eval, speed_scale)
        self._lb[:n], self._ub[:n] = lb, ub
        f = np.zeros(n + 3)
        if self.cfg.smooth_weight > 0:
            f[:n] = -self.cfg.smooth_weight * self._q_dot_prev
        H = self._H
        if H_f is not None or H_b is not None:
            H = H.copy()
            if H_f is not None:
                H[:n, :n] += H_f
                f[:n] += f_f
            if H_b is not None:
                H[:n, :n] += H_b
        sol = self.backend.solve(H, f, self._A_eq, b_eq, G, h, self._lb, self._ub)
        if not sol.ok and self.m_body:
            # Infeasible by construction: a joint moving fast cannot brake within one tick, at
            # the acceleration limits, to the approach speed a damper that just became active
            # allows (every solver failed on the same 3 of 1371 benchmark states, and a run
            # held 5-13 ticks). The dampers and the safety bounds stay; the acceleration
            # window widens for this tick (``accel_retry_scale``): braking harder than the
            # limit beats holding (q_dot = 0), which is the hardest braking of all.
            lb_w, ub_w = self.joint_bounds(q_eval, speed_scale, accel_scale=self.cfg.accel_retry_scale)
            self._lb[:n], self._ub[:n] = lb_w, ub_w
            t_first = sol.solve_time_s
            sol = self.backend.solve(H, f, self._A_eq, b_eq, G, h, self._lb, self._ub)
            sol.solve_time_s += t_first
            if sol.ok:
                sol.status = f"braked ({sol.status})"
        if not sol.ok and self.m_body:
            # Recover: a push-back request can make the problem infeasible after a model
            # error; retry with the dampers at "no closer". The acceleration limits stay: the
            # minimum-norm solution without them can be a fast null-space swing of the whole
            # arm (the tip task is kept at any joint cost), which a lagging servo turns into a
            # fast true tip. If this fails too, the tick holds (zero velocity).
            h2 = h.copy()
            h2[: self.m_body] = np.where(h2[: self.m_body] < INF, np.maximum(h2[: self.m_body], 0.0), INF)
            t_first = sol.solve_time_s
            sol = self.backend.solve(H, f, self._A_eq, b_eq, G, h2, self._lb, self._ub)
            sol.solve_time_s += t_first
            if sol.ok:
                sol.status = f"recovered ({sol.status})"

        if sol.ok:
            q_dot = sol.x[:n].copy()
            q_dot[self.locked] = 0.0  # exactly: solvers return ~1e-20 on fixed variables
            slack = float(np.linalg.norm(sol.x[n:])) * self._slack_scale
        else:
            q_dot = np.zeros(n)
            slack = float("nan")
        self._q_dot_prev = q_dot
        return TickResult(q_dot, sol.ok, sol.status, sol.solve_time_s, time.perf_counter() - t0,
                          min_clear, n_active, slack, pts)
