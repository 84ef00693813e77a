"""`ctendo train-tip`, `train-tip-refiner`, `train-tip-heatmap` and `calibrate-tip-heatmap`:
training the tip detectors' nets (:mod:`ctendo_cli.vision`'s ``*_train`` modules) and
calibrating the heat-map method's confidence. Glue only.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ctendo_cli.cli import console
from ctendo_cli.cli import limits
from ctendo_cli.cli.app import app
from ctendo_cli.cli.common import int_list, require_suffix
from ctendo_cli.errors import CtendoError
from ctendo_cli.vision.heatmap_train import FINE_CANDIDATES
from ctendo_cli.vision.pixel_size import PIXEL_MM_RANGE
from ctendo_cli.vision.unet_train import DEFAULT_LR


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
_GeneratorHeads = Annotated[int, typer.Option(
    "--generator-heads", min=1, max=64, help="Procedural head CTs the generator draws backgrounds from.")]
_BackgroundCt = Annotated[Optional[list[Path]], typer.Option(
    "--background-ct", help="A CT (DICOM folder or NIfTI) the generator also draws backgrounds from; repeatable.")]
TRAIN_PHANTOM_SEEDS = "100,101,102,103,104,105"
TRAIN_SYNTHETIC_SEEDS = "200,201,202,203,204,205"


def _training_pool(phantom_seeds: str, synthetic_seeds: str):
    """``(pool, anatomy seeds, synthetic seeds)`` for a training command; exit 1 on none."""
    from ctendo_cli.vision import training

    ps = int_list(phantom_seeds, "--phantom-seeds")
    ss = int_list(synthetic_seeds, "--synthetic-seeds")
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


def _report(rep) -> str:
    """A training report in words: parameters, time and the first and last epoch's loss."""
    return (f"{rep.params} parameters in {rep.time_s:.0f} s; loss {rep.losses[0]:.3f} -> "
            f"{rep.losses[-1]:.3f}")


def _trained(rep, out: Path) -> None:
    console.note(f"trained {_report(rep)}")
    console.result(str(out))


def _background_cts(paths: Optional[list[Path]]) -> tuple[str, ...]:
    """``--background-ct`` as path strings; exit 1 naming the first that does not exist."""
    for ct_path in paths or ():
        if not ct_path.exists():
            raise CtendoError("CT not found", ct_path)
    return tuple(str(p) for p in paths or ())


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
    generator_heads: _GeneratorHeads = 4,
    background_ct: _BackgroundCt = None,
) -> None:
    require_suffix(out, (".pt",), "--out")
    import numpy as np

    from ctendo_cli.vision import training, unet_train

    ct_paths = _background_cts(background_ct)
    pool, ps, ss = _training_pool(phantom_seeds, synthetic_seeds)
    X, Y, T = training.make_training_set(pool, n_frames, seed, with_tips=True)
    console.note(f"simulated {len(X)} frames over {len(pool)} phantoms")
    if generator_frames:
        G = training.generator_training_set(generator_frames, generator_seed, n_heads=generator_heads,
                                            ct_paths=ct_paths, log=console.note)
        X, Y, T = (np.concatenate([a, b]) for a, b in zip((X, Y, T), G))
        console.note(f"and {generator_frames} frames of the randomised generator")
    model, rep = unet_train.train_unet(X, Y, T if heatmap else None, epochs=epochs, seed=seed,
                                       threads=threads, max_steps=max_steps, crop_px=crop_px,
                                       log=console.note)
    meta = _training_meta(rep, n_frames=n_frames, epochs=epochs, seed=seed, phantom_seeds=ps,
                          synthetic_seeds=ss, crop_px=crop_px, heatmap=heatmap,
                          generator_frames=generator_frames, generator_seed=generator_seed,
                          generator_heads=generator_heads, background_ct=list(ct_paths))
    unet_train.save_weights(model, out, input_px=128, meta=meta)
    _trained(rep, out)


