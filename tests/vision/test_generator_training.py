"""train-tip on the randomised generator: the training set and the command's round trip."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import torch
from scipy.ndimage import binary_dilation

from ctendo_cli.vision.training import generator_training_set


def test_generator_training_set_matches_the_nets_input():
    X, Y, T = generator_training_set(6, 5, n_heads=1)
    assert X.shape == (6, 128, 128) and X.dtype == np.float32 and Y.shape == X.shape
    assert 0.0 <= X.min() and X.max() <= 1.0
    scope = np.all(np.isfinite(T), axis=1)
    assert scope.any()
    darker = []
    for x, y, t in zip(X[scope], Y[scope], T[scope]):
        assert np.all((t >= -0.5) & (t <= 127.5))           # the tip is inside the input
        u, v = np.round(t).astype(int)
        assert y[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2].any()   # ... on the scope's mask
        # the scope is dark (bright-scope frames are flipped back): never brighter on its mask
        # than just beside it, and darker where the display leaves both above black (clutter
        # and the window can clip a shaft and its surroundings to black together)
        ring = binary_dilation(y > 0, iterations=2) & (y == 0)
        on, beside = np.median(x[y > 0]), np.median(x[ring])
        assert on <= beside
        darker.append(on < beside)
    assert np.mean(darker) >= 0.75
    assert not Y[~scope].any()


def test_train_tip_with_generator_frames_round_trip(tmp_path):
    out = tmp_path / "unet.pt"
    r = subprocess.run([sys.executable, "-m", "ctendo_cli.cli.main", "train-tip", "--out", str(out),
                        "--n-frames", "8", "--generator-frames", "8", "--generator-heads", "1", "--epochs", "1",
                        "--max-steps", "1", "--phantom-seeds", "", "--synthetic-seeds", "200"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    ck = torch.load(out, map_location="cpu", weights_only=False)
    assert ck["meta"]["generator_frames"] == 8 and ck["meta"]["generator_seed"] == 11
    assert ck["meta"]["generator_heads"] == 1
    from ctendo_cli.vision.learned import LearnedSegmenter

    assert LearnedSegmenter.load(out).segment(np.full((96, 96), 0.5, np.float32)).shape == (24, 24)
    r = subprocess.run([sys.executable, "-m", "ctendo_cli.cli.main", "train-tip", "--out", str(out),
                        "--generator-frames", "8", "--background-ct", str(tmp_path / "nope")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "CT not found" in r.stderr and "nope" in r.stderr
