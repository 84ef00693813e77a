"""`ctendo detect-tip`, `ctendo train-tip`, `ctendo simulate xray`, `ctendo simulate image-points`
(issue #6): the endoscope tip in intraoperative C-arm images. Glue only; the maths lives in
:mod:`ctendo_cli.vision` and :mod:`ctendo_cli.phantom.xray`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ctendo_cli.cli import console
from ctendo_cli.cli import limits
from ctendo_cli.cli.app import app, simulate_app
from ctendo_cli.cli.common import require_detect_method, require_suffix
from ctendo_cli.errors import CtendoError
from ctendo_cli.vision.pixel_size import PIXEL_MM_RANGE, pixel_source, pixel_sizes


def _int_list(text: Optional[str], option: str) -> list[int]:
    if not text:
        return []
    try:
        return [int(x) for x in text.replace(" ", "").split(",") if x]
    except ValueError:
        raise typer.BadParameter("must be comma-separated integers, e.g. 1,2,3", param_hint=option)


# ----------------------------------------------------------------------------- detect-tip
#: Pixel spacings whose row and column differ by more than this fraction are warned about
#: (the detector assumes square pixels and takes their mean).
ANISOTROPY_WARN = 0.01


def _report_pixel_sizes(frames: list, sizes: list[tuple[float, str]], image_map: Optional[Path]) -> None:
    """One note on the pixel size used and where from (and one warning for non-square DICOM
    pixels taken as their mean). Only once the frames are done: an error on the way stays
    the one line on stderr."""
    used = [f.pixel for f, (_, src) in zip(frames, sizes) if src in ("dicom", "npz")]
    skew = [px for px in used if px.anisotropy > ANISOTROPY_WARN]
    if skew:
        worst = max(skew, key=lambda px: px.anisotropy)
        console.warn(f"{len(skew)} frame(s) have non-square pixels ({worst.attribute} "
                     f"{worst.row_mm:.4g} x {worst.col_mm:.4g} mm, rows x columns, differ by "
                     f"{100 * worst.anisotropy:.1f} %); the detector takes their mean")
    values = sorted({mm for mm, _ in sizes})
    span = f"{values[0]:.4g}" if len(values) == 1 else f"{values[0]:.4g}-{values[-1]:.4g}"
    source = pixel_source(sizes)
    if source == "per frame":
        counts = ", ".join(f"{src}: {sum(s == src for _, s in sizes)}"
                           for src in sorted({src for _, src in sizes}))
        console.note(f"pixel size {span} mm/px, per frame (frames by source: {counts})")
        return
    where = {"--pixel-mm": "--pixel-mm", "image-map": f"the image map {image_map} at the image centre",
             "detect.toml": "configs/detect.toml (the frames give none)",
             "dicom": f"the DICOM's {used[0].attribute}" if used else "",
             "npz": f"the frames file's {used[0].attribute}" if used else ""}
    console.note(f"pixel size {span} mm/px from {where[source]}")


@app.command("detect-tip", no_args_is_help=True, help=(
    "Find the endoscope tip in C-arm frames (the paper's segment -> skeleton -> endpoint).\n\n"
    "Input: a PNG (8/16-bit), an NPY image or (N, H, W) stack, a folder of them, an X-ray "
    "frames .npz, or a (multi-frame) DICOM. Writes tips.json (u, v sub-pixel, confidence, "
    "found, pixel size, time per frame).\n\n"
    "Pixel size (mm/px on the scope's plane), first found: --pixel-mm; --image-map (its "
    "scale at the image centre); the DICOM's pixel spacing (functional groups, PixelSpacing, "
    "or ImagerPixelSpacing over the magnification factor); configs/detect.toml.\n\n"
    "Overlays are named after their frames: a.png -> a_overlay.png, frame 3 of frames.npz -> "
    "frames_0003_overlay.png (a name taken twice gets the frame's index appended).\n\n"
    "Example: ctendo detect-tip out/demo/xray/frames.npz --out out/demo/xray/tips.json "
    "--overlays out/demo/xray/overlays"))
def detect_tip_cmd(
    frames_in: Annotated[Path, typer.Argument(help="Frame file or folder.", metavar="FRAMES")],
    out: Annotated[Path, typer.Option("--out", help="tips.json to write.",
                                      rich_help_panel="Outputs")] = Path("tips.json"),
    overlays: Annotated[Optional[Path], typer.Option(
        "--overlays", help="Folder for PNG overlays (mask, centerline, tip).",
        rich_help_panel="Outputs")] = None,
    method: Annotated[Optional[str], typer.Option(
        "--method", help="classic | learned | heatmap | plugin (default from configs/detect.toml).")] = None,
    segmenter: Annotated[Optional[str], typer.Option(
        "--segmenter", help="Plug-in segmenter 'module:Class' or entry-point name "
                            "(group ctendo.segmenters); implies --method plugin.")] = None,
    segmenter_weights: Annotated[Optional[Path], typer.Option(
        "--segmenter-weights", help="Local weights for the plug-in or learned segmenter.")] = None,
    pixel_mm: Annotated[Optional[float], typer.Option(
        "--pixel-mm", min=PIXEL_MM_RANGE[0], max=PIXEL_MM_RANGE[1],
        help="mm per pixel on the plane the scope moves in, for every frame.",
        rich_help_panel="Pixel size")] = None,
    image_map: Annotated[Optional[Path], typer.Option(
        "--image-map", help="image_map.json (ctendo calibrate image-map): mm per pixel at the "
                            "image centre.", dir_okay=False, rich_help_panel="Pixel size")] = None,
    track: Annotated[bool, typer.Option(
        "--track", help="Video mode: Kalman tracking with gating; hidden tips are predicted.")] = False,
    fps: Annotated[float, typer.Option("--fps", min=0.1, help="Frame rate for --track.")] = 15.0,
    invert: Annotated[Optional[bool], typer.Option(
        "--invert/--no-invert", help="The scope is bright in these images.")] = None,
) -> None:
    require_suffix(out, (".json",), "--out")
    from ctendo_cli.io.artifacts import require_outputs_free

    require_outputs_free(out, folders=(overlays,))
    from ctendo_cli.io.artifacts import TIPS, Manifest, StagedOutputs, write_json
    from ctendo_cli.vision.config import load_detect_config
    from ctendo_cli.vision.detector import TipDetector
    from ctendo_cli.vision.frames_io import output_names, read_frames
    from ctendo_cli.vision.overlay import overlay
    from ctendo_cli.vision.tracking import TipTracker

    if segmenter:
        method = "plugin"
    require_detect_method(method, "--method")
    overrides = {"method": method, "invert": invert, "plugin": segmenter}
    if segmenter_weights is not None:
        overrides["plugin_weights" if (method or "") == "plugin" else "learned_weights"] = str(segmenter_weights)
    cfg = load_detect_config(overrides)
    frames_list = read_frames(frames_in, pixel_sizes=pixel_mm is None and image_map is None)
    sizes = pixel_sizes(frames_list, pixel_mm=pixel_mm, image_map=image_map,
                        default_mm=cfg.pixel_mm)
    source = pixel_source(sizes)
    detectors: dict[float, TipDetector] = {}  # one per pixel size (a detector's lengths are in px)

    def detector_for(mm: float) -> TipDetector:
        if mm not in detectors:
            c = load_detect_config({**overrides, "pixel_mm": mm})
            detectors[mm] = TipDetector(c.method, config=c)
        return detectors[mm]

    names = output_names(frames_list) if overlays is not None else None
    first = detector_for(sizes[0][0])
    manifest = Manifest.start("detect-tip", inputs=[frames_in, image_map],
                              config=first.config if len({mm for mm, _ in sizes}) == 1 else cfg)
    tracker = TipTracker.from_config(cfg) if track else None
    rows, overlay_imgs = [], []
    prior = None
    for k, fr in enumerate(console.track(frames_list, "detecting tips")):
        mm, src = sizes[k]
        detector = detector_for(mm)
        try:
            det = detector.detect(fr.image, prior_uv=prior)
        except CtendoError as exc:
            raise CtendoError(f"{fr.source}: {exc.message}", frames_in) from None
        row = {"index": k, "source": fr.source, "found": bool(det.found),
               "u": float(det.uv[0]) if det.found else None,
               "v": float(det.uv[1]) if det.found else None,
               "confidence": round(float(det.confidence), 4), "time_s": round(det.time_s, 6),
               "predicted": False, "pixel_mm": mm}
        if source == "per frame":
            row["pixel_mm_source"] = src
        if not det.found and det.reason:
            row["reason"] = det.reason
        if tracker is not None:
            tr = tracker.update(det, k / fps)
            row.update(predicted=bool(tr.predicted and tr.valid), gated=bool(tr.gated))
            if tr.valid:
                row["u"], row["v"] = float(tr.uv[0]), float(tr.uv[1])
                row["sigma_px"] = round(tr.sigma_px, 3)
                prior = tr.uv
        if names is not None:
            row["overlay"] = names[k]
            overlay_imgs.append(overlay(fr.image, det, config=detector.config,
                                        tracked=(row["u"], row["v"]) if tracker else None))
        rows.append(row)
    times = [r["time_s"] for r in rows]
    n_found = sum(r["found"] for r in rows)
    summary = {"n_frames": len(rows), "n_found": n_found,
               "median_time_s": float(sorted(times)[len(times) // 2]) if times else None,
               "paper_time_s": 1.16}
    payload = {"frames": rows, "method": first.method, "tracking": bool(track),
               "pixel_mm_source": source, "summary": summary, "frame": "image",
               "units": "px (u column, v row); pixel_mm: mm per px on the scope's plane"}
    with StagedOutputs() as staged:
        if overlays is not None:
            import cv2

            for name, ov in zip(names, overlay_imgs):
                p = overlays / name
                tmp = staged.path(p)
                if not cv2.imwrite(str(tmp) + ".png", ov):
                    raise CtendoError("could not write overlay", p)
                Path(str(tmp) + ".png").rename(tmp)
        write_json(staged.path(out), TIPS, payload, manifest=manifest)
    _report_pixel_sizes(frames_list, sizes, image_map)
    console.note(f"tip found in {n_found}/{len(rows)} frames; median {summary['median_time_s'] or 0:.4f} s "
                 f"per frame ({first.method}), paper 1.16 s")
    console.result(str(out))


# ----------------------------------------------------------------------------- train-tip
# Options both training commands take.
_WeightsOut = Annotated[Path, typer.Option("--out", help="Weights file (.pt).", rich_help_panel="Outputs")]
_NFrames = Annotated[int, typer.Option("--n-frames", min=8, max=limits.MAX_TRAIN_FRAMES, help="Simulated training frames.")]
_Epochs = Annotated[int, typer.Option("--epochs", min=1)]
_FrameSeed = Annotated[int, typer.Option("--seed", help="Frame seed (keep disjoint from evaluation).")]
_PhantomSeeds = Annotated[str, typer.Option("--phantom-seeds", help="Anatomy generator seeds, comma-separated.")]
_SyntheticSeeds = Annotated[str, typer.Option("--synthetic-seeds", help="Synthetic head seeds, comma-separated.")]
_Threads = Annotated[int, typer.Option("--threads", min=1, help="torch CPU threads.")]
_MaxSteps = Annotated[Optional[int], typer.Option("--max-steps", min=1, help="Stop after this many steps.")]
TRAIN_PHANTOM_SEEDS = "100,101,102,103,104,105"
TRAIN_SYNTHETIC_SEEDS = "200,201,202,203,204,205"


def _training_pool(phantom_seeds: str, synthetic_seeds: str):
    """``(pool, anatomy seeds, synthetic seeds)`` for a training command; exit 1 on none."""
    from ctendo_cli.vision import training

    ps = _int_list(phantom_seeds, "--phantom-seeds")
    ss = _int_list(synthetic_seeds, "--synthetic-seeds")
    if not ps and not ss:
        raise typer.BadParameter("give at least one phantom or synthetic seed", param_hint="--phantom-seeds")
    pool = training.simulator_pool(ps, synthetic_seeds=ss)
    if not pool:
        raise CtendoError("no phantom could be built for the given seeds")
    return pool, ps, ss


def _training_meta(rep, *, n_frames: int, epochs: int, seed: int, phantom_seeds: list,
                   synthetic_seeds: list, **extra) -> dict:
    """The weights file's ``meta``: how it was trained (both training commands)."""
    return {"n_frames": n_frames, "epochs": epochs, "seed": seed, "phantom_seeds": phantom_seeds,
            "synthetic_seeds": synthetic_seeds, **extra, "losses": rep.losses,
            "train_time_s": round(rep.time_s, 1), "params": rep.params}