# ----------------------------------------------------------------------------- train-tip-refiner
@app.command("train-tip-refiner", help=(
    "Train the learned method's tip refiner (a small net that finds the tip in a full-resolution "
    "patch around the path's end) on simulated frames, with the patches where the detector "
    "without it (skeleton and learned) puts the tip.\n\nExample: ctendo train-tip-refiner "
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
        dets = (TipDetector("learned", config=cfg), TipDetector("skeleton", config=cfg))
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
    "Example (the shipped weights: configs/detect.toml lists the three steps): ctendo "
    "train-tip-heatmap --generator-frames 24000 --n-frames 3000 --epochs 8 --seed 11 --jobs 2 "
    "--threads 2 --out coarse.pt; then --coarse-from coarse.pt --generator-frames 12000 "
    "--n-frames 1500 --epochs 10 --mine-frames 8000 --candidates 8 for the fine net; then "
    "calibrate-tip-heatmap"))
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
    generator_heads: _GeneratorHeads = 4,
    background_ct: _BackgroundCt = None,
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
    candidates: Annotated[int, typer.Option(
        "--candidates", min=1, max=32,
        help="Coarse peaks per frame that --mine-frames turns into fine patches, and that the "
        "detector then judges per frame (its fine net runs on all of them in one batch).")] = FINE_CANDIDATES,
    init: Annotated[Optional[Path], typer.Option(
        "--init", help="Start both nets from these weights (train-tip-heatmap's) and train them on "
        "this run's samples: an earlier file brought to a newer generator (use a lower --lr).")] = None,
    hard_frames: Annotated[int, typer.Option(
        "--hard-frames", min=0, max=limits.MAX_TRAIN_FRAMES,
        help="Fresh generator frames on which the coarse net's peaks that outrank the tip (or "
        "lie in a frame without one) become its extra training crops, with the tips they "
        "outrank; mined with --init's coarse net, or from scratch after --epochs without "
        "them, followed by --epochs more with them.")] = 0,
    fine_epochs: Annotated[Optional[int], typer.Option(
        "--fine-epochs", min=1, help="The fine net's epochs (default: --epochs).")] = None,
    lr: Annotated[float, typer.Option(
        "--lr", min=1e-5, max=0.1, help="Peak learning rate of the one-cycle schedule.")] = DEFAULT_LR,
) -> None:
    require_suffix(out, (".pt",), "--out")
    for given in (coarse_from, init):
        if given is not None and not given.is_file():
            raise CtendoError("weights not found", given)
    if generator_frames + n_frames < 8:
        raise typer.BadParameter("give at least 8 frames in all", param_hint="--generator-frames")
    ct_paths = _background_cts(background_ct)
    from ctendo_cli.phantom.xray_random import GENERATOR_VERSION
    from ctendo_cli.vision import heatmap_train
    from ctendo_cli.vision.config import load_detect_config

    parts, ps, ss = [], [], []
    if generator_frames:
        key = f"generator-v{GENERATOR_VERSION}-{generator_frames}-s{seed}-h{generator_heads}-j{jobs}-ct{_ct_key(ct_paths)}"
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
            "background_ct": list(ct_paths), "generator_version": GENERATOR_VERSION,
            "coarse_from": str(coarse_from) if coarse_from else None, "init": str(init) if init else None,
            "hard_frames": hard_frames, "fine_epochs": fine_epochs, "lr": lr}
    rep_c, rep_f = heatmap_train.train_heatmap(samples, out, epochs=epochs, seed=seed, threads=threads,
                                               max_steps=max_steps, mine_frames=mine_frames, jobs=jobs,
                                               candidates=candidates, n_heads=generator_heads,
                                               coarse_from=coarse_from, init=init, hard_frames=hard_frames,
                                               fine_epochs=fine_epochs, lr=lr, meta=meta, log=console.note)
    coarse = f"coarse net {_report(rep_c)}" if rep_c else f"coarse net from {coarse_from}"
    console.note(f"trained: {coarse}; fine net {_report(rep_f)}")
    console.result(str(out))


@app.command("calibrate-tip-heatmap", help=(
    "Calibrate the heat-map detector's confidence: map its raw heat-map peak to the fraction of "
    "labelled frames whose tip it finds within 3 px (isotonic regression), then fit a logistic "
    "model of the same over that and the measures of the tube path from the border to the tip "
    "(gaps, shape, cross-sections, mask cover), both stored in the weights file. Frames: an "
    "X-ray frames .npz with truth (ctendo simulate xray) or any frames detect-tip reads with "
    "--truth tips.json (detect-tip's output, corrected by hand), else the randomised generator's own "
    "stream; --n-frames adds C-arm simulator frames of the training phantoms to either.\n\n"
    "Example (the shipped weights): ctendo calibrate-tip-heatmap --weights "
    "ctendo_cli/vision/weights/tip_heatmap.pt --generator-frames 2000 --seed 21 --candidates 4"))
