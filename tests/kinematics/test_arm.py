"""The generated Rizon 4 URDF against an independent product of the modified D-H matrices."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.kinematics.arm import load_arm, load_robot_config, urdf_from_config


def _dh_product(rows, flange, q):
    """Textbook modified D-H: RotX(alpha) TransX(a) RotZ(theta + offset) TransZ(d), written out."""
    T = np.eye(4)
    for (a, alpha_deg, d, off_deg), qi in zip(rows, q):
        al, th = np.deg2rad(alpha_deg), qi + np.deg2rad(off_deg)
        ca, sa, ct, st = np.cos(al), np.sin(al), np.cos(th), np.sin(th)
        T = T @ np.array([[ct, -st, 0, a],
                          [st * ca, ct * ca, -sa, -sa * d],
                          [st * sa, ct * sa, ca, ca * d],
                          [0, 0, 0, 1.0]])
    return T @ frames.rot_z(np.deg2rad(flange[0])) @ frames.trans(0, 0, flange[1])


# The brief's table, typed in again here so the test does not read the config it checks.
ROWS = [(0, 0, 365, 0), (0, 90, 65, 0), (0, -90, 395, 0), (20, -90, 55, 180),
        (20, -90, 385, 180), (0, 90, 100, 90), (110, 90, 55, 0)]


def test_generated_urdf_matches_dh_product():
    arm = load_arm()
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.uniform(arm.q_min, arm.q_max)
        np.testing.assert_allclose(arm.base_from_flange(q), _dh_product(ROWS, (180, 81), q),
                                   atol=1e-6)


def test_limits_from_config():
    arm = load_arm()
    np.testing.assert_allclose(arm.q_min, [-2.7925, -2.2689, -2.9671, -1.8675, -2.9671, -1.3963,
                                           -2.9671])
    np.testing.assert_allclose(arm.q_max, [2.7925, 2.2689, 2.9671, 2.6878, 2.9671, 4.5379,
                                           2.9671])
    np.testing.assert_allclose(arm.qd_max, [2.0944, 2.0944, 2.4435, 2.4435, 4.8869, 4.8869,
                                            4.8869])


def test_other_urdf_is_loaded(tmp_path):
    cfg = load_robot_config()
    cfg.joints[1].d_mm = 80.0  # a different robot: joint 2 offset moved
    p = tmp_path / "other.urdf"
    p.write_text(urdf_from_config(cfg))
    arm = load_arm(p)
    q = np.full(7, 0.3)
    rows = list(ROWS)
    rows[1] = (0, 90, 80, 0)
    np.testing.assert_allclose(arm.base_from_flange(q), _dh_product(rows, (180, 81), q), atol=1e-6)


def test_bad_urdf_errors(tmp_path):
    p = tmp_path / "bad.urdf"
    p.write_text("<robot name='x'><link name='a'/></robot>")
    with pytest.raises(CtendoError, match="7 revolute joints"):
        load_arm(p)
    p.write_text("not xml at all")
    with pytest.raises(CtendoError, match=str(p)):
        load_arm(p)
    with pytest.raises(CtendoError, match="not found"):
        load_arm(tmp_path / "missing.urdf")
