"""The bench set-up of the paper's experiment, as true (simulated) geometry.

Where the phantom, the C-arm and the stereo camera stand relative to the robot base, and
the C-arm's projection model. Every simulator (markers, X-ray, the sim plant) takes its
truth from here, so they all agree; registration and calibration then *estimate* these
transforms from simulated measurements.

Frames (see :mod:`ctendo_cli.frames`): the phantom frame {O_P} is the planning frame of the
plane gamma_p (origin at the nostril landmark, x toward the ostium, z the plane normal), so
``ct_from_phantom`` is ``ct_from_plane`` from ``path.json``. The C-arm frame {O_A} has its
origin at the isocentre, x and y along the detector's u and v axes, z from the isocentre
toward the X-ray source. The image frame {O_I} is in pixels, (u, v) = (column, row).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ctendo_cli import frames
from ctendo_cli.config import StrictModel, load_section


class CArmConfig(StrictModel):
    """Cone-beam C-arm geometry (defaults: a mobile C-arm, 0.42 mm/px at the isocentre)."""

    source_to_iso_mm: float = 600.0
    iso_to_detector_mm: float = 400.0
    image_size_px: tuple[int, int] = (512, 512)  # (width u, height v)
    pixel_mm_at_iso: float = 0.42
    iso_in_phantom_mm: tuple[float, float, float] = (30.0, 0.0, 0.0)
    # Residual misalignment of the image plane against gamma_p after the paper's adjustment.
    tilt_deg: tuple[float, float] = (0.4, -0.3)  # about carm x, then y
    spin_deg: float = 3.0  # rotation of the detector axes about the plane normal


class SetupConfig(StrictModel):
    """True placement of the bench (``configs/setup.toml``)."""

    nostril_in_base_mm: tuple[float, float, float] = (560.0, 0.0, 260.0)
    phantom_yaw_deg: float = 0.0  # rotation of the phantom axes about base z
    camera_in_base_mm: tuple[float, float, float] = (500.0, -900.0, 700.0)
    q_measure_rad: tuple[float, ...] = (0.0, -0.4, 0.0, 1.2, 0.0, 0.6, 0.0, 0.0, 0.0, 0.0, 0.0)
    carm: CArmConfig = CArmConfig()


def load_setup_config(overrides: dict | None = None) -> SetupConfig:
    """``configs/setup.toml``, the user's ``[setup]`` table, then ``overrides``."""
    return load_section("setup", SetupConfig, overrides)


@dataclass(frozen=True)
class CArm:
    """Pinhole model of the C-arm: maps points in the C-arm frame (mm) to pixels.

    The source sits at (0, 0, ``source_to_iso_mm``) in the C-arm frame, the detector plane at
    z = -``iso_to_detector_mm``. Rays through the isocentre plane z = 0 are sampled at
    ``pixel_mm_at_iso``, so one pixel covers that many mm of gamma_p.
    """

    source_to_iso_mm: float
    iso_to_detector_mm: float
    width_px: int
    height_px: int
    pixel_mm_at_iso: float

    @property
    def principal_point_px(self) -> np.ndarray:
        """(u0, v0): the pixel of the isocentre's projection (the image centre)."""
        return np.array([(self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0])

    def project(self, points_carm: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of points (N, 3) in the C-arm frame (perspective from the source)."""
        p = np.atleast_2d(np.asarray(points_carm, dtype=float))
        depth = self.source_to_iso_mm - p[:, 2]  # distance from the source along -z
        scale = self.source_to_iso_mm / (depth * self.pixel_mm_at_iso)
        return p[:, :2] * scale[:, None] + self.principal_point_px

    def rays(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Source point (3,) and unit directions (N, 3), C-arm frame, of pixel rays (N, 2)."""
        uv = np.atleast_2d(np.asarray(uv, dtype=float))
        on_iso = np.column_stack([(uv - self.principal_point_px) * self.pixel_mm_at_iso,
                                  np.zeros(len(uv))])
        source = np.array([0.0, 0.0, self.source_to_iso_mm])
        d = on_iso - source
        return source, d / np.linalg.norm(d, axis=1, keepdims=True)


@dataclass(frozen=True)
class Setup:
    """True transforms of the bench, all rigid 4x4 in mm.

    Attributes
    ----------
    base_from_phantom : (4, 4)
    phantom_from_carm : (4, 4)
    base_from_camera : (4, 4)
        Pose of the stereo tracker.
    q_measure : (11,)
        Arm (7) + endoscope (4) joint angles, rad, while markers are measured.
    carm : CArm
    """

    base_from_phantom: np.ndarray
    phantom_from_carm: np.ndarray
    base_from_camera: np.ndarray
    q_measure: np.ndarray
    carm: CArm

    @property
    def base_from_carm(self) -> np.ndarray:
        return self.base_from_phantom @ self.phantom_from_carm

    def base_from_ct(self, ct_from_phantom: np.ndarray) -> np.ndarray:
        """Robot base from CT-LPS, given the plane frame ``ct_from_phantom`` of path.json."""
        return self.base_from_phantom @ frames.invert(ct_from_phantom)

    def image_from_phantom_points(self, points_phantom: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of points (N, 3) in the phantom frame."""
        carm_from_phantom = frames.invert(self.phantom_from_carm)
        return self.carm.project(frames.apply(carm_from_phantom, points_phantom))


def default_setup(config: SetupConfig | None = None) -> Setup:
    """Build the true bench from a :class:`SetupConfig` (default: ``configs/setup.toml``)."""
    cfg = config if config is not None else load_setup_config()
    base_from_phantom = frames.trans(*cfg.nostril_in_base_mm) @ frames.rot_z(
        np.deg2rad(cfg.phantom_yaw_deg))
    c = cfg.carm
    tilt_x, tilt_y = np.deg2rad(c.tilt_deg)
    # C-arm z along the plane normal (source above gamma_p), then the residual misalignment.
    phantom_from_carm = (frames.trans(*c.iso_in_phantom_mm) @ frames.rot_z(np.deg2rad(c.spin_deg))
                         @ frames.rot_x(tilt_x) @ frames.rot_y(tilt_y))
    # The camera looks at the phantom from the side: its z axis points at the nostril.
    cam = np.asarray(cfg.camera_in_base_mm, dtype=float)
    look = np.asarray(cfg.nostril_in_base_mm, dtype=float) - cam
    z = look / np.linalg.norm(look)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    base_from_camera = frames.make_transform(np.column_stack([x, y, z]), cam)
    q = np.asarray(cfg.q_measure_rad, dtype=float)
    if q.shape != (11,):
        raise ValueError("q_measure_rad needs 11 joint angles (7 arm + 4 endoscope)")
    carm = CArm(c.source_to_iso_mm, c.iso_to_detector_mm, c.image_size_px[0], c.image_size_px[1],
                c.pixel_mm_at_iso)
    return Setup(base_from_phantom, phantom_from_carm, base_from_camera, q, carm)