def _trained(rep, out: Path) -> None:
    console.note(f"trained {rep.params} parameters in {rep.time_s:.0f} s; loss {rep.losses[0]:.3f} -> "
                 f"{rep.losses[-1]:.3f}")
    console.result(str(out))


@app.command("train-tip", help=(
    "Train the learned tip segmenter (tiny U-Net, CPU) on simulated frames with domain "
    "randomisation.\n\nExample: ctendo train-tip --n-frames 2000 --epochs 3 --seed 100 "
    "--out ctendo_cli/vision/weights/tip_unet.pt"))
def train_tip_cmd(
    out: _WeightsOut,
    n_frames: _NFrames = 2000,
    epochs: _Epochs = 3,
    seed: _FrameSeed = 100,
    phantom_seeds: _PhantomSeeds = TRAIN_PHANTOM_SEEDS,
    synthetic_seeds: _SyntheticSeeds = TRAIN_SYNTHETIC_SEEDS,
    threads: _Threads = 2,
    max_steps: _MaxSteps = None,
    crop_px: Annotated[int, typer.Option("--crop-px", min=16, help="Training crop size.")] = 48,
    heatmap: Annotated[bool, typer.Option("--heatmap/--no-heatmap",
                                          help="Also learn a tip heat map (second output).")] = False,
    generator_frames: Annotated[int, typer.Option(
        "--generator-frames", min=0, max=limits.MAX_TRAIN_FRAMES,
        help="Frames of the randomised generator (any background, scope, distractor and "
        "display) besides the --n-frames of the C-arm simulator.")] = 0,
    generator_seed: Annotated[int, typer.Option(
        "--generator-seed", help="The generator's seed (keep apart from eval-detect's).")] = 11,
    generator_heads: Annotated[int, typer.Option(
        "--generator-heads", min=1, max=64,
        help="Procedural head CTs the generator draws backgrounds from.")] = 4,
    background_ct: Annotated[Optional[list[Path]], typer.Option(
        "--background-ct", help="A CT (DICOM folder or NIfTI) the generator also draws "
        "backgrounds from; repeatable.")] = None,
) -> None:
    require_suffix(out, (".pt",), "--out")
    import numpy as np

    from ctendo_cli.vision import training, unet_train

    for ct_path in background_ct or ():
        if not ct_path.exists():
            raise CtendoError("CT not found", ct_path)
    pool, ps, ss = _training_pool(phantom_seeds, synthetic_seeds)
    X, Y, T = training.make_training_set(pool, n_frames, seed, with_tips=True)
    console.note(f"simulated {len(X)} frames over {len(pool)} phantoms")
    if generator_frames:
        G = training.generator_training_set(generator_frames, generator_seed, n_heads=generator_heads,
                                            ct_paths=tuple(background_ct or ()), log=console.note)
        X, Y, T = (np.concatenate([a, b]) for a, b in zip((X, Y, T), G))
        console.note(f"and {generator_frames} frames of the randomised generator")
    model, rep = unet_train.train_unet(X, Y, T if heatmap else None, epochs=epochs, seed=seed,
                                       threads=threads, max_steps=max_steps, crop_px=crop_px,
                                       log=console.note)
    meta = _training_meta(rep, n_frames=n_frames, epochs=epochs, seed=seed, phantom_seeds=ps,
                          synthetic_seeds=ss, crop_px=crop_px, heatmap=heatmap,
                          generator_frames=generator_frames, generator_seed=generator_seed,
                          generator_heads=generator_heads, background_ct=[str(p) for p in background_ct or ()])
    unet_train.save_weights(model, out, input_px=128, meta=meta)
    _trained(rep, out)


