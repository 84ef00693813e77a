"""Versioned NPZ and JSON artifacts: one writer and one reader per kind, atomic writes, manifests.

Every artifact carries ``schema`` (``"ctendo.cavity/1"``), the frame and units of its
coordinates (``meta``), and a ``manifest`` (inputs with sha256, resolved config, package
versions, seed, wall time, and the other files the stage wrote with their sha256).

An NPZ artifact stores its arrays under their names plus one 0-d string array
``__meta__`` holding ``{"schema", "meta", "manifest"}`` as JSON. A JSON artifact is an
object ``{"schema", ..., "manifest"}``. Readers check the schema name and version and the
required keys, and raise :class:`~ctendo_cli.errors.CtendoError` naming the file.

Writes are atomic: data go to a temporary file in the destination folder that is renamed
over the target only when complete. :class:`StagedOutputs` extends that to a stage's whole
set of outputs: nothing is renamed into place unless every file was written.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import platform
import sys
import tempfile
import threading
import time
import zipfile
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from ctendo_cli.errors import CtendoError


@dataclass(frozen=True)
class Schema:
    """An artifact schema: name, version, file kind and the keys a valid file must have."""

    name: str
    version: int
    kind: str  # "npz" or "json"
    required: tuple[str, ...] = ()

    @property
    def id(self) -> str:
        return f"{self.name}/{self.version}"


# The project's artifacts. A stage that adds keys adds them here, so readers check them.
CAVITY = Schema("ctendo.cavity", 1, "npz", ("mask", "sdf_mm", "ijk_to_lps"))
TRUTH = Schema("ctendo.truth", 1, "npz", ("labels", "ijk_to_lps"))
SEGMENT_REPORT = Schema("ctendo.segment", 1, "json", ("volumes_ml",))
LANDMARKS = Schema("ctendo.landmarks", 1, "json", ("landmarks_lps", "confidence", "clearance_mm"))
PHANTOM_REPORT = Schema("ctendo.phantom", 1, "json", ("seed",))
PATH = Schema("ctendo.path", 1, "json", ("waypoints_lps", "waypoints_plane", "ct_from_plane",
                                         "landmarks_lps"))
FRAMES = Schema("ctendo.frames", 1, "json", ("transforms",))
MARKERS = Schema("ctendo.markers", 1, "json", ("bodies",))
CALIB_DATA = Schema("ctendo.calib_data", 1, "npz", (
    "q_cmd", "base_markers_camera", "tip_marker_camera", "wrist_marker_camera", "base_markers_endo"))
CALIBRATION = Schema("ctendo.calibration", 1, "json", (
    "theta_rz", "k_c", "std_error", "condition_number", "rmse_tip_after_mm", "n_poses"))
IMAGE_MAP = Schema("ctendo.image_map", 1, "json", ("plane_from_image",))
IMAGE_CORRESPONDENCES = Schema("ctendo.image_correspondences", 1, "json", ("image_px", "plane_mm"))
XRAY_FRAMES = Schema("ctendo.xray_frames", 1, "npz", ("images", "tip_uv", "has_scope", "masks",
                                                      "centerlines_base"))
TIPS = Schema("ctendo.tips", 1, "json", ("frames", "method", "summary"))
RUN = Schema("ctendo.run", 1, "npz", ("t_s", "q", "q_dot", "tip_true_base", "tip_measured_base",
                                      "target_base", "min_clearance_mm", "solve_time_s", "status",
                                      "waypoint_index", "image_time_s", "path_base",
                                      "base_from_phantom_true"))
RUN_SUMMARY = Schema("ctendo.run_summary", 1, "json", ("success", "time_to_target_s", "faults",
                                                       "status_names"))
METRICS = Schema("ctendo.metrics", 1, "json", ("trials", "summary"))

SCHEMAS: dict[str, Schema] = {
    s.name: s
    for s in (CAVITY, TRUTH, SEGMENT_REPORT, LANDMARKS, PHANTOM_REPORT, PATH, FRAMES, MARKERS, CALIB_DATA,
              CALIBRATION, IMAGE_MAP, IMAGE_CORRESPONDENCES, XRAY_FRAMES, TIPS, RUN,
              RUN_SUMMARY, METRICS)
}

_VERSIONED_PACKAGES = ("numpy", "scipy", "pydicom", "open3d-cpu", "ompl", "pin", "qpsolvers",
                       "clarabel", "daqp", "opencv-python-headless", "scikit-image", "torch")


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file's bytes (for a folder: of its files' names and hashes, sorted)."""
    p = Path(path)
    h = hashlib.sha256()
    if p.is_dir():
        for f in sorted(q for q in p.rglob("*") if q.is_file()):
            h.update(str(f.relative_to(p)).encode())
            h.update(sha256_file(f).encode())
        return h.hexdigest()
    with open(p, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def package_versions() -> dict[str, str]:
    """Installed versions of ctendo, Python and the libraries whose results we depend on."""
    out = {"python": platform.python_version()}
    for name in ("ctendo", *_VERSIONED_PACKAGES):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


@dataclass
class Manifest:
    """Provenance of one output: what went in, how it was configured, what made it.

    ``deterministic=True`` (for artifacts that must be byte-identical for the same seed,
    e.g. the phantom) leaves the wall-clock fields out of the written manifest.
    """

    stage: str
    inputs: dict[str, str] = field(default_factory=dict)  # path -> sha256
    config: dict[str, Any] = field(default_factory=dict)
    seed: int | None = None
    outputs: dict[str, str] = field(default_factory=dict)  # name -> sha256
    deterministic: bool = False
    _t0: float = field(default_factory=time.perf_counter, repr=False)
    wall_time_s: float | None = None

    @classmethod
    def start(cls, stage: str, *, inputs: list[str | Path] | tuple = (), config: Any = None,
              seed: int | None = None, deterministic: bool = False) -> "Manifest":
        """Begin a manifest; hashes every existing input file or folder now."""
        m = cls(stage=stage, seed=seed, deterministic=deterministic)
        for p in inputs:
            if p is not None and Path(p).exists():
                m.inputs[str(p)] = sha256_file(p)
        if config is not None:
            m.config = _jsonable(config)
        return m

    def add_output(self, path: str | Path) -> None:
        self.outputs[Path(path).name] = sha256_file(path)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "stage": self.stage,
            "inputs": dict(self.inputs),
            "config": self.config,
            "seed": self.seed,
            "outputs": dict(self.outputs),
            "versions": package_versions(),
        }
        if not self.deterministic:
            d["wall_time_s"] = (self.wall_time_s if self.wall_time_s is not None
                                else round(time.perf_counter() - self._t0, 4))
            d["created_unix"] = round(time.time(), 3)
            d["argv"] = list(sys.argv)
        return d


