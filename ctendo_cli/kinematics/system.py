"""The combined 11-DOF system: 7-DOF arm + 4-DOF endoscope (paper eq. 1-4).

``q = [arm theta1..theta7, endoscope theta1..theta4]`` (rad). The endoscope joints in ``q``
are the *commanded* joints ``q_e'`` (what a controller sends). Kinematic chain, every pose
in the robot base frame, mm::

    base_from_tip = base_from_flange(q_arm)          # pinocchio (D-H config or any URDF)
                    @ Trans_z(shaft)                 # T_FB^RE: the rigid shaft (mount)
                    @ R_z(theta_rz)                  # compensation roll (see below)
                    @ (T_y T_p)^N                    # T_F^FB, eq. 2, bend shared over N notches
                    @ Trans_z(d_c) Rot_x(th3) Rot_y(th4) Trans_z(d_f)   # T_E^F, eq. 3

Compensation (eq. 4): the plant's geometric joint angles are ``q_e = q_e' + q_e' K_c =
q_e' * (1 + k_c)`` with ``K_c = diag(k_c)``, and ``R_z(theta_rz)`` is a roll of the
endoscope about its own axis at the mount. **Deviation from the paper:** eq. 4 writes
``R_z(theta_rz)`` after ``T_E^F``, i.e. about the tip's own z axis, where it would not move
the tip position and so could not be calibrated from a tip marker; we place it between
``T_FB^RE`` and the flexible section, where it rotates the bending planes against the
mount (the assembly error it stands for). Because the shaft is straight along the mount's
z axis, the roll leaves the shaft where it is.

The frame of the endoscope's markers ``{O_E}`` (``base_from_endo``) is the mount frame
moved to the base of the flexible section, *before* the roll: the markers sit on the
endoscope's base, so {O_E} depends on the arm joints only and not on the compensation.

Jacobians are taken with respect to the commanded ``q`` (the gains ``1 + k_c`` included).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ctendo_cli.errors import CtendoError
from ctendo_cli.kinematics.arm import Arm, load_arm
from ctendo_cli.kinematics.endoscope import SKEW_BASIS, EndoGeometry
from ctendo_cli.kinematics.scope_model import build_scope_model
from ctendo_cli.kinematics.endoscope_config import EndoscopeConfig, load_endoscope_config

N_ARM = 7
N_ENDO = 4
N_JOINTS = N_ARM + N_ENDO


@dataclass(frozen=True)
class Compensation:
    """Empirical compensation terms of eq. 4.

    Attributes
    ----------
    theta_rz
        Roll of the endoscope about its axis at the mount, rad.
    k_c : (4,)
        Diagonal of K_c: geometric joint = commanded * (1 + k_c).
    """

    theta_rz: float
    k_c: np.ndarray = field(default_factory=lambda: np.zeros(N_ENDO))

    def __post_init__(self) -> None:
        k = np.asarray(self.k_c, dtype=float).reshape(-1)
        if k.shape != (N_ENDO,) or not np.all(np.isfinite(k)) or not np.isfinite(self.theta_rz):
            raise ValueError("Compensation needs a finite theta_rz and 4 finite k_c terms")
        if np.any(k <= -1.0):
            raise ValueError("k_c terms must be > -1 (a joint cannot reverse)")
        object.__setattr__(self, "k_c", k)
        object.__setattr__(self, "theta_rz", float(self.theta_rz))

    @classmethod
    def identity(cls) -> "Compensation":
        """No compensation: the nominal (uncalibrated) model."""
        return cls(0.0, np.zeros(N_ENDO))

    @classmethod
    def paper(cls) -> "Compensation":
        """The paper's calibrated values (Kinematics Verification); the simulated plant's truth."""
        return cls(0.0597, np.array([0.7255, 0.7255, 0.3435, 0.7793]))

    @property
    def gains(self) -> np.ndarray:
        """(4,) d q_e / d q_e' = 1 + k_c."""
        return 1.0 + self.k_c

    def geometric(self, q_endo_cmd: np.ndarray) -> np.ndarray:
        """Geometric joint angles q_e (..., 4) of commanded q_e' (..., 4)."""
        return np.asarray(q_endo_cmd, dtype=float) * self.gains

    def to_dict(self) -> dict:
        return {"theta_rz": self.theta_rz, "k_c": self.k_c.tolist()}


