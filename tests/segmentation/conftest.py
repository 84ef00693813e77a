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


@pytest.fixture(scope="session")
def segmented(seg_phantom, tmp_path_factory):
    """The outputs folder of ``ctendo segment-ct`` on :func:`seg_phantom` (run once, read by
    several tests; none of them may write into it)."""
    from ctendo_cli.cli.main import run

    src, _ = seg_phantom
    out = tmp_path_factory.mktemp("segmented") / "seg"
    with pytest.raises(SystemExit) as e:
        run(["--quiet", "segment-ct", str(src / "ct"), "--landmarks",
             str(src / "landmarks.mrk.json"), "--out-dir", str(out)])
    assert e.value.code == 0
    return out
