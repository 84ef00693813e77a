"""Configuration of ``ctendo run-control`` (``configs/control.toml``; units mm, rad, s).

Four tables: ``[qp]`` the optimisation each tick, ``[tracking]`` waypoint progression,
``[supervisor]`` measurement gating and hold/stop rules, ``[sim]`` the simulated plant and
C-arm (latency, faults), ``[tcp]`` the hardware link. The defaults here mirror the TOML file.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from ctendo_cli.config import StrictModel, load_section

SolverName = Literal["clarabel", "daqp", "proxqp", "osqp", "quadprog"]


class QpConfig(StrictModel):
    """The per-tick QP (paper eq. 7 with a soft task and velocity dampers)."""

    solver: SolverName = "daqp"
    dt_s: float = Field(0.01, gt=0.0, le=0.1)          # control tick
    arm_weight: float = Field(1.0, gt=0.0)            # diagonal of A for the 7 arm joints
    endo_weight: float = Field(0.02, gt=0.0)          # ... and the 4 endoscope joints
    smooth_weight: float = Field(0.0, ge=0.0)         # (q_dot - q_dot_prev)^2 penalty
    slack_weight: float = Field(1.0e4, gt=0.0)        # w in w |s|^2 / 2 (soft task)
    v_max_mm_s: float = Field(5.0, gt=0.0)            # tip speed limit
    n_body_points: int = Field(20, ge=1, le=200)      # delta in eq. 7 (constrained per tick)
    screen_step_mm: float = Field(0.5, gt=0.0)        # dense clearance screen along the scope
    offset_fade_mm: float = Field(28.0, gt=0.0)       # bending part of the image offset fades over this
    lag_compensation_s: float = Field(0.03, ge=0.0)   # constraints at q + this * q_dot_prev
    body_span_mm: float | None = Field(None, gt=0.0)  # arc length covered from the tip (None: path length + 30)
    damper_gain_mm_s: float = Field(2.0, gt=0.0)      # xi: approach speed at the influence distance
    influence_mm: float = Field(2.0, gt=0.0)          # damper active within this of d_safe
    recover_mm_s: float = Field(1.0, ge=0.0)          # max push-back speed requested inside d_safe
    accel_retry_scale: float = Field(4.0, ge=1.0)     # acceleration window of an infeasible tick's retry
    margin_mm: float = Field(0.0, ge=0.0)             # extra clearance kept beyond d_o (model error)
    slack_margin_mm: float = Field(0.4, ge=0.0)       # extra damper margin where the path has room
    slack_keep_mm: float = Field(0.1, ge=0.0)         # ... leaving the path this much room inside it
    body_motion_weight: float = Field(1.0, ge=0.0)    # (mm/s)^-2: mean body-point speed in the cost
    follow_weight: float = Field(50.0, ge=0.0)        # soft task: body points onto the path (0: off)
    follow_gain_per_s: float = Field(2.0, ge=0.0)     # ... lateral pull gain
    follow_from_mm: float = Field(3.0, ge=0.0)        # ... for body points this far behind the tip
    joint_limit_gain_per_s: float = Field(2.0, gt=0.0)  # joint-space damper toward the limits
    joint_limit_margin_rad: float = Field(0.02, ge=0.0)
    velocity_scale: float = Field(0.95, gt=0.0, le=1.0)  # fraction of qd_max used
    arm_accel_rad_s2: float = Field(2.0, gt=0.0)      # joint acceleration limits
    endo_accel_rad_s2: float = Field(5.0, gt=0.0)


class TrackingConfig(StrictModel):
    """Waypoint progression along the planned path."""

    gain_per_s: float = Field(4.0, gt=0.0)            # proportional gain on the tip error
    cruise_mm_s: float = Field(3.0, ge=0.0)           # feed-forward speed along the path
    cruise_error_mm: float = Field(1.0, gt=0.0)       # feed-forward fades out at this error
    advance_tol_mm: float = Field(0.3, gt=0.0)        # a waypoint is passed within this
    reach_tol_mm: float = Field(0.3, gt=0.0)          # the target is reached within this
    settle_s: float = Field(0.3, ge=0.0)              # ... held for this long
    start_offset_mm: float = Field(3.0, ge=0.0)       # tip starts this far outside the path start


class SupervisorConfig(StrictModel):
    """Measurement fusion, fault handling, hold and stop."""

    gate_mm: float = Field(2.5, gt=0.0)               # innovation gate for image measurements
    init_gate_mm: float = Field(4.0, gt=0.0)          # first offset: this close to the model alone
    max_bias_mm: float = Field(10.0, gt=0.0)          # an image-model offset beyond this is refused
    bias_alpha: float = Field(0.5, gt=0.0, le=1.0)    # low-pass of the image-model offset
    straight_tol_rad: float = Field(0.05, gt=0.0)     # endoscope "straight": offset = registration
    max_image_age_s: float = Field(0.6, gt=0.0)       # older frames are dropped
    slow_after_s: float = Field(0.5, gt=0.0)          # no measurement: slow down after this
    slow_scale: float = Field(0.3, gt=0.0, le=1.0)
    hold_after_s: float = Field(2.0, gt=0.0)          # ... hold still after this
    stop_after_s: float = Field(20.0, gt=0.0)         # ... give up after this
    creep_scale: float = Field(0.15, ge=0.0, le=1.0)  # while holding: creep at this speed ...
    creep_s: float = Field(0.5, ge=0.0)               # ... for this long ...
    creep_period_s: float = Field(2.0, gt=0.0)        # ... in every period of this
    max_consecutive_outliers: int = Field(8, ge=1)    # then re-acquire (accept and re-seed) ...
    reacquire_motion_mm: float = Field(1.0, ge=0.0)   # ... if the scope moved this much meanwhile
    max_solver_failures: int = Field(50, ge=1)        # consecutive failed solves: stop
    stuck_tol_rad: float = Field(0.0005, gt=0.0)      # commanded motion that must show in the encoders
    stuck_window_s: float = Field(0.5, gt=0.0)
    stuck_persist_s: float = Field(0.3, gt=0.0)


class SimConfig(StrictModel):
    """The simulated plant (``phantom/sim_plant.py``) and C-arm (``phantom/sim_imager.py``)."""

    joint_lag_s: float = Field(0.03, ge=0.0)          # first-order servo lag
    hysteresis_rad: float = Field(0.02, ge=0.0)       # backlash width of the flexible section
    fps: float = Field(15.0, gt=0.0)
    latency_s: float = Field(0.1, ge=0.0)
    dropout_rate: float = Field(0.0, ge=0.0, le=1.0)
    outlier_rate: float = Field(0.0, ge=0.0, le=1.0)
    frozen_rate: float = Field(0.0, ge=0.0, le=1.0)
    latency_spike_ms: float = Field(0.0, ge=0.0)
    latency_spike_rate: float = Field(0.1, ge=0.0, le=1.0)
    stuck_joint: int | None = Field(None, ge=0, le=10)
    stuck_at_s: float = Field(0.0, ge=0.0)


class TcpConfig(StrictModel):
    """The hardware link (``control/tcp_plant.py``)."""

    host: str = "127.0.0.1"
    port: int = Field(30110, ge=1, le=65535)
    timeout_s: float = Field(0.2, gt=0.0)             # no reply within this: stop
    watchdog_s: float = Field(0.25, gt=0.0)           # server side: no command within this: stop


class ControlConfig(StrictModel):
    """All of ``configs/control.toml``."""

    max_time_s: float = Field(240.0, gt=0.0)
    qp: QpConfig = QpConfig()
    tracking: TrackingConfig = TrackingConfig()
    supervisor: SupervisorConfig = SupervisorConfig()
    sim: SimConfig = SimConfig()
    tcp: TcpConfig = TcpConfig()


def load_control_config(overrides: dict | None = None) -> ControlConfig:
    """``configs/control.toml``, the user's ``[control]`` table, then ``overrides`` (nested dicts)."""
    return load_section("control", ControlConfig, overrides)
