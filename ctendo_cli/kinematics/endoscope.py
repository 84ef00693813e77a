"""Geometry of the notched flexible endoscope (paper eq. 2-3) and a batched tip model.

The scope is a chain of straight *segments* along its centreline, mount to tip:

* segment 0: the rigid shaft, from the flange (mount) to the base of the flexible section;
* segments 1..2N: the flexible section, ``(T_y T_p)^N``. Notch pair k is
  ``T_y = Rot_y(theta1 / N) Trans_z(h / 2)`` then ``T_p = Rot_x(theta2 / N) Trans_z(h / 2)``
  with ``h = flexible_length / N``: each notch is a joint, the tube between notches is rigid;
* segment 2N+1: ``Trans_z(d_c)`` to the wrist joints; segment 2N+2:
  ``Rot_x(theta3) Rot_y(theta4) Trans_z(d_f)`` to the endpoint (tip).

Yaw theta1 bends the tip toward +x of the flexible-section base frame, pitch theta2 toward
-y. :mod:`ctendo_cli.kinematics.scope_model` builds this chain as pinocchio joints;
:func:`tip_and_wrist` evaluates tip and wrist for many poses at once (calibration).
"""

from __future__ import annotations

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


#: ``(p @ SKEW_BASIS).reshape(-1, 3, 3)`` is the cross-product matrix of each row of ``p``.
SKEW_BASIS = np.zeros((3, 9))
SKEW_BASIS[2, 1], SKEW_BASIS[1, 2], SKEW_BASIS[2, 3] = -1.0, 1.0, 1.0
SKEW_BASIS[0, 5], SKEW_BASIS[1, 6], SKEW_BASIS[0, 7] = -1.0, -1.0, 1.0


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
