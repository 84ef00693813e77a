"""The learned segmenter: the training loop learns, weights round-trip, shipped weights load."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli.errors import CtendoError
from ctendo_cli.vision import learned, training, unet, unet_train


def test_training_loop_reduces_the_loss(sim, tmp_path):
    X, Y, T = training.make_training_set([("t", sim)], 16, seed=1, no_scope_fraction=0.0,
                                         with_tips=True)
    assert X.shape == (16, 128, 128) and Y.any() and T.shape == (16, 2)
    # Tips in input pixels: the tip pixel lies on the downsampled mask.
    v, u = np.round(T[0][::-1]).astype(int)
    assert Y[0, v - 1:v + 2, u - 1:u + 2].any()
    model, rep = unet_train.train_unet(X, Y, T, epochs=4, batch=8, seed=0, threads=1, crop_px=32,
                                       channels=(4, 8, 8, 8))
    assert len(rep.losses) == 4 and rep.losses[-1] < rep.losses[0]
    p = unet_train.save_weights(model, tmp_path / "w.pt", input_px=128)
    seg = learned.LearnedSegmenter.load(p)
    import cv2

    frame = cv2.resize(np.asarray(X[0]), (512, 512), interpolation=cv2.INTER_LINEAR)
    prob = seg.probabilities(frame)  # a fixed 4x downsampling: 512 -> 128
    assert prob.shape == (128, 128) and 0.0 <= prob.min() and prob.max() <= 1.0
    assert seg.probabilities(frame[:128, :128]).shape == (32, 32)


def test_shipped_weights_are_small_and_load():
    assert unet.DEFAULT_WEIGHTS.is_file()
    assert unet.DEFAULT_WEIGHTS.stat().st_size <= 5 * 1024 * 1024
    seg = learned.LearnedSegmenter.load()
    assert seg.input_px == 128
    assert seg.model.out_channels in (1, 2)  # scope mask (+ tip heat map)


def test_bad_weights_file(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    with pytest.raises(CtendoError, match="cannot load"):
        learned.LearnedSegmenter.load(bad)


def test_folded_batch_norm_gives_the_same_outputs():
    import torch

    torch.manual_seed(0)
    model = unet.build_unet((4, 8, 8), out_channels=1)
    model.train()
    with torch.no_grad():  # move the running statistics off their defaults
        for _ in range(3):
            model(torch.rand(4, 1, 32, 32) * 3.0 + 1.0)
    model.eval()
    x = torch.rand(2, 1, 32, 32)
    with torch.inference_mode():
        want = model(x)
        got = unet.fold_batchnorm(model)(x)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())
    assert torch.allclose(got, want, atol=1e-4)
