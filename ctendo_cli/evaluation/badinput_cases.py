"""The bad-input corpus (:mod:`ctendo_cli.evaluation.badinput`): every command, every input
kind, broken in the ways real files and hands break them.

Families, applied to each input of each command that reads it:

- any file: missing, a folder in its place, empty, truncated, random bytes, another artifact;
- NPZ artifacts: each required array of the wrong rank, of text, complex or boolean dtype,
  with NaN or Inf, missing; a corrupt or foreign ``__meta__``; a pickled object array;
- JSON artifacts: not JSON, not an object, a wrong or missing schema, a missing key, NaN or
  text in a number, a transform that is not rigid or not 4 x 4;
- Slicer markups: text coordinates, NaN, a missing landmark, no control points;
- DICOM series / NIfTI: NaN rescale, missing pixels, slices of another size, a stray file,
  NaN voxels, a singular affine;
- flags: negative seeds, counts and sizes past any memory, NaN / Inf / negative lengths,
  unknown choices, an output name taken by a folder, an output folder that is a file;
- ``--config``: binary, an unknown section or key, a value of the wrong type.
"""

from __future__ import annotations

import numpy as np

from ctendo_cli.evaluation.badinput import Case, both, edit_json, edit_npz, make_dir, remove, write_text
from ctendo_cli.evaluation.badinput_families import (
    CMD, GARBAGE, _case, _flag, _any_file, _npz_family, _set, _with_nan, _json_family,
    _json_nan, _markups_family, _transform, _scaled, _singular, _dicom_family, _nifti_family,
    _path_through_wall, _other_grid, _config_case, _frames_json_rigid, _run_joints,
    _output_taken, _outdir_is_file, _existing_output, _markers_nan, _markers_one_point,
    _collinear_points, _sweep_cases, _frame_file_cases)


def _dicom_frame_spacing(name: str, spacing: list) -> Case:
    """detect-tip on one slice of the CT series as a DICOM frame whose PixelSpacing is
    ``spacing``: exit 1 naming the slice (no pixel size from a broken spacing)."""
    def prep(d) -> None:
        import warnings

        import pydicom

        f = sorted((d / "ct").glob("*.dcm"))[0]
        with warnings.catch_warnings():  # pydicom warns about the value the case writes
            warnings.simplefilter("ignore")
            ds = pydicom.dcmread(f)
            ds.PixelSpacing = spacing
            ds.save_as(f)
        f.rename(d / "frame.dcm")

    return Case(f"detect-tip/pixel-dicom-spacing-{name}", ["detect-tip", "{c}/frame.dcm", "--out", "{c}/out/tips.json"],
                ("ct",), prep, ("frame.dcm",))


def _copy_shipped_heatmap(d) -> None:
    """The shipped heat-map weights as ``w.pt`` (calibrate-tip-heatmap updates its file in place)."""
    import shutil

    from ctendo_cli.vision.heatmap import DEFAULT_HEATMAP_WEIGHTS

    shutil.copy(DEFAULT_HEATMAP_WEIGHTS, d / "w.pt")


