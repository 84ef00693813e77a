"""Fixtures for the kinematics tests: the default system, with and without compensation."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli.kinematics.system import Compensation, ScopeSystem, load_system


@pytest.fixture(scope="session")
def system() -> ScopeSystem:
    return load_system()


@pytest.fixture(scope="session")
def system_comp(system: ScopeSystem) -> ScopeSystem:
    return system.with_compensation(Compensation(0.21, np.array([0.3, -0.2, 0.5, 0.1])))


def _random_q(system: ScopeSystem, rng: np.random.Generator, shrink: float = 1.0) -> np.ndarray:
    mid = 0.5 * (system.q_min + system.q_max)
    half = 0.5 * (system.q_max - system.q_min) * shrink
    return rng.uniform(mid - half, mid + half)


@pytest.fixture(scope="session")
def random_q():
    """``random_q(system, rng, shrink=1.0)``: uniform joints within (shrunk) limits."""
    return _random_q
