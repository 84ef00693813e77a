"""Identification of theta_rz and K_c from simulated Kinematics Verification data."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli.calibration.kinematic import identify_compensation, noise_floor, validate_calib_data
from ctendo_cli.errors import CtendoError
from ctendo_cli.kinematics.system import Compensation


def test_recovery_over_20_seeds(system, cal_config, make_data):
    """Acceptance: 0.1 mm noise -> theta_rz within 0.002 rad, each K_c term within 0.01."""
    truth = Compensation.paper()
    errs = []
    for seed in range(20):
        arrays, meta = make_data(seed)
        data = validate_calib_data("sim", arrays, meta)
        res = identify_compensation(data, system.geometry, config=cal_config)
        errs.append(np.r_[res.compensation.theta_rz - truth.theta_rz, res.compensation.k_c - truth.k_c])
        floor = noise_floor(data, system.geometry, truth)
        # After calibration the tip RMSE sits at the floor the true terms reach (noise + hysteresis).
        assert res.rmse_tip_after_mm <= floor["rmse_tip_mm"] + 0.01
        assert res.rmse_wrist_after_mm <= floor["rmse_wrist_mm"] + 0.01
        assert res.rmse_tip_before_mm > 10 * res.rmse_tip_after_mm
        assert res.condition_number < 100
        assert np.all(res.std_error > 0) and np.all(res.std_error < 0.01)
    errs = np.abs(np.array(errs))
    assert errs[:, 0].max() < 0.002
    assert errs[:, 1:].max() < 0.01


def test_noise_free_data_recovers_exactly(system, cal_config, make_data):
    arrays, meta = make_data(3, noise_mm=0.0, hysteresis_deg=0.0, n_cycles=1, n_combined=10)
    meta["noise_mm"] = 0.01
    res = identify_compensation(validate_calib_data("sim", arrays, meta), system.geometry,
                                config=cal_config)
    truth = Compensation.paper()
    assert abs(res.compensation.theta_rz - truth.theta_rz) < 1e-7
    np.testing.assert_allclose(res.compensation.k_c, truth.k_c, atol=1e-7)
    assert res.rmse_tip_after_mm < 1e-6


def test_robust_to_gross_outliers(system, cal_config, make_data):
    arrays, meta = make_data(5)
    rng = np.random.default_rng(0)
    bad = rng.choice(len(arrays["q_cmd"]), 30, replace=False)
    arrays["tip_marker_camera"][bad] += rng.normal(scale=5.0, size=(30, 3))  # swapped markers
    res = identify_compensation(validate_calib_data("sim", arrays, meta), system.geometry,
                                config=cal_config)
    truth = Compensation.paper()
    assert abs(res.compensation.theta_rz - truth.theta_rz) < 0.002
    np.testing.assert_allclose(res.compensation.k_c, truth.k_c, atol=0.015)
    assert res.n_outliers >= 30


def test_unidentifiable_inputs_raise(system, cal_config, make_data):
    arrays, meta = make_data(1)
    few = {k: (v[:5] if k != "base_markers_endo" else v) for k, v in arrays.items()}
    with pytest.raises(CtendoError, match="too few poses"):
        identify_compensation(validate_calib_data("f.npz", few, meta), system.geometry,
                              config=cal_config)
    still = {k: v.copy() for k, v in arrays.items()}
    still["q_cmd"][:, 10] = 0.0
    with pytest.raises(CtendoError, match=r"joint\(s\) \[4\] never move"):
        identify_compensation(validate_calib_data("f.npz", still, meta), system.geometry,
                              config=cal_config)


def test_validation_names_the_field(make_data):
    arrays, meta = make_data(2, n_cycles=1, n_combined=0)
    a = {k: v.copy() for k, v in arrays.items()}
    a["tip_marker_camera"][3, 1] = np.nan
    with pytest.raises(CtendoError, match="tip_marker_camera: contains NaN"):
        validate_calib_data("f.npz", a, meta)
    a = dict(arrays, q_cmd=arrays["q_cmd"][:, :10])
    with pytest.raises(CtendoError, match="q_cmd: expected shape Nx11"):
        validate_calib_data("f.npz", a, meta)
    a = dict(arrays, base_markers_endo=arrays["base_markers_endo"][:2])
    with pytest.raises(CtendoError, match=">= 3 base markers"):
        validate_calib_data("f.npz", a, meta)
