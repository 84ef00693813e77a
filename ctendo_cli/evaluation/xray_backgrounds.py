"""Backgrounds of the independent X-ray renderer (:mod:`ctendo_cli.evaluation.xray_families`):
synthetic anatomy, the tip's hard cases, DRRs of a real CT or of CT volumes in memory, and the
small drawing helpers the renderer shares with them.

Like the renderer, it shares no code with the phantom's X-ray simulators. Images are (H, W)
line integrals (mu in 1/mm times mm), u column, v row, pixels; lengths in mm are converted
with the frame's ``px`` (mm per pixel).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ctendo_cli.io.dicom import read_ct

MU_WATER_PER_MM = 0.02
# DRR rays, tilted (deg) from the slice normal towards i and j. The CT is a thin axial slab
# (tens of mm): rays across it would give a strip a few tens of px high, which only invented
# (mirrored) anatomy could stretch to a frame, so every ray runs through it.
DRR_TILTS_DEG = ((0.0, 0.0), (20.0, 0.0), (0.0, 20.0), (-15.0, 15.0))
SHIFT = 4                       # cv2 drawing: fractional bits, for sub-pixel geometry


# ----------------------------------------------------------------------------- helpers


def fix(p) -> tuple[int, ...]:
    return tuple(int(x) for x in np.round(np.ravel(p) * (1 << SHIFT)))


def poly(points) -> np.ndarray:
    return np.round(np.asarray(points) * (1 << SHIFT)).astype(np.int32).reshape(-1, 1, 2)


def rot(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def grid(shape) -> tuple[np.ndarray, np.ndarray]:
    """u (1, W) and v (H, 1) pixel coordinates, broadcasting to (H, W)."""
    return (np.arange(shape[1], dtype=np.float32)[None, :],
            np.arange(shape[0], dtype=np.float32)[:, None])


def log_uniform(rng, lo_hi) -> float:
    return float(np.exp(rng.uniform(*np.log(lo_hi))))


def soft_step(shape, point, normal_angle: float, width: float) -> np.ndarray:
    """0 behind the line through ``point``, 1 beyond it (along the normal), edge ``width`` px."""
    uu, vv = grid(shape)
    s = (uu - point[0]) * np.cos(normal_angle) + (vv - point[1]) * np.sin(normal_angle)
    return (0.5 * (1.0 + np.tanh(s / max(width, 0.3)))).astype(np.float32)


def smooth_field(rng, shape, cells: int) -> np.ndarray:
    """Zero-mean unit-std random field varying over about 1 / cells of the frame's long side."""
    grid = [int(round(cells * n / max(shape))) + 3 for n in shape]   # isotropic features
    g = rng.standard_normal(grid).astype(np.float32)
    f = cv2.resize(g, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)
    return (f - f.mean()) / (f.std() + 1e-9)


# ----------------------------------------------------------------------------- backgrounds


def anatomy_background(rng, shape, px: float) -> np.ndarray:
    """Soft tissue (smooth fields), soft bone-like blobs with a cortex, smooth tissue edges."""
    h, w = shape
    L = (rng.uniform(0.5, 2.5) + rng.uniform(0.1, 0.5) * smooth_field(rng, shape, 3)
         + rng.uniform(0.05, 0.25) * smooth_field(rng, shape, 10))
    bones = np.zeros(shape, np.float32)
    for _ in range(int(rng.integers(1, 7))):
        layer = np.zeros(shape, np.float32)
        c, axes = fix(rng.uniform([0, 0], [w, h])), fix(rng.uniform(4.0, 40.0, 2) / px)
        angle, density = rng.uniform(0, 360), rng.uniform(0.3, 1.5)
        cortex = max(1, int(rng.uniform(1.0, 4.0) / px))
        cv2.ellipse(layer, c, axes, angle, 0, 360, 0.6 * density, -1, cv2.LINE_AA, SHIFT)
        cv2.ellipse(layer, c, axes, angle, 0, 360, density, cortex, cv2.LINE_AA, SHIFT)
        bones += layer
    L += cv2.GaussianBlur(bones, (0, 0), rng.uniform(0.5, 3.0) / px)
    for _ in range(int(rng.integers(0, 3))):
        L += rng.uniform(0.2, 0.8) * soft_step(shape, rng.uniform([0, 0], [w, h]),
                                                rng.uniform(0, 2 * np.pi), rng.uniform(2, 8) / px)
    return np.clip(L, 0.0, None).astype(np.float32)