def _jsonable(obj: Any) -> Any:
    """Convert pydantic models, dataclasses, numpy types and Paths to JSON-ready values."""
    if hasattr(obj, "model_dump"):
        return _jsonable(obj.model_dump())
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "__dataclass_fields__"):
        return {k: _jsonable(getattr(obj, k)) for k in obj.__dataclass_fields__}
    return obj


def to_jsonable(obj: Any) -> Any:
    """Public form of the JSON conversion used by the writers (numpy arrays become lists)."""
    return _jsonable(obj)


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# Mode a plain ``open()`` gives a new file (mkstemp's 0600 is too private for outputs); read
# once, since os.umask can only be read by setting it, which races with other threads.
_OUTPUT_MODE = 0o666 & ~_read_umask()


def _check_target(path: Path) -> None:
    """An output name taken by something that is not a file is an error naming the output."""
    if path.exists() and not path.is_file():
        raise CtendoError("this output name is taken by a folder (or another non-file); "
                          "move it or choose another output", path)


def require_outputs_free(*paths: str | Path | None, folders: tuple = ()) -> None:
    """Before a stage's work: each output file name free of folders (and each output folder
    in ``folders`` free of files), so a taken name fails at once rather than after minutes
    of work (:class:`StagedOutputs` checks again when it writes)."""
    for p in paths:
        if p is not None:
            _check_target(Path(p))
    for f in folders:
        if f is not None and Path(f).exists() and not Path(f).is_dir():
            raise CtendoError("this output folder's name is taken by a file", f)


