"""Tip detection settings (``configs/detect.toml``) and the pixel scale they are applied at.

Every length the detectors use is derived here from the scope's diameter
(``configs/endoscope.toml: scope_diameter_mm``) and the frame's pixel size, which comes, in
this order, from ``--pixel-mm``, the frame file (DICOM ``ImagerPixelSpacing``), the image map
(``image_map.json``), else ``detect.toml: pixel_mm``. Nothing in the detectors is a pixel
length of its own.
"""

from __future__ import annotations

from pydantic import Field

from ctendo_cli.config import StrictModel, load_section


class ClassicConfig(StrictModel):
    """The classic detector's settings (``[classic]`` of ``configs/detect.toml``).

    Lengths are in units of the scope's projected width (``width_px``); ``analysis_scope_px``
    is the width the frame is rescaled to.
    """

    analysis_scope_px: float = Field(2.5, gt=0.5)
    ridge_sigmas: tuple[float, ...] = Field((0.3, 0.5), min_length=1)
    side_offset: float = Field(1.0, gt=0.0)
    saturated_level: float = Field(0.01, ge=0.0, lt=0.5)
    collimator_width: float = Field(3.0, gt=0.0)
    seed_band: float = Field(0.7, gt=0.0)
    min_snr: float = Field(3.0, gt=0.0)
    path_cost_floor: float = Field(0.02, gt=0.0)
    gap_bridge: float = Field(1.0, ge=0.0)
    end_reach: float = Field(1.2, gt=0.0)
    min_endness: float = Field(0.5, gt=0.0, le=1.0)
    leaf_window: float = Field(1.0, gt=0.0)
    candidates: int = Field(6, ge=1)
    ridge_end_fraction: float = Field(0.5, gt=0.0, lt=1.0)
    ref_window: float = Field(4.0, gt=0.0)
    end_gap: float = Field(1.0, gt=0.0)
    stations: tuple[float, ...] = Field((1.0, 1.5, 2.0, 2.5), min_length=1)
    profile_reach: float = Field(2.0, gt=0.5)
    axis_spread: float = Field(1.0, ge=0.0)
    bg_start: float = Field(0.4, ge=0.0)
    cap_offset: float = Field(0.9, ge=0.0)
    accept_snr: float = Field(40.0, ge=0.0)
    min_path_widths: float = Field(6.0, ge=0.0)
    width_ratio: tuple[float, float] = (0.6, 2.0)
    min_balance: float = Field(0.4, ge=0.0, le=1.0)
    fan_deg: float = Field(60.0, ge=0.0, le=90.0)
    min_end_ratio: float = Field(0.25, ge=0.0)
    depth_weight: float = Field(1.0, ge=0.0)
    prior_sigma: float = Field(3.0, gt=0.0)
    min_confidence: float = Field(0.5, ge=0.0, le=1.0)


class DetectConfig(StrictModel):
    """Tip detection settings; see ``configs/detect.toml`` for each one's why."""

    method: str = "learned"
    pixel_mm: float = Field(0.42, gt=0.0)
    invert: bool = False
    min_confidence: float = Field(0.5, ge=0.0, le=1.0)
    learned_weights: str = ""
    coarse_scope_px: float = Field(2.5, gt=0.5)
    coarse_max_px: int = Field(320, ge=64)
    fine_scope_px: float = Field(5.0, gt=0.5)
    fine_crop_px: int = Field(64, ge=32)
    plugin: str = ""
    plugin_weights: str = ""
    classic: ClassicConfig = ClassicConfig()
    track_accel_px_s2: float = 400.0
    track_meas_px: float = 0.7
    track_gate_chi2: float = 13.8
    track_reacquire: int = 3
    track_max_coast_s: float = 2.0


def load_detect_config(overrides: dict | None = None) -> DetectConfig:
    """``configs/detect.toml``, the user's ``[detect]`` table, then ``overrides``."""
    return load_section("detect", DetectConfig, overrides)


def scope_geometry() -> tuple[float, str]:
    """``(scope diameter mm, distal face "hemisphere" | "flat")`` from ``configs/endoscope.toml``."""
    from ctendo_cli.kinematics.endoscope_config import load_endoscope_config

    e = load_endoscope_config()
    return float(e.scope_diameter_mm), str(e.distal_face)


def scope_width_px(pixel_mm: float, diameter_mm: float | None = None) -> float:
    """The scope's projected width in pixels of a frame with ``pixel_mm`` mm per pixel."""
    d = scope_geometry()[0] if diameter_mm is None else float(diameter_mm)
    return d / float(pixel_mm)