def calibrate_tip_heatmap_cmd(
    weights: Annotated[Path, typer.Option("--weights", help="Weights file of train-tip-heatmap (updated in place).")],
    frames: Annotated[Optional[Path], typer.Option(
        "--frames", help="Labelled frames: an X-ray frames .npz with tip_uv and has_scope, or anything "
        "detect-tip reads with --truth (default: generator frames).")] = None,
    truth: Annotated[Optional[Path], typer.Option(
        "--truth", help="The true tips of --frames: a tips JSON as detect-tip writes it, corrected by hand "
        "(found false where no scope is in view).")] = None,
    generator_frames: Annotated[int, typer.Option("--generator-frames", min=1, max=limits.MAX_TRAIN_FRAMES)] = 1000,
    n_frames: Annotated[int, typer.Option(
        "--n-frames", min=0, max=limits.MAX_TRAIN_FRAMES,
        help="Also this many C-arm simulator frames (the closed loop's renderer) of --phantom-seeds "
        "and --synthetic-seeds.")] = 0,
    phantom_seeds: _PhantomSeeds = TRAIN_PHANTOM_SEEDS,
    synthetic_seeds: _SyntheticSeeds = TRAIN_SYNTHETIC_SEEDS,
    seed: Annotated[int, typer.Option("--seed", help="The generator's and the simulator's seed (keep apart from "
                                      "training and eval-detect).")] = 21,
    pixel_mm: Annotated[Optional[float], typer.Option(
        "--pixel-mm", min=PIXEL_MM_RANGE[0], max=PIXEL_MM_RANGE[1],
        help="Pixel size of --frames (default: the file's recorded one).")] = None,
    path_model: Annotated[bool, typer.Option(
        "--path-model/--no-path-model",
        help="Also fit the tube-path model (slower to run; without it the peak's table alone is the confidence).")] = True,
    candidates: Annotated[Optional[int], typer.Option(
        "--candidates", min=1, max=32,
        help="Coarse peaks the detector's fine net judges per frame from now on (default: the "
        "weights' own; the calibration holds for this number).")] = None,
) -> None:
    require_suffix(weights, (".pt",), "--weights")
    if truth is not None and frames is None:
        raise typer.BadParameter("--truth needs --frames", param_hint="--truth")
    import itertools

    import numpy as np
    import torch

    from ctendo_cli.vision import heatmap_calibrate
    from ctendo_cli.vision.config import load_detect_config
    from ctendo_cli.vision.heatmap import HeatmapLocator

    torch.set_num_threads(1)
    cfg = load_detect_config()
    # a stale calibration is what this replaces; the coarse input bounded as detect-tip bounds it
    locator = HeatmapLocator.load(weights, calibrated=False, coarse_max_px=cfg.heatmap_coarse_max_px)
    if candidates is not None:
        locator.candidates = candidates
    if frames is not None:
        source = heatmap_calibrate.labelled_frames(frames, pixel_mm=pixel_mm, invert=cfg.invert,
                                                   scope_diameter_mm=2 * cfg.scope_radius_mm, truth=truth)
    else:
        source = heatmap_calibrate.generator_frames(generator_frames, seed)
    if n_frames:
        pool, _, _ = _training_pool(phantom_seeds, synthetic_seeds)
        from ctendo_cli.vision.heatmap_train import simulator_frames

        source = itertools.chain(source, simulator_frames(pool, n_frames, seed, radius_mm=cfg.scope_radius_mm))
    with console.status("calibrating"):
        table = heatmap_calibrate.calibrate(locator, source, path_model=path_model, config=cfg, log=console.note)
    heatmap_calibrate.write_calibration(weights, table, candidates=locator.candidates)
    p = np.asarray(table["p"])
    console.note(f"{table['n']} frames; {len(p)} knots, confidence {p[0]:.2f} (lowest peak) to {p[-1]:.2f} (highest)")
    if "path_model" in table:
        from ctendo_cli.vision.tube_path import FEATURES

        w = table["path_model"]["weights"]
        console.note("path model: " + ", ".join(f"{k} {v:+.2f}" for k, v in
                                                 zip(("confidence", *FEATURES, "bias"), w)))
    console.result(str(weights))
