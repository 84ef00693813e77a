"""The image mapping K: normalised DLT + RANSAC on synthetic homographies with outliers."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ctendo_cli.calibration.image_map import ImageMap, dlt_homography, fit_image_map, load_image_map
from ctendo_cli.errors import CtendoError


def _homography(rng):
    """A C-arm-like pixel -> plane map: ~0.42 mm/px, small rotation, perspective terms."""
    a = rng.uniform(-0.1, 0.1)
    s = 0.42 * rng.uniform(0.9, 1.1)
    H = np.array([[s * np.cos(a), -s * np.sin(a), rng.uniform(-120, -80)],
                  [s * np.sin(a), s * np.cos(a), rng.uniform(-120, -80)],
                  [rng.uniform(-2e-5, 2e-5), rng.uniform(-2e-5, 2e-5), 1.0]])
    return H


def test_dlt_exact_on_noise_free_points():
    rng = np.random.default_rng(0)
    H = _homography(rng)
    uv = rng.uniform(0, 512, (6, 2))
    xy = ImageMap(H).to_plane(uv)
    np.testing.assert_allclose(dlt_homography(uv, xy), H / H[2, 2], rtol=1e-7, atol=1e-9)
    m = ImageMap(H)
    np.testing.assert_allclose(m.to_image(m.to_plane(uv)), uv, atol=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_ransac_rejects_outliers(seed):
    rng = np.random.default_rng(seed)
    H = _homography(rng)
    uv_true = rng.uniform(0, 512, (80, 2))
    xy = ImageMap(H).to_plane(uv_true)
    uv = uv_true + rng.normal(scale=0.3, size=uv_true.shape)
    bad = rng.choice(80, 20, replace=False)  # 25 % outliers
    uv[bad] += rng.uniform(8, 60, (20, 2)) * rng.choice([-1, 1], (20, 2))
    imap, rep = fit_image_map(uv, xy, ransac_threshold_px=1.5, seed=seed)
    assert set(rep["outlier_indices"]) == set(bad.tolist())
    assert rep["n_inliers"] == 60
    assert 0.25 < rep["reprojection_rmse_px"] < 0.6  # ~ sqrt(2) * 0.3 px noise
    assert rep["mm_per_pixel"] == pytest.approx(ImageMap(H).mm_per_pixel(uv_true.mean(0)), rel=1e-2)
    grid = rng.uniform(0, 512, (100, 2))
    assert np.abs(imap.to_plane(grid) - ImageMap(H).to_plane(grid)).max() < 0.2


def test_too_few_or_degenerate_points():
    with pytest.raises(ValueError, match=">= 4"):
        fit_image_map(np.zeros((3, 2)), np.zeros((3, 2)))
    line = np.column_stack([np.arange(10.0), 2 * np.arange(10.0)])
    with pytest.raises(ValueError, match="no 4 correspondences"):
        fit_image_map(line, line)


def _points_file(path, uv, xy):
    from ctendo_cli.io.artifacts import IMAGE_CORRESPONDENCES, write_json

    write_json(path, IMAGE_CORRESPONDENCES, {"image_px": uv, "plane_mm": xy, "frame": "plane"})
    return path


def test_cli_image_map(tmp_path, run_cli):
    rng = np.random.default_rng(7)
    H = _homography(rng)
    uv = rng.uniform(0, 512, (40, 2))
    xy = ImageMap(H).to_plane(uv)
    uv_n = uv + rng.normal(scale=0.2, size=uv.shape)
    uv_n[:4] += 30.0
    pts = _points_file(tmp_path / "image-points.json", uv_n, xy)
    out = tmp_path / "image_map.json"
    code, stdout, stderr = run_cli("calibrate", "image-map", str(pts), "--out", str(out))
    assert code == 0, stderr
    assert stdout.strip() == str(out) and "mm/px" in stderr
    doc = json.loads(out.read_text())
    assert doc["schema"] == "ctendo.image_map/1" and doc["outlier_indices"] == [0, 1, 2, 3]
    assert doc["reprojection_rmse_px"] < 0.5 and doc["plane_rmse_mm"] < 0.25
    m = load_image_map(out)
    assert np.abs(m.to_plane(uv) - xy).max() < 0.3
    # Bad inputs: NaN, mismatched lengths, too few points -> exit 1, nothing written.
    for i, (a, b) in enumerate([(np.where(np.arange(80).reshape(40, 2) == 5, np.nan, uv_n), xy),
                                (uv_n, xy[:-1]), (uv_n[:3], xy[:3])]):
        f = tmp_path / f"bad{i}.json"
        f.write_text(json.dumps({"schema": "ctendo.image_correspondences/1",
                                 "image_px": np.asarray(a).tolist(), "plane_mm": b.tolist()}
                                ).replace("NaN", "NaN"))
        o = tmp_path / f"map{i}.json"
        code, _, stderr = run_cli("calibrate", "image-map", str(f), "--out", str(o))
        assert code == 1 and str(f) in stderr and not o.exists()
    with pytest.raises(CtendoError):
        load_image_map(pts)  # a correspondences file is not an image map
