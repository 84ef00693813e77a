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


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it over ``path`` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + "".join(path.suffixes),
                               dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, _OUTPUT_MODE)
        os.replace(tmp_path, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


class StagedOutputs:
    """All-or-nothing outputs of one stage.

    >>> with StagedOutputs() as out:                     # doctest: +SKIP
    ...     write_npz(out.path(dir / "cavity.npz"), CAVITY, arrays, manifest=m)
    ...     mesh_writer(out.path(dir / "cavity_mesh.ply"))

    ``path(target)`` returns a temporary path to write to; on a clean exit every temporary
    file is renamed to its target, on an exception every one is removed and no target is
    touched.
    """

    def __init__(self) -> None:
        self._pending: list[tuple[Path, Path]] = []

    def path(self, target: str | Path) -> Path:
        target = Path(target)
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp" + target.suffix,
                                   dir=target.parent)
        os.close(fd)
        os.unlink(tmp)  # writers such as open3d or np.savez create the file themselves
        self._pending.append((Path(tmp), target))
        return Path(tmp)

    def __enter__(self) -> "StagedOutputs":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            missing = [t for tmp, t in self._pending if not tmp.exists()]
            if missing:
                self._cleanup()
                raise CtendoError("stage wrote no file for this output", missing[0])
            for tmp, target in self._pending:
                if tmp.is_file():
                    os.chmod(tmp, _OUTPUT_MODE)
                os.replace(tmp, target)
        else:
            self._cleanup()

    def _cleanup(self) -> None:
        for tmp, _ in self._pending:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()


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
    header = json.loads(str(arrays.pop("__meta__")))
    _check_schema(path, header.get("schema"), schema)
    missing = [k for k in schema.required if k not in arrays]
    if missing:
        raise CtendoError(f"{schema.id} file lacks arrays {missing}", path)
    return NpzArtifact(arrays, header.get("meta", {}), header.get("manifest", {}), header["schema"])


def write_json(path: str | Path, schema: Schema, payload: dict[str, Any], *,
               manifest: Manifest | None = None) -> Path:
    """Write a JSON artifact atomically: ``{"schema": ..., **payload, "manifest": ...}``."""
    if schema.kind != "json":
        raise ValueError(f"{schema.id} is not a JSON schema")
    missing = [k for k in schema.required if k not in payload]
    if missing:
        raise ValueError(f"{schema.id}: missing keys {missing}")
    doc = {"schema": schema.id, **_jsonable(payload)}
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
