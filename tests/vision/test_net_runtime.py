"""The nets' runtimes: an ONNX graph runs as the torch net does, on any batch and frame size,
and the engine is chosen as ``heatmap_engine`` says."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli.errors import CtendoError
from ctendo_cli.vision.net_runtime import OrtNet, TorchNet, onnx_graph, runtime_net
from ctendo_cli.vision.unet import build_unet, fold_batchnorm


@pytest.fixture(scope="module")
def net():
    import torch

    torch.manual_seed(0)
    m = build_unet((4, 8, 8), out_channels=2)
    for p in m.parameters():  # not the initial weights only: non-trivial batch norms too
        torch.nn.init.normal_(p, 0.0, 0.3)
    for mod in m.modules():
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.normal_(0.0, 0.2)
            mod.running_var.uniform_(0.5, 2.0)
    return fold_batchnorm(m.eval())


def test_onnx_graph_runs_as_torch_on_any_size(net):
    graph = onnx_graph(net)
    ort_net, torch_net = OrtNet(graph), TorchNet(net)
    rng = np.random.default_rng(1)
    for shape in [(1, 1, 64, 64), (3, 1, 37, 52), (2, 1, 333, 95)]:
        x = rng.random(shape, dtype=np.float32)
        a, b = ort_net(x), torch_net(x)
        assert a.shape == b.shape == (shape[0], 2, *shape[2:])
        np.testing.assert_allclose(a, b, atol=1e-4)


def test_engine_choice(net):
    graph = onnx_graph(net)
    assert runtime_net(net, graph, "auto").engine == "onnxruntime"
    assert runtime_net(net, None, "auto").engine == "torch"
    assert runtime_net(net, graph, "torch").engine == "torch"
    with pytest.raises(CtendoError, match="no ONNX graph"):
        runtime_net(net, None, "onnxruntime")
    with pytest.raises(CtendoError, match="unknown net engine"):
        runtime_net(net, graph, "gpu")


def test_shipped_heatmap_weights_run_on_onnxruntime_as_on_torch():
    from ctendo_cli.evaluation.xray_families import render_family
    from ctendo_cli.vision.heatmap import HeatmapLocator
    from ctendo_cli.vision.preprocess import normalise_image

    fast, ref = HeatmapLocator.load(), HeatmapLocator.load(engine="torch")
    assert fast.coarse.engine == fast.fine.engine == "onnxruntime"
    assert ref.coarse.engine == "torch"
    for f in render_family("rings", 3, seed=4):
        img = normalise_image(f.image)
        a, b = fast.locate(img, 7.0), ref.locate(img, 7.0)
        assert np.linalg.norm(a.tip_uv - b.tip_uv) < 1e-2 and abs(a.confidence - b.confidence) < 1e-3
