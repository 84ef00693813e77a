"""Geometry and limits of the robotic flexible endoscope (``configs/endoscope.toml``).

The scope, from the arm's flange forward along the flange z axis (paper eq. 2-4):

1. a rigid shaft of ``shaft_length_mm`` (the mount ``T_FB^RE = Trans_z(shaft_length_mm)``),
   which goes through the nostril into the nasal passage;
2. a notched flexible section of ``flexible_length_mm`` with ``n_notch_pairs`` = N pairs
   of orthogonal notches, ``T_F^FB = (T_y T_p)^N``; the yaw (theta1, about y) and pitch
   (theta2, about x) bend angles are shared equally over the N notches;
3. the rigid wrist ``Trans_z(d_c) Rot_x(theta3) Rot_y(theta4) Trans_z(d_f)``.

Defaults describe a 3 mm sinus scope: 150 mm shaft, 20 mm flexible section with 10 notch
pairs, bending +-90 deg per axis, wrist d_c = 3 mm and d_f = 5 mm with +-45 deg per axis,
so 178 mm from the flange to the tip along the straight centreline.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from ctendo_cli.config import StrictModel, load_section


class EndoscopeConfig(StrictModel):
    """Endoscope geometry, limits and clearances; lengths mm, angles deg (rad inside code).

    Joint limits bound the commanded joints q_e' (what a controller sends).
    """

    scope_diameter_mm: float = Field(3.0, gt=0.0)
    d_o_mm: float = Field(0.5, ge=0.0)
    shaft_length_mm: float = Field(150.0, gt=0.0)
    flexible_length_mm: float = Field(20.0, gt=0.0)
    n_notch_pairs: int = Field(10, ge=1, le=64)
    wrist_d_c_mm: float = Field(3.0, ge=0.0)
    wrist_d_f_mm: float = Field(5.0, gt=0.0)
    bend_limit_deg: float = Field(90.0, gt=0.0, le=180.0)
    wrist_limit_deg: float = Field(45.0, gt=0.0, le=90.0)
    velocity_limit_rad_s: tuple[float, float, float, float] = (1.0, 1.0, 1.5, 1.5)
    # The distal end's shape: a hemispherical cap (the tip point is the cap's centre, one
    # radius inside the visible end) or a flat face (the tip is the face's centre, at the
    # visible end). The X-ray renderer draws it and the tip detector follows it.
    distal_end: Literal["hemisphere", "flat"] = "hemisphere"

    @property
    def scope_radius_mm(self) -> float:
        return 0.5 * self.scope_diameter_mm

    @property
    def scope_length_mm(self) -> float:
        """Flange mount to tip along the (straight) centreline, mm."""
        return (self.shaft_length_mm + self.flexible_length_mm + self.wrist_d_c_mm
                + self.wrist_d_f_mm)

    @property
    def max_curvature_per_mm(self) -> float:
        """Largest bend per mm of arc the flexible section makes (1/mm): bend limit / length.

        The nominal (uncompensated) figure, for one bending axis at its limit.
        """
        return float(np.deg2rad(self.bend_limit_deg) / self.flexible_length_mm)

    @property
    def q_min(self) -> np.ndarray:
        """(4,) commanded joint lower limits, rad."""
        return -self.q_max

    @property
    def q_max(self) -> np.ndarray:
        """(4,) commanded joint upper limits, rad."""
        b, w = np.deg2rad(self.bend_limit_deg), np.deg2rad(self.wrist_limit_deg)
        return np.array([b, b, w, w])

    @property
    def qd_max(self) -> np.ndarray:
        """(4,) joint velocity limits, rad/s."""
        return np.asarray(self.velocity_limit_rad_s, dtype=float)


def load_endoscope_config(file: str | Path | None = None,
                          overrides: dict | None = None) -> EndoscopeConfig:
    """``configs/endoscope.toml`` (or ``file``), the user's ``[endoscope]`` table, then ``overrides``."""
    return load_section("endoscope", EndoscopeConfig, overrides, file=file)
