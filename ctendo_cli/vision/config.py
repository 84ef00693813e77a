"""Tip detection settings: :class:`DetectConfig` (``configs/detect.toml``) and its loader."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from ctendo_cli.config import StrictModel, load_section
from ctendo_cli.vision.net_runtime import Engine


def _endoscope():
    from ctendo_cli.kinematics.endoscope_config import load_endoscope_config

    return load_endoscope_config()


def _scope_radius_mm() -> float:
    """The scope's radius from ``configs/endoscope.toml`` (one source of truth for its size)."""
    return _endoscope().scope_radius_mm


def _distal_end() -> str:
    """The distal end's shape from ``configs/endoscope.toml`` (the renderer draws the same)."""
    return _endoscope().distal_end


class DetectConfig(StrictModel):
    """Tip detection settings (``configs/detect.toml``)."""

    method: str = "heatmap"
    scope_radius_mm: float = Field(default_factory=_scope_radius_mm, gt=0.0)
    distal_end: Literal["hemisphere", "flat"] = Field(default_factory=_distal_end)
    pixel_mm: float = 0.42
    invert: bool = False
    classic_scale: int = 2
    ridge_sigma_px: float = 1.0
    ridge_high: float = 6.0
    ridge_low: float = 3.0
    min_length_px: float = 40.0
    min_whole_path_mm: float = 34.0
    straight_shaft_px: float = 100.0
    alternate_paths: int = 5
    entry_candidates: int = 3
    straight_tol_px: float = 3.5
    bending_length_mm: float = 28.0
    shaft_tol_px: float = 6.0
    max_backtrack_mm: float = 8.0
    width_tolerance: tuple[float, float] = (0.8, 2.0)
    min_contrast_snr: float = 1.2
    min_end_ratio: float = 0.3
    min_confidence: float = 0.3
    min_side_balance: float = 0.6
    min_path_width_ratio: float = 0.9
    second_look_below: float = 0.0
    second_look_sigmas_px: tuple[float, ...] = (1.4,)
    second_look_min_clip: float = 0.1
    ridge_filter: Literal["bar", "sato"] = "bar"
    ridge_grid_px: float = Field(default=3.0, gt=0.0)
    ridge_sigmas: tuple[float, ...] = (0.3, 0.5, 0.8)
    ridge_edge_weight: float = Field(default=1.0, ge=0.0)
    ridge_snr_low: float = 2.0
    ridge_snr_high: float = 6.0
    ridge_snr_pass: float = 1.0
    ridge_on_cost: float = Field(default=0.05, gt=0.0)
    ridge_mid_cost: float = Field(default=0.5, gt=0.0)
    ridge_min_length_widths: float = 6.0
    ridge_candidates: int = Field(default=6, ge=1)
    ridge_suppress_widths: float = 1.5
    ridge_end_fraction: float = Field(default=0.35, ge=0.0, lt=1.0)
    learned_weights: str = ""
    learned_threshold: float = 0.2
    learned_refiner: bool = True
    learned_refiner_weights: str = ""
    learned_fallback: bool = False
    refiner_min_peak: float = 0.5
    refiner_sure_peak: float = 0.95
    heatmap_weights: str = ""
    heatmap_min_confidence: float = Field(default=0.7, ge=0.0, le=1.0)
    heatmap_engine: Engine = "auto"
    heatmap_coarse_max_px: int = Field(default=224, ge=0)
    plugin: str = ""
    plugin_weights: str = ""
    track_accel_px_s2: float = 400.0
    track_meas_px: float = 0.7
    track_gate_chi2: float = 13.8
    track_reacquire: int = 3
    track_max_coast_s: float = 2.0

    @property
    def scope_width_px(self) -> float:
        """The scope's diameter in image px at ``pixel_mm`` (every pixel length derives from it)."""
        return 2.0 * self.scope_radius_mm / self.pixel_mm


def load_detect_config(overrides: dict | None = None) -> DetectConfig:
    """``configs/detect.toml``, the user's ``[detect]`` table, then ``overrides``."""
    return load_section("detect", DetectConfig, overrides)
