"""Simulated stereo-camera measurements of the bench's marker bodies (``markers.json``).

Truth comes from :mod:`ctendo_cli.phantom.setup` (where phantom, C-arm and camera stand) and the
endoscope marker frame ``base_from_endo`` at the measuring configuration (from the kinematics).
Each marker's camera-frame position gets two isotropic Gaussian errors: a static one, drawn once
per marker for the whole capture, of RMS 3-D length ``fle_static_mm`` (the tracker's
volumetric accuracy, which averaging does not remove), and a jitter drawn per frame, of RMS
3-D length ``fle_mm`` (``sigma = rms / sqrt(3)`` per axis). ``register`` averages the
``frames`` measurements of a marker, so its effective FLE is
``sqrt(fle_static^2 + fle^2 / frames)``. An outlier is a marker displaced by a fixed distance
in a random direction in every frame (a bumped or mis-modelled marker).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ctendo_cli import frames
from ctendo_cli.frames import FrameTransform
from ctendo_cli.registration.config import MarkerSimConfig

#: Body name -> marker-id prefix.
ID_PREFIX = {"carm": "C", "phantom": "P", "endo": "E", "base": "B"}


@dataclass(frozen=True)
class Outlier:
    """Displace marker ``marker_id`` of body ``body`` by ``distance_mm``."""

    body: str
    marker_id: str
    distance_mm: float

    @classmethod
    def parse(cls, text: str) -> "Outlier":
        """``"BODY:ID:MM"``, e.g. ``"phantom:P3:5"``; ``ValueError`` otherwise."""
        parts = text.split(":")
        if len(parts) != 3:
            raise ValueError(f"{text!r}: expected BODY:ID:MM, e.g. phantom:P3:5")
        try:
            mm = float(parts[2])
        except ValueError:
            raise ValueError(f"{text!r}: MM must be a number of millimetres") from None
        if not np.isfinite(mm):
            raise ValueError(f"{text!r}: MM must be finite")
        return cls(parts[0], parts[1], mm)


def true_transforms(*, base_from_phantom: np.ndarray, phantom_from_carm: np.ndarray,
                    base_from_camera: np.ndarray, base_from_endo: np.ndarray
                    ) -> list[FrameTransform]:
    """The core transforms of frames.json, from the bench truth."""
    b_p = FrameTransform("base", "phantom", base_from_phantom)
    p_c = FrameTransform("phantom", "carm", phantom_from_carm)
    b_e = FrameTransform("base", "endo", base_from_endo)
    b_cam = FrameTransform("base", "camera", base_from_camera)
    return [b_e, b_e.inv() @ b_p, p_c, b_cam, b_p, b_p @ p_c]


def simulate_markers(*, base_from_phantom: np.ndarray, phantom_from_carm: np.ndarray,
                     base_from_camera: np.ndarray, base_from_endo: np.ndarray,
                     q_measured: np.ndarray, config: MarkerSimConfig, seed: int,
                     outliers: list[Outlier] = ()) -> dict[str, Any]:
    """A ``markers.json`` payload (schema ``ctendo.markers/1``, without the schema key).

    Parameters
    ----------
    base_from_phantom, phantom_from_carm, base_from_camera : (4, 4)
        The bench truth (:func:`ctendo_cli.phantom.setup.default_setup`).
    base_from_endo : (4, 4)
        True endoscope marker frame at ``q_measured``.
    q_measured : (11,)
        Joint angles written into the file (rad).
    config
        Layouts, FLE (static and per frame), number of frames, whether to add the robot-base
        target.
    seed
        Seed of the noise and the outlier directions.
    outliers
        Markers to displace; an unknown body or id raises ``ValueError``.

    Returns
    -------
    dict
        ``camera_frame``, ``q_measured``, ``units``, ``bodies`` and a ``truth`` section.
    """
    rng = np.random.default_rng(seed)
    camera_from_base = frames.invert(np.asarray(base_from_camera, dtype=float))
    base_from = {"carm": base_from_phantom @ phantom_from_carm, "phantom": base_from_phantom,
                 "endo": base_from_endo, "base": np.eye(4)}
    lay = config.layouts
    layouts = {"carm": lay.carm, "phantom": lay.phantom, "endo": lay.endo}
    if config.base_target:
        layouts["base"] = lay.base
    known = {(b, f"{ID_PREFIX[b]}{k + 1}") for b, pts in layouts.items() for k in range(len(pts))}
    for o in outliers:
        if (o.body, o.marker_id) not in known:
            raise ValueError(f"outlier {o.body}:{o.marker_id}: no such marker (bodies "
                             f"{sorted(layouts)}, ids like {ID_PREFIX.get(o.body, 'X')}1)")
    shift = {(o.body, o.marker_id): o.distance_mm for o in outliers}
    sigma = config.fle_mm / np.sqrt(3.0)
    sigma_static = config.fle_static_mm / np.sqrt(3.0)
    bodies: dict[str, Any] = {}
    applied = []
    for body, pts in layouts.items():
        body_mm = np.asarray(pts, dtype=float).reshape(-1, 3)
        true_cam = frames.apply(camera_from_base @ base_from[body], body_mm)
        noise = rng.normal(scale=sigma, size=(config.frames, len(body_mm), 3))
        noise += rng.normal(scale=sigma_static, size=(1, len(body_mm), 3))
        markers = []
        for k, p in enumerate(body_mm):
            mid = f"{ID_PREFIX[body]}{k + 1}"
            meas = true_cam[k] + noise[:, k, :]
            if (body, mid) in shift:
                d = rng.normal(size=3)
                d *= shift[(body, mid)] / np.linalg.norm(d)
                meas = meas + d
                applied.append({"body": body, "id": mid, "displacement_mm": d})
            markers.append({"id": mid, "body_mm": p, "measured_mm": meas})
        bodies[body] = {"frame": body, "markers": markers}
    truth = [t.to_dict() for t in true_transforms(
        base_from_phantom=base_from_phantom, phantom_from_carm=phantom_from_carm,
        base_from_camera=base_from_camera, base_from_endo=base_from_endo)]
    return {
        "units": "mm",
        "camera_frame": "camera",
        "q_measured": np.asarray(q_measured, dtype=float),
        "bodies": bodies,
        "truth": {"note": "simulation ground truth; register only uses it to report errors",
                  "transforms": truth, "fle_mm": config.fle_mm, "fle_static_mm": config.fle_static_mm,
                  "frames": config.frames,
                  "seed": seed, "outliers": applied},
    }


def simulate_default_bench(*, config: MarkerSimConfig, seed: int, outliers: list[Outlier] = (),
                           robot_urdf: str | None = None) -> tuple[dict[str, Any], np.ndarray]:
    """:func:`simulate_markers` for the default bench (``configs/setup.toml``, kinematics model).

    Returns the ``markers.json`` payload and the true ``base_from_endo`` (4, 4) at the
    measuring configuration.
    """
    from ctendo_cli.kinematics.system import load_system  # pinocchio: import where used
    from ctendo_cli.phantom.setup import default_setup

    setup = default_setup()
    base_from_endo = load_system(robot_urdf=robot_urdf).base_from_endo(setup.q_measure)
    payload = simulate_markers(
        base_from_phantom=setup.base_from_phantom, phantom_from_carm=setup.phantom_from_carm,
        base_from_camera=setup.base_from_camera, base_from_endo=base_from_endo,
        q_measured=setup.q_measure, config=config, seed=seed, outliers=list(outliers))
    return payload, base_from_endo
