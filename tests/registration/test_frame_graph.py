"""FrameGraph: composition by name, inverses, JSON round trip, refusals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.frames import FrameTransform
from ctendo_cli.io.artifacts import FRAMES, write_json
from ctendo_cli.registration.frame_graph import FrameGraph
from ctendo_cli.registration.rigid import transform_error


def _graph(seed: int):
    rng = np.random.default_rng(seed)
    A, B, C, D = (frames.random_rigid(rng, max_translation_mm=500.0) for _ in range(4))
    g = FrameGraph([FrameTransform("base", "endo", A), FrameTransform("endo", "phantom", B),
                    FrameTransform("phantom", "carm", C), FrameTransform("camera", "endo", D)])
    return g, A, B, C, D


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_compose_by_name_and_inverse(seed):
    g, A, B, C, D = _graph(seed)
    assert transform_error(g.get("base", "carm"), A @ B @ C)[1] < 1e-9
    assert transform_error(g.get("carm", "base"), frames.invert(A @ B @ C))[1] < 1e-9
    assert transform_error(g.get("base", "camera"), A @ frames.invert(D))[1] < 1e-9
    for a, b in (("base", "carm"), ("camera", "phantom")):
        rot, tr = transform_error(g.get(a, b) @ g.get(b, a), np.eye(4))
        assert rot < 1e-12 and tr < 1e-9
    assert np.array_equal(g.get("carm", "carm"), np.eye(4))


def test_json_round_trip(tmp_path):
    g, A, B, C, _ = _graph(7)
    p = write_json(tmp_path / "frames.json", FRAMES, g.to_json_payload())
    g2 = FrameGraph.from_json(p)
    assert np.array_equal(g2.get("base", "carm"), g.get("base", "carm"))
    assert g2.frames == ["base", "camera", "carm", "endo", "phantom"]


def test_refusals(tmp_path):
    g, A, *_ = _graph(1)
    with pytest.raises(ValueError, match="already holds"):
        g.add(FrameTransform("endo", "base", frames.invert(A)))
    with pytest.raises(ValueError, match="rigid"):
        g.add(FrameTransform("ct", "base", np.diag([2.0, 1, 1, 1])))
    g.add(FrameTransform("image", "pixels", np.eye(4)))
    with pytest.raises(CtendoError, match="not connected"):
        g.get("base", "image")
    with pytest.raises(CtendoError, match="no frame 'nowhere'"):
        g.get("base", "nowhere")
    bad = tmp_path / "bad.json"
    write_json(bad, FRAMES, {"transforms": [{"from": "a", "to": "b", "matrix": [[1, 0], [0, 1]]}]})
    with pytest.raises(CtendoError, match="4x4"):
        FrameGraph.from_json(bad)