class _Active(threading.local):
    """The open StagedOutputs blocks of this thread, innermost last: a single-file write
    inside a stage's block joins it instead of landing in place on its own."""

    def __init__(self) -> None:
        self.stack: list[StagedOutputs] = []


_ACTIVE = _Active()  # per thread: a Dask worker may run several stages at once


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it over ``path`` only if the block
    succeeds. Inside a :class:`StagedOutputs` block the file is staged with that block's
    outputs instead (moved into place with them, or not at all)."""
    path = Path(path)
    if _ACTIVE.stack:
        staged = _ACTIVE.stack[-1]
        yield path if staged.owns(path) else staged.path(path)
        return
    _check_target(path)
    with StagedOutputs() as staged:
        yield staged.path(path)


class StagedOutputs:
    """All-or-nothing outputs of one stage.

    >>> with StagedOutputs() as out:                     # doctest: +SKIP
    ...     write_npz(out.path(dir / "cavity.npz"), CAVITY, arrays, manifest=m)
    ...     mesh_writer(out.path(dir / "cavity_mesh.ply"))

    ``path(target)`` returns where to write ``target`` now: a file in a staging folder
    (``.ctendo-staging-*``) beside the target. When the block ends without an error every
    staged file is moved over its target (so outputs that existed before are replaced only
    then); on an error, Ctrl-C or SIGTERM (:class:`~ctendo_cli.errors.Interrupted`) the
    staging folders, and any output folder this block created, are removed and no target is
    touched. An output name taken by a folder is an error naming that output. Single-file
    writers (:func:`atomic_path`, :func:`write_json`, :func:`write_npz`) called inside the block
    join it.
    """

    def __init__(self) -> None:
        self._pending: list[tuple[Path, Path]] = []
        self._staging: dict[Path, Path] = {}  # target folder -> its staging folder
        self._created: list[Path] = []        # output folders made here (removed on failure)

    def path(self, target: str | Path) -> Path:
        target = Path(target)
        if not target.name.endswith(".folder"):
            _check_target(target)
        if any(t == target for _, t in self._pending):
            raise ValueError(f"{target} is staged twice")
        parent = target.parent
        if parent not in self._staging:
            missing = []
            p = parent
            while not p.exists():
                missing.append(p)
                p = p.parent
            if p.exists() and not p.is_dir():
                raise CtendoError("the output folder's name is taken by a file", p)
            parent.mkdir(parents=True, exist_ok=True)
            self._created += missing
            self._staging[parent] = Path(tempfile.mkdtemp(prefix=".ctendo-staging-", dir=parent))
        tmp = self._staging[parent] / target.name
        self._pending.append((tmp, target))
        return tmp

    def folder(self, target: str | Path) -> Path:
        """A staged folder for ``target`` (a folder output such as a DICOM series): made empty
        now, it replaces ``target`` (and whatever that held) at the end of the block."""
        target = Path(target)
        if target.exists() and not target.is_dir():
            raise CtendoError("this output folder's name is taken by a file", target)
        tmp = self.path(target.with_name(target.name + ".folder"))
        self._pending[-1] = (tmp, target)
        tmp.mkdir()
        return tmp

    def owns(self, path: Path) -> bool:
        """Whether ``path`` is one of this block's staged files (already a place to write)."""
        return Path(path).parent in self._staging.values()

    def __enter__(self) -> "StagedOutputs":
        _ACTIVE.stack.append(self)
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        _ACTIVE.stack.remove(self)
        try:
            if exc_type is None:
                missing = [t for tmp, t in self._pending if not tmp.exists()]
                if missing:
                    raise CtendoError("stage wrote no file for this output", missing[0])
                for tmp, target in self._pending:
                    if not tmp.is_dir():
                        _check_target(target)
                for tmp, target in self._pending:
                    if tmp.is_dir():
                        _replace_folder(tmp, target)
                        continue
                    os.chmod(tmp, _OUTPUT_MODE)
                    os.replace(tmp, target)
                self._created.clear()
        finally:
            self._cleanup()

    def _cleanup(self) -> None:
        import shutil

        for d in self._staging.values():
            shutil.rmtree(d, ignore_errors=True)
        self._staging.clear()
        for d in self._created:  # deepest first, only if nothing else landed there
            with contextlib.suppress(OSError):
                d.rmdir()
        self._created.clear()