# ----------------------------------------------------------------------------- train-tip-refiner
@app.command("train-tip-refiner", help=(
    "Train the learned method's tip refiner (a small net that finds the tip in a full-resolution "
    "patch around the path's end) on simulated frames, with the patches where the detector "
    "without it (classic and learned) puts the tip.\n\nExample: ctendo train-tip-refiner "
    "--n-frames 6000 --epochs 6 --seed 102 --out ctendo_cli/vision/weights/tip_refiner.pt"))
def train_tip_refiner_cmd(
    out: _WeightsOut,
    n_frames: _NFrames = 2000,
    epochs: _Epochs = 6,
    seed: _FrameSeed = 102,
    phantom_seeds: _PhantomSeeds = TRAIN_PHANTOM_SEEDS,
    synthetic_seeds: _SyntheticSeeds = TRAIN_SYNTHETIC_SEEDS,
    threads: _Threads = 2,
    max_steps: _MaxSteps = None,
    mine: Annotated[bool, typer.Option("--mine/--no-mine", help=(
        "Also train on the patches where the detectors without the refiner put the tip."))] = True,
) -> None:
    require_suffix(out, (".pt",), "--out")
    import numpy as np
    import torch

    from ctendo_cli.vision import tip_refiner_train
    from ctendo_cli.vision.config import load_detect_config
    from ctendo_cli.vision.detector import TipDetector

    pool, ps, ss = _training_pool(phantom_seeds, synthetic_seeds)
    dets = ()
    if mine:
        torch.set_num_threads(1)
        cfg = load_detect_config({"learned_refiner": False})
        dets = (TipDetector("learned", config=cfg), TipDetector("classic", config=cfg))
    X, T = tip_refiner_train.refiner_training_set(pool, n_frames, seed, detectors=dets)
    console.note(f"{len(X)} patches from {n_frames} frames over {len(pool)} phantoms "
                 f"({int(np.isfinite(T[:, 0]).sum())} with the tip)")
    model, rep = tip_refiner_train.train_refiner(X, T, epochs=epochs, seed=seed, threads=threads,
                                                 max_steps=max_steps, log=console.note)
    meta = _training_meta(rep, n_frames=n_frames, epochs=epochs, seed=seed, phantom_seeds=ps,
                          synthetic_seeds=ss, mine=mine, n_patches=len(X),
                          distal_end=pool[0][1].distal_end)
    tip_refiner_train.save_refiner(model, out, meta=meta)
    _trained(rep, out)


