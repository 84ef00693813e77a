"""Closed-form kinematics of the notched flexible endoscope (paper eq. 2-3), vectorised.

The scope is described as a chain of straight *segments* along its centreline, each with
an origin, a unit direction and a length, from the mount to the tip:

* segment 0: the rigid shaft, from the flange (mount) to the base of the flexible section;
* segments 1..2N: the flexible section, ``(T_y T_p)^N``. Notch pair k is
  ``T_y = Rot_y(theta1 / N) Trans_z(h / 2)`` then ``T_p = Rot_x(theta2 / N) Trans_z(h / 2)``
  with ``h = flexible_length / N``: each notch is a joint, the tube between notches is rigid;
* segment 2N+1: ``Trans_z(d_c)`` to the wrist joints; segment 2N+2:
  ``Rot_x(theta3) Rot_y(theta4) Trans_z(d_f)`` to the endpoint (tip).

Yaw theta1 bends the tip toward +x of the flexible-section base frame, pitch theta2 toward
-y. A point ``p`` on a segment moves, per unit of endoscope joint ``i``, by
``A[i] x p + C[i]`` where ``A`` sums the axes (times gains) of the joints before the segment
and ``C`` their origins crossed with the axes; the cumulative sums make every body-point
Jacobian one batched product.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EndoGeometry:
    """Lengths (mm) and notch count of the scope; see ``configs/endoscope.toml``."""

    shaft_length_mm: float
    flexible_length_mm: float
    n_notch_pairs: int
    d_c_mm: float
    d_f_mm: float

    @property
    def n_segments(self) -> int:
        return 2 * self.n_notch_pairs + 3

    @property
    def segment_lengths(self) -> np.ndarray:
        """(S,) lengths of the segments, mount to tip, mm."""
        h2 = 0.5 * self.flexible_length_mm / self.n_notch_pairs
        return np.concatenate([[self.shaft_length_mm], np.full(2 * self.n_notch_pairs, h2),
                               [self.d_c_mm, self.d_f_mm]])

    @property
    def length_mm(self) -> float:
        return (self.shaft_length_mm + self.flexible_length_mm + self.d_c_mm + self.d_f_mm)


@dataclass(frozen=True)
class Segments:
    """The scope's centreline segments in some frame ``ref`` (the base, or the mount).

    Attributes
    ----------
    origins, directions : (S, 3)
        Start point (mm) and unit direction of each segment, mount to tip.
    A, C : (S, 3, 4)
        A point ``p`` on segment ``s`` moves by ``C[s, :, i] - skew(p) @ A[s, :, i]``
        (= ``A x p + C``) per rad of commanded endoscope joint ``i`` (gains ``1 + k_c``
        included). ``A[s]`` is also the segment's angular-velocity Jacobian.
    ref_from_tip : (4, 4)
        Tip frame (z along the distal wrist segment).
    wrist_point : (3,)
        Centre of the wrist joints (end of ``d_c``), mm.
    """

    origins: np.ndarray
    directions: np.ndarray
    A: np.ndarray
    C: np.ndarray
    ref_from_tip: np.ndarray
    wrist_point: np.ndarray


#: ``(p @ SKEW_BASIS).reshape(-1, 3, 3)`` is the cross-product matrix of each row of ``p``.
SKEW_BASIS = np.zeros((3, 9))
SKEW_BASIS[2, 1], SKEW_BASIS[1, 2], SKEW_BASIS[2, 3] = -1.0, 1.0, 1.0
SKEW_BASIS[0, 5], SKEW_BASIS[1, 6], SKEW_BASIS[0, 7] = -1.0, -1.0, 1.0


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays (``np.cross`` costs ~20 us on small inputs)."""
    out = np.empty_like(a)
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    out[:, 0] = a1 * b2 - a2 * b1
    out[:, 1] = a2 * b0 - a0 * b2
    out[:, 2] = a0 * b1 - a1 * b0
    return out


