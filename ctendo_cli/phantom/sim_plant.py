"""The simulated robot for the closed loop: the true arm + endoscope, differing from any model.

The true system differs from the controller's model the way the paper's bench does:

- **compensation**: the true kinematics carry the paper's compensation terms
  (``Compensation.paper()``: theta_rz 0.0597 rad, k_c 0.7255, 0.7255, 0.3435, 0.7793); a
  controller that does not load ``calibration.json`` is off by them;
- **hysteresis** in the flexible section: the two bending joints' geometric angles follow
  the motor through a backlash (play) of width ``hysteresis_rad`` (the tendons' slack),
  invisible to the motor encoders;
- **joint tracking lag**: each joint follows its integrated velocity command through a
  first-order servo with time constant ``joint_lag_s``;
- **a stuck joint** (fault injection): from ``stuck_at_s`` joint ``stuck_joint`` stops
  moving and ignores its commands (its encoder shows it standing still);
- **registration error** enters through the frames: the plant lives in the true bench
  (``setup.base_from_phantom``) while the controller uses the registered estimate.

Encoders report the motor-side joints (after the lag, before the backlash). The run record
gets the truth (true tip, true joints, true clearance) through ``JointState.truth``; the
controller never reads it.
"""

from __future__ import annotations

import numpy as np

from ctendo_cli.devices import JointState

_BEND_JOINTS = (7, 8)  # flexible section yaw and pitch in q (arm 0..6, endoscope 7..10)


class SimPlant:
    """Simulated arm + endoscope (implements :class:`~ctendo_cli.devices.Plant`).

    Parameters
    ----------
    true_system
        ``ScopeSystem`` with the TRUE compensation (``Compensation.paper()``).
    joint_lag_s
        First-order servo time constant (0: ideal tracking).
    hysteresis_rad
        Backlash width of the bending joints (0: none).
    stuck_joint, stuck_at_s
        Joint index (0..10) that sticks from ``stuck_at_s`` on (``None``: no fault).
    clearance
        Optional ``points_base (M, 3) -> sdf (M,)`` of the cavity in the TRUE base frame, to
        log the true clearance of the body points past ``entry`` (point (3,), direction (3,)).
    s_from_tip_mm : (M,)
        Body points for the true clearance.
    """

    def __init__(self, true_system, *, joint_lag_s: float = 0.03, hysteresis_rad: float = 0.02,
                 stuck_joint: int | None = None, stuck_at_s: float = 0.0, clearance=None,
                 entry: tuple[np.ndarray, np.ndarray] | None = None,
                 s_from_tip_mm: np.ndarray | None = None):
        self.system = true_system
        self.lag_s = float(joint_lag_s)
        self.hyst = float(hysteresis_rad)
        self.stuck_joint = stuck_joint
        self.stuck_at_s = float(stuck_at_s)
        self.clearance = clearance
        self.entry = entry
        self.s_from_tip_mm = (np.asarray(s_from_tip_mm, dtype=float) if s_from_tip_mm is not None
                              else np.linspace(0.0, 100.0, 40))
        self.t_s = 0.0
        self.q_ref = np.zeros(true_system.n)
        self.q_motor = np.zeros(true_system.n)
        self.q_geo = np.zeros(true_system.n)
        self._bend: dict[int, float] = {j: 0.0 for j in _BEND_JOINTS}
        self.stopped = False

    # ------------------------------------------------------------------ truth
    @property
    def q_true(self) -> np.ndarray:
        """Joints that set the true shape: motor joints with the bending backlash applied."""
        return self.q_geo.copy()

    def true_centerline(self, n: int = 64) -> np.ndarray:
        """(n, 3) true centreline, mount to tip, base frame mm."""
        return self.system.centerline(self.q_geo, n)

    def true_tip(self) -> np.ndarray:
        return self.system.tip_position_jacobian(self.q_geo)[0]

    def true_clearance_mm(self) -> float:
        """Smallest true clearance (SDF minus scope radius) of the inserted body points, mm."""
        if self.clearance is None:
            return float("nan")
        pts = self.system.body_points(self.q_geo, self.s_from_tip_mm)
        if self.entry is not None:
            pts = pts[(pts - self.entry[0]) @ self.entry[1] >= 0.0]
        if len(pts) == 0:
            return float("inf")
        return float(np.min(self.clearance(pts)) - self.system.scope_radius_mm)

    def _state(self) -> JointState:
        truth = {"tip_base": self.true_tip(), "q_true": self.q_true,
                 "min_clearance_mm": self.true_clearance_mm()}
        return JointState(self.t_s, self.q_motor.copy(), True, "", truth)

    # ------------------------------------------------------------------ Plant protocol
    def start(self, q0: np.ndarray) -> JointState:
        q0 = np.asarray(q0, dtype=float)
        self.t_s = 0.0
        self.q_ref = q0.copy()
        self.q_motor = q0.copy()
        self.q_geo = q0.copy()
        self._bend = {j: float(q0[j]) for j in _BEND_JOINTS}
        self.stopped = False
        return self._state()

    def step(self, q_dot: np.ndarray, dt_s: float) -> JointState:
        q_dot = np.asarray(q_dot, dtype=float)
        if self.stopped or not np.all(np.isfinite(q_dot)):
            q_dot = np.zeros_like(self.q_ref)
        stuck = self.stuck_joint is not None and self.t_s + dt_s >= self.stuck_at_s
        self.q_ref = self.q_ref + q_dot * dt_s
        if stuck:
            self.q_ref[self.stuck_joint] = self.q_motor[self.stuck_joint]
        a = 1.0 if self.lag_s <= 0 else 1.0 - np.exp(-dt_s / self.lag_s)
        self.q_motor = self.q_motor + a * (self.q_ref - self.q_motor)
        self.q_geo[:] = self.q_motor
        half = 0.5 * self.hyst
        for j in _BEND_JOINTS:  # play operator: the section moves once the slack is taken up
            self._bend[j] = min(max(self._bend[j], self.q_motor[j] - half), self.q_motor[j] + half)
            self.q_geo[j] = self._bend[j]
        self.t_s += dt_s
        return self._state()

    def stop(self) -> None:
        self.stopped = True


