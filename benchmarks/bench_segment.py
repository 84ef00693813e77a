"""segment-ct on a 512 x 512 x 300 phantom: time and peak memory against reading the series.

Two like-with-like comparisons, each repeated ``--repeat`` times (min and median printed;
the machine is shared, so the min is the cleaner figure and the median the typical one):

* **in-process** (the figure of the issue): one Python process imports everything first
  (numpy, scipy, pydicom, skimage, open3d), then alternates ``read_ct(series)`` and the
  whole ``run_segment`` stage (read + segment + SDF + surfaces + writing the four outputs).
  Ratio = stage / read (target <= 2x); also the stage without its own reading
  (``total_s - read_s`` of segment.json) against the reading.
* **fresh process**: each run is a new interpreter, so library imports are in both times
  (pydicom only for reading; scipy, skimage, open3d as well for segment-ct), and the peak
  resident memory is that run's own (target: segment-ct <= 15 s and <= 6 GiB on the
  2-core CI machine).

    .venv/bin/python benchmarks/bench_segment.py [--size 512 512 300] [--spacing 0.6] [--repeat 5]
    .venv/bin/python benchmarks/bench_segment.py --accuracy   # seeds 0-9 at 0.6 mm vs truth
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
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

IN_PROCESS = r"""
import json, sys, time
import numpy, scipy.ndimage, pydicom, skimage.measure
from ctendo_cli.io import ply
from ctendo_cli.io.dicom import read_ct
from ctendo_cli.segmentation.stage import run_segment
ply._o3d()  # open3d imported up front, like every other library
ct_dir, out_dir, landmarks, n = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
read_ct(ct_dir)  # warm-up (page cache, first-call costs), not timed
rows = []
for _ in range(n):
    t = time.perf_counter()
    ct = read_ct(ct_dir)
    t_read = time.perf_counter() - t
    del ct
    t = time.perf_counter()
    out = run_segment(ct_dir, out_dir, landmarks_path=landmarks)
    t_seg = time.perf_counter() - t
    rows.append({"read_s": t_read, "segment_s": t_seg,
                 "steps": json.load(open(out["segment_json"]))["timing_s"]})
print(json.dumps(rows))
"""


def _child(*args: str) -> dict:
    r = subprocess.run([sys.executable, "-c", CHILD, *args], capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"benchmark child failed:\n{r.stderr}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _in_process(ct: Path, out: Path, landmarks: Path, n: int) -> list[dict]:
    r = subprocess.run([sys.executable, "-c", IN_PROCESS, str(ct), str(out), str(landmarks),
                        str(n)], capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"benchmark child failed:\n{r.stderr}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _mm(values: list[float]) -> str:
    return f"min {min(values):6.2f}  median {statistics.median(values):6.2f}"


def accuracy(spacing: float) -> None:
    """Dice, landmark connectivity, SDF vs scipy EDT of the truth, route after segmentation."""
    import numpy as np
    from scipy import ndimage

    from ctendo_cli.io.dicom import read_ct
    from ctendo_cli.phantom.route_check import check_route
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
    ap.add_argument("--repeat", type=int, default=5, help="runs of each measurement")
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
    ct, lm, seg = ph / "ct", ph / "landmarks.mrk.json", work / "seg"
    _child("read", str(ct))  # warm the page cache: every run reads from memory
    rows = _in_process(ct, seg, lm, a.repeat)
    rd = [r["read_s"] for r in rows]
    sg = [r["segment_s"] for r in rows]
    ex = [r["steps"]["total_s"] - r["steps"]["read_s"] for r in rows]
    ratio = [s / r for s, r in zip(sg, rd)]
    print(f"in-process, libraries imported first ({a.repeat} runs each, alternating; s):")
    print(f"  read_ct only                 {_mm(rd)}")
    print(f"  segment-ct stage (with read) {_mm(sg)}")
    print(f"  stage minus its own read     {_mm(ex)}")
    print(f"  ratio stage / read           min {min(ratio):6.2f}x median "
          f"{statistics.median(ratio):6.2f}x   (target <= 2x; of mins "
          f"{min(sg) / min(rd):.2f}x)")
    print(f"  ratio (stage - read) / read  median "
          f"{statistics.median([e / r for e, r in zip(ex, rd)]):6.2f}x")
    med = rows[sorted(range(len(rows)), key=lambda i: sg[i])[len(rows) // 2]]["steps"]
    print("  steps of the median run: " + ", ".join(f"{k} {v:.2f}" for k, v in med.items()))
    rds = [_child("read", str(ct)) for _ in range(a.repeat)]
    sgs = [_child("segment", str(ct), str(seg), str(lm)) for _ in range(a.repeat)]
    print(f"fresh process per run, imports included ({a.repeat} runs each; s):")
    print(f"  volume {'x'.join(map(str, rds[0]['shape'][::-1]))} voxels")
    print(f"  read_ct only    {_mm([r['time_s'] for r in rds])}   peak RSS "
          f"{max(r['peak_rss_gib'] for r in rds):.2f} GiB")
    print(f"  segment-ct      {_mm([r['time_s'] for r in sgs])}   peak RSS "
          f"{max(r['peak_rss_gib'] for r in sgs):.2f} GiB   (target <= 15 s, <= 6 GiB)")
    rc = [s["time_s"] / r["time_s"] for s, r in zip(sgs, rds)]
    print(f"  ratio           min {min(rc):6.2f}x median {statistics.median(rc):6.2f}x")


if __name__ == "__main__":
    main()
