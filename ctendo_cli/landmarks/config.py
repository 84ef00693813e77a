"""Settings of the landmark proposal (``configs/landmarks.toml``); lengths mm, volumes mL."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from ctendo_cli.config import StrictModel, load_section

Side = Literal["left", "right"]
TargetRule = Literal["depth", "clearance"]


class LandmarksConfig(StrictModel):
    """``configs/landmarks.toml``; each field's why is written there."""

    side: Side = "left"
    target_rule: TargetRule = "depth"
    min_nostril_area_mm2: float = Field(15.0, gt=0.0)
    nostril_depth_mm: float = Field(6.5, ge=0.0)
    entry_mm: float = Field(1.5, gt=0.0)
    sinus_min_clearance_mm: float = Field(5.0, gt=0.0)
    sinus_lateral_mm: float = Field(5.0, ge=0.0)
    sinus_min_ml: float = Field(2.0, gt=0.0)
    chamber_ratio: float = Field(1.5, gt=1.0)
    max_candidates: int = Field(6, ge=1)
    route_floor_mm: float = Field(0.5, gt=0.0)
    route_power: float = Field(2.0, gt=0.0)
    neck_recovery_mm: float = Field(1.0, gt=0.0)
    neck_flat_mm: float = Field(0.25, ge=0.0)
    canal_span_mm: float = Field(2.0, gt=0.0)
    target_depth_mm: float = Field(12.0, gt=0.0)
    target_reach_mm: float = Field(40.0, gt=0.0)
    target_min_clearance_mm: float = Field(3.0, gt=0.0)


def load_landmarks_config(overrides: dict | None = None) -> LandmarksConfig:
    """``configs/landmarks.toml``, the user's ``[landmarks]`` table, then flag ``overrides``."""
    return load_section("landmarks", LandmarksConfig, overrides)