def tip_hard_case(rng, shape, scope, kind: str) -> np.ndarray:
    """A dense flat-topped region under the tip, or a dense wall band beside it, parallel
    (``scope``: with ``tip`` (u, v), ``width_px`` and unit ``direction``)."""
    w = scope.width_px
    if kind == "dense":
        uu, vv = grid(shape)
        c = scope.tip + rng.uniform(-0.5, 0.5, 2) * w
        d = np.hypot(uu - c[0], vv - c[1]) / (rng.uniform(3.5, 6.0) * w)
        return (rng.uniform(0.8, 2.5) / (1.0 + d ** 8)).astype(np.float32)
    normal = rng.choice([-1.0, 1.0]) * np.array([-scope.direction[1], scope.direction[0]])
    near = scope.tip + normal * rng.uniform(1.5, 2.5) * w
    far = near + normal * rng.uniform(1.0, 4.0) * w     # a bony wall: a band, not a half-plane
    angle, edge = np.arctan2(normal[1], normal[0]), rng.uniform(1.0, 3.0)
    band = soft_step(shape, near, angle, edge) - soft_step(shape, far, angle, edge)
    return rng.uniform(0.8, 2.5) * band


class DrrSource:
    """The real CT's attenuation, read on first use, and its projections, one per tilt."""

    def __init__(self, folder: Path):
        self.folder = folder
        self._mu: np.ndarray | None = None
        self._cache: dict[int, np.ndarray] = {}
        self.n_views = len(DRR_TILTS_DEG)

    def _volume(self) -> np.ndarray:
        if self._mu is None:
            ct = read_ct(self.folder)
            mu = MU_WATER_PER_MM * (1.0 + ct.hu / 1000.0)
            self._mu = np.clip(mu, 0.0, None).astype(np.float32)
            self.spacing = ct.spacing_mm                       # (di, dj, dk)
        return self._mu

    def projection(self, which: int) -> np.ndarray:
        """(J, I) line integrals along DRR_TILTS_DEG[which]; pixels (di, dj) mm."""
        if which not in self._cache:
            mu = self._volume()
            (k_n, j_n, i_n), (di, dj, dk) = mu.shape, self.spacing
            tx, ty = np.tan(np.deg2rad(DRR_TILTS_DEG[which]))
            out = np.zeros((j_n, i_n), np.float32)
            for k, z in enumerate((np.arange(k_n) - (k_n - 1) / 2.0) * dk):
                m = np.float32([[1, 0, tx * z / di], [0, 1, ty * z / dj]])
                out += cv2.warpAffine(mu[k], m, (i_n, j_n), flags=cv2.INTER_LINEAR)
            self._cache[which] = out * np.float32(dk * np.hypot(1.0, np.hypot(tx, ty)))
        return self._cache[which]


class VolumesDrrSource:
    """Lateral projections (along the volume's i axis, LPS x for an axial head CT) of CT
    volumes given in memory (``.hu`` (K, J, I) HU, ``.spacing_mm`` (di, dj, dk)), one per
    volume; pixels (dj, dk) mm, taken from the first volume."""

    def __init__(self, volumes):
        self.volumes = list(volumes)
        self._cache: dict[int, np.ndarray] = {}
        self.spacing = np.asarray(self.volumes[0].spacing_mm)[[1, 2]]  # image (u: j, v: k)
        self.n_views = len(self.volumes)

    def projection(self, which: int) -> np.ndarray:
        key = which % len(self.volumes)
        if key not in self._cache:
            vol = self.volumes[key]
            mu = np.clip(MU_WATER_PER_MM * (1.0 + vol.hu / 1000.0), 0.0, None)
            di = float(vol.spacing_mm[0])
            # (K, J) image, flipped so the head is upright (v down toward the feet)
            self._cache[key] = (mu.sum(axis=2) * di)[::-1].astype(np.float32)
        return self._cache[key]


def drr_background(rng, shape, px: float, source, anchor=None) -> np.ndarray:
    """A rotated, possibly mirrored crop of a projection of ``source`` (a :class:`DrrSource` or
    :class:`VolumesDrrSource`) at ``px`` mm/px; ``anchor`` (u, v),
    when given, lands on a dense part of the anatomy (the tip over bone)."""
    proj = source.projection(int(rng.integers(source.n_views)))
    body = proj > 0.25 * proj.max()
    jj, ii = np.nonzero(proj > np.percentile(proj[body], 85) if anchor is not None else body)
    pick = int(rng.integers(len(ii)))
    q = np.array([ii[pick], jj[pick]], float)
    ref = np.asarray(anchor, float) if anchor is not None else np.array(shape[::-1]) / 2.0
    lin = (np.diag(1.0 / source.spacing[:2]) @ rot(rng.uniform(0, 2 * np.pi))
           @ np.diag([rng.choice([-1.0, 1.0]), 1.0]) * px)
    m = np.hstack([lin, (q - lin @ ref)[:, None]]).astype(np.float32)
    return cv2.warpAffine(proj, m, shape[::-1], flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
