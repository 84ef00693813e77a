"""Fixtures for the calibration tests: the nominal system and simulated calibration data."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli.calibration.config import CalibrateConfig, load_calibrate_config
from ctendo_cli.kinematics.system import ScopeSystem, load_system
from ctendo_cli.phantom.calib_sim import simulate_calib_data
from ctendo_cli.phantom.setup import default_setup


@pytest.fixture(scope="session")
def system() -> ScopeSystem:
    return load_system()


@pytest.fixture(scope="session")
def cal_config() -> CalibrateConfig:
    return load_calibrate_config()


@pytest.fixture(scope="session")
def make_data(system, cal_config):
    """``make_data(seed, **sim_overrides) -> (arrays, meta)`` with the default bench."""
    setup = default_setup()

    def make(seed: int = 0, **overrides):
        sim = cal_config.simulate.model_copy(update=overrides)
        return simulate_calib_data(system, setup.base_from_camera, setup.q_measure[:7],
                                   config=sim, seed=seed)

    return make


@pytest.fixture
def run_cli(capsys):
    """Run ``ctendo ARGS`` in-process; returns (exit code, stdout, stderr)."""
    from ctendo_cli.cli.main import run

    def _run(*args: str):
        try:
            run(list(args))
            code = 0
        except SystemExit as exc:
            code = exc.code
        out = capsys.readouterr()
        return code, out.out, out.err

    return _run


def write_calib(path, arrays, meta):
    from ctendo_cli.io.artifacts import CALIB_DATA, write_npz

    write_npz(path, CALIB_DATA, {k: np.asarray(v) for k, v in arrays.items()}, meta=meta)
    return path


@pytest.fixture(scope="session")
def write_calib_file():
    return write_calib
