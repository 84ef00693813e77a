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

import json
from pathlib import Path

import numpy as np

from ctendo_cli.evaluation.badinput import (Case, both, edit_json, edit_npz, make_dir, remove, truncate,
                                            write_text)

GARBAGE = bytes(range(256)) * 8

# ----------------------------------------------------------------------------- command lines
CMD = {
    "landmarks": (["landmarks", "{c}/cavity.npz", "--out", "{c}/out/lm.mrk.json"], ("cavity.npz",)),
    "plan": (["plan", "{c}/cavity.npz", "--landmarks", "{c}/landmarks.mrk.json", "--out", "{c}/out/path.json"],
             ("cavity.npz", "landmarks.mrk.json")),
    "register": (["register", "{c}/markers.json", "--path", "{c}/path.json", "--out-dir", "{c}/out"],
                 ("markers.json", "path.json")),
    "calibrate": (["calibrate", "{c}/calib-data.npz", "--out", "{c}/out/calibration.json"], ("calib-data.npz",)),
    "image-map": (["calibrate", "image-map", "{c}/image-points.json", "--out", "{c}/out/image_map.json"],
                  ("image-points.json",)),
    "detect-tip": (["detect-tip", "{c}/xray.npz", "--out", "{c}/out/tips.json"], ("xray.npz",)),
    "run-control": (["run-control", "--path", "{c}/path.json", "--cavity", "{c}/cavity.npz", "--frames",
                     "{c}/frames.json", "--calibration", "{c}/calibration.json", "--feedback", "kinematic",
                     "--max-time", "2", "--out-dir", "{c}/out"],
                    ("path.json", "cavity.npz", "frames.json", "calibration.json")),
    "run-control-image": (["run-control", "--path", "{c}/path.json", "--cavity", "{c}/cavity.npz", "--frames",
                           "{c}/frames.json", "--calibration", "{c}/calibration.json", "--ct", "{c}/ct",
                           "--image-map", "{c}/image_map.json", "--max-time", "2", "--out-dir", "{c}/out"],
                          ("path.json", "cavity.npz", "frames.json", "calibration.json", "ct", "image_map.json")),
    "evaluate": (["evaluate", "{c}/run.npz", "--path", "{c}/path.json", "--out-dir", "{c}/out"],
                 ("run.npz", "path.json")),
    "xray": (["simulate", "xray", "--ct", "{c}/ct", "--path", "{c}/path.json", "--n-frames", "1", "--no-png",
              "--out-dir", "{c}/out"], ("ct", "path.json")),
    "markers": (["simulate", "markers", "--path", "{c}/path.json", "--out", "{c}/out/markers.json"], ("path.json",)),
    "image-points": (["simulate", "image-points", "--path", "{c}/path.json", "--out", "{c}/out/ip.json"],
                     ("path.json",)),
    "segment-ct": (["segment-ct", "{c}/ct", "--out-dir", "{c}/out"], ("ct",)),
    "calib-data": (["simulate", "calib-data", "--n-cycles", "1", "--out", "{c}/out/cd.npz"], ()),
    "phantom": (["phantom", "--out-dir", "{c}/out"], ()),
}


def _case(name, cmd, prepare=None, names=(), *, extra=(), argv=None, uses=None, short=False) -> Case:
    base_argv, base_uses = CMD[cmd]
    a = list(argv if argv is not None else base_argv) + list(extra)
    u = tuple(uses if uses is not None else base_uses)
    return Case(f"{cmd}/{name}", a, u, prepare, tuple(names), short)


def _flag(cmd, flag, value, *, name=None, short=False) -> Case:
    """``cmd`` with ``flag value`` appended (or replacing its value where present)."""
    base_argv, uses = CMD[cmd]
    a = list(base_argv)
    if flag in a:
        a[a.index(flag) + 1] = value
    else:
        a += [flag, value]
    return Case(f"{cmd}/{name or (flag.lstrip('-') + '=' + value)}", a, tuple(uses), None, (flag,), short)