def load_compensation(calibration_json: str | Path) -> Compensation:
    """Compensation from a ``calibration.json`` (schema CALIBRATION) written by ``ctendo calibrate``."""
    from ctendo_cli.io.artifacts import CALIBRATION, finite_array, read_json

    doc = read_json(calibration_json, CALIBRATION)
    k = finite_array(calibration_json, "k_c", doc["k_c"], shape=(N_ENDO,))
    theta = finite_array(calibration_json, "theta_rz", doc["theta_rz"], shape=())
    try:
        return Compensation(float(theta), k)
    except ValueError as exc:
        raise CtendoError(str(exc), calibration_json) from None


@dataclass
class _State:
    q: bytes
    base_from_mount: np.ndarray  # (4, 4) = flange
    origins: np.ndarray  # (S, 3) segment start points
    dirs: np.ndarray  # (S, 3) segment unit directions
    arm: np.ndarray  # (6, 7): [v0; omega] of the arm joints (WORLD)
    endo: np.ndarray  # (S, 6, 4): [sum v0; sum omega] of the endoscope joints before each segment


class ScopeSystem:
    """Arm + endoscope kinematics in the base frame (mm, rad); results are cached per ``q``.

    Attributes
    ----------
    n, n_arm : int
        11 joints: arm 1..7 then endoscope 1..4 (commanded); 7 of them the arm's.
    q_min, q_max, qd_max : (11,)
        Joint limits (rad) and velocity limits (rad/s); the endoscope's bound the commanded joints.
    scope_radius_mm, scope_length_mm
        Outer radius; flange mount to tip along the centreline.
    """

    n = N_JOINTS
    n_arm = N_ARM

    def __init__(self, arm: Arm, endoscope: EndoscopeConfig,
                 compensation: Compensation | None = None) -> None:
        self.arm = arm
        self.endoscope = endoscope
        self.compensation = compensation if compensation is not None else Compensation.identity()
        self.geometry = EndoGeometry(endoscope.shaft_length_mm, endoscope.flexible_length_mm,
                                     endoscope.n_notch_pairs, endoscope.wrist_d_c_mm,
                                     endoscope.wrist_d_f_mm)
        self.q_min = np.concatenate([arm.q_min, endoscope.q_min])
        self.q_max = np.concatenate([arm.q_max, endoscope.q_max])
        self.qd_max = np.concatenate([arm.qd_max, endoscope.qd_max])
        self.scope_radius_mm = endoscope.scope_radius_mm
        self.scope_length_mm = self.geometry.length_mm
        self._pin = build_scope_model(arm, self.geometry, self.compensation.gains,
                                      self.compensation.theta_rz)
        lengths = self.geometry.segment_lengths
        self._seg_start = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
        self._seg_end = np.cumsum(lengths)
        self._seg_end[-1] = self.scope_length_mm
        self._state: _State | None = None
        self._last = np.array([self.geometry.n_segments - 1])
        self._locate_cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def with_compensation(self, compensation: Compensation) -> "ScopeSystem":
        """The same arm and scope with other compensation terms."""
        return ScopeSystem(self.arm, self.endoscope, compensation)

    # ------------------------------------------------------------------ evaluation
    def _check_q(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (N_JOINTS,):
            raise ValueError(f"q must have shape (11,), got {q.shape}")
        return q

    def _eval(self, q: np.ndarray) -> _State:
        """One pinocchio pass (FK + WORLD joint Jacobians) and the per-segment sums; cached."""
        import pinocchio as pin

        q = self._check_q(q)
        key = q.tobytes()
        st = self._state
        if st is not None and st.q == key:
            return st
        m = self._pin
        J = pin.computeJointJacobians(m.model, m.data, m.q_map @ q + m.q_offset)
        T = m.data.oMi[m.mount_joint].homogeneous
        dirs = J[:3, m.seg_v].T
        origins = T[:3, 3] + m.origin_map @ dirs
        # Sums of the endoscope joints' twists before each segment, per commanded joint.
        # Contiguous copies: numpy's batched matmul is several times slower on strided views.
        endo = np.ascontiguousarray(
            (J[:, m.endo_v] @ m.endo_sum).reshape(6, m.n_segments, N_ENDO).transpose(1, 0, 2))
        st = _State(key, T, origins, dirs, np.ascontiguousarray(J[:, :N_ARM]), endo)
        self._state = st
        return st

    def _locate(self, s_from_tip_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = np.asarray(s_from_tip_mm, dtype=float).reshape(-1)
        key = s.tobytes()
        hit = self._locate_cache.get(key)
        if hit is not None:
            return hit
        if s.size and (np.any(~np.isfinite(s)) or s.min() < -1e-9
                       or s.max() > self.scope_length_mm + 1e-9):
            raise ValueError(f"arc lengths must lie in [0, {self.scope_length_mm}] mm from the tip")
        u = self.scope_length_mm - s
        j = np.minimum(np.searchsorted(self._seg_end, u, side="left"), len(self._seg_end) - 1)
        hit = (j, (u - self._seg_start[j])[:, None])
        if len(self._locate_cache) > 64:
            self._locate_cache.clear()
        self._locate_cache[key] = hit
        return hit

    def base_from_flange(self, q: np.ndarray) -> np.ndarray:
        """(4, 4) flange pose, mm."""
        return self._eval(q).base_from_mount.copy()

    def base_from_endo(self, q: np.ndarray) -> np.ndarray:
        """(4, 4) frame {O_E} of the endoscope's markers: base of the flexible section, before the roll."""
        T = self._eval(q).base_from_mount.copy()
        T[:3, 3] += T[:3, 2] * self.geometry.shaft_length_mm
        return T

    def base_from_tip(self, q: np.ndarray) -> np.ndarray:
        """(4, 4) tip (endpoint) frame, z along the distal wrist segment, mm."""
        st = self._eval(q)
        T = self._pin.data.oMi[self._pin.tip_joint].homogeneous  # data hold the cached q
        T[:3, 3] = st.origins[-1] + self.geometry.d_f_mm * st.dirs[-1]
        return T

    def wrist_point(self, q: np.ndarray) -> np.ndarray:
        """(3,) centre of the wrist joints (end of d_c) in the base frame, mm."""
        return self._eval(q).origins[-1].copy()

    def _jacobians(self, st: _State, j: np.ndarray, p: np.ndarray) -> np.ndarray:
        """(M, 3, 11) translational Jacobians of points p (M, 3) on segments j (M,)."""
        K = (p @ SKEW_BASIS).reshape(-1, 3, 3)
        out = np.empty((len(p), 3, N_JOINTS))
        # v = v0 + omega x p = v0 - skew(p) omega, for the arm and the summed endoscope joints.
        out[:, :, :N_ARM] = st.arm[:3] - K @ st.arm[3:]
        e = st.endo[j]
        out[:, :, N_ARM:] = e[:, :3] - K @ e[:, 3:]
        return out

    def tip_position_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tip position (3,) mm and its translational Jacobian (3, 11), mm/rad."""
        st = self._eval(q)
        p = st.origins[-1] + self.geometry.d_f_mm * st.dirs[-1]
        return p, self._jacobians(st, self._last, p[None])[0]

    def tip_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tip frame (4, 4), translational (3, 11) and angular (3, 11) Jacobians (base frame)."""
        p, Jp = self.tip_position_jacobian(q)
        st = self._state
        Jw = np.concatenate([st.arm[3:], st.endo[-1, 3:]], axis=1)
        return self.base_from_tip(q), Jp, Jw

    def body_points(self, q: np.ndarray, s_from_tip_mm: np.ndarray) -> np.ndarray:
        """Points (M, 3) on the centreline at arc lengths ``s_from_tip_mm`` (M,) back from the tip."""
        st = self._eval(q)
        j, t = self._locate(s_from_tip_mm)
        return st.origins[j] + st.dirs[j] * t

    def body_points_jacobians(self, q: np.ndarray,
                              s_from_tip_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Body points (M, 3) and their translational Jacobians (M, 3, 11), mm/rad.

        Points on the shaft depend on the arm joints only.
        """
        st = self._eval(q)
        j, t = self._locate(s_from_tip_mm)
        p = st.origins[j] + st.dirs[j] * t
        return p, self._jacobians(st, j, p)

    def centerline(self, q: np.ndarray, n: int = 64) -> np.ndarray:
        """(n, 3) centreline from the mount (flange) to the tip, mm."""
        return self.body_points(q, np.linspace(self.scope_length_mm, 0.0, n))


def load_system(*, robot_urdf: str | Path | None = None,
                endoscope_config: EndoscopeConfig | str | Path | None = None,
                compensation: Compensation | None = None) -> ScopeSystem:
    """Build the 11-DOF system.

    Parameters
    ----------
    robot_urdf
        Any 7-DOF URDF (``--robot-urdf``); default: the Rizon 4 generated from ``configs/rizon4.toml``.
    endoscope_config
        An :class:`EndoscopeConfig`, a TOML file, or ``None`` for ``configs/endoscope.toml``.
    compensation
        Compensation terms applied inside FK/Jacobians; default identity (uncalibrated).
    """
    arm = load_arm(robot_urdf)
    cfg = (endoscope_config if isinstance(endoscope_config, EndoscopeConfig)
           else load_endoscope_config(endoscope_config))
    return ScopeSystem(arm, cfg, compensation)


def solve_ik(system: ScopeSystem, p_tip_base: np.ndarray, axis_tip_base: np.ndarray,
             q_init: np.ndarray, *, endo_q: np.ndarray | None = None, tol_mm: float = 1e-3,
             tol_rad: float = 1e-4, max_iter: int = 300, restarts: int = 8,
             seed: int = 0) -> np.ndarray:
    """Joint angles that put the tip at ``p_tip_base`` with its z axis along ``axis_tip_base``.

    Damped least squares on position (mm) and tip-axis direction, clamped to the joint
    limits, with random restarts around ``q_init`` if it stalls.

    Parameters
    ----------
    p_tip_base : (3,)
        Tip position in the base frame, mm.
    axis_tip_base : (3,)
        Desired tip z axis in the base frame (normalised here).
    q_init : (11,)
        Start configuration (the solution stays near it).
    endo_q : (4,), optional
        Hold the endoscope joints at these values and move only the arm.

    Returns
    -------
    q : (11,) within ``[q_min, q_max]``.

    Raises
    ------
    CtendoError
        If no configuration within the limits reaches the pose within tolerance.
    """
    p_goal = np.asarray(p_tip_base, dtype=float).reshape(3)
    a_goal = np.asarray(axis_tip_base, dtype=float).reshape(3)
    if not (np.all(np.isfinite(p_goal)) and np.all(np.isfinite(a_goal))):
        raise CtendoError("IK target is not finite")
    a_goal = a_goal / np.linalg.norm(a_goal)
    q0 = np.clip(np.asarray(q_init, dtype=float).reshape(N_JOINTS), system.q_min, system.q_max)
    active = np.ones(N_JOINTS, dtype=bool)
    if endo_q is not None:
        q0[N_ARM:] = np.asarray(endo_q, dtype=float).reshape(N_ENDO)
        active[N_ARM:] = False
    w_rot = 50.0  # mm per rad: weighs axis error against position error
    rng = np.random.default_rng(seed)
    best_q, best_err = q0, np.inf
    span = system.q_max - system.q_min
    for attempt in range(restarts + 1):
        q = q0.copy()
        if attempt:
            q[active] += rng.normal(scale=0.15 * attempt / restarts, size=active.sum()) * span[active]
            q = np.clip(q, system.q_min, system.q_max)
        lam = 1.0
        for _ in range(max_iter):
            T, Jp, Jw = system.tip_jacobian(q)
            z = T[:3, 2]
            e_p = p_goal - T[:3, 3]
            e_a = np.cross(z, a_goal)
            # Near-antiparallel axes: cross() vanishes, so push about any perpendicular axis.
            if z @ a_goal < 0 and np.linalg.norm(e_a) < 1e-6:
                e_a = np.cross(z, np.eye(3)[np.argmin(np.abs(z))])
            err_p, err_a = np.linalg.norm(e_p), np.arccos(np.clip(z @ a_goal, -1, 1))
            if err_p + w_rot * err_a < best_err:
                best_q, best_err = q.copy(), err_p + w_rot * err_a
            if err_p < tol_mm and err_a < tol_rad:
                return q
            # Only the tip-axis direction matters: drop the roll about z.
            P = np.eye(3) - np.outer(z, z)
            J = np.vstack([Jp, w_rot * (P @ Jw)])[:, active]
            e = np.concatenate([e_p, w_rot * e_a])
            dq = J.T @ np.linalg.solve(J @ J.T + lam ** 2 * np.eye(6), e)
            step = np.linalg.norm(dq)
            if step > 0.3:
                dq *= 0.3 / step
            q_new = q.copy()
            q_new[active] = np.clip(q[active] + dq, system.q_min[active], system.q_max[active])
            if np.linalg.norm(q_new - q) < 1e-12:
                break
            q = q_new
            lam = max(0.05, lam * 0.7)
    T = system.base_from_tip(best_q)
    raise CtendoError(
        f"IK did not reach the tip pose within the joint limits (best: "
        f"{np.linalg.norm(p_goal - T[:3, 3]):.3f} mm, "
        f"{np.degrees(np.arccos(np.clip(T[:3, 2] @ a_goal, -1, 1))):.3f} deg off)")


__all__ = ["Compensation", "ScopeSystem", "load_compensation", "load_system", "solve_ik"]
