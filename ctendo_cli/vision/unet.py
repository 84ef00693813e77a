"""The tiny U-Net of the ``learned`` method (torch, CPU): the architecture, loading saved
weights and folding batch norms for inference.

The segmenter (:class:`~ctendo_cli.vision.learned.LearnedSegmenter`) runs it on the normalised
frame downsampled to ``input_px`` (128 x 128 for 512 x 512 frames: the 3 mm scope is ~2 px wide
there, enough to segment it, and the sub-pixel tip comes from the full-resolution refinement of
:func:`ctendo_cli.vision.refine.refine_tip`). Four levels, 8-32 channels, ~40 k parameters
(~0.2 MB of weights), ~10 ms per frame on one core. The tip refiner
(:mod:`ctendo_cli.vision.tip_refiner`) is a smaller net of the same build. Training:
:mod:`ctendo_cli.vision.unet_train`.
"""

from __future__ import annotations

from pathlib import Path

from ctendo_cli.errors import CtendoError

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "tip_unet.pt"
UNET_FORMAT = "ctendo.tip_unet/1"


def build_unet(channels: tuple[int, ...] = (8, 16, 32, 32), out_channels: int = 2):
    """A small U-Net: 1 input channel (the frame); outputs per pixel the scope logit and (with
    ``out_channels=2``) a tip heat-map logit."""
    import torch
    from torch import nn

    def block(cin: int, cout: int) -> nn.Sequential:
        return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout),
                             nn.ReLU(inplace=True),
                             nn.Conv2d(cout, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout),
                             nn.ReLU(inplace=True))

    class TinyUNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            c = list(channels)
            self.channels = tuple(c)
            self.out_channels = int(out_channels)
            self.down = nn.ModuleList([block(1, c[0])] + [block(c[i - 1], c[i])
                                                          for i in range(1, len(c))])
            self.up = nn.ModuleList([block(c[i] + c[i - 1], c[i - 1])
                                     for i in range(len(c) - 1, 0, -1)])
            self.head = nn.Conv2d(c[0], out_channels, 1)

        def forward(self, x):
            skips = []
            for i, blk in enumerate(self.down):
                x = blk(x if i == 0 else nn.functional.max_pool2d(x, 2))
                skips.append(x)
            for j, blk in enumerate(self.up):
                skip = skips[-2 - j]
                x = nn.functional.interpolate(x, size=skip.shape[-2:], mode="nearest")
                x = blk(torch.cat([x, skip], dim=1))
            return self.head(x)

    return TinyUNet()


def load_checkpoint(path: str | Path, fmt: str, *, what: str, train_hint: str,
                    key: str | tuple[str, ...] | None = None, fold: bool = True):
    """``(checkpoint dict, model in eval mode)`` from a :func:`save_weights` file of format
    ``fmt``; with ``key``, the net stored under that key of a file holding several (its
    ``channels``, ``out_channels`` and ``state_dict``), with a tuple of keys a tuple of those
    nets (the file read once). :class:`CtendoError` naming ``what`` for a missing or
    unreadable file. ``fold=False``: the model as trained (batch norms kept, to train on)."""
    import torch

    p = Path(path)
    if not p.is_file():
        raise CtendoError(f"{what} weights not found (train them with `{train_hint}`)", p)

    def model_of(net):
        return model_from_state(net, fold=fold)

    try:
        ck = torch.load(p, map_location="cpu", weights_only=True)
        if ck.get("format") != fmt:
            raise ValueError(f"not a {fmt} file")
        if isinstance(key, tuple):
            return ck, tuple(model_of(ck[k]) for k in key)
        return ck, model_of(ck if key is None else ck[key])
    except Exception as exc:  # torch raises many kinds for a bad file
        raise CtendoError(f"cannot load {what} weights ({exc})", p) from None


def model_from_state(net: dict, *, fold: bool = True):
    """The net (eval mode) of a stored ``{"channels", "out_channels", "state_dict"}``; ``fold``:
    batch norms folded into the convolutions (:func:`fold_batchnorm`)."""
    model = build_unet(tuple(net["channels"]), out_channels=int(net.get("out_channels", 1)))
    model.load_state_dict(net["state_dict"])
    return fold_batchnorm(model.eval()) if fold else model.eval()


def fold_batchnorm(model):
    """Fold each block's batch norms into the convolutions before them, in place (eval mode:
    the same outputs to float rounding, a third fewer layers to run on the CPU)."""
    from torch import nn
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    for blocks in (model.down, model.up):
        for j, blk in enumerate(blocks):
            layers, out = list(blk), []
            for layer in layers:
                if isinstance(layer, nn.BatchNorm2d) and out and isinstance(out[-1], nn.Conv2d):
                    out[-1] = fuse_conv_bn_eval(out[-1], layer)
                else:
                    out.append(layer)
            blocks[j] = nn.Sequential(*out)
    return model
