"""The device protocols, on the ground floor: what the closed loop needs of a robot, of an
imaging system, of the robot's kinematic model and of the clearance field.

The loop (:mod:`ctendo_cli.control.loop`) and the controller
(:mod:`ctendo_cli.control.controller`) talk to these protocols only, so a simulated bench
(``ctendo_cli.phantom.sim_plant`` / ``sim_imager``), the TCP link to real controllers
(:mod:`ctendo_cli.control.tcp_plant`) or a real C-arm grabber plug in without touching them,
and the simulators need nothing from ``control/``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass
class JointState:
    """Measured joint state (encoders) at time ``t_s``.

    Attributes
    ----------
    t_s : float
        Plant time, s.
    q : (11,) rad
        Measured joints (arm 1..7, endoscope 1..4 as commanded-joint angles q_e').
    ok : bool
        False when the plant stopped itself (watchdog, fault); the loop then stops.
    message : str
        Why it is not ok.
    truth : dict
        Simulation only, for the run record (never read by the controller):
        ``tip_base`` (3,), ``q_true`` (11,), ``min_clearance_mm``.
    """

    t_s: float
    q: np.ndarray
    ok: bool = True
    message: str = ""
    truth: dict = field(default_factory=dict)


class Plant(Protocol):
    """A robot that takes joint-velocity commands each control tick."""

    def start(self, q0: np.ndarray) -> JointState:
        """Bring the robot to (or confirm it is at) ``q0`` (11,) rad and return its state."""
        ...

    def step(self, q_dot: np.ndarray, dt_s: float) -> JointState:
        """Apply ``q_dot`` (11,) rad/s for one tick of ``dt_s`` and return the state after it."""
        ...

    def stop(self) -> None:
        """Command zero velocity and release the link; safe to call more than once."""
        ...


@dataclass
class ImageFrame:
    """One imaging frame as it arrives at the controller.

    Attributes
    ----------
    image : (H, W) float32
    t_acquired_s : float
        When the X-ray exposure was taken (the C-arm's timestamp), plant time.
    t_arrival_s : float
        When it reached the controller (acquisition + latency).
    index : int
        Frame counter of the imager.
    truth : dict
        Simulation only, for logs and tests: ``tip_uv`` (2,), ``fault`` (str).
    """

    image: np.ndarray
    t_acquired_s: float
    t_arrival_s: float
    index: int
    truth: dict = field(default_factory=dict)


class Imager(Protocol):
    """A source of imaging frames (C-arm fluoroscopy)."""

    def poll(self, t_s: float) -> list[ImageFrame]:
        """Frames that have arrived by time ``t_s`` and were not returned before (oldest first)."""
        ...


class KinematicModel(Protocol):
    """What the controller needs of the robot model (``kinematics.system.ScopeSystem``)."""

    n: int
    n_arm: int  # the first n_arm joints are the arm's, the rest the endoscope's
    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray
    scope_radius_mm: float

    def tip_position_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def body_points(self, q: np.ndarray, s_from_tip_mm: np.ndarray) -> np.ndarray:
        """(M, 3) mm in the base frame: the scope's centreline at arc lengths ``s_from_tip_mm``
        (M,) back from the tip."""
        ...

    def body_points_jacobians(self, q: np.ndarray, s_from_tip_mm: np.ndarray
                              ) -> tuple[np.ndarray, np.ndarray]:
        """``(points (M, 3) mm, position Jacobians (M, 3, n) mm/rad)`` in the base frame."""
        ...


class ClearanceField(Protocol):
    """Signed distance (mm, + in the cavity) and its gradient at points in the base frame."""

    def distance_and_gradient(self, points_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(distance (N,) mm, gradient (N, 3))`` at points (N, 3) mm, base frame."""
        ...

    def distance(self, points_base: np.ndarray) -> np.ndarray:
        """Distance (N,) mm at points (N, 3) mm, base frame."""
        ...