# ----------------------------------------------------------------------------- train-tip-heatmap
def _ct_key(paths: tuple[str, ...]) -> str:
    """A short stable key of the background CTs' paths (for the sample cache's file names)."""
    import hashlib

    return hashlib.sha256("\n".join(paths).encode()).hexdigest()[:10] if paths else "none"


def _cached_samples(cache_dir: Path | None, key: str, what: str, make):
    """``make()``'s :class:`~ctendo_cli.vision.heatmap_train.HeatmapSamples`, read from
    ``cache_dir/key.npz`` where present and written there after drawing."""
    from ctendo_cli.vision import heatmap_train

    path = cache_dir / f"{key}.npz" if cache_dir is not None else None
    if path is not None and path.is_file():
        console.note(f"samples from {path}")
        return heatmap_train.load_samples([path])
    with console.status(what):
        samples = make()
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        heatmap_train.save_samples(samples, path)
        console.note(f"samples kept in {path}")
    return samples


@app.command("train-tip-heatmap", help=(
    "Train the heat-map tip detector (`detect-tip --method heatmap`: a coarse and a fine tiny "
    "U-Net, each predicting the scope mask and a tip heat map at a scale set by the scope's "
    "width in pixels) on frames of the randomised generator and of the C-arm simulator.\n\n"
    "Example (the shipped weights): ctendo train-tip-heatmap --generator-frames 20000 "
    "--n-frames 4000 --epochs 8 --seed 11 --jobs 2 --out ctendo_cli/vision/weights/tip_heatmap.pt"))
