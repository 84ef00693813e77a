"""Configuration of ``ctendo register`` and ``ctendo simulate markers`` (``configs/register.toml``)."""

from __future__ import annotations

from pydantic import Field

from ctendo_cli.config import StrictModel, load_section

Point = tuple[float, float, float]


class MarkerLayouts(StrictModel):
    """Simulated marker coordinates per body, mm, in each body's own frame."""

    carm: list[Point] = [(-90.0, -70.0, -400.0), (90.0, -70.0, -410.0), (90.0, 75.0, -395.0),
                         (-85.0, 70.0, -420.0), (0.0, 95.0, -370.0), (-40.0, -95.0, -440.0)]
    phantom: list[Point] = [(-40.0, -60.0, -50.0), (80.0, -65.0, -40.0), (85.0, 60.0, -55.0),
                            (-45.0, 55.0, -45.0), (20.0, 0.0, -90.0)]
    endo: list[Point] = [(50.0, 0.0, 0.0), (-40.0, 35.0, 5.0), (-20.0, -45.0, 20.0),
                         (0.0, 20.0, -50.0), (30.0, 35.0, 45.0)]
    base: list[Point] = [(150.0, -200.0, 0.0), (250.0, -200.0, 10.0), (250.0, -300.0, 40.0),
                         (150.0, -300.0, 70.0)]


class MarkerSimConfig(StrictModel):
    """``[register.simulate]``: the stereo-camera marker simulator."""

    fle_mm: float = Field(0.25, ge=0.0)  # RMS 3-D jitter per frame
    fle_static_mm: float = Field(0.1, ge=0.0)  # RMS 3-D static error per marker (not averaged out)
    frames: int = Field(30, ge=1)  # a static capture: 0.5 s at 60 Hz
    base_target: bool = True
    layouts: MarkerLayouts = MarkerLayouts()


class RegisterConfig(StrictModel):
    """``[register]``: marker registration.

    ``fle_mm`` is one frame's FLE (RMS 3-D length, mm); ``None`` estimates it from the
    residuals. A marker is dropped when its leave-one-out residual exceeds the larger of
    ``outlier_threshold_mm`` and ``outlier_fle_factor`` times its predicted RMS
    ``sqrt(FLE^2 + TRE_others^2)``, with FLE = ``fle_mm`` (or ``outlier_fle_mm`` when that is
    not given) / sqrt(frames).
    """

    fle_mm: float | None = Field(None, gt=0.0)
    collinear_tol_mm: float = Field(1.0, gt=0.0)
    reject_outliers: bool = True
    outlier_threshold_mm: float = Field(1.0, gt=0.0)
    outlier_fle_factor: float = Field(5.0, gt=0.0)
    outlier_fle_mm: float = Field(0.25, gt=0.0)
    max_rejections_per_body: int = Field(2, ge=0)
    cross_check_fail_factor: float = Field(10.0, gt=1.0)
    simulate: MarkerSimConfig = MarkerSimConfig()


def load_register_config(overrides: dict | None = None) -> RegisterConfig:
    """``configs/register.toml``, the user's ``[register]`` table, then ``overrides``."""
    return load_section("register", RegisterConfig, overrides)
