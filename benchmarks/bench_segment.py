"""segment-ct on a 512 x 512 x 300 phantom: time and peak memory against reading the series.

Prints the time to only read the DICOM series (read_ct), the time of the whole segment-ct
stage (read + segment + SDF + surfaces + writing), their ratio (target <= 2x) and the peak
resident memory of each (target: segment-ct <= 15 s and <= 6 GiB on the 2-core CI machine).
Each measurement runs in a fresh subprocess so peak RSS is its own.

    .venv/bin/python benchmarks/bench_segment.py [--size 512 512 300] [--spacing 0.6]
    .venv/bin/python benchmarks/bench_segment.py --accuracy   # seeds 0-9 at 0.6 mm vs truth
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHILD = r"""
import json, resource, sys, time
t = time.perf_counter()
if sys.argv[1] == "read":
    from ctendo_cli.io.dicom import read_ct
    ct = read_ct(sys.argv[2])
    extra = {"shape": list(ct.hu.shape)}
else:
    from ctendo_cli.segmentation.stage import run_segment
    out = run_segment(sys.argv[2], sys.argv[3], landmarks_path=sys.argv[4])
    extra = {"report": json.load(open(out["segment_json"]))["timing_s"]}
dt = time.perf_counter() - t
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2  # KiB -> GiB
print(json.dumps({"time_s": dt, "peak_rss_gib": rss, **extra}))
"""


def _child(*args: str) -> dict:
    r = subprocess.run([sys.executable, "-c", CHILD, *args], capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"benchmark child failed:\n{r.stderr}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def accuracy(spacing: float) -> None:
    """Dice, landmark connectivity, SDF vs scipy EDT of the truth, route after segmentation."""
    import numpy as np
    from scipy import ndimage

    from ctendo_cli.io.dicom import read_ct
    from ctendo_cli.phantom.anatomy import check_route
    from ctendo_cli.phantom.ct_phantom import load_phantom_config, make_phantom
    from ctendo_cli.phantom.ct_phantom_io import save_phantom
    from ctendo_cli.segmentation.airway import segment_cavity

    cfg = load_phantom_config({"spacing_mm": spacing})
    for seed in range(10):
        ph = make_phantom(seed, cfg)
        with tempfile.TemporaryDirectory() as d:
            save_phantom(d, ph, seed=seed, config=cfg)
            ct = read_ct(Path(d) / "ct")
        lm = ph.anatomy.landmarks_lps
        c = segment_cavity(ct.hu, ct.ijk_to_lps, nostril_lps=lm["nostril"], landmarks_lps=lm)
        truth = ph.anatomy.labels == 1
        full = c.full_mask()
        dice = 2 * (full & truth).sum() / (full.sum() + truth.sum())
        sl = tuple(slice(int(o), int(o) + n) for o, n in zip(c.crop_offset_kji, c.mask.shape))
        tm = truth[sl]
        ref = (ndimage.distance_transform_edt(tm, sampling=spacing)
               - ndimage.distance_transform_edt(~tm, sampling=spacing))
        body = ph.anatomy.labels[sl] != 0
        err = np.abs(c.sdf_mm - ref)
        chk = check_route(c.mask, c.ijk_to_lps, spacing, lm, required_clearance_mm=2.5,
                          sdf_mm=c.sdf_mm)
        conn = c.info["landmarks_in_cavity"]
        print(f"seed {seed}: dice {dice:.4f}  ostium+target connected "
              f"{conn['ostium'] and conn['target']}  SDF within 1 voxel: body "
              f"{(err[body] <= spacing + 1e-6).mean():.4f} (max {err[body].max():.2f} mm), all "
              f"{(err <= spacing + 1e-6).mean():.4f}  route after segmentation {chk.ok} "
              f"(bottleneck {chk.bottleneck_clearance_mm:.2f} mm)", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, nargs=3, default=[512, 512, 300])
    ap.add_argument("--spacing", type=float, default=0.6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", type=Path, default=None, help="reuse/keep the phantom here")
    ap.add_argument("--accuracy", action="store_true", help="10-seed accuracy figures instead")
    a = ap.parse_args()
    if a.accuracy:
        accuracy(a.spacing)
        return
    work = a.work or Path(tempfile.mkdtemp(prefix="bench_segment_"))
    ph = work / f"phantom_{a.seed}_{'x'.join(map(str, a.size))}_{a.spacing}"
    if not (ph / "phantom.json").is_file():
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "ctendo_cli.cli.main", "--quiet", "phantom",
                        "--seed", str(a.seed), "--spacing", str(a.spacing), "--size",
                        *map(str, a.size), "--out-dir", str(ph)], check=True,
                       stdout=subprocess.DEVNULL)
        print(f"phantom {'x'.join(map(str, a.size))} at {a.spacing} mm written in "
              f"{time.perf_counter() - t:.1f} s")
    os.sync()
    _child("read", str(ph / "ct"))  # warm the page cache: both runs read from memory
    rd = _child("read", str(ph / "ct"))
    sg = _child("segment", str(ph / "ct"), str(work / "seg"), str(ph / "landmarks.mrk.json"))
    ratio = sg["time_s"] / rd["time_s"]
    print(f"volume            {'x'.join(map(str, rd['shape'][::-1]))} voxels "
          f"({rd['shape'][0]} slices)")
    print(f"read_ct only      {rd['time_s']:6.2f} s   peak RSS {rd['peak_rss_gib']:.2f} GiB")
    print(f"segment-ct        {sg['time_s']:6.2f} s   peak RSS {sg['peak_rss_gib']:.2f} GiB"
          f"   (target <= 15 s, <= 6 GiB)")
    print(f"ratio segment/read {ratio:5.2f}x  (target <= 2x)")
    print("segment-ct steps: " + ", ".join(f"{k} {v:.2f}" for k, v in sg["report"].items()))


if __name__ == "__main__":
    main()