def train_tip_heatmap_cmd(
    out: _WeightsOut,
    generator_frames: Annotated[int, typer.Option(
        "--generator-frames", min=0, max=limits.MAX_TRAIN_FRAMES,
        help="Frames of the randomised generator (any background, scope, distractor, display, "
        "pixel size).")] = 2000,
    n_frames: Annotated[int, typer.Option("--n-frames", min=0, max=limits.MAX_TRAIN_FRAMES,
                                          help="Frames of the C-arm simulator (the closed loop's renderer).")] = 500,
    epochs: _Epochs = 4,
    seed: _FrameSeed = 11,
    phantom_seeds: _PhantomSeeds = TRAIN_PHANTOM_SEEDS,
    synthetic_seeds: _SyntheticSeeds = TRAIN_SYNTHETIC_SEEDS,
    generator_heads: Annotated[int, typer.Option(
        "--generator-heads", min=1, max=64,
        help="Procedural head CTs each generator process draws backgrounds from.")] = 4,
    background_ct: Annotated[Optional[list[Path]], typer.Option(
        "--background-ct", help="A CT (DICOM folder or NIfTI) the generator also draws "
        "backgrounds from; repeatable.")] = None,
    jobs: Annotated[int, typer.Option("--jobs", min=1, max=64, help="Processes drawing generator frames.")] = 1,
    threads: _Threads = 1,
    max_steps: _MaxSteps = None,
    cache_dir: Annotated[Optional[Path], typer.Option(
        "--cache-dir", help="Keep the drawn training samples here (.npz per source and settings) "
        "and reuse them on the next run with the same settings.")] = None,
    mine_frames: Annotated[int, typer.Option(
        "--mine-frames", min=0, max=limits.MAX_TRAIN_FRAMES,
        help="Fresh generator frames on which the trained coarse net's highest peaks become the "
        "fine net's training patches (its negatives where no tip is there); 0: none, the "
        "detector then judges the highest coarse peak only.")] = 0,
    coarse_from: Annotated[Optional[Path], typer.Option(
        "--coarse-from", help="Take the coarse net from these weights (made by this command with "
        "the same samples) and train the fine net only.")] = None,
) -> None:
    require_suffix(out, (".pt",), "--out")
    if coarse_from is not None and not coarse_from.is_file():
        raise CtendoError("weights not found", coarse_from)
    if generator_frames + n_frames < 8:
        raise typer.BadParameter("give at least 8 frames in all", param_hint="--generator-frames")
    for ct_path in background_ct or ():
        if not ct_path.exists():
            raise CtendoError("CT not found", ct_path)
    from ctendo_cli.vision import heatmap_train
    from ctendo_cli.vision.config import load_detect_config

    parts, ps, ss = [], [], []
    ct_paths = tuple(str(p) for p in background_ct or ())
    if generator_frames:
        key = f"generator-{generator_frames}-s{seed}-h{generator_heads}-j{jobs}-ct{_ct_key(ct_paths)}"
        parts.append(_cached_samples(cache_dir, key, f"drawing {generator_frames} generator frames",
                                     lambda: heatmap_train.generator_samples_parallel(
                                         generator_frames, seed, jobs=jobs, n_heads=generator_heads,
                                         ct_paths=ct_paths, log=console.note)))
    if n_frames:
        pool, ps, ss = _training_pool(phantom_seeds, synthetic_seeds)
        r_mm = load_detect_config().scope_radius_mm
        key = f"simulator-{n_frames}-s{seed + 1}-p{'_'.join(map(str, ps))}-y{'_'.join(map(str, ss))}-r{r_mm:g}"
        parts.append(_cached_samples(cache_dir, key, f"simulating {n_frames} C-arm frames",
                                     lambda: heatmap_train.simulator_samples(pool, n_frames, seed + 1,
                                                                             radius_mm=r_mm)))
    samples = heatmap_train.concat_samples(parts)
    console.note(f"{len(samples.xc)} coarse crops, {len(samples.xf)} fine patches")
    meta = {"generator_frames": generator_frames, "n_frames": n_frames, "epochs": epochs, "seed": seed,
            "phantom_seeds": ps, "synthetic_seeds": ss, "generator_heads": generator_heads, "jobs": jobs,
            "background_ct": [str(p) for p in background_ct or ()],
            "coarse_from": str(coarse_from) if coarse_from else None}
    rep_c, rep_f = heatmap_train.train_heatmap(samples, out, epochs=epochs, seed=seed, threads=threads,
                                               max_steps=max_steps, mine_frames=mine_frames, jobs=jobs,
                                               coarse_from=coarse_from, meta=meta, log=console.note)
    coarse = (f"coarse {rep_c.params} parameters, loss {rep_c.losses[0]:.3f} -> {rep_c.losses[-1]:.3f}, "
              f"{rep_c.time_s:.0f} s" if rep_c else f"coarse net from {coarse_from}")
    console.note(f"trained: {coarse}; fine {rep_f.params} parameters, loss {rep_f.losses[0]:.3f} -> "
                 f"{rep_f.losses[-1]:.3f}, {rep_f.time_s:.0f} s")
    console.result(str(out))