def build_sim_bench(*, setup, waypoints_plane: np.ndarray, ct_from_phantom: np.ndarray, sdf,
                    config, feedback: str, seed: int, start_direction_phantom: np.ndarray,
                    s_from_tip_mm: np.ndarray, ct=None, xray=None, true_system=None):
    """The simulated bench of one run: the true plant and (for image feedback) the C-arm.

    Parameters
    ----------
    setup
        True bench geometry (:func:`~ctendo_cli.phantom.setup.default_setup`).
    waypoints_plane : (N, 2)
        The planned path on gamma_p (its start is the entry of the true clearance check).
    ct_from_phantom : (4, 4)
    sdf
        Cavity SDF (CT-LPS), for the true clearance.
    config
        :class:`~ctendo_cli.control.config.ControlConfig` (its ``[sim]`` table).
    feedback
        ``"image"`` builds the imager; ``"kinematic"`` none.
    start_direction_phantom : (3,)
        Insertion direction in the phantom frame (entry plane normal).
    ct
        ``CtVolume`` for the X-ray simulator (needed unless ``xray`` is given).
    xray
        A ready ``XraySimulator`` (e.g. shared across runs on the same phantom).
    true_system
        The true ``ScopeSystem`` (default: the default system with ``Compensation.paper()``).

    Returns
    -------
    plant : SimPlant
    imager : SimImager or None
    """
    from ctendo_cli import frames
    from ctendo_cli.segmentation.sdf import SdfInBase
    from ctendo_cli.kinematics.system import Compensation, load_system

    sim = config.sim
    if true_system is None:
        true_system = load_system(compensation=Compensation.paper())
    bfp = setup.base_from_phantom
    field = SdfInBase(sdf, np.asarray(ct_from_phantom) @ frames.invert(bfp))
    p0 = frames.apply(bfp, np.array([[*np.asarray(waypoints_plane)[0], 0.0]]))[0]
    d0 = bfp[:3, :3] @ np.asarray(start_direction_phantom, dtype=float)
    stuck = sim.stuck_joint
    plant = SimPlant(true_system, joint_lag_s=sim.joint_lag_s, hysteresis_rad=sim.hysteresis_rad,
                     stuck_joint=stuck, stuck_at_s=sim.stuck_at_s, clearance=field.distance,
                     entry=(p0, d0), s_from_tip_mm=np.linspace(0.0, float(np.max(s_from_tip_mm)),
                                                              max(40, 2 * len(s_from_tip_mm))))
    imager = None
    if feedback == "image":
        from ctendo_cli.phantom.sim_imager import SimImager
        from ctendo_cli.phantom.xray import XraySimulator

        if xray is None:
            if ct is None:
                raise ValueError("image feedback needs the CT (or a ready X-ray simulator)")
            xray = XraySimulator(ct, setup, ct_from_phantom)
        imager = SimImager(xray, plant.true_centerline, radius_mm=true_system.scope_radius_mm,
                           seed=seed, fps=sim.fps, latency_s=sim.latency_s,
                           dropout_rate=sim.dropout_rate, outlier_rate=sim.outlier_rate,
                           frozen_rate=sim.frozen_rate, latency_spike_ms=sim.latency_spike_ms,
                           latency_spike_rate=sim.latency_spike_rate)
    return plant, imager
