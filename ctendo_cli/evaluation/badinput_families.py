"""Families of bad inputs for :mod:`ctendo_cli.evaluation.badinput_cases`: the command
lines (:data:`CMD`), and builders that break one input of a case in one way."""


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


def _json_update(rel, path, fn):
    """Replace the value at ``path`` (keys / indices) of JSON file ``rel`` by ``fn(value)``."""
    def edit(doc: dict) -> None:
        node = doc
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = fn(node[path[-1]])
    return edit_json(rel, edit)


def _json_set(rel, path, value):
    return _json_update(rel, path, lambda _old: value)  # json.dumps writes 1e400 as Infinity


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
    """The array at ``path`` of JSON file ``rel`` replaced by ``fn(array)``."""
    return _json_update(rel, path, lambda old: fn(np.asarray(old, float)).tolist())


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


def _path_through_wall_edit(doc: dict) -> None:
    """Waypoints pushed 12 mm sideways in the plane (through the wall), consistently in both frames."""
    plane = np.asarray(doc["waypoints_plane"], float)
    n = len(plane)
    plane[n // 3: 2 * n // 3, 1] += 12.0
    t = np.asarray(doc["ct_from_plane"], float)
    doc["waypoints_plane"] = plane.tolist()
    doc["waypoints_lps"] = ((t[:3, :2] @ plane.T).T + t[:3, 3]).tolist()


_path_through_wall = edit_json("path.json", _path_through_wall_edit)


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


def _frames_json_rigid(fn):
    """The first transform of frames.json replaced by ``fn(matrix)``."""
    return _transform("frames.json", ("transforms", 0, "matrix"), fn)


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


def _markers_nan_edit(doc: dict) -> None:
    _first_number_list(next(iter(doc["bodies"].values())))[0] = float("nan")


_markers_nan = edit_json("markers.json", _markers_nan_edit)


def _markers_one_point_edit(doc: dict) -> None:
    body = next(iter(doc["bodies"].values()))
    body["markers"] = body["markers"][:1]


_markers_one_point = edit_json("markers.json", _markers_one_point_edit)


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


def _collinear_points_edit(doc: dict) -> None:
    line = [[float(i), float(i)] for i in range(len(doc["image_px"]))]
    doc["image_px"], doc["plane_mm"] = line, [list(p) for p in line]


_collinear_points = edit_json("image-points.json", _collinear_points_edit)


def _sweep_cases() -> list[Case]:
    good = 'name = "x"\nkind = "closed-loop"\nphantom_seeds = "0-1"\nconfigs = ["calibrated"]\n'
    argv = ["sweep", "{c}/s.toml", "--out-dir", "{c}/out", "--scheduler", "none"]

    def sweep(name, text, names, extra=()):
        return Case(f"sweep/{name}", [*argv, *extra], (), write_text("s.toml", text), tuple(names))
    return [
        sweep("not-toml", "kind = = closed", ("s.toml",)),
        sweep("binary", GARBAGE, ("s.toml",)),
        sweep("unknown-kind", good.replace("closed-loop", "open-loop"), ("s.toml", "kind")),
        sweep("unknown-key", good + "phantom_sedes = 3\n", ("s.toml", "phantom_sedes")),
        sweep("seeds-negative", good.replace('"0-1"', '"-1-3"'), ("s.toml", "phantom_seeds")),
        sweep("seeds-text", good.replace('"0-1"', '"a-b"'), ("s.toml", "phantom_seeds")),
        sweep("unknown-config", good.replace('"calibrated"', '"fastest"'), ("s.toml", "fastest")),
        sweep("cohort-no-ct-dir", 'name = "x"\nkind = "cohort"\n', ("s.toml", "ct_dir")),
        sweep("workers-0", good, ("--workers",), extra=("--workers", "0")),
        Case("sweep/file-missing", argv, (), None, ("s.toml",)),
        sweep("scheduler-bad", good, ("--scheduler", "nowhere"), extra=("--scheduler", "nowhere")),
    ]


def _frame_file_cases() -> list[Case]:
    """detect-tip on the other frame files it reads: PNG, NPY, a folder of them."""
    def png(rel, img):
        def prep(d: Path) -> None:
            import cv2

            (d / rel).parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(d / rel), img)
        return prep

    def npy(rel, arr):
        def prep(d: Path) -> None:
            np.save(d / rel, arr)
        return prep

    nan_img = np.full((64, 64), np.nan, np.float32)
    out = ["--out", "{c}/out/tips.json"]
    return [
        Case("detect-tip/png-truncated", ["detect-tip", "{c}/f.png", *out], (),
             both(png("f.png", np.full((128, 128), 128, np.uint8)), truncate("f.png", 0.3)), ("f.png",)),
        Case("detect-tip/png-garbage", ["detect-tip", "{c}/f.png", *out], (), write_text("f.png", GARBAGE), ("f.png",)),
        Case("detect-tip/png-tiny", ["detect-tip", "{c}/f.png", *out], (), png("f.png", np.zeros((4, 4), np.uint8)),
             ("f.png",)),
        Case("detect-tip/npy-nan", ["detect-tip", "{c}/f.npy", *out], (), npy("f.npy", nan_img), ("f.npy",)),
        Case("detect-tip/npy-text", ["detect-tip", "{c}/f.npy", *out], (), npy("f.npy", np.array([["a", "b"]])),
             ("f.npy",)),
        Case("detect-tip/npy-4d", ["detect-tip", "{c}/f.npy", *out], (), npy("f.npy", np.zeros((2, 2, 64, 64))),
             ("f.npy",)),
        Case("detect-tip/folder-empty", ["detect-tip", "{c}/frames", *out], (), make_dir("frames"), ("frames",)),
        Case("detect-tip/folder-bad-png", ["detect-tip", "{c}/frames", *out], (),
             both(png("frames/a.png", np.full((128, 128), 90, np.uint8)), write_text("frames/b.png", "nope")),
             ("b.png",)),
        Case("detect-tip/unsupported", ["detect-tip", "{c}/f.txt", *out], (), write_text("f.txt", "x"), ("f.txt",)),
    ]
