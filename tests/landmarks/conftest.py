"""Phantom cavities segmented once (segment-ct's function, no landmarks) for the landmark tests."""

from __future__ import annotations

import pytest

from ctendo_cli.phantom.ct_phantom import load_phantom_config, make_phantom
from ctendo_cli.segmentation.airway import segment_cavity


def _case(seed: int, **overrides):
    cfg = load_phantom_config({"spacing_mm": 0.7, **overrides})
    ph = make_phantom(seed, cfg)
    return ph, segment_cavity(ph.hu, ph.anatomy.ijk_to_lps)


@pytest.fixture(scope="session")
def open_case():
    """(Phantom, Cavity) of seed 4 at 0.7 mm."""
    return _case(4)


@pytest.fixture(scope="session")
def blocked_case():
    """(Phantom, Cavity) of seed 4 at 0.7 mm with the ostium closed."""
    return _case(4, block_ostium=True)
