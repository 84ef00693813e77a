"""The 7-DOF arm: modified D-H configuration -> URDF -> pinocchio model.

The default robot is the Flexiv Rizon 4 of ``configs/rizon4.toml`` (modified / Craig D-H
rows ``RotX(alpha) TransX(a) RotZ(theta + offset) TransZ(d)``). :func:`urdf_from_config`
writes it as a URDF (metres, as URDF requires) whose joint ``i`` has the fixed origin
``RotX(alpha) TransX(a) RotZ(offset) TransZ(d)`` and rotates about its own z axis: a
revolute joint about z commutes with ``TransZ(d)``, so this equals the D-H row.
:func:`load_arm` loads that URDF, or any other URDF (``--robot-urdf``), with pinocchio.

Everything this module returns is in mm and rad, in the robot base frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import Field

from ctendo_cli import frames
from ctendo_cli.config import StrictModel, load_section
from ctendo_cli.errors import CtendoError

M_TO_MM = 1000.0


class DHJoint(StrictModel):
    """One modified D-H row and the joint's limits."""

    name: str
    a_mm: float
    alpha_deg: float
    d_mm: float
    offset_deg: float = 0.0
    lower_rad: float
    upper_rad: float
    velocity_rad_s: float = Field(gt=0.0)
    effort: float = 100.0


class FlangeConfig(StrictModel):
    """Flange = last D-H frame, then ``RotZ(rot_z_deg) TransZ(d_mm)``."""

    rot_z_deg: float = 0.0
    d_mm: float = 0.0


class RobotConfig(StrictModel):
    """A serial arm given by modified D-H rows (``configs/rizon4.toml``)."""

    name: str = "robot"
    joints: list[DHJoint]
    flange: FlangeConfig = FlangeConfig()


def load_robot_config(file: str | Path | None = None) -> RobotConfig:
    """``configs/rizon4.toml`` (or ``file``), then the user's ``[rizon4]`` table."""
    return load_section("rizon4", RobotConfig, None, file=file)


def dh_modified(a_mm: float, alpha_rad: float, theta_rad: float, d_mm: float) -> np.ndarray:
    """(4, 4) ``RotX(alpha) TransX(a) RotZ(theta) TransZ(d)`` (Craig's convention), mm."""
    return frames.rot_x(alpha_rad) @ frames.trans(a_mm) @ frames.rot_z(theta_rad) @ frames.trans(
        0.0, 0.0, d_mm)


def dh_base_from_flange(config: RobotConfig, q: np.ndarray) -> np.ndarray:
    """Flange pose (4, 4, mm) as a plain product of the D-H matrices (reference for tests)."""
    T = np.eye(4)
    for j, qi in zip(config.joints, np.asarray(q, dtype=float)):
        T = T @ dh_modified(j.a_mm, np.deg2rad(j.alpha_deg), qi + np.deg2rad(j.offset_deg), j.d_mm)
    return T @ frames.rot_z(np.deg2rad(config.flange.rot_z_deg)) @ frames.trans(
        0.0, 0.0, config.flange.d_mm)


def _origin_xml(T: np.ndarray) -> str:
    import pinocchio as pin

    xyz = T[:3, 3] / M_TO_MM
    rpy = pin.rpy.matrixToRpy(T[:3, :3])
    return (f'<origin xyz="{xyz[0]:.9g} {xyz[1]:.9g} {xyz[2]:.9g}" '
            f'rpy="{rpy[0]:.12g} {rpy[1]:.12g} {rpy[2]:.12g}"/>')


def urdf_from_config(config: RobotConfig) -> str:
    """URDF text (metres) of the arm: links ``base_link``, ``link1..n``, ``flange``.

    Joint ``i`` has origin ``RotX(alpha) TransX(a) RotZ(offset) TransZ(d)`` and axis z;
    the fixed joint ``flange_joint`` carries ``RotZ(rot_z_deg) TransZ(d_mm)``.
    """
    links = ["base_link"] + [f"link{i + 1}" for i in range(len(config.joints))]
    parts = [f'<?xml version="1.0"?>\n<robot name="{config.name}">']
    for name in links + ["flange"]:
        parts.append(f'  <link name="{name}"/>')
    for i, j in enumerate(config.joints):
        T = dh_modified(j.a_mm, np.deg2rad(j.alpha_deg), np.deg2rad(j.offset_deg), j.d_mm)
        parts.append(
            f'  <joint name="{j.name}" type="revolute">\n'
            f'    <parent link="{links[i]}"/>\n    <child link="{links[i + 1]}"/>\n'
            f'    {_origin_xml(T)}\n    <axis xyz="0 0 1"/>\n'
            f'    <limit lower="{j.lower_rad}" upper="{j.upper_rad}" '
            f'velocity="{j.velocity_rad_s}" effort="{j.effort}"/>\n  </joint>')
    F = frames.rot_z(np.deg2rad(config.flange.rot_z_deg)) @ frames.trans(0, 0, config.flange.d_mm)
    parts.append(
        f'  <joint name="flange_joint" type="fixed">\n    <parent link="{links[-1]}"/>\n'
        f'    <child link="flange"/>\n    {_origin_xml(F)}\n  </joint>')
    parts.append("</robot>\n")
    return "\n".join(parts)


