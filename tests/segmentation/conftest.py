"""A small phantom written once for the segmentation tests."""

from __future__ import annotations

import pytest

from ctendo_cli.phantom.ct_phantom import load_phantom_config, make_phantom
from ctendo_cli.phantom.ct_phantom_io import save_phantom


@pytest.fixture(scope="session")
def seg_phantom(tmp_path_factory):
    """(phantom dir, Phantom) of seed 4 at 0.7 mm."""
    cfg = load_phantom_config({"spacing_mm": 0.7})
    ph = make_phantom(4, cfg)
    out = tmp_path_factory.mktemp("segphantom")
    save_phantom(out, ph, seed=4, config=cfg)
    return out, ph