def segments(geom: EndoGeometry, ref_from_mount: np.ndarray, q_geo: np.ndarray, *,
             theta_rz: float = 0.0, gains: np.ndarray | None = None) -> Segments:
    """Centreline segments and their joint sensitivities, in the frame of ``ref_from_mount``.

    Parameters
    ----------
    geom
        Scope geometry.
    ref_from_mount : (4, 4)
        The flange (mount) pose in the output frame (identity: output in the mount frame).
    q_geo : (4,)
        Geometric joint angles theta1..theta4, rad (after compensation).
    theta_rz
        Roll of the endoscope about its axis between the shaft and the flexible section, rad.
    gains : (4,), optional
        d q_geo / d q_commanded (``1 + k_c``); ones by default.
    """
    N = geom.n_notch_pairs
    h2 = 0.5 * geom.flexible_length_mm / N
    g = np.ones(4) if gains is None else np.asarray(gains, dtype=float)
    th1, th2, th3, th4 = (float(v) for v in q_geo)
    ca, sa = math.cos(th1 / N), math.sin(th1 / N)
    cb, sb = math.cos(th2 / N), math.sin(th2 / N)
    # P = Rot_y(a) Tz(h/2) Rot_x(b) Tz(h/2) (one notch pair); Q = Rot_y(a) Tz(h/2).
    P = np.array([[ca, sa * sb, sa * cb, h2 * sa * (1.0 + cb)],
                  [0.0, cb, -sb, -h2 * sb],
                  [-sa, ca * sb, ca * cb, h2 * ca * (1.0 + cb)],
                  [0.0, 0.0, 0.0, 1.0]])
    Q = np.array([[ca, 0.0, sa, h2 * sa], [0.0, 1.0, 0.0, 0.0], [-sa, 0.0, ca, h2 * ca],
                  [0.0, 0.0, 0.0, 1.0]])
    cr, sr = math.cos(theta_rz), math.sin(theta_rz)
    mount_from_flex = np.array([[cr, -sr, 0.0, 0.0], [sr, cr, 0.0, 0.0],
                                [0.0, 0.0, 1.0, geom.shaft_length_mm], [0.0, 0.0, 0.0, 1.0]])
    Y = np.empty((N + 1, 4, 4))  # y-notch frames; Y[N] = distal end of the flexible section
    np.matmul(ref_from_mount, mount_from_flex, out=Y[0])
    for k in range(N):
        np.matmul(Y[k], P, out=Y[k + 1])
    X = Y[:N] @ Q  # x-notch frames
    E = Y[N]
    # Wrist: Trans_z(d_c) Rot_x(theta3) Rot_y(theta4) Trans_z(d_f).
    c3, s3, c4, s4 = math.cos(th3), math.sin(th3), math.cos(th4), math.sin(th4)
    R_w1 = E[:3, :3] @ np.array([[1.0, 0.0, 0.0], [0.0, c3, -s3], [0.0, s3, c3]])
    R_tip = R_w1 @ np.array([[c4, 0.0, s4], [0.0, 1.0, 0.0], [-s4, 0.0, c4]])
    o_w = E[:3, 3] + geom.d_c_mm * E[:3, 2]
    # Joints in chain order: 2N notches (y, x alternating), wrist x, wrist y.
    n_j = 2 * N + 2
    axes = np.empty((n_j, 3))
    axes[0:2 * N:2] = Y[:N, :3, 1]
    axes[1:2 * N:2] = X[:, :3, 0]
    axes[2 * N] = E[:3, 0]
    axes[2 * N + 1] = R_w1[:, 1]
    joint_o = np.empty((n_j, 3))
    joint_o[0:2 * N:2] = Y[:N, :3, 3]
    joint_o[1:2 * N:2] = X[:, :3, 3]
    joint_o[2 * N:] = o_w
    G = _gain_map(N) * g  # (n_j, 4)
    # Segment s is preceded by IDX[s] joints (shaft 0, flex n+1, d_c 2N, d_f all); row 0 = none.
    cum = np.zeros((2, n_j + 1, 3, 4))
    np.cumsum(axes[:, :, None] * G[:, None, :], axis=0, out=cum[0, 1:])
    np.cumsum(cross_rows(joint_o, axes)[:, :, None] * G[:, None, :], axis=0, out=cum[1, 1:])
    idx = _segment_joint_count(N)
    origins = np.empty((2 * N + 3, 3))
    origins[0] = ref_from_mount[:3, 3]
    origins[1:2 * N + 1] = joint_o[:2 * N]
    origins[2 * N + 1] = E[:3, 3]
    origins[2 * N + 2] = o_w
    dirs = np.empty((2 * N + 3, 3))
    dirs[0] = ref_from_mount[:3, 2]
    dirs[1:2 * N + 1:2] = X[:, :3, 2]
    dirs[2:2 * N + 2:2] = Y[1:, :3, 2]
    dirs[2 * N + 1] = E[:3, 2]
    dirs[2 * N + 2] = R_tip[:, 2]
    tip = np.eye(4)
    tip[:3, :3] = R_tip
    tip[:3, 3] = o_w + geom.d_f_mm * R_tip[:, 2]
    AC = cum[:, idx]
    return Segments(origins, dirs, AC[0], AC[1], tip, o_w)