@app.command("calibrate-tip-heatmap", help=(
    "Calibrate the heat-map detector's confidence: map its raw heat-map peak to the fraction of "
    "labelled frames whose tip it finds within 3 px (isotonic regression), stored in the "
    "weights file. Frames: an X-ray frames .npz with truth (ctendo simulate xray), else the "
    "randomised generator's own stream.\n\nExample (the shipped weights): ctendo "
    "calibrate-tip-heatmap --weights ctendo_cli/vision/weights/tip_heatmap.pt "
    "--generator-frames 2000 --seed 21"))
def calibrate_tip_heatmap_cmd(
    weights: Annotated[Path, typer.Option("--weights", help="Weights file of train-tip-heatmap (updated in place).")],
    frames: Annotated[Optional[Path], typer.Option(
        "--frames", help="X-ray frames .npz with tip_uv and has_scope (default: generator frames).")] = None,
    generator_frames: Annotated[int, typer.Option("--generator-frames", min=1, max=limits.MAX_TRAIN_FRAMES)] = 1000,
    seed: Annotated[int, typer.Option("--seed", help="The generator's seed (keep apart from training and eval-detect).")] = 21,
    pixel_mm: Annotated[Optional[float], typer.Option(
        "--pixel-mm", min=PIXEL_MM_RANGE[0], max=PIXEL_MM_RANGE[1],
        help="Pixel size of --frames (default: the file's recorded one).")] = None,
) -> None:
    require_suffix(weights, (".pt",), "--weights")
    import numpy as np
    import torch

    from ctendo_cli.vision import heatmap_calibrate
    from ctendo_cli.vision.config import load_detect_config
    from ctendo_cli.vision.heatmap import HeatmapLocator

    torch.set_num_threads(1)
    locator = HeatmapLocator.load(weights)
    if frames is not None:
        cfg = load_detect_config()
        source = heatmap_calibrate.labelled_frames(frames, pixel_mm=pixel_mm, invert=cfg.invert,
                                                   scope_diameter_mm=2 * cfg.scope_radius_mm)
    else:
        source = heatmap_calibrate.generator_frames(generator_frames, seed)
    with console.status("calibrating"):
        table = heatmap_calibrate.calibrate(locator, source, log=console.note)
    heatmap_calibrate.write_calibration(weights, table)
    p = np.asarray(table["p"])
    console.note(f"{table['n']} frames; {len(p)} knots, confidence {p[0]:.2f} (lowest peak) to {p[-1]:.2f} (highest)")
    console.result(str(weights))