# ----------------------------------------------------------------------------- file families
def _any_file(cmd: str, rel: str, other: str | None, *, short=False) -> list[Case]:
    """Breakages every file input shares."""
    n = Path(rel).name
    out = [
        _case(f"{rel}-missing", cmd, remove(rel), (n,), short=short),
        _case(f"{rel}-is-folder", cmd, both(remove(rel), make_dir(rel)), (n,)),
        _case(f"{rel}-empty", cmd, write_text(rel, b""), (n,), short=short),
        _case(f"{rel}-truncated", cmd, truncate(rel, 0.5), (n,)),
        _case(f"{rel}-garbage", cmd, write_text(rel, GARBAGE), (n,)),
    ]
    if other:
        out.append(_case(f"{rel}-is-{other}", cmd, _swap(rel, other), (n,), uses=CMD[cmd][1] + (other,)))
    return out


def _swap(rel: str, other: str):
    def prep(d: Path) -> None:
        (d / rel).write_bytes((d / other).read_bytes())
    return prep


def _npz_family(cmd: str, rel: str, arrays: dict[str, int], *, short_first=False) -> list[Case]:
    """NPZ breakages: ``arrays`` maps each array checked to its rank."""
    n = Path(rel).name
    out = []
    for i, (key, rank) in enumerate(arrays.items()):
        s = short_first and i == 0
        out += [
            _case(f"{rel}-{key}-rank", cmd, edit_npz(rel, _set(key, lambda a: np.asarray(a).reshape(-1)[:5]
                                                                if rank != 1 else np.zeros((2, 2, 2)))), (n,), short=s),
            _case(f"{rel}-{key}-nan", cmd, edit_npz(rel, _set(key, _with_nan)), (n,), short=s),
            _case(f"{rel}-{key}-text", cmd, edit_npz(rel, _set(key, lambda a: np.asarray(a).astype(str))), (n,)),
            _case(f"{rel}-{key}-complex", cmd, edit_npz(rel, _set(key, lambda a: np.asarray(a) * (1 + 1j))), (n,)),
            _case(f"{rel}-{key}-missing", cmd, edit_npz(rel, lambda z, k=key: z.pop(k)), (n,)),
        ]
    out += [
        _case(f"{rel}-meta-corrupt", cmd, edit_npz(rel, _set("__meta__", lambda a: np.array("{not json"))), (n,),
              short=short_first),
        _case(f"{rel}-meta-list", cmd, edit_npz(rel, _set("__meta__", lambda a: np.array("[1, 2]"))), (n,)),
        _case(f"{rel}-meta-missing", cmd, edit_npz(rel, lambda z: z.pop("__meta__")), (n,)),
        _case(f"{rel}-schema-version", cmd, edit_npz(rel, _set("__meta__", _bump_schema)), (n,)),
        _case(f"{rel}-object-array", cmd, _pickled(rel), (n,)),
    ]
    return out


def _set(key, fn):
    def edit(z: dict) -> None:
        z[key] = fn(z[key])
    return edit


