"""The arm and the endoscope as one pinocchio model (mm), for one fast C++ pass per ``q``.

The endoscope is appended to the arm's flange as extra joints (see
:mod:`ctendo_cli.kinematics.endoscope` for the chain): the compensation roll (RZ), per notch
pair a y-notch (RY) and an x-notch (RX), then the wrist (RX, RY). A zero-range prismatic
joint along z (PZ, always at 0) heads every straight segment of the centreline; its WORLD
Jacobian column is the segment's direction, so one ``computeJointJacobians`` gives every
joint's axis ``omega`` and ``v0 = o x omega`` and every segment direction, and the segment
origins follow as the cumulative sum of length x direction from the mount. A point ``p`` on
segment ``s`` then moves with ``sum_n G[n] (v0_n + omega_n x p)`` per commanded joint, the
sum over the joints before the segment, where the constant ``G`` maps the commanded joints to
the model's (notches share ``theta / N``; gains ``1 + k_c``): cumulative sums along the chain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ctendo_cli.kinematics.arm import M_TO_MM, Arm
from ctendo_cli.kinematics.endoscope import EndoGeometry


@dataclass
class ScopeModel:
    """Combined pinocchio model and the constant maps around it.

    Attributes
    ----------
    model, data
        Pinocchio model in mm (arm joints rescaled from the URDF's metres).
    q_map : (nq, 11), q_offset : (nq,)
        ``q_model = q_map @ q + q_offset`` (notch shares, gains, the roll, prismatic zeros).
    endo_v : (2N+2,)
        Velocity indices of the endoscope's revolute joints (notches, wrist) in chain order.
    endo_sum : (2N+2, S * 4)
        ``J[:, endo_v] @ endo_sum`` sums, for each segment and commanded endoscope joint,
        the twists of the joints before the segment times d(model joint)/d(commanded)
        (1/N per notch, times ``1 + k_c``).
    seg_v : (S,)
        Velocity index of each segment's prismatic joint.
    origin_map : (S, S)
        ``origins = o_mount + origin_map @ directions`` (lengths of the segments before).
    mount_joint, tip_joint
        Joint ids of the shaft's prismatic joint (at the flange) and the last one (d_f).
    """

    model: object
    data: object
    q_map: np.ndarray
    q_offset: np.ndarray
    endo_v: np.ndarray
    endo_sum: np.ndarray
    seg_v: np.ndarray
    origin_map: np.ndarray
    mount_joint: int
    tip_joint: int
    n_segments: int
    n_arm: int


def _se3_z(z_mm: float):
    import pinocchio as pin

    return pin.SE3(np.eye(3), np.array([0.0, 0.0, z_mm]))


def build_scope_model(arm: Arm, geom: EndoGeometry, gains: np.ndarray, theta_rz: float
                      ) -> ScopeModel:
    """Append the endoscope to a copy of the arm model, in mm."""
    import pinocchio as pin

    model = pin.Model(arm.model)
    for j in range(1, model.njoints):
        M = model.jointPlacements[j]
        model.jointPlacements[j] = pin.SE3(M.rotation, M.translation * M_TO_MM)
    frame = arm.model.frames[arm.flange_frame_id]
    flange = pin.SE3(frame.placement.rotation, frame.placement.translation * M_TO_MM)
    N = geom.n_notch_pairs
    h2 = 0.5 * geom.flexible_length_mm / N
    seg_joints: list[int] = []
    add = model.addJoint
    parent = int(frame.parentJoint)
    parent = add(parent, pin.JointModelPZ(), flange, "endo_shaft")
    seg_joints.append(parent)
    roll = add(parent, pin.JointModelRZ(), _se3_z(geom.shaft_length_mm), "endo_roll")
    parent = roll
    notch_y, notch_x = [], []
    for k in range(N):
        parent = add(parent, pin.JointModelRY(), _se3_z(0.0 if k == 0 else h2), f"endo_y{k}")
        notch_y.append(parent)
        parent = add(parent, pin.JointModelPZ(), _se3_z(0.0), f"endo_seg{2 * k + 1}")
        seg_joints.append(parent)
        parent = add(parent, pin.JointModelRX(), _se3_z(h2), f"endo_x{k}")
        notch_x.append(parent)
        parent = add(parent, pin.JointModelPZ(), _se3_z(0.0), f"endo_seg{2 * k + 2}")
        seg_joints.append(parent)
    parent = add(parent, pin.JointModelPZ(), _se3_z(h2), "endo_dc")
    seg_joints.append(parent)
    wrist_x = add(parent, pin.JointModelRX(), _se3_z(geom.d_c_mm), "endo_wrist_x")
    wrist_y = add(wrist_x, pin.JointModelRY(), _se3_z(0.0), "endo_wrist_y")
    tip_joint = add(wrist_y, pin.JointModelPZ(), _se3_z(0.0), "endo_df")
    seg_joints.append(tip_joint)
    data = model.createData()

    n_arm = arm.model.nv
    iq = [model.joints[j].idx_q for j in range(model.njoints)]
    iv = [model.joints[j].idx_v for j in range(model.njoints)]
    q_map = np.zeros((model.nq, n_arm + 4))
    q_map[np.arange(n_arm), np.arange(n_arm)] = 1.0
    for jy, jx in zip(notch_y, notch_x):
        q_map[iq[jy], n_arm] = gains[0] / N
        q_map[iq[jx], n_arm + 1] = gains[1] / N
    q_map[iq[wrist_x], n_arm + 2] = gains[2]
    q_map[iq[wrist_y], n_arm + 3] = gains[3]
    q_offset = np.zeros(model.nq)
    q_offset[iq[roll]] = theta_rz

    S = len(seg_joints)
    # Endoscope joints in chain order and d(model joint)/d(commanded joint) per column.
    endo_joints = [j for pair in zip(notch_y, notch_x) for j in pair] + [wrist_x, wrist_y]
    G = np.zeros((len(endo_joints), 4))
    G[0:2 * N:2, 0] = gains[0] / N
    G[1:2 * N:2, 1] = gains[1] / N
    G[2 * N, 2] = gains[2]
    G[2 * N + 1, 3] = gains[3]
    # Segment s is preceded by count[s] endoscope joints: shaft none, flexible segment n the
    # notches 0..n, d_c all notches, d_f also the wrist.
    count = np.concatenate([[0], np.arange(1, 2 * N + 1), [2 * N, 2 * N + 2]])
    before = (np.arange(len(endo_joints))[:, None] < count[None, :]).astype(float)  # (2N+2, S)
    endo_sum = (before[:, :, None] * G[:, None, :]).reshape(len(endo_joints), S * 4)
    lengths = geom.segment_lengths
    origin_map = np.tril(np.broadcast_to(lengths, (S, S)), k=-1)
    return ScopeModel(model, data, q_map, q_offset, np.array([iv[j] for j in endo_joints]),
                      endo_sum, np.array([iv[j] for j in seg_joints]), origin_map, seg_joints[0],
                      tip_joint, S, n_arm)
