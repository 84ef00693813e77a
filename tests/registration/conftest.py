"""Fixtures for the registration tests: the default bench, noise-free and noisy markers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from ctendo_cli.io.artifacts import to_jsonable
from ctendo_cli.phantom.marker_sim import simulate_default_bench
from ctendo_cli.phantom.setup import Setup, default_setup
from ctendo_cli.registration.config import MarkerSimConfig, RegisterConfig
from ctendo_cli.registration.markers import MarkerSet, parse_markers


@dataclass(frozen=True)
class Bench:
    setup: Setup
    base_from_endo: np.ndarray
    doc: dict  # noise-free markers.json document (JSON-ready)
    markers: MarkerSet  # parsed, noise-free


def markers_doc(*, fle_mm: float, seed: int = 0, frames: int = 1, outliers=(),
                fle_static_mm: float = 0.0) -> dict:
    payload, _ = simulate_default_bench(
        config=MarkerSimConfig(fle_mm=fle_mm, fle_static_mm=fle_static_mm, frames=frames),
        seed=seed, outliers=list(outliers))
    return {"schema": "ctendo.markers/1", **to_jsonable(payload)}


@pytest.fixture(scope="session")
def bench() -> Bench:
    payload, base_from_endo = simulate_default_bench(
        config=MarkerSimConfig(fle_mm=0.0, fle_static_mm=0.0, frames=1), seed=0)
    doc = {"schema": "ctendo.markers/1", **to_jsonable(payload)}
    return Bench(default_setup(), base_from_endo, doc, parse_markers(doc, "markers.json"))


@pytest.fixture()
def config() -> RegisterConfig:
    return RegisterConfig()
