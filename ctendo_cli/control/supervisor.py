"""Safety supervisor: fuses image measurements with the kinematics, gates faults, slows, holds, stops.

Measurement model. An image gives the tip on the plane gamma_p (x, y in the phantom frame
through the calibrated map K); the out-of-plane coordinate is not observable from one view,
so it comes from the kinematic model. The tip measured at acquisition time ``t_a`` is
``m = base_from_phantom_est @ (x, y, z_model(q(t_a)))`` and the image-model offset is
``b = m - p_model(q(t_a))``, using the joints recorded at ``t_a`` (latency compensation:
the joint history is kept). Between images the tip is predicted as ``p_model(q) + b``, i.e.
the image at ``t_a`` plus the model's motion since ``t_a``.

Gating. A new offset that differs from the current one by more than ``gate_mm``, or is
larger than ``max_bias_mm`` (more than any plausible model + registration error), is an
outlier and is dropped. After ``max_consecutive_outliers`` drops in a row the supervisor
re-acquires: if the last three rejected offsets agree within half the gate, are plausible,
and were taken while the model tip moved at least ``reacquire_motion_mm`` (a false structure
in the image only looks consistent while the scope stands still), their median becomes the
offset (the world changed, e.g. the scope slipped);
otherwise it keeps predicting. The first offset is accepted only when two frames agree
within the gate and both lie within ``init_gate_mm`` of the model alone: at the start the
scope is straight and outside the nose, where the model is only off by the registration,
so a detection far from it is a false one (anatomy that looks like a tip).
Frames repeating the previous image exactly (frozen grabber) and frames older than
``max_image_age_s`` are dropped.

Degradation. With no accepted measurement for ``slow_after_s`` the speed is scaled by
``slow_scale``; after ``hold_after_s`` the robot holds still (zero velocity), except that
it creeps at ``creep_scale`` for ``creep_s`` of every ``creep_period_s`` (recovery: a
different pose gives the detector a different view); after ``stop_after_s`` the run stops. A failed QP holds the robot for that tick; after
``max_solver_failures`` in a row the run stops. A joint whose measured motion stays below a
quarter of its commanded motion over ``stuck_window_s`` is declared stuck and locked (zero
velocity bounds) so the QP uses the remaining joints; the deficit must persist for
``stuck_persist_s`` (a lagging servo trails its command when the command reverses).
"""

from __future__ import annotations

import hashlib
from collections import deque
from dataclasses import dataclass

import numpy as np

from ctendo_cli import frames
from ctendo_cli.control.config import SupervisorConfig
from ctendo_cli.control.status import Status


@dataclass
class Measurement:
    """What perception made of one frame.

    Attributes
    ----------
    t_acquired_s : float
    found : bool
        The detector found a tip.
    plane_xy : (2,) mm or None
        Tip on gamma_p (phantom frame), through the image map K.
    uv : (2,) px or None
    image_digest : bytes
        Hash of the image bytes (frozen-frame check).
    """

    t_acquired_s: float
    found: bool
    plane_xy: np.ndarray | None
    uv: np.ndarray | None
    image_digest: bytes
    confidence: float = 0.0
    time_s: float = 0.0  # detection time


def image_digest(image: np.ndarray) -> bytes:
    """A short hash of an image's bytes."""
    return hashlib.blake2b(np.ascontiguousarray(image).tobytes(), digest_size=16).digest()


class JointHistory:
    """Recent (t, q) samples; :meth:`at` interpolates linearly (clamped to the stored span)."""

    def __init__(self, span_s: float = 2.0):
        self.span_s = span_s
        self._t: deque[float] = deque()
        self._q: deque[np.ndarray] = deque()

    def append(self, t_s: float, q: np.ndarray) -> None:
        self._t.append(float(t_s))
        self._q.append(np.array(q, dtype=float))
        while len(self._t) > 2 and self._t[-1] - self._t[0] > self.span_s:
            self._t.popleft()
            self._q.popleft()

    def at(self, t_s: float) -> np.ndarray:
        if not self._t:
            raise ValueError("no joint samples recorded")
        ts = np.fromiter(self._t, float)
        if t_s <= ts[0]:
            return self._q[0].copy()
        if t_s >= ts[-1]:
            return self._q[-1].copy()
        k = int(np.searchsorted(ts, t_s))
        a = (t_s - ts[k - 1]) / (ts[k] - ts[k - 1])
        return (1 - a) * self._q[k - 1] + a * self._q[k]


