"""Simulated Kinematics Verification experiment (paper, Sec. Kinematics Verification).

The arm holds the endoscope still (``Setup.q_measure``'s arm joints). Each endoscope joint
is driven to its limits and back, ``n_cycles`` times, while the others stay at zero, and
then ``n_combined`` poses move all four together so every term (the roll couples the two
bending joints) is identifiable. The TRUE plant is the nominal system with the paper's
compensation (``Compensation.paper()``) and a backlash (play) of ``hysteresis_deg`` on each
endoscope joint: the joint lags a change of direction of its command by the dead band.

The stereo camera (pose ``Setup.base_from_camera``) measures, per pose, in its own frame:
the ``n_base_markers`` markers on a plate at the base of the flexible section (rigid in
{O_E}; their layout in {O_E} is known from the design and stored), the tip marker (the
endpoint) and the wrist-joint marker (centre of the wrist joints), each with isotropic
Gaussian noise of ``noise_mm`` per axis.
"""

from __future__ import annotations

import numpy as np

from ctendo_cli import frames
from ctendo_cli.calibration.config import CalibSimConfig
from ctendo_cli.kinematics.system import N_ARM, Compensation, ScopeSystem


def command_schedule(system: ScopeSystem, q_arm: np.ndarray, config: CalibSimConfig,
                     rng: np.random.Generator) -> np.ndarray:
    """Commanded joints (M, 11): per-joint sweeps to the limits and back, then combined poses."""
    lo, hi = system.q_min[N_ARM:], system.q_max[N_ARM:]
    n = config.steps_per_leg
    up = np.linspace(0.0, 1.0, n + 1)[1:]
    # One cycle: 0 -> max -> 0 -> min -> 0 (as fractions of the limit).
    cycle = np.concatenate([up, 1.0 - up, -up, -1.0 + up])
    rows = [np.zeros(4)]
    for i in range(4):
        for _ in range(config.n_cycles):
            for f in cycle:
                q = np.zeros(4)
                q[i] = f * (hi[i] if f >= 0 else -lo[i])
                rows.append(q)
    if config.n_combined:
        rows.extend(rng.uniform(0.8 * lo, 0.8 * hi, size=(config.n_combined, 4)))
    q_endo = np.array(rows)
    return np.column_stack([np.tile(q_arm, (len(q_endo), 1)), q_endo])


def backlash(q_cmd: np.ndarray, dead_band: float) -> np.ndarray:
    """Play model: each column's output stays put until its input moves ``dead_band/2`` past it."""
    out = np.empty_like(q_cmd)
    half = 0.5 * dead_band
    y = q_cmd[0].copy()
    for m, x in enumerate(q_cmd):
        y = np.clip(y, x - half, x + half)
        out[m] = y
    return out


def base_marker_layout(config: CalibSimConfig) -> np.ndarray:
    """(K, 3) base-plate marker positions in {O_E}, mm (a ring around the scope axis)."""
    ang = 2 * np.pi * np.arange(config.n_base_markers) / config.n_base_markers + 0.3
    r = config.base_marker_radius_mm * (1.0 + 0.15 * np.arange(config.n_base_markers))
    # Unequal radii break the ring's symmetry, so every marker can be told apart.
    return np.column_stack([r * np.cos(ang), r * np.sin(ang),
                            np.full(config.n_base_markers, config.base_marker_z_mm)])


def simulate_calib_data(system: ScopeSystem, base_from_camera: np.ndarray, q_arm: np.ndarray,
                        *, config: CalibSimConfig, seed: int,
                        true_compensation: Compensation | None = None
                        ) -> tuple[dict[str, np.ndarray], dict]:
    """Make one calibration data set.

    Parameters
    ----------
    system
        The nominal 11-DOF system (its compensation is ignored: the plant uses the truth).
    base_from_camera : (4, 4)
        True pose of the stereo camera.
    q_arm : (7,)
        Arm joints held during the experiment, rad.
    true_compensation
        The plant's terms; default ``Compensation.paper()``.

    Returns
    -------
    arrays
        ``q_cmd`` (M, 11) rad; ``base_markers_camera`` (M, K, 3), ``tip_marker_camera`` (M, 3),
        ``wrist_marker_camera`` (M, 3) mm in the camera frame; ``base_markers_endo`` (K, 3)
        the plate layout in {O_E}, mm.
    meta
        Frames, units, noise, hysteresis and the true terms (simulation only).
    """
    rng = np.random.default_rng(seed)
    truth = true_compensation if true_compensation is not None else Compensation.paper()
    plant = system.with_compensation(truth)
    q_cmd = command_schedule(system, np.asarray(q_arm, dtype=float), config, rng)
    q_eff = q_cmd.copy()
    q_eff[:, N_ARM:] = backlash(q_cmd[:, N_ARM:], np.deg2rad(config.hysteresis_deg))
    camera_from_base = frames.invert(base_from_camera)
    layout = base_marker_layout(config)
    M, K = len(q_cmd), len(layout)
    base_cam = np.empty((M, K, 3))
    tip_cam = np.empty((M, 3))
    wrist_cam = np.empty((M, 3))
    for m, q in enumerate(q_eff):
        camera_from_endo = camera_from_base @ plant.base_from_endo(q)
        base_cam[m] = frames.apply(camera_from_endo, layout)
        tip_cam[m] = frames.apply(camera_from_base, plant.base_from_tip(q)[:3, 3])
        wrist_cam[m] = frames.apply(camera_from_base, plant.wrist_point(q))
    sigma = config.noise_mm
    base_cam += rng.normal(scale=sigma, size=base_cam.shape)
    tip_cam += rng.normal(scale=sigma, size=tip_cam.shape)
    wrist_cam += rng.normal(scale=sigma, size=wrist_cam.shape)
    arrays = {"q_cmd": q_cmd, "base_markers_camera": base_cam, "tip_marker_camera": tip_cam,
              "wrist_marker_camera": wrist_cam, "base_markers_endo": layout}
    meta = {"frame": "camera", "units": "mm, rad",
            "layout_frame": "endo (base of the flexible section, before the roll)",
            "noise_mm": sigma, "hysteresis_deg": config.hysteresis_deg,
            "true_compensation": truth.to_dict(), "simulated": True,
            "base_from_camera_true": base_from_camera.tolist()}
    return arrays, meta
