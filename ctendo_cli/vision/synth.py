"""Synthetic CT heads for X-ray training data and tests (domain randomisation).

The phantom helper's generator (:mod:`ctendo_cli.phantom.anatomy`) makes the anatomical
phantom of the pipeline; this module makes cruder but fast and varied head volumes so that the
tip detector is trained and evaluated on many backgrounds: a soft-tissue ellipsoid in a bone
shell, nasal passage and sinus air cavities, random septa and dense patches.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ctendo_cli import frames


@dataclass
class HuVolume:
    """A CT volume: HU (k, j, i) float32 and ``ijk_to_lps`` (4, 4) (duck-types ``CtVolume``)."""

    hu: np.ndarray
    ijk_to_lps: np.ndarray
    info: dict = field(default_factory=dict)


def synthetic_head_ct(rng: np.random.Generator, *, spacing_mm: float = 1.2
                      ) -> tuple[HuVolume, np.ndarray]:
    """A random head CT and its ``ct_from_phantom`` (4, 4).

    The phantom frame has its origin at the nostril, x toward the back of the head (toward the
    ostium), z the normal of the working plane; the CT's LPS axes are a random small rotation of
    it, so DRRs are not axis-aligned.
    """
    ext = np.array([[-25.0, 170.0], [-85.0, 85.0], [-110.0, 75.0]])  # phantom-frame box, mm
    n = np.ceil((ext[:, 1] - ext[:, 0]) / spacing_mm).astype(int)
    xs = [ext[a, 0] + spacing_mm * (np.arange(n[a]) + 0.5) for a in range(3)]
    # Volume axes: i along phantom x, j along y, k along z (k, j, i) storage.
    z, y, x = np.meshgrid(xs[2], xs[1], xs[0], indexing="ij")
    c = np.array([75.0, 0.0, -15.0]) + rng.normal(0, 4, 3)
    ax = np.array([88.0, 72.0, 85.0]) * rng.uniform(0.9, 1.08, 3)
    rho = ((x - c[0]) / ax[0]) ** 2 + ((y - c[1]) / ax[1]) ** 2 + ((z - c[2]) / ax[2]) ** 2
    hu = np.full(x.shape, -1000.0, dtype=np.float32)
    hu[rho < 1.0] = rng.uniform(20, 60)
    shell = rng.uniform(4.0, 8.0) / ax.mean()
    hu[(rho < 1.0) & (rho > (1.0 - shell) ** 2)] = rng.uniform(600, 1300)
    # Skull base / facial bones: a few dense slabs and patches.
    for _ in range(int(rng.integers(3, 8))):
        p = c + rng.normal(0, 30, 3)
        r = rng.uniform(6, 25, 3)
        e = ((x - p[0]) / r[0]) ** 2 + ((y - p[1]) / r[1]) ** 2 + ((z - p[2]) / r[2]) ** 2
        hu[(e < 1.0) & (rho < 1.0)] = rng.uniform(300, 1100)
    # Nasal passage (from the nostril posteriorly) and the maxillary sinus, with bony walls.
    wall = rng.uniform(1.5, 3.0)
    y_off = rng.uniform(-6, 6)
    d_pass = np.sqrt((y - y_off) ** 2 / rng.uniform(20, 50) + (z / rng.uniform(4, 8)) ** 2 * 4)
    in_len = (x > -5) & (x < rng.uniform(60, 90))
    sinus_c = np.array([rng.uniform(35, 60), rng.uniform(15, 30), rng.uniform(-10, 5)])
    sinus_r = rng.uniform(14, 22, 3)
    es = (((x - sinus_c[0]) / sinus_r[0]) ** 2 + ((y - sinus_c[1]) / sinus_r[1]) ** 2
          + ((z - sinus_c[2]) / sinus_r[2]) ** 2)
    bone_wall = ((d_pass < 1.0 + wall / 6) & in_len) | (es < (1 + wall / sinus_r.mean()) ** 2)
    hu[bone_wall & (rho < 1.0)] = rng.uniform(300, 900)
    hu[(d_pass < 1.0) & in_len & (x < ext[0, 1])] = -1000.0
    hu[es < 1.0] = -1000.0
    # Turbinate-like septa across the passage.
    for _ in range(int(rng.integers(1, 4))):
        zc = rng.uniform(-6, 6)
        hu[(np.abs(z - zc) < 0.8) & (d_pass < 1.0) & in_len & (x > 15)] = rng.uniform(200, 700)
    hu += rng.normal(0, 8, hu.shape).astype(np.float32)
    phantom_from_ijk = frames.trans(*(ext[:, 0] + 0.5 * spacing_mm)) @ np.diag(
        [spacing_mm, spacing_mm, spacing_mm, 1.0])
    rot = frames.rotvec_to_matrix(rng.normal(0, 0.15, 3))
    ct_from_phantom = frames.make_transform(rot[:3, :3] if rot.shape == (4, 4) else rot,
                                            rng.normal(0, 20, 3))
    ijk_to_lps = ct_from_phantom @ phantom_from_ijk
    return HuVolume(hu.astype(np.float32), ijk_to_lps, {"synthetic": True}), ct_from_phantom
