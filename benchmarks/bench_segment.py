"""segment-ct on a 512 x 512 x 300 phantom: time and peak memory against reading the series.

Prints the time to only read the DICOM series (read_ct), the time of the whole segment-ct
stage (read + segment + SDF + surfaces + writing), their ratio (target <= 2x) and the peak
resident memory of each (target: segment-ct <= 15 s and <= 6 GiB on the 2-core CI machine).
Each measurement runs in a fresh subprocess so peak RSS is its own.

    .venv/bin/python benchmarks/bench_segment.py [--size 512 512 300] [--spacing 0.6]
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, nargs=3, default=[512, 512, 300])
    ap.add_argument("--spacing", type=float, default=0.6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", type=Path, default=None, help="reuse/keep the phantom here")
    a = ap.parse_args()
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
