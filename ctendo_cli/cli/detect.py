"""`ctendo detect-tip`, `ctendo simulate xray`, `ctendo simulate image-points` (issue #6): the
endoscope tip in intraoperative C-arm images (training the detectors' nets:
:mod:`ctendo_cli.cli.train_tip`). Glue only; the maths lives in
:mod:`ctendo_cli.vision` and :mod:`ctendo_cli.phantom.xray`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ctendo_cli.cli import console
from ctendo_cli.cli import limits
from ctendo_cli.cli.app import app, simulate_app
from ctendo_cli.cli.common import int_list, require_detect_method, require_suffix
from ctendo_cli.errors import CtendoError
from ctendo_cli.vision.pixel_size import PIXEL_MM_RANGE, pixel_source, pixel_sizes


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
    "Find the endoscope tip in C-arm frames (default method: configs/detect.toml's, the heat-map "
    "nets; --method skeleton: the paper's segment -> skeleton -> endpoint).\n\n"
    "Input: a PNG (8/16-bit), a TIFF (8/16-bit or float; one frame per page), a JPEG, an NPY "
    "image or (N, H, W) stack, a folder of them, an X-ray frames .npz, or a (multi-frame) "
    "DICOM; colour is read as grey. Writes tips.json (u, v sub-pixel, confidence, "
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
        "--method", help="heatmap | classic | learned | skeleton | plugin (default from configs/detect.toml).")] = None,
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

            pool += simulator_pool(int_list(phantom_seeds, "--phantom-seeds"), setup=setup, config=cfg)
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
