import json

import numpy as np
import pytest

from ctendo_cli.errors import CtendoError
from ctendo_cli.io import artifacts as art


# Schemas of the tests' own, so that stages adding required keys to theirs do not matter here.
_JSON = art.Schema("ctendo.testdoc", 1, "json", ("theta_rz", "k_c"))
_OTHER = art.Schema("ctendo.otherdoc", 1, "json", ())


def _cavity_arrays():
    return {"mask": np.ones((2, 3, 4), np.uint8), "sdf_mm": np.zeros((2, 3, 4), np.float32),
            "ijk_to_lps": np.eye(4)}


def test_npz_round_trip_with_manifest(tmp_path):
    src = tmp_path / "in.txt"
    src.write_text("hello")
    m = art.Manifest.start("segment-ct", inputs=[src], config={"threshold_hu": -400}, seed=3)
    p = art.write_npz(tmp_path / "cavity.npz", art.CAVITY, _cavity_arrays(),
                      meta={"frame": "ct", "units": "mm"}, manifest=m)
    a = art.read_npz(p, art.CAVITY)
    assert a.schema == "ctendo.cavity/1"
    assert a.meta == {"frame": "ct", "units": "mm"}
    assert a.manifest["inputs"][str(src)] == art.sha256_file(src)
    assert a.manifest["config"] == {"threshold_hu": -400} and a.manifest["seed"] == 3
    assert "numpy" in a.manifest["versions"] and a.manifest["wall_time_s"] >= 0
    np.testing.assert_array_equal(a["mask"], _cavity_arrays()["mask"])
    assert a["sdf_mm"].dtype == np.float32


def test_deterministic_manifest_gives_same_bytes(tmp_path):
    def write(name):
        m = art.Manifest.start("phantom", seed=0, deterministic=True)
        return art.write_json(tmp_path / name, art.PHANTOM_REPORT, {"seed": 0}, manifest=m)

    assert write("a.json").read_bytes() == write("b.json").read_bytes()


def test_json_round_trip_converts_numpy(tmp_path):
    p = art.write_json(tmp_path / "cal.json", _JSON,
                       {"theta_rz": np.float64(0.05), "k_c": np.arange(4.0)})
    d = art.read_json(p, _JSON)
    assert d["schema"] == "ctendo.testdoc/1" and d["k_c"] == [0.0, 1.0, 2.0, 3.0]


def test_reader_rejects_wrong_schema_version_and_missing_keys(tmp_path):
    p = art.write_json(tmp_path / "cal.json", _JSON, {"theta_rz": 0.0, "k_c": [0] * 4})
    with pytest.raises(CtendoError, match="wrong kind of file"):
        art.read_json(p, _OTHER)
    doc = json.loads(p.read_text())
    doc["schema"] = "ctendo.testdoc/9"
    p.write_text(json.dumps(doc))
    with pytest.raises(CtendoError, match="not supported"):
        art.read_json(p, _JSON)
    doc["schema"] = "ctendo.testdoc/1"
    del doc["k_c"]
    p.write_text(json.dumps(doc))
    with pytest.raises(CtendoError, match="lacks keys"):
        art.read_json(p, _JSON)
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(CtendoError, match="not a readable NPZ"):
        art.read_npz(tmp_path / "bad.npz", art.CAVITY)
    with pytest.raises(CtendoError, match="file not found"):
        art.read_npz(tmp_path / "none.npz", art.CAVITY)


def test_writer_refuses_incomplete_payload(tmp_path):
    with pytest.raises(ValueError, match="missing"):
        art.write_npz(tmp_path / "c.npz", art.CAVITY, {"mask": np.ones(3)})
    assert not (tmp_path / "c.npz").exists()


def test_staged_outputs_are_all_or_nothing(tmp_path):
    with pytest.raises(RuntimeError):
        with art.StagedOutputs() as out:
            art.write_json(out.path(tmp_path / "a.json"), art.PHANTOM_REPORT, {"seed": 1})
            raise RuntimeError("stage failed half-way")
    assert list(tmp_path.iterdir()) == []
    with art.StagedOutputs() as out:
        art.write_json(out.path(tmp_path / "a.json"), art.PHANTOM_REPORT, {"seed": 1})
        art.write_npz(out.path(tmp_path / "c.npz"), art.CAVITY, _cavity_arrays())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "c.npz"]
    art.read_npz(tmp_path / "c.npz", art.CAVITY)


def test_finite_array_validates_shape_and_values(tmp_path):
    f = tmp_path / "x.json"
    np.testing.assert_array_equal(art.finite_array(f, "pts", [[1, 2, 3]], shape=(None, 3)),
                                  [[1.0, 2.0, 3.0]])
    with pytest.raises(CtendoError, match="expected shape Nx3"):
        art.finite_array(f, "pts", [[1, 2]], shape=(None, 3))
    with pytest.raises(CtendoError, match="NaN or Inf"):
        art.finite_array(f, "pts", [[1, np.nan, 3]])
    with pytest.raises(CtendoError, match="not a numeric"):
        art.finite_array(f, "pts", [["a", "b"]])


def test_npz_same_arrays_same_bytes_and_readable_mode(tmp_path):
    import os
    import time

    m = art.Manifest.start("phantom", seed=0, deterministic=True)
    a = art.write_npz(tmp_path / "a.npz", art.CAVITY, _cavity_arrays(), manifest=m)
    time.sleep(1.1)  # zip entries would carry a different timestamp
    b = art.write_npz(tmp_path / "b.npz", art.CAVITY, _cavity_arrays(), manifest=m)
    assert a.read_bytes() == b.read_bytes()
    with np.load(a) as z:  # still a plain NPZ for numpy users
        np.testing.assert_array_equal(z["mask"], _cavity_arrays()["mask"])
    assert os.stat(a).st_mode & 0o044  # group/other may read outputs (mkstemp makes 0600)