# ----------------------------------------------------------------------------- simulate xray
@simulate_app.command("xray", no_args_is_help=True, help=(
    "C-arm frames of the phantom with the endoscope inside (DRR + radio-opaque tube + noise), "
    "with ground truth (tip pixel, mask, 3-D shape).\n\n"
    "Without --batch the scope lies along the planned path (tip at random arc lengths); with "
    "--batch shapes are random and phantoms are drawn over --phantom-seeds as well.\n\n"
    "Example: ctendo simulate xray --ct out/demo/phantom/ct --path out/demo/plan/path.json "
    "--n-frames 8 --seed 0 --out-dir out/demo/xray"))
def simulate_xray_cmd(
    ct: Annotated[Path, typer.Option("--ct", help="CT: DICOM folder or NIfTI.")],
    path: Annotated[Path, typer.Option("--path", help="path.json (gives ct_from_plane).")],
    out_dir: Annotated[Path, typer.Option("--out-dir", rich_help_panel="Outputs")],
    n_frames: Annotated[int, typer.Option("--n-frames", min=1, max=limits.MAX_XRAY_FRAMES)] = 8,
    seed: Annotated[int, typer.Option("--seed")] = 0,
    batch: Annotated[bool, typer.Option("--batch", help="Random shapes over several phantoms.")] = False,
    phantom_seeds: Annotated[Optional[str], typer.Option(
        "--phantom-seeds", help="With --batch: anatomy generator seeds, comma-separated.")] = None,
    no_scope_fraction: Annotated[float, typer.Option("--no-scope-fraction", min=0.0, max=1.0)] = 0.0,
    occlusion: Annotated[str, typer.Option("--occlusion", help="none | random")] = "none",
    radius_mm: Annotated[Optional[float], typer.Option("--radius-mm", min=0.1,
                                                       help="Scope radius (default: path.json's).")] = None,
    no_png: Annotated[bool, typer.Option("--no-png", help="Only frames.npz.")] = False,
) -> None:
    if occlusion not in ("none", "random"):
        raise typer.BadParameter("must be none or random", param_hint="--occlusion")
    import numpy as np

    from ctendo_cli import frames
    from ctendo_cli.io.artifacts import XRAY_FRAMES, Manifest, StagedOutputs, write_npz
    from ctendo_cli.io.dicom import read_ct
    from ctendo_cli.phantom import xray
    from ctendo_cli.phantom.setup import default_setup

    from ctendo_cli.planning.path_io import load_path

    planned = load_path(path)
    ct_from_plane = np.asarray(planned.ct_from_plane, dtype=float)
    wp = np.asarray(planned.waypoints_plane, dtype=float)
    r_mm = float(radius_mm if radius_mm is not None else planned.scope_radius_mm)
    cfg = xray.load_xray_config()
    setup = default_setup()
    vol = read_ct(ct)
    with console.status("ray-casting the DRR"):
        pool = [("ct", xray.XraySimulator(vol, setup, ct_from_plane, config=cfg))]
        if batch and phantom_seeds:
            from ctendo_cli.vision.training import simulator_pool

            pool += simulator_pool(_int_list(phantom_seeds, "--phantom-seeds"), setup=setup, config=cfg)
    w_px, h_px = pool[0][1].size_wh
    # per frame: the float32 image, the uint8 mask, and the copies np.stack makes of both
    limits.require_memory("--n-frames", 2.0 * n_frames * w_px * h_px * 5,
                          f"{n_frames} frames of {w_px}x{h_px} px")
    rng = np.random.default_rng(seed)
    seg = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    length = float(seg.sum())
    imgs, tips, has, masks, cls, names = [], [], [], [], [], []
    for k in console.track(range(n_frames), "rendering frames"):
        name, sim = pool[int(rng.integers(len(pool)))] if batch else pool[0]
        scope = bool(rng.random() >= no_scope_fraction)
        if batch:
            cl_ph = xray.random_centerline_phantom(rng)
        else:
            cl_ph = xray.path_centerline_phantom(wp, rng.uniform(0.25, 1.0) * length)
        cl_base = frames.apply(setup.base_from_phantom, cl_ph)
        tip_uv = sim.project_base(cl_base[-1:])[0][0] if scope else None
        occ = (xray.random_occlusion(rng, cfg, tip_uv, sim.size_wh, setup.carm.pixel_mm_at_iso)
               if occlusion == "random" else None)
        fr = sim.render(cl_base, r_mm, rng, occlusion=occ, scope=scope)
        imgs.append(fr.image)
        tips.append(fr.tip_uv)
        has.append(scope)
        masks.append(fr.mask.astype(np.uint8))
        cls.append(cl_base)
        names.append(name)
    arrays = {"images": np.stack(imgs).astype(np.float32), "tip_uv": np.stack(tips),
              "has_scope": np.array(has), "masks": np.stack(masks), "centerlines_base": np.stack(cls)}
    manifest = Manifest.start("simulate xray", inputs=[ct, path], config=cfg, seed=seed)
    meta = {"frame": "image px (u column, v row); centerlines in base mm", "radius_mm": r_mm,
            "phantoms": names, "image_convention": "float32 in [0, 1], attenuation dark",
            "pixel_mm_at_iso": setup.carm.pixel_mm_at_iso}
    with StagedOutputs() as staged:
        if not no_png:
            import cv2

            for k, img in enumerate(arrays["images"]):
                base = out_dir / f"frame_{k:04d}"
                tmp = staged.path(base.with_suffix(".png"))
                ok = cv2.imwrite(str(tmp) + ".png", np.round(img * 65535).astype(np.uint16))
                if not ok:
                    raise CtendoError("could not write PNG", base.with_suffix(".png"))
                Path(str(tmp) + ".png").rename(tmp)
                with open(staged.path(base.with_suffix(".npy")), "wb") as fh:
                    np.save(fh, img)
        write_npz(staged.path(out_dir / "frames.npz"), XRAY_FRAMES, arrays, meta=meta, manifest=manifest)
    console.note(f"{n_frames} frames ({sum(has)} with the scope); DRR {pool[0][1].drr_time_s:.2f} s")
    console.result(str(out_dir / "frames.npz"))


