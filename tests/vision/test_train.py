"""train-tip end to end on a tiny run: samples as inference cuts them, weights, calibration."""

from __future__ import annotations

import numpy as np

from ctendo_cli.phantom.xray_random import RandomXray
from ctendo_cli.vision import train as training
from ctendo_cli.vision.config import load_detect_config
from ctendo_cli.vision.net import load_onnx, load_weights


def test_samples_hold_the_tip_where_the_crop_shows_it():
    cfg = load_detect_config()
    s = training.make_samples(RandomXray(None), 12, 3, cfg)
    assert s.x.shape == (24, training.CROP_PX, training.CROP_PX) and s.x.dtype == np.uint8
    has = np.isfinite(s.tip[:, 0])
    assert has[1::2].sum() >= 8  # fine crops are cut around the tip of every frame with a scope
    for x, m, t in zip(s.x[has], s.mask[has], s.tip[has]):
        u, v = np.round(t).astype(int)
        assert 0 <= u < training.CROP_PX and 0 <= v < training.CROP_PX
        near = m[max(v - 3, 0):v + 4, max(u - 3, 0):u + 4]
        assert near.any()  # the mask reaches the tip


def test_train_tip_writes_loadable_calibrated_weights(tmp_path):
    out = tmp_path / "tiny.onnx"
    res = training.train_tip(out, n_frames=16, epochs=1, seed=5, n_heads=1, threads=1, processes=1,
                             max_steps=2, n_calibration=8)
    sess, meta = load_onnx(out)
    assert len(meta["calibration"]) == 4 and meta["n_frames"] == 16 and meta["losses"] == res.losses
    model, meta_pt = load_weights(out.with_suffix(".pt"))
    assert meta_pt["calibration"] == meta["calibration"]
    y = sess.run(None, {"frame": np.zeros((1, 1, 64, 48), np.float32)})[0]
    assert y.shape == (1, 2, 64, 48)