class Supervisor:
    """State of the measurement fusion and the fault handling for one run.

    Parameters
    ----------
    tip_position
        ``q (11,) -> p_tip (3,)`` of the controller's model, base frame mm.
    base_from_phantom_est : (4, 4)
        Registered phantom (plane) frame.
    config
        The ``[supervisor]`` table.
    feedback
        ``"image"`` (fuse images) or ``"kinematic"`` (model alone; images ignored).
    nominal_age_s
        The age of a measurement in normal operation (latency plus a frame period or two):
        older than this but younger than ``slow_after_s`` reads as ``predicted``.
    n_joints
    """

    def __init__(self, tip_position, base_from_phantom_est: np.ndarray, *,
                 config: SupervisorConfig, feedback: str = "image", nominal_age_s: float = 0.25,
                 n_joints: int = 11, dt_s: float = 0.01):
        if feedback not in ("image", "kinematic"):
            raise ValueError("feedback must be 'image' or 'kinematic'")
        self.tip_position = tip_position
        self.base_from_phantom = np.asarray(base_from_phantom_est, dtype=float)
        self.phantom_from_base = frames.invert(self.base_from_phantom)
        self.cfg = config
        self.feedback = feedback
        self.nominal_age_s = float(nominal_age_s)
        self.history = JointHistory(span_s=max(2.0, 2 * config.max_image_age_s))
        self.bias_base: np.ndarray | None = None if feedback == "image" else np.zeros(3)
        self.bias_straight: np.ndarray | None = None
        self.t_last_accept: float | None = None
        self._t_start: float | None = None
        self._last_digest: bytes | None = None
        self._rejected: list[np.ndarray] = []
        self._init_candidates: list[np.ndarray] = []
        self.consecutive_outliers = 0
        self.consecutive_solver_failures = 0
        self.stuck = np.zeros(n_joints, dtype=bool)
        self._suspect_ticks = np.zeros(n_joints, dtype=int)
        self._persist_ticks = max(1, int(round(config.stuck_persist_s / dt_s)))
        self._cmd: deque[tuple[float, np.ndarray]] = deque()
        self.counts = {"frames": 0, "accepted": 0, "not_found": 0, "outliers": 0, "frozen": 0,
                       "stale": 0, "reacquired": 0, "solver_failures": 0, "stuck_joints": 0}

    # ---------------------------------------------------------------- joints
    def record_joints(self, t_s: float, q: np.ndarray) -> None:
        if self._t_start is None:
            self._t_start = float(t_s)
        self.history.append(t_s, q)

    def record_command(self, t_s: float, q_dot: np.ndarray, dt_s: float) -> None:
        """Remember commanded motion for the stuck-joint check."""
        self._cmd.append((float(t_s), np.asarray(q_dot, dtype=float) * dt_s))
        while self._cmd and t_s - self._cmd[0][0] > self.cfg.stuck_window_s:
            self._cmd.popleft()

    def check_stuck(self, t_s: float, q: np.ndarray) -> np.ndarray:
        """Joints newly found stuck (bool (n,)); they stay locked for the rest of the run."""
        new = np.zeros_like(self.stuck)
        if (self._t_start is None or t_s - self._t_start < self.cfg.stuck_window_s
                or len(self._cmd) < 3):
            return new
        t0 = self._cmd[0][0]
        cmd = np.sum([d for _, d in self._cmd], axis=0)
        moved = np.asarray(q) - self.history.at(t0)
        big = np.abs(cmd) > self.cfg.stuck_tol_rad
        suspect = big & (np.abs(moved) < 0.25 * np.abs(cmd)) & ~self.stuck
        # A servo lag makes motion trail the command by a few ticks (most when the command
        # reverses): only a deficit that persists for stuck_persist_s is a stuck joint.
        self._suspect_ticks = np.where(suspect, self._suspect_ticks + 1, 0)
        new = self._suspect_ticks >= self._persist_ticks
        if np.any(new):
            self.stuck |= new
            self.counts["stuck_joints"] += int(new.sum())
        return new

    # ---------------------------------------------------------------- measurements
    def _measured_tip(self, m: Measurement) -> tuple[np.ndarray, np.ndarray]:
        """(measured tip in base, model tip at acquisition) both (3,) mm."""
        q_a = self.history.at(m.t_acquired_s)
        p_model = np.asarray(self.tip_position(q_a), dtype=float)
        z = frames.apply(self.phantom_from_base, p_model[None])[0, 2]
        p_meas = frames.apply(self.base_from_phantom, np.array([[m.plane_xy[0], m.plane_xy[1], z]]))[0]
        return p_meas, p_model

    def on_measurement(self, m: Measurement, t_now_s: float) -> tuple[Status | None, np.ndarray | None]:
        """Fuse one frame's measurement; returns (event status or None, measured tip (3,) or None)."""
        self.counts["frames"] += 1
        frozen = self._last_digest is not None and m.image_digest == self._last_digest
        self._last_digest = m.image_digest
        if self.feedback != "image":
            return None, None
        if frozen:
            self.counts["frozen"] += 1
            return Status.FROZEN_FRAME, None
        if t_now_s - m.t_acquired_s > self.cfg.max_image_age_s:
            self.counts["stale"] += 1
            return Status.STALE_FRAME, None
        if not m.found or m.plane_xy is None:
            self.counts["not_found"] += 1
            return Status.NO_DETECTION, None
        p_meas, p_model = self._measured_tip(m)
        b_new = p_meas - p_model
        gate = self.cfg.gate_mm
        if self.bias_base is None:  # initial acquisition: two agreeing frames near the model
            if np.linalg.norm(b_new) > self.cfg.init_gate_mm:
                self.counts["outliers"] += 1
                return Status.GATED_OUTLIER, p_meas
            self._init_candidates.append(b_new)
            if len(self._init_candidates) >= 2 and np.linalg.norm(
                    self._init_candidates[-1] - self._init_candidates[-2]) < gate:
                self.bias_base = 0.5 * (self._init_candidates[-1] + self._init_candidates[-2])
                self._accept(m)
                self._note_straight(m)
                return None, p_meas
            return Status.HOLD_NO_MEASUREMENT, p_meas
        if np.linalg.norm(b_new - self.bias_base) > gate or np.linalg.norm(b_new) > self.cfg.max_bias_mm:
            self.counts["outliers"] += 1
            self.consecutive_outliers += 1
            self._rejected.append((b_new, p_model))
            self._rejected = self._rejected[-3:]
            if self.consecutive_outliers >= self.cfg.max_consecutive_outliers and len(self._rejected) == 3:
                r = np.array([b for b, _ in self._rejected])
                pm = np.array([p for _, p in self._rejected])
                med = np.median(r, axis=0)
                # A false structure in the image (bone edge) gives a consistent offset only
                # while the scope stands still: require the scope to have moved meanwhile.
                moved = float(np.max(np.linalg.norm(pm - pm[0], axis=1)))
                if (np.max(np.linalg.norm(r - med, axis=1)) < 0.5 * gate
                        and moved >= self.cfg.reacquire_motion_mm
                        and np.linalg.norm(med) <= self.cfg.max_bias_mm):
                    self.bias_base = np.median(r, axis=0)
                    self.counts["reacquired"] += 1
                    self._accept(m)
                    return None, p_meas
            return Status.GATED_OUTLIER, p_meas
        self.bias_base = self.bias_base + self.cfg.bias_alpha * (b_new - self.bias_base)
        self._accept(m)
        self._note_straight(m)
        return None, p_meas

    def _note_straight(self, m: Measurement) -> None:
        q_a = self.history.at(m.t_acquired_s)
        if np.all(np.abs(q_a[7:]) < self.cfg.straight_tol_rad):
            self.bias_straight = self.bias_base.copy()

    def _accept(self, m: Measurement) -> None:
        self.counts["accepted"] += 1
        self.consecutive_outliers = 0
        self._rejected = []
        self.t_last_accept = m.t_acquired_s if self.t_last_accept is None else max(
            self.t_last_accept, m.t_acquired_s)

    def body_offsets(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(shaft offset, tip offset) (3,) each for the body points, or None before any image.

        The shaft offset is the image offset as last measured while the endoscope was
        straight (registration error: a rigid shift); the tip offset is the current one.
        """
        if self.bias_base is None:
            return None
        shaft = self.bias_straight if self.bias_straight is not None else self.bias_base
        return shaft, self.bias_base

    def tip_estimate(self, q: np.ndarray) -> np.ndarray:
        """Best estimate of the tip (3,) mm, base: the model plus the image offset."""
        p = np.asarray(self.tip_position(q), dtype=float)
        return p if self.bias_base is None else p + self.bias_base

    # ---------------------------------------------------------------- decisions
    def speed(self, t_now_s: float) -> tuple[float, Status]:
        """Allowed speed fraction and the steady-state status for this tick."""
        if self.feedback == "kinematic":
            return 1.0, Status.KINEMATIC
        c = self.cfg
        ref = self.t_last_accept if self.t_last_accept is not None else self._t_start
        age = t_now_s - (ref if ref is not None else t_now_s)
        if self.bias_base is None:
            if age > c.stop_after_s:
                return 0.0, Status.STOPPED_NO_MEASUREMENT
            return 0.0, Status.HOLD_NO_MEASUREMENT
        if age <= self.nominal_age_s:
            return 1.0, Status.OK
        if age <= c.slow_after_s:
            return 1.0, Status.PREDICTED
        if age <= c.hold_after_s:
            return c.slow_scale, Status.SLOWED
        if age <= c.stop_after_s:
            # Recover: hold, but creep on the prediction for creep_s of every creep_period_s,
            # so a view where the detector keeps failing (the tip against bone) changes.
            phase = (age - c.hold_after_s) % c.creep_period_s
            if c.creep_scale > 0 and phase >= c.creep_period_s - c.creep_s:
                return c.creep_scale, Status.SLOWED
            return 0.0, Status.HOLD_NO_MEASUREMENT
        return 0.0, Status.STOPPED_NO_MEASUREMENT

    def on_solve(self, ok: bool) -> Status | None:
        """Count solver failures; HOLD or STOPPED_SOLVER when the solve failed, else None."""
        if ok:
            self.consecutive_solver_failures = 0
            return None
        self.counts["solver_failures"] += 1
        self.consecutive_solver_failures += 1
        if self.consecutive_solver_failures >= self.cfg.max_solver_failures:
            return Status.STOPPED_SOLVER
        return Status.HOLD_SOLVER_FAILED
