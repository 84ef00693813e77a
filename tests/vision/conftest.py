"""Fixtures for the vision tests: a small synthetic head, its simulator, and CLI inputs."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli import frames
from ctendo_cli.io.artifacts import PATH, write_json
from ctendo_cli.phantom import xray
from ctendo_cli.phantom.setup import default_setup
from ctendo_cli.vision.synth import synthetic_head_ct


@pytest.fixture(scope="session")
def head():
    ct, ct_from_phantom = synthetic_head_ct(np.random.default_rng(5), spacing_mm=2.0)
    return ct, ct_from_phantom


@pytest.fixture(scope="session")
def sim(head):
    ct, ct_from_phantom = head
    return xray.XraySimulator(ct, default_setup(), ct_from_phantom)


def scope_frames(sim, n: int, seed: int, *, occlusion: bool = False):
    """n frames with random scope shapes: list of (XrayFrame, centerline_base)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        cl = frames.apply(sim.setup.base_from_phantom, xray.random_centerline_phantom(rng))
        tip = sim.project_base(cl[-1:])[0][0]
        occ = xray.random_occlusion(rng, sim.config, tip, sim.size_wh, 0.42) if occlusion else None
        out.append((sim.render(cl, 1.5, rng, occlusion=occ), cl))
    return out


@pytest.fixture(scope="session")
def cli_inputs(tmp_path_factory, head):
    """A DICOM CT folder and a path.json (straight-ish path on the plane) for the CLI tests."""
    from ctendo_cli.io.dicom import write_ct_series

    ct, ct_from_phantom = head
    d = tmp_path_factory.mktemp("vision_cli")
    write_ct_series(d / "ct", ct.hu, ct.ijk_to_lps)
    s = np.linspace(0.0, 60.0, 31)
    wp_plane = np.column_stack([s, 8.0 * np.sin(s / 25.0)])
    wp_lps = frames.apply(ct_from_phantom, np.column_stack([wp_plane, np.zeros(len(s))]))
    landmarks = {"nostril": wp_lps[0], "ostium": wp_lps[20], "target": wp_lps[-1]}
    write_json(d / "path.json", PATH, {"waypoints_lps": wp_lps, "waypoints_plane": wp_plane,
                                       "ct_from_plane": ct_from_phantom, "landmarks_lps": landmarks,
                                       "scope_radius_mm": 1.5})
    return d / "ct", d / "path.json"
