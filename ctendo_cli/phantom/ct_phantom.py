"""`ctendo phantom` as a pure stage: config -> checked anatomy + CT image (no file I/O)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Optional

import numpy as np

from ctendo_cli.config import StrictModel, load_section
from ctendo_cli.phantom.anatomy import LABEL_NAMES, Anatomy, build_anatomy
from ctendo_cli.phantom.ct_image import synthesize_hu


class CtConfig(StrictModel):
    """Intensities of the synthetic CT (``[ct]`` of ``configs/phantom.toml``)."""

    soft_hu: float = 40.0
    polyp_hu: float = 55.0
    bone_hu: tuple[float, float] = (300.0, 1200.0)
    air_hu: float = -1000.0
    blur_sigma_vox: float = 0.5
    noise_sigma_hu: float = 18.0
    rescale_intercept: float = -1024.0


class PhantomConfig(StrictModel):
    """``configs/phantom.toml``."""

    spacing_mm: float = 0.6
    size: Optional[tuple[int, int, int]] = None
    ostium_diameter_mm: tuple[float, float] = (6.0, 7.0)
    polyps: int = 1
    thickening_mm: tuple[float, float] = (0.0, 2.5)
    block_ostium: bool = False
    required_clearance_mm: float = 2.5
    clearance_margin_mm: float = 0.15
    max_attempts: int = 25
    ct: CtConfig = CtConfig()


def load_phantom_config(overrides: dict | None = None) -> PhantomConfig:
    """``configs/phantom.toml``, the user's ``[phantom]`` table, then flag ``overrides``."""
    return load_section("phantom", PhantomConfig, overrides)


@dataclass
class Phantom:
    """A generated phantom: truth anatomy and its CT image (HU, float32 (K, J, I))."""

    anatomy: Anatomy
    hu: np.ndarray

    def report(self, seed: int) -> dict[str, Any]:
        """The facts ``phantom.json`` records (JSON-ready)."""
        a = self.anatomy
        p = asdict(a.params)
        return {
            "seed": int(seed),
            "frame": "ct-lps",
            "units": "mm",
            "side": "left (patient's left, +x lateral; nasal passage along +y; +z superior)",
            "shape_kji": list(a.labels.shape),
            "spacing_mm": a.spacing_mm,
            "ijk_to_lps": a.ijk_to_lps,
            "landmarks_lps": {k: v for k, v in a.landmarks_lps.items()},
            "labels": {str(k): v for k, v in LABEL_NAMES.items()},
            "volumes_ml": a.volumes_ml(),
            "sinus_shape_volume_ml": a.params.sinus_volume_ml,
            "ostium_diameter_mm": a.params.ostium_diameter,
            "blocked_ostium": a.params.blocked,
            "route_check": a.check.to_dict() if a.check else None,
            "attempts": a.attempts,
            "anatomy_to_lps_mm": a.anatomy_to_lps,
            "params": p,
        }


def make_phantom(seed: int, config: PhantomConfig) -> Phantom:
    """Build the checked anatomy of ``seed`` and its CT image (same seed, same arrays)."""
    anatomy = build_anatomy(
        seed, spacing_mm=config.spacing_mm, size=config.size,
        ostium_diameter_mm=config.ostium_diameter_mm, n_polyps=config.polyps,
        thickening_mm=config.thickening_mm, block_ostium=config.block_ostium,
        required_clearance_mm=config.required_clearance_mm,
        clearance_margin_mm=config.clearance_margin_mm, max_attempts=config.max_attempts)
    # the image noise has its own stream, so changing the CT settings keeps the anatomy
    rng = np.random.default_rng([seed, 1])
    c = config.ct
    hu = synthesize_hu(anatomy.labels, rng, air_hu=c.air_hu, soft_hu=c.soft_hu,
                       polyp_hu=c.polyp_hu, bone_hu=c.bone_hu, blur_sigma_vox=c.blur_sigma_vox,
                       noise_sigma_hu=c.noise_sigma_hu)
    return Phantom(anatomy, hu)
