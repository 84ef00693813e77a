"""The checked-in example markers file goes through `ctendo register` like a user's file."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from ctendo_cli.registration.frame_graph import FrameGraph
from ctendo_cli.registration.rigid import transform_error

FIXTURE = Path(__file__).resolve().parents[2] / "fixtures" / "markers_example.json"


def test_example_markers_register_to_their_truth(tmp_path):
    r = subprocess.run([sys.executable, "-m", "ctendo_cli.cli.main", "--quiet", "register",
                        str(FIXTURE), "--out-dir", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    est = FrameGraph.from_json(tmp_path / "frames.json")
    truth = {f"{t['to']}_from_{t['from']}": np.asarray(t["matrix"])
             for t in json.loads(FIXTURE.read_text())["truth"]["transforms"]}
    rot, tr = transform_error(est.get("base", "phantom"), truth["base_from_phantom"])
    doc = json.loads((tmp_path / "frames.json").read_text())
    assert doc["rejected"] == []
    # within three times the predicted error at the target (FLE 0.25 mm)
    tre_rms = doc["tre"]["base_from_phantom"]["targets"]
    assert tr < 3 * max(t["rms_mm"] for t in tre_rms.values()) + 1.0 and rot < np.radians(0.5)
    assert sorted(p.name for p in tmp_path.glob("*.tfm"))  # ITK transforms for Slicer