def _replace_folder(src: Path, dst: Path) -> None:
    """Put folder ``src`` at ``dst``, removing what ``dst`` held (swapped aside first, so a
    failure between the two renames leaves the old folder recoverable beside it)."""
    import shutil

    old = None
    if dst.exists():
        old = dst.with_name(f".{dst.name}.old.{os.getpid()}")
        os.replace(dst, old)
    os.replace(src, dst)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_npz(path: str | Path, schema: Schema, arrays: dict[str, np.ndarray], *,
              meta: dict[str, Any] | None = None, manifest: Manifest | None = None) -> Path:
    """Write an NPZ artifact atomically (compressed). Returns ``path``.

    ``arrays`` must hold every key in ``schema.required``; ``meta`` holds small JSON-able
    facts (frame names, units). Arrays with ``dtype=object`` are refused (they would need
    pickle to read back).
    """
    if schema.kind != "npz":
        raise ValueError(f"{schema.id} is not an NPZ schema")
    missing = [k for k in schema.required if k not in arrays]
    if missing:
        raise ValueError(f"{schema.id}: missing arrays {missing}")
    header = {"schema": schema.id, "meta": _jsonable(meta or {}),
              "manifest": manifest.to_dict() if manifest else {}}
    payload = {k: np.asarray(v) for k, v in arrays.items()}
    for k, v in payload.items():
        if v.dtype == object:
            raise ValueError(f"{schema.id}: array {k!r} has dtype object")
    payload["__meta__"] = np.array(json.dumps(header, sort_keys=True))
    with atomic_path(path) as tmp:
        _savez_deterministic(tmp, payload)
    return Path(path)


def _savez_deterministic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez_compressed`` with fixed zip timestamps, so the same arrays give the same bytes."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
        for name, arr in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(arr), allow_pickle=False)


@dataclass
class NpzArtifact:
    """What :func:`read_npz` returns: the arrays, the ``meta`` facts and the manifest."""

    arrays: dict[str, np.ndarray]
    meta: dict[str, Any]
    manifest: dict[str, Any]
    schema: str

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]


