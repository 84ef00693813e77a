"""Speed of tip detection on 512 x 512 frames, ONE CPU core, beside the paper's 1.16 s (LISA).

    .venv/bin/python benchmarks/bench_detect.py [--n 100] [--families rings,wires,head-drr]
        [--stages] [--against DIR]

Every method on the project's renderer's 512 x 512 frames and on frames without a scope; with
``--families``, ``classic`` and ``heatmap`` also on those families of ``eval_detect`` (their
512 px frames, hard ones included: clutter, rings, wires; ``scale-0.25`` and ``scale-0.8`` also
with their pixel size stated, as ``eval_detect`` states it, where the scope's width in px and so
every scale the detectors work at follow it). The learned method is also timed
without its tip refiner, and the refiner per call; the heat-map method also with its nets on
torch (its default runs them on ONNX Runtime). ``--stages`` and ``--against DIR`` time the
skeleton method per stage, and against the ``classic`` method of another checkout (e.g. a
``git worktree`` of an earlier commit, where ``classic`` was the skeleton method) frame by frame,
alternating with this one, with the paired ratio: this VM's speed drifts by +-30 % over
minutes, which separate runs cannot tell from a change.

Targets (issue #20, one core, p99 is the budget): classic <= 10 ms, learned and heatmap
<= 30 ms. Also times the X-ray renderer (the closed loop renders at 15 fps of simulated time)
and the DRR set-up.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

PAPER_S = 1.16


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--families", default="rings,wires,head-drr,scale-0.25,scale-0.8,no-scope",
                    help="eval_detect families whose 512 px frames classic and heatmap are also "
                         "timed on (comma-separated, empty: none; --n // 2 frames each)")
    ap.add_argument("--stages", action="store_true",
                    help="also the skeleton method's time per stage (ms per frame, nested stages "
                         "counted in their callers too)")
    ap.add_argument("--against", metavar="DIR",
                    help="another checkout whose classic detector is timed alternately with this "
                         "one's skeleton method")
    a = ap.parse_args()
    import cv2
    import torch

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    from ctendo_cli import frames
    from ctendo_cli.phantom import xray
    from ctendo_cli.phantom.setup import default_setup
    from ctendo_cli.vision import detector
    from ctendo_cli.vision.config import load_detect_config
    from ctendo_cli.vision.training import anatomy_simulator

    setup = default_setup()
    t0 = time.perf_counter()
    sim = anatomy_simulator(301, setup)
    t_drr = time.perf_counter() - t0
    rng = np.random.default_rng(3)
    imgs, t_render = [], []
    for _ in range(a.n):
        cl = frames.apply(setup.base_from_phantom, xray.random_centerline_phantom(rng))
        t = time.perf_counter()
        imgs.append(sim.render(cl, 1.5, rng).image)
        t_render.append(time.perf_counter() - t)
    print(f"one CPU core, {imgs[0].shape[1]} x {imgs[0].shape[0]} frames, {a.n} frames each; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"phantom + DRR set-up: {t_drr:.2f} s; render: median {1e3 * np.median(t_render):.2f} ms "
          f"(target <= 10 ms)")
    targets = {"classic": 10.0, "heatmap": 30.0, "learned": 30.0, "skeleton": None}
    # Frames without a scope take the skeleton method's second looks, where on, and the learned
    # method's fallback (no tip to be sure of).
    empty = [sim.render(None, 1.5, rng, scope=False).image for _ in range(max(a.n // 4, 5))]
    dets = {}
    for method, target in targets.items():
        det = dets[method] = detector.TipDetector(method)
        _time_method(det, method, target, imgs)
        if method == "skeleton":
            _print_second_looks(det, imgs)
        _time_method(det, f"{method}, frames without a scope", target, empty)
    if a.families:
        from ctendo_cli.evaluation.detect_eval import PIXEL_KNOWN, Detectors, family_frames

        for fam in a.families.split(","):
            fam_frames = [f for f in family_frames(fam, max(a.n // 2, 5), seed=0) if max(f.image.shape) <= 512]
            fam_imgs = [f.image for f in fam_frames]
            for method in ("classic", "heatmap"):
                _time_method(dets[method], f"{method}, {fam} ({len(fam_imgs)} frames)",
                             targets[method], fam_imgs)
            # a family of one stated pixel size (eval_detect states it too): also timed at it
            sizes = {f.pixel_mm for f in fam_frames}
            if fam in PIXEL_KNOWN and len(sizes) == 1:
                px = sizes.pop()
                for method in ("classic", "heatmap"):
                    _time_method(Detectors(method), f"{method}, {fam} at its {px:.2f} mm/px ({len(fam_imgs)} frames)",
                                 targets[method], fam_imgs, pixel_mm=px)
    # The heat-map nets on torch, beside ONNX Runtime (heatmap_engine "auto" above).
    _time_method(detector.TipDetector("heatmap", config=load_detect_config({"heatmap_engine": "torch"})),
                 "heatmap on torch", None, imgs)
    # The learned method's tip refiner: its share, side by side with the method without it.
    _time_method(detector.TipDetector("learned", config=load_detect_config({"learned_refiner": False})),
                 "learned without the refiner", None, imgs)
    _print_refiner(detector.TipDetector("learned"), imgs)
    if a.stages:
        _print_stages(detector, imgs)
    if a.against:
        _print_against(detector, a.against, imgs)


def _time_method(det, label: str, target: float | None, imgs: list, pixel_mm: float | None = None) -> None:
    """Print the median wall and CPU time per frame of ``det`` over ``imgs`` (after a warm-up);
    ``pixel_mm``: the frames' pixel size, stated to ``det`` (a ``detect_eval.Detectors``) as a
    user who knows it states it (the scope's width in px, and so every scale, follows it)."""
    def detect(im):
        return det.detect(im) if pixel_mm is None else det.detect(im, pixel_mm=pixel_mm)

    for im in imgs[:3]:
        detect(im)  # warm-up (imports, first-call allocations)
    ts, cpu = [], []
    for im in imgs:
        t, c = time.perf_counter(), time.process_time()
        detect(im)
        ts.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    med = float(np.median(ts))
    # CPU time of this process: the wall time of an idle core (the figure a shared, loaded
    # machine distorts least); both are printed.
    med_cpu = float(np.median(cpu))
    p99 = float(np.percentile(ts, 99))
    verdict = ("" if target is None else f"(target p99 <= {target:.0f} ms: "
               f"{'PASS' if 1e3 * p99 <= target else 'FAIL'})  ")
    print(f"{label:8s} wall median {1e3 * med:6.2f} ms (mean {1e3 * np.mean(ts):6.2f}, "
          f"p95 {1e3 * np.percentile(ts, 95):6.2f}, p99 {1e3 * p99:6.2f})  cpu median {1e3 * med_cpu:6.2f} ms  {verdict}"
          f"paper 1.16 s -> {PAPER_S / med:.0f}x faster (wall)")


def _print_second_looks(det, imgs: list) -> None:
    """How many frames of ``imgs`` the skeleton method ``det`` looks at more than once (its
    looks counted in one more pass)."""
    look, calls = det._look, [0]

    def counted(*args, **kwargs):
        calls[0] += 1
        return look(*args, **kwargs)

    det._look = counted
    try:
        again = 0
        for im in imgs:
            before = calls[0]
            det.detect(im)
            again += calls[0] - before > 1
    finally:
        del det._look
    print(f"skeleton second looks (second_look_below {det.config.second_look_below:g}): "
          f"{again} of {len(imgs)} frames")


def _print_refiner(det, imgs: list) -> None:
    """The tip refiner's time per call and calls per frame in the learned method (one more
    pass, with a timer around :meth:`TipRefiner.locate`)."""
    ref = det.segmenter.refiner
    for im in imgs[:3]:
        det.detect(im)
    times: list[float] = []

    def timed(*args):
        t = time.perf_counter()
        try:
            return locate(*args)
        finally:
            times.append(time.perf_counter() - t)

    locate = ref.locate
    ref.locate = timed
    try:
        for im in imgs:
            det.detect(im)
    finally:
        del ref.locate
    print(f"learned tip refiner: {1e3 * np.median(times):.2f} ms per call (median), "
          f"{len(times) / len(imgs):.2f} calls per frame")


def _print_stages(detect, imgs: list) -> None:
    """Time per stage of the skeleton method over ``imgs``, by wrapping the module's stage
    functions (and the segmenter's ``segment``) for one more pass."""
    import collections

    det = detect.TipDetector("skeleton")
    for im in imgs[:3]:
        det.detect(im)
    total = collections.Counter()
    calls = collections.Counter()

    def timed(name, fn):
        def wrapper(*args, **kwargs):
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                total[name] += time.perf_counter() - t
                calls[name] += 1
        return wrapper

    names = ["normalise_image", "_candidates", "scope_end_cuts", "refine_tip", "verify_scope_path",
             "smooth_frame"]
    saved = {n: getattr(detect, n) for n in names}
    seg = det.segmenter.segment
    try:
        for n in names:
            setattr(detect, n, timed(n, saved[n]))
        det.segmenter.segment = timed("segment", seg)
        ts = [det.detect(im).time_s for im in imgs]
    finally:
        for n, fn in saved.items():
            setattr(detect, n, fn)
        del det.segmenter.segment
    print(f"skeleton per stage (with the timers: median {1e3 * np.median(ts):.2f} ms per frame):")
    for name, t in sorted(total.items(), key=lambda x: -x[1]):
        print(f"  {name:18s} {1e3 * t / len(imgs):5.2f} ms per frame  ({calls[name] / len(imgs):.1f} calls)")


def _load_detect_from(root: str):
    """The ``ctendo_cli.vision.detector`` module (``ctendo_cli.vision.detect`` before the split)
    of the checkout at ``root``, imported beside this checkout's (whose modules are put back in
    ``sys.modules`` afterwards)."""
    import importlib
    import sys

    ours = {k: m for k, m in sys.modules.items() if k == "ctendo_cli" or k.startswith("ctendo_cli.")}
    for k in ours:
        del sys.modules[k]
    sys.path.insert(0, root)
    try:
        try:
            other = importlib.import_module("ctendo_cli.vision.detector")
        except ModuleNotFoundError:
            other = importlib.import_module("ctendo_cli.vision.detect")
    finally:
        sys.path.remove(root)
        for k in [k for k in sys.modules if k == "ctendo_cli" or k.startswith("ctendo_cli.")]:
            del sys.modules[k]
        sys.modules.update(ours)
    return other


def _print_against(detect, root: str, imgs: list, reps: int = 3) -> None:
    """Median time per frame of this checkout's skeleton method and of the classic one at ``root``,
    frame by frame in turn over ``reps`` passes, and the median of the per-frame ratios."""
    other = _load_detect_from(os.path.abspath(root))
    if os.path.realpath(other.__file__) == os.path.realpath(detect.__file__):
        raise SystemExit(f"--against {root}: that is this checkout's detector")
    ours, theirs = detect.TipDetector("skeleton"), other.TipDetector("classic")
    for im in imgs[:3]:
        ours.detect(im)
        theirs.detect(im)
    t_ours, t_theirs = [], []
    for _ in range(reps):
        for im in imgs:
            t = time.perf_counter()
            theirs.detect(im)
            t_theirs.append(time.perf_counter() - t)
            t = time.perf_counter()
            ours.detect(im)
            t_ours.append(time.perf_counter() - t)
    a, b = np.array(t_ours), np.array(t_theirs)
    print(f"skeleton, alternating with {root}'s classic ({reps} x {len(imgs)} frames): this "
          f"{1e3 * np.median(a):.2f} ms, that {1e3 * np.median(b):.2f} ms per frame (medians); "
          f"this / that per frame: median {np.median(a / b):.3f}; means {1e3 * a.mean():.2f} "
          f"and {1e3 * b.mean():.2f} ms")


if __name__ == "__main__":
    main()
