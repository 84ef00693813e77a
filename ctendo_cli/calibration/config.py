"""Configuration of calibration and its simulator (``configs/calibrate.toml``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from ctendo_cli.config import StrictModel, load_section


class CalibSimConfig(StrictModel):
    """The simulated Kinematics Verification experiment (``[simulate]`` table)."""

    noise_mm: float = Field(0.1, ge=0.0)
    hysteresis_deg: float = Field(0.5, ge=0.0)
    n_cycles: int = Field(5, ge=1)
    steps_per_leg: int = Field(10, ge=1)
    n_combined: int = Field(40, ge=0)
    base_marker_radius_mm: float = Field(12.0, gt=0.0)
    n_base_markers: int = Field(4, ge=3)
    base_marker_z_mm: float = -6.0


class CalibrateConfig(StrictModel):
    """Identification settings of ``ctendo calibrate``."""

    loss: Literal["linear", "soft_l1", "huber", "cauchy"] = "soft_l1"
    f_scale_sigma: float = Field(3.0, gt=0.0)
    noise_mm: float = Field(0.1, gt=0.0)
    min_poses: int = Field(12, ge=3)
    max_condition: float = Field(1.0e6, gt=1.0)
    ransac_threshold_px: float = Field(1.5, gt=0.0)
    ransac_iterations: int = Field(500, ge=1)
    simulate: CalibSimConfig = CalibSimConfig()


def load_calibrate_config(overrides: dict | None = None) -> CalibrateConfig:
    """``configs/calibrate.toml``, the user's ``[calibrate]`` table, then ``overrides``."""
    return load_section("calibrate", CalibrateConfig, overrides)