# ----------------------------------------------------------------------------- image points
@simulate_app.command("image-points", no_args_is_help=True, help=(
    "Bead-plate images for the image-map calibration: beads on gamma_p at known (x, y) mm, "
    "detected in the true C-arm image with noise and a few outliers.\n\n"
    "Example: ctendo simulate image-points --path out/demo/plan/path.json --seed 0 "
    "--out out/demo/calib/image-points.json"))
def simulate_image_points_cmd(
    path: Annotated[Path, typer.Option("--path", help="path.json: the grid covers the path.")],
    out: Annotated[Path, typer.Option("--out", rich_help_panel="Outputs")],
    seed: Annotated[int, typer.Option("--seed")] = 0,
    noise_px: Annotated[float, typer.Option("--noise-px", min=0.0)] = 0.2,
    n_outliers: Annotated[int, typer.Option("--n-outliers", min=0, max=limits.MAX_OUTLIERS)] = 3,
    pitch_mm: Annotated[float, typer.Option("--pitch-mm", min=1.0)] = 10.0,
) -> None:
    require_suffix(out, (".json",), "--out")
    import numpy as np

    from ctendo_cli.io.artifacts import IMAGE_CORRESPONDENCES, Manifest, write_json
    from ctendo_cli.phantom.image_points import simulate_image_points
    from ctendo_cli.phantom.setup import default_setup
    from ctendo_cli.planning.path_io import load_path

    wp = np.asarray(load_path(path).waypoints_plane, dtype=float)
    res = simulate_image_points(default_setup(), np.random.default_rng(seed), region_plane_mm=wp,
                                pitch_mm=pitch_mm, noise_px=noise_px, n_outliers=n_outliers)
    manifest = Manifest.start("simulate image-points", inputs=[path], seed=seed,
                              config={"noise_px": noise_px, "n_outliers": n_outliers, "pitch_mm": pitch_mm})
    payload = {"image_px": res["image_px"], "plane_mm": res["plane_mm"],
               "outlier_truth": res["outlier"], "true_image_px": res["true_px"],
               "noise_px": noise_px, "frame": "image px (u, v) <-> plane gamma_p (x, y) mm"}
    write_json(out, IMAGE_CORRESPONDENCES, payload, manifest=manifest)
    console.note(f"{len(res['plane_mm'])} beads, {int(res['outlier'].sum())} outliers")
    console.result(str(out))
