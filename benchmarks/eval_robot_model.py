"""One robot model throughout (issue #21): the demo's closed loop with a vendor-style URDF (the
built-in Rizon 4 with a flange 40 mm longer) on every side - markers, register, calibration data,
calibrate, run-control all given ``--robot-urdf`` - against the built-in model, and the mismatch
(the vendor registration with the built-in model) refused.

    python benchmarks/eval_robot_model.py [--demo out/demo] [--work out/eval/robot-model]

Needs the demo's outputs (``make demo``): its plan, cavity, CT and image map.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

FLANGE_EXTRA_MM = 40.0


def ctendo(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ctendo_cli.cli.main", "--quiet", *args],
                          capture_output=True, text=True)


def must(*args: str) -> None:
    r = ctendo(*args)
    if r.returncode != 0:
        sys.exit(f"ctendo {' '.join(args[:2])} failed: {r.stderr.strip()}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demo", type=Path, default=Path("out/demo"))
    ap.add_argument("--work", type=Path, default=Path("out/eval/robot-model"))
    ap.add_argument("--seed", default="0")
    a = ap.parse_args()
    demo, w = a.demo, a.work
    for f in ("plan/path.json", "segment/cavity.npz", "phantom/ct", "calib/image_map.json",
              "register/frames.json", "calib/calibration.json"):
        if not (demo / f).exists():
            sys.exit(f"{demo / f} missing: run `make demo` first")
    from ctendo_cli.kinematics.arm import load_robot_config, urdf_from_config

    cfg = load_robot_config()
    cfg = cfg.model_copy(update={"flange": cfg.flange.model_copy(
        update={"d_mm": cfg.flange.d_mm + FLANGE_EXTRA_MM})})
    w.mkdir(parents=True, exist_ok=True)
    urdf = w / "vendor.urdf"
    urdf.write_text(urdf_from_config(cfg))
    u = ("--robot-urdf", str(urdf))
    path = str(demo / "plan/path.json")
    must("simulate", "markers", "--path", path, "--seed", a.seed, *u, "--out", str(w / "register/markers.json"))
    must("register", str(w / "register/markers.json"), "--path", path, *u, "--out-dir", str(w / "register"))
    must("simulate", "calib-data", "--seed", a.seed, *u, "--out", str(w / "calib/calib-data.npz"))
    must("calibrate", str(w / "calib/calib-data.npz"), *u, "--out", str(w / "calib/calibration.json"))
    common = ("--path", path, "--cavity", str(demo / "segment/cavity.npz"), "--ct", str(demo / "phantom/ct"),
              "--image-map", str(demo / "calib/image_map.json"), "--seed", a.seed)
    runs = {"vendor URDF": (w / "register/frames.json", w / "calib/calibration.json", u),
            "built-in": (demo / "register/frames.json", demo / "calib/calibration.json", ())}
    print(f"{'model':<12} {'success':>8} {'final mm':>9} {'waypoint RMSE mm':>17} {'min clearance mm':>17}")
    for name, (frames, calib, extra) in runs.items():
        out = w / f"run-{name.split()[0]}"
        must("run-control", *common, "--frames", str(frames), "--calibration", str(calib), *extra,
             "--out-dir", str(out))
        s = json.loads((out / "run.json").read_text())
        print(f"{name:<12} {str(s['success']):>8} {s['final_error_mm']:>9.2f} {s['waypoint_rmse_mm']:>17.2f} "
              f"{s['min_clearance_mm']:>17.2f}")
    r = ctendo("run-control", "--path", path, "--cavity", str(demo / "segment/cavity.npz"), "--frames",
               str(w / "register/frames.json"), "--feedback", "kinematic", "--out-dir", str(w / "run-mismatch"))
    print(f"vendor registration, built-in model: exit {r.returncode}: {r.stderr.strip()}")
    r = ctendo("register", str(demo / "register/markers.json"), "--path", path, *u, "--out-dir",
               str(w / "register-mismatch"))
    print(f"built-in markers registered with the vendor URDF: exit {r.returncode}: {r.stderr.strip()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
