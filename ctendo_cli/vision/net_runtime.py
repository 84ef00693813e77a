"""Running the tiny U-Nets of :mod:`ctendo_cli.vision.unet` on the CPU, in torch or in ONNX
Runtime (issue #20, item 2: "ONNX Runtime for inference is welcome if it is faster").

ONNX Runtime runs the same graph faster on one core: the whole heat-map detector took 0.55-0.75
of its time on torch in ``benchmarks/bench_detect.py``, which prints both. A weights
file carries the ONNX graph of each of its nets beside the torch state (:func:`onnx_graph`,
written by the training and calibration commands), so inference needs ``onnxruntime`` only,
not the exporter. Both engines take and give numpy: input (N, 1, H, W) float32, any N, H, W the
net's pooling allows, output logits (N, C, H, W) float32; they agree to ~1e-5.
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np

from ctendo_cli.errors import CtendoError

Engine = Literal["auto", "onnxruntime", "torch"]  # auto: ONNX Runtime where the weights carry graphs
ENGINES = get_args(Engine)
ONNX_OPSET = 17
EXPORT_TOLERANCE = 1e-3     # max |logit| difference to torch on the export check (seen: ~1e-5)
_CHECK_SHAPE = (2, 1, 45, 67)  # odd sizes and a batch: the graph must not have fixed them


def onnx_graph(module) -> bytes:
    """The ONNX graph (serialised ``ModelProto``) of the torch net ``module`` (eval mode), with
    batch, height and width left free; checked against torch on an odd-sized batch.

    Raises
    ------
    CtendoError
        The exporter is missing or its graph disagrees with torch.
    """
    import io
    import warnings

    import torch

    buf = io.BytesIO()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
            torch.onnx.export(module, torch.zeros(1, 1, 64, 64), buf, input_names=["x"], output_names=["y"],
                              dynamic_axes={"x": {0: "n", 2: "h", 3: "w"}, "y": {0: "n", 2: "h", 3: "w"}},
                              dynamo=False, opset_version=ONNX_OPSET)
    except Exception as exc:  # the exporter raises many kinds (missing onnx, unsupported op)
        raise CtendoError(f"cannot export the net to ONNX ({exc})") from None
    graph = buf.getvalue()
    x = np.random.default_rng(0).random(_CHECK_SHAPE, dtype=np.float32)
    with torch.inference_mode():
        ref = module(torch.from_numpy(x)).numpy()
    got = OrtNet(graph)(x)
    if got.shape != ref.shape or not np.abs(got - ref).max() <= EXPORT_TOLERANCE:
        raise CtendoError("the ONNX graph of the net disagrees with torch")
    return graph


class TorchNet:
    """A torch net (eval mode) as a numpy function."""

    engine = "torch"

    def __init__(self, module) -> None:
        self.module = module

    def __call__(self, x: np.ndarray) -> np.ndarray:
        import torch

        with torch.inference_mode():
            return self.module(torch.from_numpy(np.ascontiguousarray(x, np.float32))).numpy()


class OrtNet:
    """An ONNX graph in an ONNX Runtime session on one thread (the time budget is per core,
    and sweeps run one process per core)."""

    engine = "onnxruntime"

    def __init__(self, graph: bytes) -> None:
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3  # errors only: its warnings are no user's business
        self.session = ort.InferenceSession(graph, opts, providers=["CPUExecutionProvider"])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.session.run(None, {"x": np.ascontiguousarray(x, np.float32)})[0]


def runtime_net(module, graph: bytes | None, engine: Engine = "auto"):
    """``module`` (a torch net) as a numpy function on ``engine``: ``onnxruntime`` (its ONNX
    ``graph`` required), ``torch``, or ``auto`` (ONNX Runtime where there is a graph and the
    package imports, else torch)."""
    if engine not in ENGINES:
        raise CtendoError(f"unknown net engine {engine!r}; known: {', '.join(ENGINES)}")
    if engine == "torch" or (engine == "auto" and graph is None):
        return TorchNet(module)
    if graph is None:
        raise CtendoError("these weights carry no ONNX graph (rerun calibrate-tip-heatmap on them, "
                          "or use the torch engine)")
    try:
        return OrtNet(graph)
    except ImportError:
        if engine == "auto":
            return TorchNet(module)
        raise CtendoError("the onnxruntime engine needs the onnxruntime package") from None
