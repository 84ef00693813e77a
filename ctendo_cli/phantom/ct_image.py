"""CT intensities (HU) of a label volume: tissue values, partial-volume blur, noise."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from ctendo_cli.phantom.anatomy import BONE, CAVITY, OUTSIDE, POLYP, SOFT


def synthesize_hu(labels: np.ndarray, rng: np.random.Generator, *, air_hu: float = -1000.0,
                  soft_hu: float = 40.0, polyp_hu: float = 55.0,
                  bone_hu: tuple[float, float] = (300.0, 1200.0), blur_sigma_vox: float = 0.5,
                  noise_sigma_hu: float = 18.0) -> np.ndarray:
    """HU volume (float32, (K, J, I)) of a label volume.

    Bone density varies smoothly across the volume within ``bone_hu``; partial volume is a
    Gaussian blur of ``blur_sigma_vox`` voxels; noise is white Gaussian, ``noise_sigma_hu``.
    Draws from ``rng`` in a fixed order, so the same generator state gives the same image.
    """
    lut = np.zeros(256, dtype=np.float32)
    lut[OUTSIDE] = air_hu
    lut[CAVITY] = air_hu
    lut[SOFT] = soft_hu
    lut[POLYP] = polyp_hu
    lut[BONE] = bone_hu[0]
    hu = lut[labels]
    coarse = rng.uniform(0.0, 1.0, size=(6, 6, 6)).astype(np.float32)
    bone = labels == BONE
    if bone.any():
        kk, jj, ii = np.nonzero(bone)
        shape = np.array(labels.shape, dtype=float)
        coords = np.stack([kk, jj, ii]).astype(np.float32) * ((np.array(coarse.shape) - 1)
                                                              / np.maximum(shape - 1, 1))[:, None]
        frac = ndimage.map_coordinates(coarse, coords, order=1)
        hu[bone] = bone_hu[0] + (bone_hu[1] - bone_hu[0]) * frac
    if blur_sigma_vox > 0:
        hu = ndimage.gaussian_filter(hu, blur_sigma_vox, mode="nearest", truncate=3.0)
    if noise_sigma_hu > 0:
        for k in range(hu.shape[0]):  # slice-wise keeps the temporary small
            hu[k] += noise_sigma_hu * rng.standard_normal(hu.shape[1:], dtype=np.float32)
    return hu