@dataclass
class Arm:
    """A pinocchio arm model with a flange frame, returning mm.

    Attributes
    ----------
    model, data
        The pinocchio model and its workspace (``nq == nv == 7`` revolute joints).
    flange_frame_id
        Frame whose pose is the flange (the endoscope mount).
    q_min, q_max, qd_max : (7,)
        Joint position limits (rad) and velocity limits (rad/s) from the URDF.
    source
        Where the model came from (config file or URDF path), for manifests.
    urdf_sha256
        sha256 of the URDF text the model was built from: with the robot's name, the model's
        identity (:attr:`model_id`), recorded by register and calibrate and checked by
        run-control.
    """

    model: object
    data: object
    flange_frame_id: int
    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray
    source: str
    urdf_sha256: str = ""

    @property
    def model_id(self) -> dict[str, str]:
        """``{"name": the URDF's robot name, "urdf_sha256": ..., "source": ...}``."""
        return {"name": str(self.model.name), "urdf_sha256": self.urdf_sha256, "source": self.source}

    def __post_init__(self) -> None:
        frame = self.model.frames[self.flange_frame_id]
        self._parent_joint = int(frame.parentJoint)
        lf = np.array(frame.placement.homogeneous)
        lf[:3, 3] *= M_TO_MM
        self._joint_from_flange = lf

    def base_from_flange(self, q: np.ndarray) -> np.ndarray:
        """(4, 4) flange pose in the base frame, mm."""
        import pinocchio as pin

        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self._joint_pose_mm() @ self._joint_from_flange

    def _joint_pose_mm(self) -> np.ndarray:
        T = np.array(self.data.oMi[self._parent_joint].homogeneous)
        T[:3, 3] *= M_TO_MM
        return T


def _arm_from_model(model, source: str, flange_frame: str | None, urdf_text: str) -> Arm:
    import pinocchio as pin

    if model.nq != 7 or model.nv != 7 or model.njoints != 8:
        raise CtendoError(f"the robot must have 7 revolute joints (got nq={model.nq}, "
                          f"nv={model.nv})", source)
    if flange_frame is not None:
        if not model.existFrame(flange_frame):
            raise CtendoError(f"no frame named {flange_frame!r} in the robot model", source)
        fid = model.getFrameId(flange_frame)
    elif model.existFrame("flange"):
        fid = model.getFrameId("flange")
    else:  # the last frame of the chain: the tool link of a serial arm
        fid = model.nframes - 1
    lo, hi = np.array(model.lowerPositionLimit), np.array(model.upperPositionLimit)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
        raise CtendoError("every joint needs finite position limits (lower < upper)", source)
    qd = np.array(model.velocityLimit)
    if not np.all(np.isfinite(qd) & (qd > 0)):
        raise CtendoError("every joint needs a positive velocity limit", source)
    _ = pin  # imported for the model's type; keeps the heavy import local
    import hashlib

    return Arm(model, model.createData(), int(fid), lo, hi, qd, source,
               hashlib.sha256(urdf_text.encode()).hexdigest())


def load_arm(robot_urdf: str | Path | None = None, *, robot_config: str | Path | None = None,
             flange_frame: str | None = None) -> Arm:
    """The arm model: the generated Rizon 4 by default, or any 7-DOF URDF.

    Parameters
    ----------
    robot_urdf
        A URDF file (metres, as URDF requires). ``None``: generate the URDF from the D-H
        configuration (``robot_config`` or ``configs/rizon4.toml``).
    flange_frame
        Name of the mount frame in the URDF; default ``flange`` if present, else the
        chain's last frame.
    """
    import pinocchio as pin

    if robot_urdf is not None:
        path = Path(robot_urdf)
        if not path.is_file():
            raise CtendoError("robot URDF not found", path)
        from ctendo_cli.io.quiet import native_stderr

        try:
            text = path.read_text()
        except UnicodeDecodeError:
            raise CtendoError("not a URDF (not text)", path) from None
        with native_stderr() as urdfdom:  # its parser prints its own lines on fd 2
            try:
                model = pin.buildModelFromXML(text)
                err = None
            except Exception as exc:  # pinocchio raises ValueError/RuntimeError on bad XML
                err = str(exc)
        if err is not None:
            detail = urdfdom.summary() or err
            raise CtendoError(f"not a loadable URDF ({detail})", path)
        return _arm_from_model(model, str(path), flange_frame, text)
    cfg = load_robot_config(robot_config)
    text = urdf_from_config(cfg)
    model = pin.buildModelFromXML(text)
    return _arm_from_model(model, str(robot_config or "configs/rizon4.toml"), flange_frame, text)


def robot_model_id(robot_urdf: str | Path | None = None) -> dict[str, str]:
    """The identity of the arm model ``--robot-urdf`` selects (default: the built-in Rizon 4):
    ``{"name", "urdf_sha256", "source"}``."""
    return load_arm(robot_urdf).model_id


def check_robot_model(used: dict, recorded, path: str | Path, *, what: str,
                      allow_mismatch: bool = False) -> str | None:
    """Compare the model a command runs with (``used``, :func:`robot_model_id`) with the one an
    input file records (its ``robot_model``; None for files from before it was recorded).

    Returns None when they agree or the file records none (files from before the model was
    recorded are not checked), a warning text when they differ and ``allow_mismatch``;
    raises :class:`CtendoError` naming ``path`` otherwise."""
    if not isinstance(recorded, dict) or "urdf_sha256" not in recorded:
        return None
    if recorded.get("urdf_sha256") == used["urdf_sha256"]:
        return None
    text = (f"{what} was made with robot model {recorded.get('name', '?')!r} "
            f"({recorded.get('source', '?')}, URDF sha256 {str(recorded['urdf_sha256'])[:12]}), "
            f"this run uses {used['name']!r} ({used['source']}, {used['urdf_sha256'][:12]})")
    if allow_mismatch:
        return text + " (--allow-model-mismatch)"
    raise CtendoError(text + "; pass the same --robot-urdf, or --allow-model-mismatch", path)
