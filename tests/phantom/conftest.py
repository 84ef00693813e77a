"""Small phantoms for the phantom tests (coarse grid: fast, same code path)."""

from __future__ import annotations

import pytest

from ctendo_cli.phantom.ct_phantom import load_phantom_config, make_phantom
from ctendo_cli.phantom.ct_phantom_io import save_phantom

TEST_SPACING_MM = 0.7


@pytest.fixture(scope="session")
def small_phantom(tmp_path_factory):
    """(out_dir, Phantom, config) of seed 3 at 0.7 mm, written once per session."""
    cfg = load_phantom_config({"spacing_mm": TEST_SPACING_MM})
    ph = make_phantom(3, cfg)
    out = tmp_path_factory.mktemp("phantom3")
    save_phantom(out, ph, seed=3, config=cfg)
    return out, ph, cfg