# ----------------------------------------------------------------------------- the corpus
def _cases() -> list[Case]:
    c: list[Case] = []
    # cavity.npz through landmarks and plan
    c += _any_file("landmarks", "cavity.npz", "calib-data.npz", short=True)
    c += _npz_family("landmarks", "cavity.npz", {"mask": 3, "sdf_mm": 3, "ijk_to_lps": 2}, short_first=True)
    c += _npz_family("plan", "cavity.npz", {"sdf_mm": 3, "ijk_to_lps": 2})
    c += [
        _case("cavity-singular-affine", "plan", edit_npz("cavity.npz", _set("ijk_to_lps", _singular)), ("cavity.npz",), short=True),
        _case("cavity-affine-3x3", "plan", edit_npz("cavity.npz", _set("ijk_to_lps", lambda m: m[:3, :3])), ("cavity.npz",)),
        _case("cavity-mask-other-grid", "plan", _other_grid, ("cavity.npz",), short=True),
        _case("cavity-complex-sdf", "plan", edit_npz("cavity.npz", _set("sdf_mm", lambda a: a.astype(np.complex64))), ("cavity.npz",)),
        _case("cavity-affine-bottom-row", "plan", edit_npz("cavity.npz", _set("ijk_to_lps", lambda m: np.vstack([m[:3], [1, 0, 0, 1]]))), ("cavity.npz",)),
    ]
    c += _any_file("plan", "landmarks.mrk.json", "frames.json")
    c += _markups_family("plan", "landmarks.mrk.json")
    c += [_flag("plan", "--seed", "-1", short=True), _flag("plan", "--time-budget", "nan"),
          _flag("plan", "--time-budget", "1e9"), _flag("plan", "--step", "0"), _flag("plan", "--step", "inf"),
          _flag("plan", "--d-o", "nan"), _flag("plan", "--d-o", "-1"), _flag("plan", "--scope-radius", "-2"),
          _flag("plan", "--planner", "astar"),
          _case("nostril-label-absent", "plan", None, ("nose", "--nostril-label"), extra=["--nostril-label", "nose"]),
          _output_taken("plan", "out/path.json", short=True), _output_taken("plan", "out/path.ply"),
          _output_taken("plan", "out/path.mrk.json"),
          _existing_output("plan", "out/path.json", "cavity.npz", remove("landmarks.mrk.json"))]
    c += [_flag("landmarks", "--side", "up"), _flag("landmarks", "--target-rule", "best"),
          _case("reference-text-coords", "landmarks",
                edit_json("landmarks.mrk.json", lambda d: d["markups"][0]["controlPoints"][0].__setitem__("position", ["a", 1, 2])),
                ("landmarks.mrk.json",), extra=["--reference", "{c}/landmarks.mrk.json"],
                uses=("cavity.npz", "landmarks.mrk.json")),
          _output_taken("landmarks", "out/lm.mrk.json"), _output_taken("landmarks", "out/lm.json")]
    # path.json through simulate markers / image-points / xray and run-control
    c += _any_file("markers", "path.json", "frames.json")
    c += _json_family("markers", "path.json", "waypoints_lps", ("waypoints_lps", 3, 1), short_first=True)
    c += [
        _case("path-nonrigid-ct-from-plane", "xray", _transform("path.json", ("ct_from_plane",), _scaled), ("path.json",), short=True),
        _case("path-singular-ct-from-plane", "markers", _transform("path.json", ("ct_from_plane",), _singular), ("path.json",)),
        _case("path-ct-from-plane-3x4", "image-points", _transform("path.json", ("ct_from_plane",), lambda m: m[:3]), ("path.json",)),
        _case("path-waypoints-2d", "image-points", _transform("path.json", ("waypoints_lps",), lambda m: m[:, :2]), ("path.json",)),
        _case("path-one-waypoint", "markers", _transform("path.json", ("waypoints_lps",), lambda m: m[:1]), ("path.json",)),
        _case("path-waypoints-mismatch", "run-control", _transform("path.json", ("waypoints_plane",), lambda m: m[:-4]), ("path.json",)),
    ]
    c += [_flag("markers", "--seed", "-1", short=True), _flag("markers", "--fle-mm", "inf"),
          _flag("markers", "--fle-mm", "nan"), _flag("markers", "--fle-mm", "-0.5"), _flag("markers", "--frames", "1000000000"),
          _flag("markers", "--frames", "0"), _flag("markers", "--fle-static-mm", "nan"),
          _case("robot-urdf-missing", "markers", None, ("none.urdf", "--robot-urdf"),
                extra=["--robot-urdf", "{c}/none.urdf"]),
          _case("robot-urdf-garbage", "markers", write_text("robot.urdf", "<robot><link"), ("robot.urdf",),
                extra=["--robot-urdf", "{c}/robot.urdf"]),
          _output_taken("markers", "out/markers.json")]
    c += [_flag("image-points", "--seed", "-1"), _flag("image-points", "--noise-px", "nan"),
          _flag("image-points", "--noise-px", "-1"), _flag("image-points", "--n-outliers", "1000000000"),
          _flag("image-points", "--n-outliers", "-3"), _flag("image-points", "--pitch-mm", "0"),
          _flag("image-points", "--pitch-mm", "inf"), _output_taken("image-points", "out/ip.json")]
    c += [_flag("xray", "--seed", "-1", short=True), _flag("xray", "--n-frames", "1000000000", short=True),
          _flag("xray", "--n-frames", "0"), _flag("xray", "--n-frames", "1e9"), _flag("xray", "--radius-mm", "nan"),
          _flag("xray", "--radius-mm", "-1"), _flag("xray", "--no-scope-fraction", "2"),
          _flag("xray", "--no-scope-fraction", "nan"),
          _case("out-frames-taken", "xray", make_dir("out/frames.npz"), ("frames.npz",)),
          _outdir_is_file("xray")]
    c += _dicom_family("xray")[:3]
    # register
    c += _any_file("register", "markers.json", "path.json", short=True)
    c += _json_family("register", "markers.json", "bodies", ("q_measured", 2))
    c += [_flag("register", "--fle-mm", "inf", short=True), _flag("register", "--fle-mm", "nan"),
          _flag("register", "--fle-mm", "0"), _flag("register", "--outlier-threshold-mm", "-1"),
          _flag("register", "--outlier-threshold-mm", "nan"),
          _case("robot-urdf-garbage", "register", write_text("robot.urdf", GARBAGE), ("robot.urdf",),
                extra=["--robot-urdf", "{c}/robot.urdf"]),
          _case("markers-nan-point", "register", _markers_nan, ("markers.json",), short=True),
          _case("markers-body-one-point", "register", _markers_one_point, ("markers.json",)),
          _output_taken("register", "out/frames.json", short=True), _output_taken("register", "out/base_from_carm.tfm"),
          _outdir_is_file("register")]
    # calibrate
    c += _any_file("calibrate", "calib-data.npz", "cavity.npz")
    c += _npz_family("calibrate", "calib-data.npz", {"q_cmd": 2, "tip_marker_camera": 2, "base_markers_camera": 3},
                     short_first=True)
    c += [_case("calib-data-rows-mismatch", "calibrate",
                edit_npz("calib-data.npz", _set("tip_marker_camera", lambda a: a[:-5])), ("calib-data.npz",)),
          _case("calib-data-joints-7", "calibrate", edit_npz("calib-data.npz", _set("q_cmd", lambda a: a[:, :7])),
                ("calib-data.npz",)),
          _flag("calibrate", "--noise-mm", "nan"), _flag("calibrate", "--noise-mm", "-1"), _flag("calibrate", "--loss", "l7"),
          _output_taken("calibrate", "out/calibration.json")]
    c += [_flag("calib-data", "--n-cycles", "1000000000", short=True), _flag("calib-data", "--n-cycles", "0"),
          _flag("calib-data", "--seed", "-1"), _flag("calib-data", "--noise-mm", "nan"),
          _flag("calib-data", "--noise-mm", "-1"), _flag("calib-data", "--hysteresis-deg", "inf"),
          _flag("calib-data", "--n-combined", "1000000000"), _output_taken("calib-data", "out/cd.npz")]
    # image map
    c += _any_file("image-map", "image-points.json", "path.json")
    c += _json_family("image-map", "image-points.json", "image_px", ("image_px", 0, 1), short_first=True)
    c += [_case("image-points-count-mismatch", "image-map",
                _transform("image-points.json", ("plane_mm",), lambda m: m[:-3]), ("image-points.json",)),
          _case("image-points-three", "image-map", both(_transform("image-points.json", ("plane_mm",), lambda m: m[:3]),
                                                       _transform("image-points.json", ("image_px",), lambda m: m[:3])),
                ("image-points.json",)),
          _case("image-points-collinear", "image-map", _collinear_points, ("image-points.json",)),
          _flag("image-map", "--ransac-threshold-px", "nan"), _flag("image-map", "--ransac-threshold-px", "-1"),
          _flag("image-map", "--seed", "-1"), _output_taken("image-map", "out/image_map.json")]
    # detect-tip
    c += _any_file("detect-tip", "xray.npz", "cavity.npz", short=True)
    c += [_case("images-nan", "detect-tip", edit_npz("xray.npz", _set("images", _with_nan)), ("xray.npz",), short=True),
          _case("images-rank-2", "detect-tip", edit_npz("xray.npz", _set("images", lambda a: a[0])), ("xray.npz",)),
          _case("images-text", "detect-tip", edit_npz("xray.npz", _set("images", lambda a: a.astype(str)[:, :4, :4])), ("xray.npz",)),
          _case("images-complex", "detect-tip", edit_npz("xray.npz", _set("images", lambda a: a.astype(np.complex64))), ("xray.npz",)),
          _case("images-empty", "detect-tip", edit_npz("xray.npz", _set("images", lambda a: a[:0])), ("xray.npz",)),
          _case("images-tiny", "detect-tip", edit_npz("xray.npz", _set("images", lambda a: a[:, :3, :3])), ("xray.npz",)),
          _case("images-huge-rank", "detect-tip", edit_npz("xray.npz", _set("images", lambda a: a[None])), ("xray.npz",)),
          _case("images-missing", "detect-tip", edit_npz("xray.npz", lambda z: z.pop("images")), ("xray.npz",)),
          _case("meta-corrupt", "detect-tip", edit_npz("xray.npz", _set("__meta__", lambda a: np.array("{{"))), ("xray.npz",)),
          _flag("detect-tip", "--fps", "nan"), _flag("detect-tip", "--fps", "-5"), _flag("detect-tip", "--method", "magic"),
          _case("overlays-is-file", "detect-tip", write_text("ov", "x"), ("ov", "--overlays"), extra=["--overlays", "{c}/ov"]),
          _output_taken("detect-tip", "out/tips.json", short=True)]
    # detect-tip's pixel size: the flags, the image map, a DICOM frame's spacing
    c += [_flag("detect-tip", "--pixel-mm", "nan", short=True), _flag("detect-tip", "--pixel-mm", "0"),
          _flag("detect-tip", "--pixel-mm", "-1"), _flag("detect-tip", "--pixel-mm", "inf"),
          _case("pixel-image-map-missing", "detect-tip", None, ("none.json",), extra=["--image-map", "{c}/none.json"]),
          _case("pixel-image-map-garbage", "detect-tip", write_text("image_map.json", GARBAGE), ("image_map.json",),
                extra=["--image-map", "{c}/image_map.json"], short=True),
          _case("pixel-image-map-nan", "detect-tip", _json_nan("image_map.json", ("plane_from_image", 0, 0)),
                ("image_map.json",), extra=["--image-map", "{c}/image_map.json"],
                uses=("xray.npz", "image_map.json")),
          _case("pixel-image-map-wrong-unit", "detect-tip",  # mm/px x 1000: micrometres taken for mm
                _transform("image_map.json", ("plane_from_image",), lambda m: np.vstack([m[:2] * 1000, m[2:]])),
                ("image_map.json",), extra=["--image-map", "{c}/image_map.json"],
                uses=("xray.npz", "image_map.json")),
          _dicom_frame_spacing("zero", [0, 0]), _dicom_frame_spacing("nan", ["NaN", "0.5"]),
          _dicom_frame_spacing("negative", [-0.5, 0.5])]
    # run-control
    c += [_case("path-through-wall", "run-control", _path_through_wall, ("path.json", "waypoint"), short=True)]
    for rel, other in (("path.json", "frames.json"), ("cavity.npz", "calib-data.npz"), ("frames.json", "path.json"),
                       ("calibration.json", "frames.json")):
        c += _any_file("run-control", rel, other, short=rel == "frames.json")
    c += _npz_family("run-control", "cavity.npz", {"sdf_mm": 3})
    c += _json_family("run-control", "frames.json", "transforms", ("transforms", 0, "matrix"))
    c += _json_family("run-control", "calibration.json", "k_c", ("k_c", 1), short_first=True)
    c += [_case("frames-nonrigid", "run-control", _frames_json_rigid(_scaled), ("frames.json",), short=True),
          _case("frames-singular", "run-control", _frames_json_rigid(_singular), ("frames.json",)),
          _case("calibration-k-c-short", "run-control", _transform("calibration.json", ("k_c",), lambda a: a[:2]),
                ("calibration.json",)),
          _case("cavity-other-grid", "run-control", _other_grid, ("cavity.npz",)),
          _flag("run-control", "--seed", "-1", short=True), _flag("run-control", "--dt-ms", "nan"),
          _flag("run-control", "--max-time", "nan"), _flag("run-control", "--max-time", "inf"),
          _flag("run-control", "--max-time", "1e12"), _flag("run-control", "--fps", "inf"),
          _flag("run-control", "--latency-ms", "nan"), _flag("run-control", "--dropout-rate", "nan"),
          _flag("run-control", "--latency-spike-ms", "inf"), _flag("run-control", "--stuck-joint", "99"),
          _flag("run-control", "--stuck-joint", "-1"), _flag("run-control", "--solver", "cplex"),
          _flag("run-control", "--plant", "ros"), _flag("run-control", "--feedback", "psychic"),
          _flag("run-control", "--port", "70000"), _flag("run-control", "--port", "-1"),
          _output_taken("run-control", "out/run.npz", short=True), _output_taken("run-control", "out/run.json"),
          _outdir_is_file("run-control")]
    c += [_case("image-map-missing", "run-control-image", remove("image_map.json"), ("image_map.json",)),
          _case("image-map-nan", "run-control-image", _json_nan("image_map.json", ("plane_from_image", 0, 0)),
                ("image_map.json",), short=True),
          _case("image-map-singular", "run-control-image",
                _transform("image_map.json", ("plane_from_image",), lambda m: np.zeros_like(m)), ("image_map.json",)),
          _case("ct-nan-rescale", "run-control-image", _dicom_family("xray")[0].prepare, ("RescaleSlope", "slice_0005"))]
    # evaluate
    c += _any_file("evaluate", "run.npz", "cavity.npz", short=True)
    c += _npz_family("evaluate", "run.npz", {"q": 2, "base_from_phantom_true": 2, "t_s": 1})
    c += [_case("run-7-joints", "evaluate", edit_npz("run.npz", _run_joints(7)), ("run.npz",), short=True),
          _case("run-empty", "evaluate", edit_npz("run.npz", lambda z: [z.__setitem__(k, v[:0]) for k, v in list(z.items())
                                                                       if k != "__meta__" and v.ndim and len(v) == len(z["t_s"])]),
                ("run.npz",)),
          _flag("evaluate", "--n-waypoints", "0"), _flag("evaluate", "--n-waypoints", "-1"),
          _flag("evaluate", "--n-waypoints", "1000000000"), _flag("evaluate", "--mm-per-px", "nan"),
          _flag("evaluate", "--clearance-threshold", "nan", short=True), _flag("evaluate", "--clearance-threshold", "inf"),
          _flag("evaluate", "--path-tolerance", "-1"),
          _case("path-missing", "evaluate", remove("path.json"), ("path.json",)),
          _output_taken("evaluate", "out/metrics.json", short=True), _output_taken("evaluate", "out/report.md"),
          _outdir_is_file("evaluate")]
    # segment-ct
    c += _dicom_family("segment-ct")
    c += _nifti_family()
    c += [_flag("segment-ct", "--threshold-hu", "nan", short=True), _flag("segment-ct", "--threshold-hu", "inf"),
          _case("series-absent", "segment-ct", None, ("--series", "no-such-series"), extra=["--series", "no-such-series"]),
          _case("landmarks-text-coords", "segment-ct",
                edit_json("landmarks.mrk.json", lambda d: d["markups"][0]["controlPoints"][0].__setitem__("position", ["a", 1, 2])),
                ("landmarks.mrk.json",), extra=["--landmarks", "{c}/landmarks.mrk.json"],
                uses=("ct", "landmarks.mrk.json")),
          _case("ct-missing", "segment-ct", remove("ct"), ("ct",)),
          _case("ct-is-file", "segment-ct", both(remove("ct"), write_text("ct", "x")), ("ct",)),
          _output_taken("segment-ct", "out/cavity.npz", short=True), _output_taken("segment-ct", "out/walls.ply"),
          _outdir_is_file("segment-ct")]
    # phantom
    c += [_flag("phantom", "--seed", "-1", short=True), _flag("phantom", "--size", "100000", name="size-1e5"),
          Case("phantom/size-1e5x3", ["phantom", "--out-dir", "{c}/out", "--size", "100000", "100000", "100000"],
               (), None, ("--size",), True),
          _flag("phantom", "--spacing", "nan"), _flag("phantom", "--spacing", "0"),
          _flag("phantom", "--ostium-diameter", "inf"), _flag("phantom", "--polyps", "-1"),
          Case("phantom/size-negative", ["phantom", "--out-dir", "{c}/out", "--size", "-5", "10", "10"], (), None, ("--size",)),
          _output_taken("phantom", "out/truth.npz"), _outdir_is_file("phantom")]
    # a good output already in place stays byte-identical when the run fails
    c += [_existing_output("register", "out/frames.json", "path.json", write_text("markers.json", "{")),
          _existing_output("run-control", "out/run.json", "frames.json", _path_through_wall),
          _existing_output("evaluate", "out/metrics.json", "path.json", edit_npz("run.npz", _run_joints(7))),
          _existing_output("detect-tip", "out/tips.json", "xray.npz", edit_npz("xray.npz", _set("images", _with_nan))),
          _existing_output("landmarks", "out/lm.mrk.json", "cavity.npz", edit_npz("cavity.npz", _set("sdf_mm", _with_nan))),
          _existing_output("calibrate", "out/calibration.json", "calib-data.npz",
                           edit_npz("calib-data.npz", _set("q_cmd", _with_nan))),
          _existing_output("image-map", "out/image_map.json", "image-points.json", write_text("image-points.json", "[]"))]
    # sweep files, training, other configs and frame files
    c += _sweep_cases() + _frame_file_cases() + [
        Case("train-tip/n-frames-1e9", ["train-tip", "--out", "{c}/out/w.pt", "--n-frames", "1000000000"],
             (), None, ("--n-frames",)),
        Case("train-tip/epochs-0", ["train-tip", "--out", "{c}/out/w.pt", "--epochs", "0"], (), None, ("--epochs",)),
        Case("train-tip/threads-0", ["train-tip", "--out", "{c}/out/w.pt", "--threads", "0"], (), None, ("--threads",)),
        Case("train-tip-heatmap/no-frames", ["train-tip-heatmap", "--out", "{c}/out/w.pt", "--generator-frames", "0",
                                             "--n-frames", "0"], (), None, ("--generator-frames",)),
        Case("train-tip-heatmap/coarse-from-missing", ["train-tip-heatmap", "--out", "{c}/out/w.pt", "--coarse-from",
                                                       "{c}/none.pt"], (), None, ("none.pt",)),
        Case("train-tip-heatmap/out-not-pt", ["train-tip-heatmap", "--out", "{c}/out/w.txt"], (), None, ("--out",)),
        Case("calibrate-tip-heatmap/weights-missing", ["calibrate-tip-heatmap", "--weights", "{c}/none.pt"], (), None,
             ("none.pt",)),
        Case("calibrate-tip-heatmap/weights-garbage", ["calibrate-tip-heatmap", "--weights", "{c}/w.pt"], (),
             write_text("w.pt", GARBAGE), ("w.pt",)),
        Case("calibrate-tip-heatmap/frames-nan", ["calibrate-tip-heatmap", "--weights", "{c}/w.pt", "--frames", "{c}/xray.npz"],
             ("xray.npz",), both(_copy_shipped_heatmap, edit_npz("xray.npz", _set("images", _with_nan))), ("xray.npz",)),
        Case("calib-data/robot-urdf-garbage", ["simulate", "calib-data", "--out", "{c}/out/cd.npz",
                                               "--robot-urdf", "{c}/robot.urdf"], (),
             write_text("robot.urdf", GARBAGE), ("robot.urdf",)),
        Case("calibrate/endoscope-config-garbage", [*CMD["calibrate"][0], "--endoscope-config", "{c}/e.toml"],
             CMD["calibrate"][1], write_text("e.toml", "this = is = not toml"), ("e.toml",)),
        Case("plan/endoscope-config-unknown-key", [*CMD["plan"][0], "--endoscope-config", "{c}/e.toml"],
             CMD["plan"][1], write_text("e.toml", "scope_diametre_mm = 3.0\n"), ("scope_diametre_mm", "e.toml")),
        Case("plan/endoscope-config-missing", [*CMD["plan"][0], "--endoscope-config", "{c}/none.toml"],
             CMD["plan"][1], None, ("none.toml",)),
    ]
    # --config
    c += [_config_case("binary", GARBAGE, ("user.toml",), short=True),
          _config_case("unknown-section", "[pln]\nstep_mm = 2.0\n", ("pln", "user.toml"), short=True),
          _config_case("unknown-key", "[plan]\nstepp_mm = 2.0\n", ("stepp_mm",)),
          _config_case("wrong-type", "[plan]\ntime_budget_s = \"fast\"\n", ("time_budget_s",)),
          _config_case("nan-value", "[plan]\ntime_budget_s = nan\n", ("time_budget_s",)),
          _config_case("not-a-table", "plan = 3\n", ("plan",)),
          _config_case("control-nan", "[control]\ndt_s = nan\n", ("dt_s", "control"), cmd="run-control"),
          Case("config/missing-file", ["--config", "{c}/nope.toml", *CMD["plan"][0]], CMD["plan"][1], None, ("nope.toml",))]
    return c


CASES: list[Case] = _cases()
SHORT: list[Case] = [c for c in CASES if c.short]
