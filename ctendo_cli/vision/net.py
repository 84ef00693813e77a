"""The learned detector's network: a small encoder-decoder (U-Net) with two outputs per pixel,
the scope's mask logit and the tip's heat-map logit, plus its weights file.

Fully convolutional, so the same weights serve the coarse pass over the whole frame and the fine
pass over a crop around the coarse tip (:mod:`ctendo_cli.vision.learned`); both see the frame
rescaled so the scope is a set number of pixels wide, and training draws that width over a
range around both. Inputs are (N, 1, H, W) float32 in [0, 1] with H, W multiples of
:data:`STRIDE`.
"""

from __future__ import annotations

from pathlib import Path

from ctendo_cli.errors import CtendoError

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "tipnet.onnx"
WEIGHTS_FORMAT = "ctendo.tipnet/1"
META_KEY = "ctendo"  # the ONNX model's metadata entry holding the training meta (JSON)
CHANNELS = (12, 16, 32, 48)
STRIDE = 2 ** (len(CHANNELS) - 1)


def build_tipnet(channels: tuple[int, ...] = CHANNELS):
    """The U-Net: per level two 3x3 conv + BN + ReLU (one at full resolution, where a conv costs
    most), max-pool down, bilinear up with skip concatenation, a 1x1 head of 2 channels."""
    import torch
    from torch import nn

    def conv(cin: int, cout: int) -> list:
        return [nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]

    class TipNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            c = list(channels)
            self.channels = tuple(c)
            self.down = nn.ModuleList([nn.Sequential(*conv(1, c[0]))] + [
                nn.Sequential(*conv(c[i - 1], c[i]), *conv(c[i], c[i])) for i in range(1, len(c))])
            self.up = nn.ModuleList([nn.Sequential(*conv(c[i] + c[i - 1], c[i - 1]))
                                     for i in range(len(c) - 1, 0, -1)])
            self.head = nn.Conv2d(c[0], 2, 1)

        def forward(self, x):
            skips = []
            for i, blk in enumerate(self.down):
                x = blk(x if i == 0 else nn.functional.max_pool2d(x, 2))
                skips.append(x)
            for j, blk in enumerate(self.up):
                skip = skips[-2 - j]
                x = nn.functional.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False)
                x = blk(torch.cat([x, skip], dim=1))
            return self.head(x)

    return TipNet()


def save_weights(model, path: str | Path, *, meta: dict) -> None:
    """Write ``{format, channels, state_dict, meta}`` (torch) to ``path``."""
    import torch

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"format": WEIGHTS_FORMAT, "channels": list(model.channels),
                "state_dict": model.state_dict(), "meta": meta}, p)


def export_onnx(model, path: str | Path, *, meta: dict) -> None:
    """Write the inference graph (dynamic H, W) to ``path`` with ``meta`` as JSON metadata."""
    import json

    import onnx
    import torch

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    x = torch.zeros(1, 1, 64, 64)
    model.eval()
    import io
    import warnings

    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(model, x, buf, input_names=["frame"], output_names=["logits"],
                          dynamic_axes={"frame": {2: "h", 3: "w"}, "logits": {2: "h", 3: "w"}},
                          dynamo=False)
    m = onnx.load_from_string(buf.getvalue())
    entry = m.metadata_props.add()
    entry.key, entry.value = META_KEY, json.dumps({"format": WEIGHTS_FORMAT, **meta})
    onnx.save(m, str(p))


def load_onnx(path: str | Path | None = None):
    """``(onnxruntime session on one thread, meta)`` of an ONNX weights file (default: shipped)."""
    import json

    import onnxruntime as ort

    p = Path(path) if path else DEFAULT_WEIGHTS
    if not p.is_file():
        raise CtendoError("tip detector weights not found (train them with `ctendo train-tip`)", p)
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.log_severity_level = 3
    try:
        sess = ort.InferenceSession(str(p), so, providers=["CPUExecutionProvider"])
        meta = json.loads(sess.get_modelmeta().custom_metadata_map.get(META_KEY, "{}"))
    except Exception as exc:
        raise CtendoError(f"not a readable ONNX weights file ({exc.__class__.__name__})", p) from None
    if meta.get("format") != WEIGHTS_FORMAT:
        raise CtendoError(f"not a {WEIGHTS_FORMAT} weights file", p)
    return sess, meta


def load_weights(path: str | Path):
    """``(torch model in eval mode, meta)`` from a ``.pt`` checkpoint (fine-tuning)."""
    import torch

    p = Path(path)
    if not p.is_file():
        raise CtendoError("tip detector weights not found (train them with `ctendo train-tip`)", p)
    try:
        ck = torch.load(p, map_location="cpu", weights_only=False)
    except Exception as exc:
        raise CtendoError(f"not a readable weights file ({exc.__class__.__name__})", p) from None
    if not isinstance(ck, dict) or ck.get("format") != WEIGHTS_FORMAT:
        raise CtendoError(f"not a {WEIGHTS_FORMAT} weights file", p)
    model = build_tipnet(tuple(ck["channels"]))
    try:
        model.load_state_dict(ck["state_dict"])
    except RuntimeError as exc:
        raise CtendoError(f"weights do not fit the network ({str(exc).splitlines()[0]})", p) from None
    model.eval()
    return model, dict(ck.get("meta", {}))