_GAIN_CACHE: dict[int, np.ndarray] = {}
_IDX_CACHE: dict[int, np.ndarray] = {}


def _segment_joint_count(N: int) -> np.ndarray:
    idx = _IDX_CACHE.get(N)
    if idx is None:
        idx = np.concatenate([[0], np.arange(1, 2 * N + 1), [2 * N, 2 * N + 2]])
        _IDX_CACHE[N] = idx
    return idx


def _gain_map(N: int) -> np.ndarray:
    """(2N+2, 4): d(joint angle)/d(geometric q_e) for each notch and wrist joint."""
    base = _GAIN_CACHE.get(N)
    if base is None:
        base = np.zeros((2 * N + 2, 4))
        base[0:2 * N:2, 0] = 1.0 / N
        base[1:2 * N:2, 1] = 1.0 / N
        base[2 * N, 2] = 1.0
        base[2 * N + 1, 3] = 1.0
        _GAIN_CACHE[N] = base
    return base


def tip_and_wrist(geom: EndoGeometry, q_geo: np.ndarray, theta_rz: float = 0.0
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Tip and wrist-joint positions for many poses at once, in the marker frame {O_E}.

    {O_E} is the base of the flexible section before the compensation roll (see
    :mod:`ctendo_cli.kinematics.system`). A batched product of the whole notch-pair
    transform ``P^N`` (``numpy.linalg.matrix_power``), independent of :func:`segments`.

    Parameters
    ----------
    q_geo : (M, 4)
        Geometric joint angles, rad.
    theta_rz
        Roll between {O_E} and the flexible section, rad.

    Returns
    -------
    tip, wrist : (M, 3) mm in {O_E}.
    """
    q = np.atleast_2d(np.asarray(q_geo, dtype=float))
    N = geom.n_notch_pairs
    h2 = 0.5 * geom.flexible_length_mm / N
    a, b = q[:, 0] / N, q[:, 1] / N
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    M = len(q)
    P = np.zeros((M, 4, 4))
    P[:, 0, 0], P[:, 0, 1], P[:, 0, 2], P[:, 0, 3] = ca, sa * sb, sa * cb, h2 * sa * (1 + cb)
    P[:, 1, 1], P[:, 1, 2], P[:, 1, 3] = cb, -sb, -h2 * sb
    P[:, 2, 0], P[:, 2, 1], P[:, 2, 2], P[:, 2, 3] = -sa, ca * sb, ca * cb, h2 * ca * (1 + cb)
    P[:, 3, 3] = 1.0
    PN = np.linalg.matrix_power(P, N)
    cr, sr = np.cos(theta_rz), np.sin(theta_rz)
    Rz = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    R_e = Rz @ PN[:, :3, :3]
    o_e = PN[:, :3, 3] @ Rz.T
    wrist = o_e + geom.d_c_mm * R_e[:, :, 2]
    c3, s3, c4, s4 = np.cos(q[:, 2]), np.sin(q[:, 2]), np.cos(q[:, 3]), np.sin(q[:, 3])
    # z column of Rot_x(theta3) Rot_y(theta4), in the distal-end frame.
    z_local = np.stack([s4, -s3 * c4, c3 * c4], axis=1)
    tip = wrist + geom.d_f_mm * np.einsum("mij,mj->mi", R_e, z_local)
    return tip, wrist
