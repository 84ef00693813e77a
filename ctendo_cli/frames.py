"""SE(3) helpers and frame-named transforms: the only place where 4x4 maths lives.

Convention: ``a_from_b`` is the 4x4 homogeneous matrix that maps coordinates of a point
given in frame ``b`` to frame ``a`` (``p_a = a_from_b @ p_b``). Compose by matching inner
names: ``base_from_carm = base_from_endo @ endo_from_phantom @ phantom_from_carm``.
Lengths in mm, angles in rad.

Frames used across ctendo: ``base`` (robot base {O_B}), ``flange`` (robot end-effector),
``endo`` (endoscope {O_E}), ``tip`` (endoscope endpoint), ``phantom`` ({O_P}; x, y span the
plane gamma_p), ``plane`` (the planning frame of gamma_p, equal to ``phantom`` in the default
set-up), ``carm`` ({O_A}), ``image`` ({O_I}, pixels), ``ct`` (DICOM patient LPS, mm), ``ras``
(Slicer RAS), ``camera`` (stereo tracker).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_EYE3 = np.eye(3)

#: LPS <-> RAS: negate x and y. Its own inverse.
RAS_FROM_LPS = np.diag([-1.0, -1.0, 1.0, 1.0])


def rot_x(angle: float) -> np.ndarray:
    """(4, 4) rotation about x by ``angle`` rad."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def rot_y(angle: float) -> np.ndarray:
    """(4, 4) rotation about y by ``angle`` rad."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])


def rot_z(angle: float) -> np.ndarray:
    """(4, 4) rotation about z by ``angle`` rad."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def trans(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    """(4, 4) translation by (x, y, z) mm."""
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(4, 4) from a (3, 3) rotation and a (3,) translation in mm."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform, exact for rotations (R^T, -R^T t).

    Raises ``ValueError`` for a matrix whose 3x3 block is not orthonormal (a voxel grid's
    ``ijk_to_lps`` has scaling: invert those with ``numpy.linalg.inv``), since R^T would
    silently be the wrong answer.
    """
    R, t = T[:3, :3], T[:3, 3]
    if np.abs(R @ R.T - _EYE3).max() > 1e-6:
        raise ValueError("frames.invert needs a rigid transform; use numpy.linalg.inv for affine ones")
    Ti = np.eye(4)
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ t
    return Ti


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map points (N, 3) or (3,) with the (4, 4) transform ``T``; same shape out."""
    p = np.asarray(points, dtype=float)
    return p @ T[:3, :3].T + T[:3, 3]


def is_rigid(T: np.ndarray, *, tol: float = 1e-6) -> bool:
    """True if ``T`` is a proper rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return (
        np.allclose(R.T @ R, np.eye(3), atol=tol)
        and abs(np.linalg.det(R) - 1.0) < tol
        and np.allclose(T[3], [0, 0, 0, 1], atol=tol)
    )


def rotation_angle(R: np.ndarray) -> float:
    """Angle in rad of a (3, 3) rotation (or the rotation block of a (4, 4))."""
    R = np.asarray(R)[:3, :3]
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """(3, 3) rotation from an axis-angle vector (rad), Rodrigues' formula."""
    rv = np.asarray(rotvec, dtype=float)
    theta = float(np.linalg.norm(rv))
    if theta < 1e-12:
        K = _skew(rv)
        return np.eye(3) + K
    k = rv / theta
    K = _skew(k)
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * (K @ K)


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0.0]])


def skew(v: np.ndarray) -> np.ndarray:
    """(3, 3) cross-product matrix of a (3,) vector: ``skew(a) @ b == cross(a, b)``."""
    return _skew(np.asarray(v, dtype=float))


def random_rigid(rng: np.random.Generator, *, max_translation_mm: float = 100.0) -> np.ndarray:
    """A random rigid transform: uniform rotation (via a random unit quaternion), uniform translation."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    return make_transform(R, rng.uniform(-max_translation_mm, max_translation_mm, size=3))


def lps_to_ras(points: np.ndarray) -> np.ndarray:
    """Points (N, 3) from DICOM LPS to Slicer RAS (negate x and y)."""
    p = np.array(points, dtype=float, copy=True)
    p[..., :2] *= -1.0
    return p


ras_to_lps = lps_to_ras  # the same sign flip in both directions


def plane_frame(origin: np.ndarray, toward: np.ndarray, third: np.ndarray) -> np.ndarray:
    """Frame of the plane through three points, as ``ref_from_plane`` (4, 4).

    The origin is ``origin``; x points from ``origin`` to ``toward``; z is the unit normal
    ``x cross (third - origin)``; y = z cross x, so ``third`` has y > 0. Points are (3,)
    in any frame ``ref`` (e.g. CT-LPS mm). Raises ``ValueError`` if the points are closer
    than 1e-9 mm or collinear; callers check their own, larger tolerances first.
    """
    o, a, b = (np.asarray(p, dtype=float).reshape(3) for p in (origin, toward, third))
    x = a - o
    nx = np.linalg.norm(x)
    if nx < 1e-9:
        raise ValueError("the first two points coincide")
    x /= nx
    z = np.cross(x, b - o)
    nz = np.linalg.norm(z)
    if nz < 1e-9:
        raise ValueError("the three points are collinear")
    z /= nz
    y = np.cross(z, x)
    return make_transform(np.column_stack([x, y, z]), o)


@dataclass(frozen=True)
class FrameTransform:
    """A rigid transform that knows its frames: maps ``from_frame`` coordinates to ``to_frame``.

    ``FrameTransform("base", "phantom", M) @ FrameTransform("phantom", "carm", N)`` gives
    ``base_from_carm``; composing mismatched inner frames raises ``ValueError``.
    """

    to_frame: str
    from_frame: str
    matrix: np.ndarray

    def __post_init__(self) -> None:
        m = np.asarray(self.matrix, dtype=float)
        if m.shape != (4, 4):
            raise ValueError(f"{self.name}: expected a 4x4 matrix, got shape {m.shape}")
        object.__setattr__(self, "matrix", m)

    @property
    def name(self) -> str:
        return f"{self.to_frame}_from_{self.from_frame}"

    def __matmul__(self, other: "FrameTransform") -> "FrameTransform":
        if not isinstance(other, FrameTransform):
            return NotImplemented
        if self.from_frame != other.to_frame:
            raise ValueError(f"cannot compose {self.name} with {other.name}: inner frames differ")
        return FrameTransform(self.to_frame, other.from_frame, self.matrix @ other.matrix)

    def inv(self) -> "FrameTransform":
        return FrameTransform(self.from_frame, self.to_frame, invert(self.matrix))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map points (N, 3) from ``from_frame`` to ``to_frame``."""
        return apply(self.matrix, points)

    def to_dict(self) -> dict:
        return {"from": self.from_frame, "to": self.to_frame, "matrix": self.matrix.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "FrameTransform":
        return cls(str(d["to"]), str(d["from"]), np.asarray(d["matrix"], dtype=float))
