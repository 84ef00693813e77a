"""What the QP terms read each tick: the clearance screen along the scope, the point where the
scope crosses the entry, and the planned path near the body points (base frame, mm, rad).

One pass per tick (:meth:`ClearanceScreen.measure`): the centreline sampled densely, one
query of the clearance field for all samples (plus the entry crossing), the ``delta``
points to constrain picked from it, one kinematic pass for the Jacobians of those and of
the follow-the-leader points, and one search of the path for both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ctendo_cli.control.config import QpConfig
from ctendo_cli.devices import ClearanceField, KinematicModel

# Only points past the entry are constrained or pulled onto the path, so the path needs
# extending behind its start only as far as such a point can lie from the entry sideways.
_ENTRY_EXTENSION_MM = 50.0

OffsetFn = Callable[[np.ndarray], np.ndarray | None]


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
    """Nearest samples of a fixed polyline (N, 3), fast enough for every control tick.

    The polyline is sampled every ``step_mm`` at most (its vertices included); a query returns
    the nearest sample, its segment and that segment's unit tangent. The sample is at most
    ``step_mm / 2`` along the path from the exact foot, so ``exact <= |sample - p| <=
    sqrt(exact^2 + step_mm^2 / 4)``; the part of ``sample - p`` across the tangent, which is
    what follow-the-leader uses, is exact wherever the point's foot lies on that segment.
    A brute-force search (one matrix product): for the few hundred samples of a plan and
    tens of points per tick it beats a k-d tree's per-call overhead several times over.
    """

    def __init__(self, points: np.ndarray, step_mm: float = 0.5):
        p = np.asarray(points, dtype=float)
        a, ab = p[:-1], np.diff(p, axis=0)
        length = np.maximum(np.linalg.norm(ab, axis=1), 1e-12)
        n_per = np.maximum(np.ceil(length / step_mm).astype(int), 1)
        seg = np.repeat(np.arange(len(ab)), n_per)
        frac = np.concatenate([np.arange(k) / k for k in n_per])
        self.samples = np.vstack([a[seg] + frac[:, None] * ab[seg], p[-1:]])
        self.segment = np.concatenate([seg, [len(ab) - 1]])
        self.tangents = (ab / length[:, None])[self.segment]
        self._samples_t2 = np.ascontiguousarray(-2.0 * self.samples.T)   # (3, S)
        self._sq = np.einsum("sk,sk->s", self.samples, self.samples)      # (S,)

    def closest(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest samples (M, 3), unit tangents (M, 3) and segment indices (M,) of points (M, 3)."""
        # |p - s|^2 = |p|^2 - 2 p.s + |s|^2; |p|^2 does not change the argmin
        i = np.argmin(pts @ self._samples_t2 + self._sq, axis=1)
        return self.samples[i], self.tangents[i], self.segment[i]


def body_offsets(body_offset, fade_mm: float) -> OffsetFn:
    """``s (M,) -> (M, 3)`` offsets added to the model's body points (None: no offset).

    ``body_offset`` is None, one (3,) offset for every point, or ``(shaft, tip)``: blended
    linearly from ``tip`` at the tip to ``shaft`` at ``fade_mm`` behind it and beyond.
    """
    if body_offset is None:
        return lambda s: None
    if isinstance(body_offset, tuple):
        shaft, tip = (np.asarray(b, dtype=float) for b in body_offset)
        return lambda s: shaft + np.clip(1.0 - s / fade_mm, 0.0, 1.0)[:, None] * (tip - shaft)
    b = np.asarray(body_offset, dtype=float)
    return lambda s: b


@dataclass
class BodyGeometry:
    """The scope against the cavity and the path in one tick (base frame, mm, rad).

    Attributes
    ----------
    d_mm, grad : (m,), (m, 3)
        Clearance (SDF of the centreline) and its gradient at the ``m`` points to constrain.
    J_body : (m, 3, n) mm/rad
        Their velocity Jacobians (the entry crossing's includes its sliding along the scope).
    constrained : (m,) bool
        Past the entry (the crossing point always).
    margin_mm : (m,)
        Extra damper margin: the room the plan leaves near each point.
    min_clearance_mm : float
        Lowest clearance minus the scope radius over the whole inserted screen (inf: none).
    J_follow : (k, 3, n) mm/rad
        Jacobians of the ``k`` fixed follow points (arc lengths ``s_from_tip_mm``).
    follow : (k,) bool
        Follow points pulled onto the path (inserted, far enough behind the tip).
    follow_error_mm, follow_tangent : (f, 3)
        For the ``f`` pulled points: the path's foot minus the point, across the path, and
        the path's unit tangent there.
    """

    d_mm: np.ndarray
    grad: np.ndarray
    J_body: np.ndarray
    constrained: np.ndarray
    margin_mm: np.ndarray
    min_clearance_mm: float
    J_follow: np.ndarray
    follow: np.ndarray
    follow_error_mm: np.ndarray
    follow_tangent: np.ndarray


