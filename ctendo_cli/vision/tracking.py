"""Video mode: a constant-velocity Kalman filter over the per-frame detections
(:class:`TipTracker`, one :class:`TrackedTip` per frame)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ctendo_cli.vision.config import DetectConfig
from ctendo_cli.vision.types import TipDetection


@dataclass
class TrackedTip:
    """Tracker output for one frame.

    ``predicted``: no measurement was used (tip hidden, not found, or gated out) and ``uv`` is
    the constant-velocity prediction. ``gated``: a detection existed but was rejected as an
    outlier. ``valid``: the track is initialised (else ``uv`` is NaN). ``sigma_px``: 1-sigma
    position uncertainty.
    """

    uv: np.ndarray
    predicted: bool
    gated: bool
    valid: bool
    sigma_px: float
    velocity_px_s: np.ndarray


class TipTracker:
    """Constant-velocity Kalman filter on (u, v, du/dt, dv/dt) with Mahalanobis gating.

    A detection whose squared Mahalanobis distance to the prediction exceeds ``gate_chi2`` is
    rejected (the tip jumped: a false detection or a hidden tip); ``reacquire`` consecutive
    rejected detections that agree with each other restart the track there, so a wrong lock
    does not persist. After ``max_coast_s`` without measurements the track is dropped.
    """

    def __init__(self, *, accel_px_s2: float = 400.0, meas_px: float = 0.7, gate_chi2: float = 13.8,
                 reacquire: int = 3, max_coast_s: float = 2.0) -> None:
        self.q = accel_px_s2 ** 2
        self.r = meas_px ** 2
        self.gate = gate_chi2
        self.reacquire = reacquire
        self.max_coast_s = max_coast_s
        self.x: np.ndarray | None = None
        self.P = np.eye(4)
        self.t: float | None = None
        self.t_meas: float | None = None
        self._rejected: list[np.ndarray] = []

    @classmethod
    def from_config(cls, config: DetectConfig) -> "TipTracker":
        return cls(accel_px_s2=config.track_accel_px_s2, meas_px=config.track_meas_px,
                   gate_chi2=config.track_gate_chi2, reacquire=config.track_reacquire,
                   max_coast_s=config.track_max_coast_s)

    def _init(self, uv: np.ndarray, t_s: float) -> None:
        self.x = np.array([uv[0], uv[1], 0.0, 0.0])
        self.P = np.diag([self.r, self.r, 50.0 ** 2, 50.0 ** 2])
        self.t = self.t_meas = t_s
        self._rejected = []

    def _predict(self, t_s: float) -> None:
        dt = max(t_s - (self.t if self.t is not None else t_s), 0.0)
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        G = np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]]) * self.q
        Q = np.zeros((4, 4))
        Q[np.ix_([0, 2], [0, 2])] = G
        Q[np.ix_([1, 3], [1, 3])] = G
        self.x = F @ self.x
        self.P = F @ self.P @ F.T + Q
        self.t = t_s

    def _out(self, predicted: bool, gated: bool) -> TrackedTip:
        if self.x is None:
            return TrackedTip(np.full(2, np.nan), True, gated, False, float("inf"), np.zeros(2))
        return TrackedTip(self.x[:2].copy(), predicted, gated, True,
                          float(np.sqrt(max(self.P[0, 0], self.P[1, 1]))), self.x[2:].copy())

    def update(self, det: TipDetection | None, t_s: float) -> TrackedTip:
        """Advance to time ``t_s`` (s) and fuse ``det`` (None or not found: predict only)."""
        z = None if det is None or not det.found or not np.all(np.isfinite(det.uv)) else \
            np.asarray(det.uv, dtype=float)
        if self.x is None:
            if z is None:
                return self._out(True, False)
            self._init(z, t_s)
            return self._out(False, False)
        self._predict(t_s)
        if z is None:
            if self.t_meas is not None and t_s - self.t_meas > self.max_coast_s:
                self.x = None
            return self._out(True, False)
        S = self.P[:2, :2] + self.r * np.eye(2)
        y = z - self.x[:2]
        d2 = float(y @ np.linalg.solve(S, y))
        if d2 > self.gate:
            self._rejected.append(z)
            recent = self._rejected[-self.reacquire:]
            if (len(recent) >= self.reacquire
                    and np.max(np.linalg.norm(np.array(recent) - recent[-1], axis=1)) < 10.0):
                self._init(z, t_s)
                return self._out(False, True)
            return self._out(True, True)
        self._rejected = []
        K = self.P[:, :2] @ np.linalg.inv(S)
        self.x = self.x + K @ y
        self.P = (np.eye(4) - K[:, :2] @ np.eye(2, 4)) @ self.P
        self.t_meas = t_s
        return self._out(False, False)