def _with_nan(a):
    a = np.array(a, dtype=float)
    a.reshape(-1)[: max(a.size // 3, 1)] = np.nan
    return a


def _bump_schema(a):
    h = json.loads(str(a))
    name, _, v = h["schema"].partition("/")
    h["schema"] = f"{name}/{int(v) + 8}"
    return np.array(json.dumps(h))


def _pickled(rel: str):
    def prep(d: Path) -> None:
        p = d / rel
        with np.load(p) as z:
            arrays = {k: z[k] for k in z.files}
        arrays["evil"] = np.array([{"a": 1}], dtype=object)
        with open(p, "wb") as fh:
            np.savez(fh, **arrays)
    return prep


def _json_family(cmd: str, rel: str, key: str, numeric_path: tuple, *, short_first=False) -> list[Case]:
    """JSON breakages: ``key`` a required key; ``numeric_path`` keys/indices to a number."""
    n = Path(rel).name
    return [
        _case(f"{rel}-not-json", cmd, write_text(rel, "{ this is not json"), (n,), short=short_first),
        _case(f"{rel}-list", cmd, write_text(rel, "[1, 2, 3]"), (n,)),
        _case(f"{rel}-no-schema", cmd, edit_json(rel, lambda d: d.pop("schema", None)), (n,)),
        _case(f"{rel}-schema-other", cmd, edit_json(rel, lambda d: d.__setitem__("schema", "ctendo.metrics/1")), (n,)),
        _case(f"{rel}-missing-{key}", cmd, edit_json(rel, lambda d: d.pop(key)), (n,), short=short_first),
        _case(f"{rel}-nan-number", cmd, _json_nan(rel, numeric_path), (n,), short=short_first),
        _case(f"{rel}-text-number", cmd, _json_set(rel, numeric_path, "12.5"), (n,)),
        _case(f"{rel}-null-number", cmd, _json_set(rel, numeric_path, None), (n,)),
        _case(f"{rel}-inf-number", cmd, _json_set(rel, numeric_path, 1e400), (n,)),
    ]


def _json_set(rel, path, value):
    def prep(d: Path) -> None:
        p = d / rel
        doc = json.loads(p.read_text())
        node = doc
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
        p.write_text(json.dumps(doc))  # 1e400 -> Infinity
    return prep


def _json_nan(rel, path):
    return _json_set(rel, path, float("nan"))


def _markups_family(cmd: str, rel: str) -> list[Case]:
    n = Path(rel).name

    def pts(fn):
        return edit_json(rel, lambda d: fn(d["markups"][0]["controlPoints"]))
    return [
        _case(f"{rel}-text-coords", cmd, pts(lambda cp: cp[0].__setitem__("position", ["1", "2", "x"])), (n,), short=True),
        _case(f"{rel}-nan-coords", cmd, pts(lambda cp: cp[1].__setitem__("position", [float("nan"), 0, 0])), (n,)),
        _case(f"{rel}-two-coords", cmd, pts(lambda cp: cp[1].__setitem__("position", [1.0, 2.0])), (n,)),
        _case(f"{rel}-no-points", cmd, pts(lambda cp: cp.clear()), (n,)),
        _case(f"{rel}-missing-target", cmd, pts(lambda cp: cp.pop()), (n,)),
        _case(f"{rel}-no-markups", cmd, edit_json(rel, lambda d: d.__setitem__("markups", [])), (n,)),
        _case(f"{rel}-bad-coord-system", cmd,
              edit_json(rel, lambda d: d["markups"][0].__setitem__("coordinateSystem", "XYZ")), (n,)),
        _case(f"{rel}-not-json", cmd, write_text(rel, "nostril 1 2 3"), (n,)),
    ]


def _transform(rel, path, fn):
    def prep(d: Path) -> None:
        p = d / rel
        doc = json.loads(p.read_text())
        node = doc
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = fn(np.asarray(node[path[-1]], float)).tolist()
        p.write_text(json.dumps(doc))
    return prep


def _scaled(m):
    m = m.copy()
    m[:3, :3] *= 1.3
    return m


def _singular(m):
    m = m.copy()
    m[:3, 2] = 0.0
    return m


def _dicom_family(cmd: str) -> list[Case]:
    def dcm(fn):
        def prep(d: Path) -> None:
            import warnings

            import pydicom

            files = sorted((d / "ct").glob("*.dcm"))
            with warnings.catch_warnings():  # pydicom warns about the values the cases write
                warnings.simplefilter("ignore")
                fn(d, files, pydicom)
        return prep

    def nan_slope(d, files, pydicom):
        ds = pydicom.dcmread(files[5])
        ds.RescaleSlope = "NaN"
        ds.save_as(files[5])

    def no_pixels(d, files, pydicom):
        ds = pydicom.dcmread(files[3])
        del ds.PixelData
        ds.save_as(files[3])

    def other_size(d, files, pydicom):
        ds = pydicom.dcmread(files[4])
        ds.Rows = int(ds.Rows) // 2
        ds.PixelData = ds.PixelData[: len(ds.PixelData) // 2]
        ds.save_as(files[4])

    def stray(d, files, pydicom):
        (d / "ct" / "notes.dcm").write_text("not a dicom file")

    def truncated(d, files, pydicom):
        b = files[2].read_bytes()
        files[2].write_bytes(b[: len(b) // 3])

    def empty(d, files, pydicom):
        for f in files:
            f.unlink()

    def zero_spacing(d, files, pydicom):
        ds = pydicom.dcmread(files[0])
        ds.PixelSpacing = [0, 0]
        ds.save_as(files[0])

    def dup_position(d, files, pydicom):
        ds = pydicom.dcmread(files[1])
        ds.ImagePositionPatient = pydicom.dcmread(files[0]).ImagePositionPatient
        ds.save_as(files[1])

    def huge_rescale(d, files, pydicom):
        ds = pydicom.dcmread(files[6])
        ds.RescaleSlope = "1e30"
        ds.save_as(files[6])

    return [
        _case("ct-nan-rescale", cmd, dcm(nan_slope), ("RescaleSlope", "slice_0005"), short=True),
        _case("ct-no-pixels", cmd, dcm(no_pixels), ("slice_0003", "PixelData")),
        _case("ct-slice-other-size", cmd, dcm(other_size), ("slice_0004",)),
        _case("ct-stray-file", cmd, dcm(stray), ("notes.dcm",)),
        _case("ct-truncated-slice", cmd, dcm(truncated), ("slice_0002",)),
        _case("ct-empty-folder", cmd, dcm(empty), ("ct",)),
        _case("ct-zero-spacing", cmd, dcm(zero_spacing), ("PixelSpacing", "slice_0000")),
        _case("ct-duplicate-position", cmd, dcm(dup_position), ("slice_0001", "slice_0000", "ImagePositionPatient")),
        _case("ct-huge-rescale", cmd, dcm(huge_rescale), ("RescaleSlope", "slice_0006")),
    ]


def _nifti_family() -> list[Case]:
    def nii(fn):
        def prep(d: Path) -> None:
            import nibabel as nib

            from ctendo_cli.io.dicom import read_ct

            vol = read_ct(d / "ct")
            arr, aff = fn(np.asarray(vol.hu, np.float32), _ras_affine(vol))
            nib.save(nib.Nifti1Image(arr, aff if aff is not None else np.eye(4)), str(d / "ct.nii.gz"))
            if aff is None:  # nibabel writes no singular affine itself: patch the header bytes
                import gzip
                import struct

                raw = bytearray(gzip.decompress((d / "ct.nii.gz").read_bytes()))
                raw[80:84] = struct.pack("<f", 0.0)      # pixdim[1]: zero voxel size along i
                raw[252:256] = struct.pack("<hh", 0, 0)  # qform_code, sform_code: none
                (d / "ct.nii.gz").write_bytes(gzip.compress(bytes(raw)))
        return prep

    def nan_block(a, aff):
        a = a.copy()
        a[10:40, 10:40, 10:40] = np.nan
        return a, aff

    def singular(a, aff):
        return a, None  # no sform/qform and a zero voxel size: see nii()

    def four_d(a, aff):
        return np.stack([a, a], -1), aff

    argv = ["segment-ct", "{c}/ct.nii.gz", "--out-dir", "{c}/out"]
    return [
        Case("segment-ct/nifti-nan-block", argv, ("ct",), nii(nan_block), ("ct.nii.gz",), True),
        Case("segment-ct/nifti-no-orientation", argv, ("ct",), nii(singular), ("ct.nii.gz",)),
        Case("segment-ct/nifti-4d", argv, ("ct",), nii(four_d), ("ct.nii.gz",)),
        Case("segment-ct/nifti-garbage", argv, (), write_text("ct.nii.gz", GARBAGE), ("ct.nii.gz",)),
    ]


def _ras_affine(vol):
    m = np.asarray(vol.ijk_to_lps, float).copy()
    m[:2] *= -1.0  # LPS -> RAS
    return m


def _path_through_wall(d: Path) -> None:
    """Waypoints pushed 12 mm sideways in the plane (through the wall), consistently in both frames."""
    p = d / "path.json"
    doc = json.loads(p.read_text())
    plane = np.asarray(doc["waypoints_plane"], float)
    n = len(plane)
    plane[n // 3: 2 * n // 3, 1] += 12.0
    t = np.asarray(doc["ct_from_plane"], float)
    lps = (t[:3, :2] @ plane.T).T + t[:3, 3]
    doc["waypoints_plane"] = plane.tolist()
    doc["waypoints_lps"] = lps.tolist()
    p.write_text(json.dumps(doc))


def _other_grid(d: Path) -> None:
    p = d / "cavity.npz"
    with np.load(p) as z:
        a = {k: z[k] for k in z.files}
    a["mask"] = a["mask"][:-3]
    with open(p, "wb") as fh:
        np.savez(fh, **a)


def _config(d: Path, text: str | bytes) -> None:
    p = d / "user.toml"
    (p.write_bytes if isinstance(text, bytes) else p.write_text)(text)


def _config_case(name, text, names, cmd="plan", short=False) -> Case:
    argv, uses = CMD[cmd]
    return Case(f"config/{name}", ["--config", "{c}/user.toml", *argv], uses,
                lambda d: _config(d, text), tuple(names), short)


def _frames_json_rigid(fn, name):
    def prep(d: Path) -> None:
        p = d / "frames.json"
        doc = json.loads(p.read_text())
        t = doc["transforms"][0]
        key = "matrix" if "matrix" in t else next(k for k, v in t.items() if isinstance(v, list))
        t[key] = fn(np.asarray(t[key], float)).tolist()
        p.write_text(json.dumps(doc))
    return prep


def _run_joints(n):
    def edit(z):
        for k in ("q", "q_dot", "q_true"):
            if k in z:
                z[k] = z[k][:, :n]
    return edit


def _output_taken(cmd, target, *, short=False) -> Case:
    return _case(f"output-{target.replace('/', '-')}-is-folder", cmd, make_dir(target), (Path(target).name,),
                 short=short)


def _outdir_is_file(cmd) -> Case:
    return _case("out-dir-is-file", cmd, write_text("out", "a file where the output folder goes\n"), ("out",))


def _existing_output(cmd, target, src, prepare) -> Case:
    """A broken input with a good output already in place: it must stay byte-identical."""
    def prep(d: Path) -> None:
        (d / target).parent.mkdir(parents=True, exist_ok=True)
        (d / target).write_bytes((d / src).read_bytes())
        prepare(d)
    return _case(f"keeps-existing-{Path(target).name}", cmd, prep, ())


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
    # run-control
    c += [_case("path-through-wall", "run-control", _path_through_wall, ("path.json", "waypoint"), short=True)]
    for rel, other in (("path.json", "frames.json"), ("cavity.npz", "calib-data.npz"), ("frames.json", "path.json"),
                       ("calibration.json", "frames.json")):
        c += _any_file("run-control", rel, other, short=rel == "frames.json")
    c += _npz_family("run-control", "cavity.npz", {"sdf_mm": 3})
    c += _json_family("run-control", "frames.json", "transforms", ("transforms", 0, "matrix"))
    c += _json_family("run-control", "calibration.json", "k_c", ("k_c", 1), short_first=True)
    c += [_case("frames-nonrigid", "run-control", _frames_json_rigid(_scaled, "scaled"), ("frames.json",), short=True),
          _case("frames-singular", "run-control", _frames_json_rigid(_singular, "singular"), ("frames.json",)),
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


def _markers_nan(d: Path) -> None:
    p = d / "markers.json"
    doc = json.loads(p.read_text())
    body = next(iter(doc["bodies"].values()))
    _first_number_list(body)[0] = float("nan")
    p.write_text(json.dumps(doc))


def _markers_one_point(d: Path) -> None:
    p = d / "markers.json"
    doc = json.loads(p.read_text())
    name = next(iter(doc["bodies"]))
    body = doc["bodies"][name]
    body["markers"] = body["markers"][:1]
    p.write_text(json.dumps(doc))


def _first_number_list(node):
    """The first list of numbers inside a JSON node (depth first)."""
    if isinstance(node, list) and node and all(isinstance(x, (int, float)) for x in node):
        return node
    items = node.values() if isinstance(node, dict) else node if isinstance(node, list) else []
    for v in items:
        r = _first_number_list(v)
        if r is not None:
            return r
    return None


def _collinear_points(d: Path) -> None:
    p = d / "image-points.json"
    doc = json.loads(p.read_text())
    n = len(doc["image_px"])
    doc["image_px"] = [[float(i), float(i)] for i in range(n)]
    doc["plane_mm"] = [[float(i), float(i)] for i in range(n)]
    p.write_text(json.dumps(doc))


CASES: list[Case] = _cases()
SHORT: list[Case] = [c for c in CASES if c.short]