class ClearanceScreen:
    """The per-tick geometry of the scope in the cavity for one model, field, entry and path.

    Parameters
    ----------
    model, field, entry
        The controller's kinematic model, clearance field and entry (``entry`` None: every
        point counts as inserted).
    config
        The ``[qp]`` table (``screen_step_mm``, ``n_body_points``, ``follow_*``,
        ``slack_margin_mm``, ``slack_keep_mm``).
    d_safe_mm
        Clearance of the centreline the dampers keep (d_o + scope radius + margin).
    s_from_tip_mm : (k,)
        Arc lengths of the follow points; the screen covers ``[0, max]``.
    path_base : (N, 3), optional
        The planned path (enables follow-the-leader and the margin where the plan has room).
    """

    def __init__(self, model: KinematicModel, field: ClearanceField, entry: Entry | None, *,
                 config: QpConfig, d_safe_mm: float, s_from_tip_mm: np.ndarray,
                 path_base: np.ndarray | None):
        self.model, self.field, self.entry, self.cfg = model, field, entry, config
        self.m = int(config.n_body_points)
        self.s_follow = np.asarray(s_from_tip_mm, dtype=float)
        span = float(np.max(self.s_follow)) if len(self.s_follow) else 0.0
        # at least m samples: the m constrained points are picked among them
        n_dense = max(2, self.m, int(np.ceil(span / config.screen_step_mm)) + 1)
        self.s_dense = np.linspace(0.0, span, n_dense)
        self._path_index = None
        self._path_room = None
        if path_base is not None:
            pb = np.asarray(path_base, dtype=float)
            # extend the path backward along its start, so that points just past the entry
            # but beside it find their foot on the extended first segment
            t0 = (pb[1] - pb[0]) / np.linalg.norm(pb[1] - pb[0])
            self._path_index = PolylineIndex(np.vstack([pb[0] - _ENTRY_EXTENSION_MM * t0, pb]),
                                             config.screen_step_mm)
            if config.slack_margin_mm > 0:
                c = field.distance(pb)
                c = np.concatenate([c[:1], c])
                # room of each segment: the lower clearance of its ends beyond d_s
                room = np.minimum(c[:-1], c[1:]) - d_safe_mm - config.slack_keep_mm
                self._path_room = np.clip(room, 0.0, config.slack_margin_mm)
        self._pad = np.full(len(self.s_dense) + 2, np.inf)
        self._follow_on = self._path_index is not None and config.follow_weight > 0
        self._follow_far = self.s_follow >= config.follow_from_mm

    def slack_margin(self, points_base: np.ndarray) -> np.ndarray:
        """(M,) extra damper margin, mm, of body points (M, 3): the plan's room near each."""
        if self._path_room is None:
            return np.zeros(len(points_base))
        return self._path_room[self._path_index.closest(np.asarray(points_base, dtype=float))[2]]

    def _inserted(self, points: np.ndarray) -> np.ndarray:
        return self.entry.inserted(points) if self.entry is not None else np.ones(len(points), bool)

    def _select(self, d: np.ndarray, inserted: np.ndarray) -> np.ndarray:
        """Indices (m,) into the dense screen of the points to constrain, by arc length.

        The local minima of the clearance ``d`` (S,) along the inserted scope, lowest first;
        then the lowest remaining inserted samples; then (nothing inserted yet) evenly spread
        ones.
        """
        m = self.m
        pad = self._pad                      # [inf, d (inserted; inf elsewhere), inf]
        big = pad[1:-1]
        np.copyto(big, d)
        big[~inserted] = np.inf
        minima = np.flatnonzero((big <= pad[:-2]) & (big <= pad[2:]) & inserted)
        chosen = minima[np.argsort(big[minima])][:m]
        if len(chosen) < m:
            taken = np.zeros(len(d), dtype=bool)
            taken[chosen] = True
            rest = np.flatnonzero(inserted & ~taken)
            chosen = np.concatenate([chosen, rest[np.argsort(big[rest])][: m - len(chosen)]])
            if len(chosen) < m:
                taken[chosen] = True
                others = np.flatnonzero(~taken)
                chosen = np.concatenate(
                    [chosen, others[np.linspace(0, len(others) - 1, m - len(chosen)).astype(int)]])
        return np.sort(chosen[:m])

    def _entry_crossing(self, pd: np.ndarray, ins: np.ndarray):
        """Where the scope crosses the entry plane: ``(s_c, point (3,), P (3, 3))`` or None.

        ``pd`` (S, 3) are the dense screen's points (tip first), ``ins`` (S,) which are
        inserted. As the scope advances, material points pass through the entry, so the
        clearance there is that of the *crossing point*, which slides along the scope:
        ``x_c' = P J(s_c) q_dot`` with ``P = I - x_s n' / (n' x_s)`` (``x_s`` the scope's
        tangent, ``n`` the entry normal). A damper on the material point there misses the
        sliding term and lets the rim come closer each tick as new shaft enters. None when
        the scope runs nearly parallel to the entry plane (the projection is ill-posed).
        """
        if self.entry is None:
            return None
        edge = np.flatnonzero(ins[:-1] > ins[1:])
        if len(edge) == 0:
            return None
        b = int(edge[-1])
        n = self.entry.direction_base
        h0, h1 = (pd[b: b + 2] - self.entry.point_base) @ n
        if not h0 > h1:
            return None
        a = h0 / (h0 - h1)
        s = self.s_dense
        ds = max(s[b + 1] - s[b], 1e-9)
        x_s = (pd[b + 1] - pd[b]) / ds
        denom = float(n @ x_s)
        if abs(denom) < 0.3 * max(float(np.sqrt(x_s @ x_s)), 1e-9):
            return None
        return s[b] + a * ds, pd[b] + a * ds * x_s, np.eye(3) - np.outer(x_s / denom, n)

    def measure(self, q: np.ndarray, offsets: OffsetFn) -> BodyGeometry:
        """The geometry at joints ``q`` (n,) rad, the body points shifted by ``offsets``."""
        s_dense, m = self.s_dense, self.m
        pd = self.model.body_points(q, s_dense)
        off = offsets(s_dense)
        if off is not None:
            pd = pd + off
        ins = self._inserted(pd)
        crossing = self._entry_crossing(pd, ins)
        # Screen the whole inserted scope densely, then constrain the m lowest local minima
        # of the clearance along it: between sparse fixed points a wall edge (the ostium
        # rim) could touch the scope unseen. One field query serves the screen, the
        # constrained points (a subset of it) and the crossing.
        query = pd if crossing is None else np.vstack([pd, crossing[1]])
        d_all, g_all = self.field.distance_and_gradient(query)
        dd = d_all[: len(s_dense)]
        idx = self._select(dd, ins)
        s_sel, d, grad = s_dense[idx], d_all[idx], g_all[idx]
        constrained = ins[idx]
        pts = pd[idx]
        k_cross = None
        if crossing is not None:
            # The sample at the entry is a minimum only because the screen stops there:
            # constrain the crossing point itself (see _entry_crossing).
            k = int(np.argmin(np.abs(s_sel - crossing[0])))
            if abs(s_sel[k] - crossing[0]) <= 2.0 * self.cfg.screen_step_mm:
                k_cross = k
                s_sel[k], d[k], grad[k] = crossing[0], d_all[-1], g_all[-1]
                pts[k], constrained[k] = crossing[1], True
        # One kinematic pass for the constrained and the follow points.
        p_all, J_all = self.model.body_points_jacobians(q, np.concatenate([s_sel, self.s_follow]))
        J_body = J_all[:m]
        if k_cross is not None:
            J_body[k_cross] = crossing[2] @ J_body[k_cross]
        J_follow = J_all[m:]
        follow = np.zeros(len(self.s_follow), bool)
        if self._follow_on:
            pf = p_all[m:]
            off_f = offsets(self.s_follow)
            if off_f is not None:
                pf = pf + off_f
            follow = self._inserted(pf) & self._follow_far
        margin = np.zeros(m)
        err = tang = np.zeros((0, 3))
        n_follow = int(follow.sum())
        if self._path_room is not None or n_follow:
            # the margin lookup and the follow points share one search of the path
            lookup = [pts] if self._path_room is not None else []
            if n_follow:
                lookup.append(pf[follow])
            feet, tangents, seg = self._path_index.closest(np.vstack(lookup))
            if self._path_room is not None:
                margin = self._path_room[seg[:m]]
            if n_follow:
                tang = tangents[-n_follow:]
                err = feet[-n_follow:] - pf[follow]
                err -= np.sum(err * tang, axis=1, keepdims=True) * tang
        min_clear = (float(np.min(dd[ins])) - self.model.scope_radius_mm) if ins.any() else np.inf
        return BodyGeometry(d, grad, J_body, constrained, margin, min_clear, J_follow, follow,
                            err, tang)