def read_npz(path: str | Path, schema: Schema) -> NpzArtifact:
    """Read and check an NPZ artifact; raises :class:`CtendoError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise CtendoError("file not found", path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # zipfile.BadZipFile, ValueError, OSError ...
        raise CtendoError(f"not a readable NPZ file ({exc.__class__.__name__})", path) from None
    if "__meta__" not in arrays:
        raise CtendoError(f"not a ctendo artifact (no schema); expected {schema.id}", path)
    try:
        header = json.loads(str(arrays.pop("__meta__")))
    except (json.JSONDecodeError, ValueError):
        header = None
    if not isinstance(header, dict) or not isinstance(header.get("meta", {}), dict) \
            or not isinstance(header.get("manifest", {}), dict):
        raise CtendoError("__meta__ is not the JSON object ctendo writes (a corrupt file?)", path)
    _check_schema(path, header.get("schema"), schema)
    missing = [k for k in schema.required if k not in arrays]
    if missing:
        raise CtendoError(f"{schema.id} file lacks arrays {missing}", path)
    for k, v in arrays.items():
        # Text, complex, structured or object arrays are never what a ctendo stage wrote.
        if v.dtype.kind not in "biuf":
            raise CtendoError(f"{k}: dtype {v.dtype} is not a real number type", path)
    return NpzArtifact(arrays, header.get("meta", {}), header.get("manifest", {}), header["schema"])


def write_json(path: str | Path, schema: Schema, payload: dict[str, Any], *,
               manifest: Manifest | None = None, nan_as_null: bool = False) -> Path:
    """Write a JSON artifact atomically: ``{"schema": ..., **payload, "manifest": ...}``.

    A NaN or Inf is an error (JSON has none), or with ``nan_as_null`` (records of runs that
    stopped early, whose figures may be undefined) written as ``null``."""
    if schema.kind != "json":
        raise ValueError(f"{schema.id} is not a JSON schema")
    missing = [k for k in schema.required if k not in payload]
    if missing:
        raise ValueError(f"{schema.id}: missing keys {missing}")
    doc = {"schema": schema.id, **_jsonable(payload)}
    if nan_as_null:
        doc = _nan_to_none(doc)
    if manifest is not None:
        doc["manifest"] = manifest.to_dict()
    text = json.dumps(doc, indent=2, allow_nan=False) + "\n"
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def load_json_file(path: str | Path) -> Any:
    """Parse a JSON file; :class:`CtendoError` naming it when it is missing or not JSON."""
    path = Path(path)
    if not path.is_file():
        raise CtendoError("file not found", path)
    try:
        return json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CtendoError(f"not valid JSON ({exc})", path) from None
    except RecursionError:
        raise CtendoError("not valid JSON (nested too deeply)", path) from None


def read_json(path: str | Path, schema: Schema) -> dict[str, Any]:
    """Read and check a JSON artifact; returns the whole object (with ``schema`` and ``manifest``)."""
    path = Path(path)
    doc = load_json_file(path)
    if not isinstance(doc, dict):
        raise CtendoError(f"expected a JSON object of schema {schema.id}", path)
    _check_schema(path, doc.get("schema"), schema)
    missing = [k for k in schema.required if k not in doc]
    if missing:
        raise CtendoError(f"{schema.id} file lacks keys {missing}", path)
    return doc


def _check_schema(path: Path, found: Any, schema: Schema) -> None:
    if not isinstance(found, str) or "/" not in found:
        raise CtendoError(f"no schema field; expected {schema.id}", path)
    name, _, version = found.partition("/")
    if name != schema.name:
        raise CtendoError(f"wrong kind of file: schema {found}, expected {schema.id}", path)
    if version != str(schema.version):
        raise CtendoError(f"schema version {found} is not supported (this ctendo reads {schema.id})",
                          path)


def finite_array(path: str | Path, name: str, value: Any, *, shape: tuple | None = None) -> np.ndarray:
    """Validate a numeric array from a file: float64, all finite, and (optionally) a shape.

    ``shape`` entries of ``None`` match any size: ``(None, 3)`` for an (N, 3) point list.
    Raises :class:`CtendoError` naming the file and the field.
    """
    if not _all_numbers(value):
        raise CtendoError(f"{name}: not a numeric array (text, null or booleans where numbers belong)",
                          path)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise CtendoError(f"{name}: not a numeric array", path) from None
    if shape is not None:
        if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
            want = "x".join("N" if s is None else str(s) for s in shape)
            raise CtendoError(f"{name}: expected shape {want}, got {'x'.join(map(str, arr.shape))}",
                              path)
    if not np.all(np.isfinite(arr)):
        raise CtendoError(f"{name}: contains NaN or Inf", path)
    return arr


def _all_numbers(value: Any) -> bool:
    """Whether ``value`` is a real number or a (nested) list / real array of them: JSON text,
    null or booleans, and complex or text arrays, are not (numbers stored as text are an
    error, not converted)."""
    if isinstance(value, np.ndarray):
        return value.dtype.kind in "iuf"
    if isinstance(value, (bool, np.bool_)):
        return False
    if isinstance(value, (int, float, np.integer, np.floating)):
        return True
    if isinstance(value, (list, tuple)):
        return all(_all_numbers(v) for v in value)
    return False


def affine_array(path: str | Path, name: str, value: Any, *, rigid: bool = False,
                 tol: float = 1e-5) -> np.ndarray:
    """A 4 x 4 homogeneous transform from a file: finite, bottom row ``[0, 0, 0, 1]``,
    invertible (well conditioned), and a rotation plus translation where ``rigid``."""
    m = finite_array(path, name, value, shape=(4, 4))
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise CtendoError(f"{name}: the bottom row is not 0 0 0 1 (not an affine transform)", path)
    lin = m[:3, :3]
    s = np.linalg.svd(lin, compute_uv=False)
    if not s[-1] > 1e-9 * max(s[0], 1e-300):
        raise CtendoError(f"{name}: singular (not invertible)", path)
    if rigid:
        if not (np.allclose(lin.T @ lin, np.eye(3), atol=tol) and np.linalg.det(lin) > 0):
            raise CtendoError(f"{name}: not a rigid transform (rotation + translation)", path)
    return m


def _nan_to_none(obj: Any) -> Any:
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_nan_to_none(v) for v in obj]
    return obj
