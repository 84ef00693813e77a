"""Waypoint progression along the planned path and the desired tip velocity.

The target is the current waypoint ``i``. The desired velocity is a proportional pull
toward it plus a feed-forward along the path's tangent, which fades out when the tip is off
the path (so the tip never cuts corners at speed)::

    x_dot = k (w_i - p) + v_ff * t_i * max(0, 1 - |e_perp| / e_c)        (clipped to v_max)

Waypoint ``i`` is passed when the tip is within ``advance_tol_mm`` of it, or has gone past
it along the tangent while within ``advance_tol_mm`` of the path. The last waypoint is the
target: no feed-forward, and it is reached when the tip stays within ``reach_tol_mm`` for
``settle_s``.
"""

from __future__ import annotations

import numpy as np

from ctendo_cli.control.config import TrackingConfig


class WaypointTracker:
    """Progress along ``path_base`` (N, 3) mm, base frame.

    Parameters
    ----------
    path_base : (N, 3)
        Waypoints from the start (nostril) to the target.
    config
        The ``[tracking]`` table.
    v_max_mm_s
        Tip speed limit; the desired velocity is clipped to it.
    """

    def __init__(self, path_base: np.ndarray, *, config: TrackingConfig, v_max_mm_s: float):
        self.path = np.asarray(path_base, dtype=float)
        if self.path.ndim != 2 or self.path.shape[1] != 3 or len(self.path) < 2:
            raise ValueError("path_base must be (N >= 2, 3)")
        self.cfg = config
        self.v_max = float(v_max_mm_s)
        seg = np.diff(self.path, axis=0)
        L = np.linalg.norm(seg, axis=1)
        keep = L > 1e-9
        t = np.zeros_like(seg)
        t[keep] = seg[keep] / L[keep, None]
        # tangent at waypoint i points toward i+1 (the last reuses the final segment)
        self.tangents = np.vstack([t, t[-1:]])
        self.index = 0
        self._settled_since: float | None = None
        self.reached = False

    @property
    def target(self) -> np.ndarray:
        return self.path[self.index]

    @property
    def is_last(self) -> bool:
        return self.index == len(self.path) - 1

    def _advance(self, p: np.ndarray) -> None:
        tol = self.cfg.advance_tol_mm
        while not self.is_last:
            w, t = self.path[self.index], self.tangents[self.index]
            e = p - w
            along = float(e @ t)
            perp = float(np.linalg.norm(e - along * t))
            if np.linalg.norm(e) < tol or (along > 0.0 and perp < tol):
                self.index += 1
            else:
                break

    def update(self, p_tip_base: np.ndarray, t_s: float, *, speed_scale: float = 1.0) -> np.ndarray:
        """Advance the waypoint for the tip estimate ``p_tip_base`` (3,) and return x_dot (3,) mm/s."""
        p = np.asarray(p_tip_base, dtype=float)
        self._advance(p)
        c = self.cfg
        w = self.target
        e = w - p
        v = c.gain_per_s * e
        if not self.is_last:
            t = self.tangents[self.index]
            e_perp = e - (e @ t) * t
            fade = max(0.0, 1.0 - float(np.linalg.norm(e_perp)) / c.cruise_error_mm)
            v = v + c.cruise_mm_s * fade * t
        else:
            if np.linalg.norm(e) < c.reach_tol_mm:
                if self._settled_since is None:
                    self._settled_since = t_s
                if t_s - self._settled_since >= c.settle_s:
                    self.reached = True
            else:
                self._settled_since = None
        vmax = self.v_max * max(speed_scale, 0.0)
        sp = float(np.linalg.norm(v))
        if sp > vmax:
            v = v * (vmax / sp) if sp > 0 else v
        return v


def start_pose(path_base: np.ndarray, offset_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Start point (3,) ``offset_mm`` before the path start along its initial tangent, and that unit tangent (3,)."""
    path = np.asarray(path_base, dtype=float)
    # use a few mm of path for a stable initial direction
    k = int(np.searchsorted(np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1)), 3.0))
    d = path[min(k + 1, len(path) - 1)] - path[0]
    t = d / np.linalg.norm(d)
    return path[0] - offset_mm * t, t
