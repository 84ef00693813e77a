"""CT volumes in and out: DICOM series (one file per slice) and NIfTI.

Geometry (DICOM PS3.3 C.7.6.2.1.1): ``ImageOrientationPatient`` = [Xx Xy Xz Yx Yy Yz], X the
direction of increasing column index i, Y of increasing row index j; ``PixelSpacing`` =
[row spacing dr, column spacing dc]; a pixel's position is ``IPP + i dc X + j dr Y`` and the
slice normal is ``n = X x Y``. Volumes are ``(k, j, i)`` arrays with an explicit
``ijk_to_lps`` (columns dc X, dr Y, dk n; origin the IPP of the first slice), in LPS mm.

:func:`read_ct` groups files by SeriesInstanceUID (several series: an error listing them,
choose one with ``series_uid``), drops localizers, sorts by ``n . IPP`` (never by
InstanceNumber or file name), checks orientation, size, uniform spacing, duplicates and
missing slices, and applies RescaleSlope/Intercept per slice. Gantry tilt is rejected: its
sheared grid is not what the rest of ctendo assumes. NIfTI (``.nii``, ``.nii.gz``) is read
with nibabel and converted from RAS to LPS.
"""

from __future__ import annotations

import math

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ctendo_cli.errors import CtendoError

CT_IMAGE_STORAGE = "1.2.840.10008.5.1.4.1.1.2"


@dataclass
class CtVolume:
    """A CT volume in Hounsfield units on an LPS grid.

    Attributes
    ----------
    hu : (K, J, I) float32
        Hounsfield units, slice k, row j, column i.
    ijk_to_lps : (4, 4) float64
        Voxel index (i, j, k, 1) to CT-LPS mm.
    info : dict
        Where it came from: ``source`` ("dicom" / "nifti"), ``series_uid``, ``n_files``,
        ``modality``, ``dropped`` (localizers, other series) ...
    """

    hu: np.ndarray
    ijk_to_lps: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def spacing_mm(self) -> np.ndarray:
        """(di, dj, dk) voxel size, mm."""
        return np.linalg.norm(self.ijk_to_lps[:3, :3], axis=0)

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.hu.shape  # type: ignore[return-value]


# ----------------------------------------------------------------------------- writing


def deterministic_uid(*parts: Any) -> str:
    """A DICOM UID ``2.25.<int>`` derived from ``parts`` (same parts, same UID)."""
    h = hashlib.sha256("|".join(str(p) for p in parts).encode()).digest()
    return "2.25." + str(int.from_bytes(h[:16], "big"))


def write_ct_series(folder: str | Path, hu: np.ndarray, ijk_to_lps: np.ndarray, *,
                    uid_seed: str = "ctendo", rescale_intercept: float | np.ndarray = -1024.0,
                    rescale_slope: float | np.ndarray = 1.0, patient_name: str = "PHANTOM^CTENDO",
                    patient_id: str = "CTENDO-PHANTOM", series_description: str = "ctendo phantom",
                    study_date: str = "20240101", modality: str = "CT",
                    body_part: str = "HEAD", progress=None) -> list[Path]:
    """Write a CT series, one Explicit VR Little Endian file per slice, deterministically.

    Parameters
    ----------
    folder
        Created if missing; files are ``slice_0000.dcm`` ... in slice order.
    hu : (K, J, I)
        Hounsfield units.
    ijk_to_lps : (4, 4)
        Grid; its columns must be orthogonal (no gantry tilt is written).
    uid_seed
        Study, series, frame-of-reference and instance UIDs are hashes of this string, so
        the same input gives the same bytes (no timestamps, no random UIDs).
    rescale_intercept, rescale_slope
        Scalars or one value per slice; stored = round((hu - intercept) / slope), int16.
    body_part
        BodyPartExamined; an unpaired part (the default HEAD), so Laterality (Type 2C) is not
        required. Every slice passes dicom3tools' ``dciodvfy`` for the CT Image IOD without
        errors (tests/io/test_dicom_conformance.py).
    progress
        Optional wrapper of the slice iterator (a progress bar).

    Returns
    -------
    The paths written, in slice order.
    """
    import pydicom
    from pydicom.dataset import FileDataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    hu = np.asarray(hu)
    K, J, I = hu.shape
    M = np.asarray(ijk_to_lps, dtype=float)
    col, row, nrm = M[:3, 0], M[:3, 1], M[:3, 2]
    dc, dr, dk = (float(np.linalg.norm(v)) for v in (col, row, nrm))
    X, Y = col / dc, row / dr
    n = nrm / dk
    if abs(np.dot(np.cross(X, Y), n) - 1.0) > 1e-6:
        raise ValueError("ijk_to_lps: slice axis must be the normal X x Y (no tilt, right-handed)")
    intercepts = np.broadcast_to(np.asarray(rescale_intercept, dtype=float), (K,))
    slopes = np.broadcast_to(np.asarray(rescale_slope, dtype=float), (K,))
    study_uid = deterministic_uid(uid_seed, "study")
    series_uid = deterministic_uid(uid_seed, "series")
    frame_uid = deterministic_uid(uid_seed, "frame")
    iop = [float(f"{v:.10g}") for v in (*X, *Y)]
    paths: list[Path] = []
    ks = range(K) if progress is None else progress(range(K))
    for k in ks:
        sop_uid = deterministic_uid(uid_seed, "slice", k)
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = CT_IMAGE_STORAGE
        meta.MediaStorageSOPInstanceUID = sop_uid
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        meta.ImplementationClassUID = "1.2.826.0.1.3680043.10.1444.1"  # fixed: same bytes
        meta.ImplementationVersionName = "CTENDO_0_1"
        path = folder / f"slice_{k:04d}.dcm"
        ds = FileDataset(str(path), {}, file_meta=meta, preamble=b"\0" * 128)
        ds.SOPClassUID = CT_IMAGE_STORAGE
        ds.SOPInstanceUID = sop_uid
        ds.StudyInstanceUID = study_uid
        ds.SeriesInstanceUID = series_uid
        ds.FrameOfReferenceUID = frame_uid
        ds.Modality = modality
        ds.ImageType = ["ORIGINAL", "PRIMARY", "AXIAL"]
        ds.PatientName = patient_name
        ds.PatientID = patient_id
        ds.PatientBirthDate = ""
        ds.PatientSex = "O"
        ds.StudyDate = study_date
        ds.SeriesDate = study_date
        ds.ContentDate = study_date
        ds.StudyTime = "120000"
        ds.SeriesTime = "120000"
        ds.ContentTime = "120000"
        ds.AccessionNumber = ""
        ds.ReferringPhysicianName = ""
        ds.StudyID = "1"
        ds.SeriesNumber = 1
        ds.InstanceNumber = k + 1
        ds.Manufacturer = "ctendo"
        ds.SeriesDescription = series_description
        ds.PatientPosition = "HFS"
        ds.BodyPartExamined = body_part
        ds.PositionReferenceIndicator = ""  # Type 2: no anatomical reference point
        ds.AcquisitionNumber = 1  # Type 2 (CT Image module)
        ipp = M[:3, 3] + k * nrm
        ds.ImagePositionPatient = [float(f"{v:.6f}") for v in ipp]
        ds.ImageOrientationPatient = iop
        ds.SliceLocation = float(f"{float(np.dot(ipp, n)):.6f}")
        ds.PixelSpacing = [float(f"{dr:.6g}"), float(f"{dc:.6g}")]
        ds.SliceThickness = float(f"{dk:.6g}")
        ds.SpacingBetweenSlices = float(f"{dk:.6g}")
        ds.KVP = 120
        ds.GantryDetectorTilt = 0
        ds.SamplesPerPixel = 1
        ds.PhotometricInterpretation = "MONOCHROME2"
        ds.Rows, ds.Columns = J, I
        ds.BitsAllocated = 16
        ds.BitsStored = 16
        ds.HighBit = 15
        ds.PixelRepresentation = 1
        ds.RescaleIntercept = float(intercepts[k])
        ds.RescaleSlope = float(slopes[k])
        ds.RescaleType = "HU"
        ds.WindowCenter = 40
        ds.WindowWidth = 2000
        stored = np.rint((hu[k].astype(np.float64) - intercepts[k]) / slopes[k])
        ds.PixelData = np.clip(stored, -32768, 32767).astype("<i2").tobytes()
        ds.save_as(path, enforce_file_format=True) if _has_enforce(pydicom) else ds.save_as(
            path, write_like_original=False)
        paths.append(path)
    return paths


def _has_enforce(pydicom) -> bool:
    return int(pydicom.__version__.split(".")[0]) >= 3


# ----------------------------------------------------------------------------- reading


@dataclass
class _Slice:
    path: Path
    ds: Any
    ipp: np.ndarray
    iop: np.ndarray


def read_ct(path: str | Path, *, series_uid: str | None = None,
            progress=None) -> CtVolume:
    """Read a CT volume from a DICOM series folder or a ``.nii`` / ``.nii.gz`` file.

    Parameters
    ----------
    path
        Folder of one DICOM series (files in sub-folders are not read), or a NIfTI file.
    series_uid
        The SeriesInstanceUID to read when the folder holds several series.
    progress
        Optional wrapper of the file iterator (a progress bar).

    Raises
    ------
    CtendoError
        Empty folder, non-DICOM files, several series and none chosen, not CT, localizers
        only, mixed orientations or sizes, duplicate positions, missing slices, non-uniform
        spacing, gantry tilt, pixel data that cannot be decoded.
    """
    path = Path(path)
    if not path.exists():
        raise CtendoError("not found", path)
    name = path.name.lower()
    if path.is_file():
        if name.endswith((".nii", ".nii.gz")):
            return _read_nifti(path)
        raise CtendoError("expected a DICOM series folder or a .nii/.nii.gz file", path)
    return _read_dicom_folder(path, series_uid, progress)


def _read_nifti(path: Path) -> CtVolume:
    import nibabel as nib

    try:
        img = nib.load(str(path))
        data = np.asarray(img.dataobj, dtype=np.float32)
    except Exception as exc:  # nibabel raises many types
        raise CtendoError(f"not a readable NIfTI file ({exc.__class__.__name__}: {exc})",
                          path) from None
    if data.ndim == 4 and data.shape[3] == 1:
        data = data[..., 0]
    if data.ndim != 3:
        raise CtendoError(f"expected a 3-D volume, got shape {data.shape}", path)
    hdr = img.header
    if "qform_code" in hdr and int(hdr["qform_code"]) == 0 and int(hdr["sform_code"]) == 0:
        # nibabel then guesses an affine (and sets zero voxel sizes to 1): positions unknown
        raise CtendoError("no qform or sform (both codes 0): the voxels' patient coordinates are "
                          "undefined", path)
    affine_ras = np.asarray(img.affine, dtype=float)
    if not np.all(np.isfinite(affine_ras)) or abs(np.linalg.det(affine_ras[:3, :3])) < 1e-12:
        raise CtendoError("NIfTI affine is singular or not finite", path)
    # nibabel: data[i, j, k], affine maps (i, j, k, 1) to RAS mm; LPS = diag(-1, -1, 1) RAS
    ijk_to_lps = np.diag([-1.0, -1.0, 1.0, 1.0]) @ affine_ras
    hu = np.ascontiguousarray(np.transpose(data, (2, 1, 0)))
    check_hu(hu, path)
    return CtVolume(hu, ijk_to_lps, {"source": "nifti", "path": str(path),
                                     "shape_kji": list(hu.shape)})


def _is_dicom(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            head = fh.read(132)
    except OSError:
        return False
    return len(head) == 132 and head[128:132] == b"DICM"


def _read_dicom_folder(folder: Path, series_uid: str | None, progress) -> CtVolume:
    import pydicom
    from pydicom.errors import InvalidDicomError

    files = sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))
    if not files:
        raise CtendoError("empty folder: no files to read as a DICOM series", folder)
    not_dicom = [p for p in files if p.name.upper() != "DICOMDIR" and not _is_dicom(p)]
    if not_dicom:
        more = f" and {len(not_dicom) - 1} more" if len(not_dicom) > 1 else ""
        raise CtendoError(f"not a DICOM file: {not_dicom[0].name}{more} (remove non-DICOM files "
                          "or point at the series folder)", folder)
    files = [p for p in files if p.name.upper() != "DICOMDIR"]
    if not files:
        raise CtendoError("folder holds only a DICOMDIR, no image files", folder)
    series: dict[str, list[Any]] = {}
    descr: dict[str, str] = {}
    it = files if progress is None else progress(files)
    for p in it:
        try:
            ds = pydicom.dcmread(p)
        except (InvalidDicomError, OSError, ValueError, EOFError) as exc:
            raise CtendoError(f"cannot read DICOM file {p.name} ({exc.__class__.__name__})",
                              folder) from None
        uid = str(getattr(ds, "SeriesInstanceUID", "") or "")
        series.setdefault(uid, []).append((p, ds))
        descr.setdefault(uid, f"{getattr(ds, 'Modality', '?')} "
                              f"'{getattr(ds, 'SeriesDescription', '')}'")
    dropped: dict[str, Any] = {}
    if series_uid is not None:
        if series_uid not in series:
            raise CtendoError(f"series {series_uid} not in this folder; it holds: "
                              + "; ".join(f"{u} ({descr[u]}, {len(v)} files)"
                                          for u, v in sorted(series.items())), folder)
        chosen = series_uid
    else:
        # series made only of localizers do not count as a choice
        image_series = {u: v for u, v in series.items()
                        if not all(_is_localizer(ds) for _, ds in v)}
        if len(image_series) > 1:
            raise CtendoError(f"{len(image_series)} series in this folder; choose one with "
                              "--series UID: " + "; ".join(
                                  f"{u} ({descr[u]}, {len(v)} files)"
                                  for u, v in sorted(image_series.items())), folder)
        if not image_series:
            raise CtendoError("only localizer (scout) images, no CT volume", folder)
        chosen = next(iter(image_series))
    if len(series) > 1:
        dropped["other_series"] = sorted(u for u in series if u != chosen)
    items = series[chosen]
    modalities = {str(getattr(ds, "Modality", "")) for _, ds in items}
    if modalities != {"CT"}:
        raise CtendoError(f"modality {', '.join(sorted(modalities)) or 'missing'} is not CT; "
                          "segment-ct needs Hounsfield units", folder)
    loc = [p.name for p, ds in items if _is_localizer(ds)]
    items = [(p, ds) for p, ds in items if not _is_localizer(ds)]
    if loc:
        dropped["localizers"] = loc
    if not items:
        raise CtendoError("only localizer (scout) images, no CT volume", folder)
    slices = []
    for p, ds in items:
        for tag in ("ImagePositionPatient", "ImageOrientationPatient", "PixelSpacing", "Rows",
                    "Columns", "PixelData"):
            if tag not in ds:
                raise CtendoError(f"{p.name} lacks {tag}", folder)
        slices.append(_Slice(p, ds, np.array(ds.ImagePositionPatient, dtype=float),
                             np.array(ds.ImageOrientationPatient, dtype=float)))
    return _assemble(folder, chosen, slices, dropped)


def _is_localizer(ds) -> bool:
    it = [str(v).upper() for v in (getattr(ds, "ImageType", None) or [])]
    return "LOCALIZER" in it


def _assemble(folder: Path, uid: str, slices: list[_Slice], dropped: dict) -> CtVolume:
    iop0 = slices[0].iop
    for s in slices:
        if s.iop.shape != (6,) or np.max(np.abs(s.iop - iop0)) > 1e-4:
            raise CtendoError(f"inconsistent ImageOrientationPatient ({s.path.name} differs from "
                              f"{slices[0].path.name}): not one volume", folder)
    sizes = {(int(s.ds.Rows), int(s.ds.Columns)) for s in slices}
    if len(sizes) > 1:
        counts = {z: sum((int(s.ds.Rows), int(s.ds.Columns)) == z for s in slices) for z in sizes}
        common = max(counts, key=counts.get)
        odd = next(s for s in slices if (int(s.ds.Rows), int(s.ds.Columns)) != common)
        raise CtendoError(f"mixed image sizes {sorted(sizes)} (rows x columns) in one series: "
                          f"{odd.path.name} is {int(odd.ds.Rows)}x{int(odd.ds.Columns)}, most are "
                          f"{common[0]}x{common[1]}", folder)
    spacings = {tuple(float(v) for v in s.ds.PixelSpacing) for s in slices}
    if len(spacings) > 1:
        raise CtendoError(f"mixed PixelSpacing {sorted(spacings)} in one series", folder)
    X, Y = iop0[:3], iop0[3:]
    if abs(np.linalg.norm(X) - 1) > 1e-3 or abs(np.linalg.norm(Y) - 1) > 1e-3 or abs(X @ Y) > 1e-3:
        raise CtendoError("ImageOrientationPatient is not two orthonormal vectors", folder)
    X, Y = X / np.linalg.norm(X), Y / np.linalg.norm(Y)
    n = np.cross(X, Y)
    tilts = {float(getattr(s.ds, "GantryDetectorTilt", 0) or 0) for s in slices}
    pos = np.array([s.ipp @ n for s in slices])
    order = np.argsort(pos, kind="stable")
    slices = [slices[i] for i in order]
    pos = pos[order]
    if len(slices) < 2:
        raise CtendoError("a single slice is not a volume (need at least 2)", folder)
    d = np.diff(pos)
    dup = np.nonzero(d < 1e-3)[0]
    if len(dup):
        a, b = slices[dup[0]].path.name, slices[dup[0] + 1].path.name
        raise CtendoError(f"duplicate slice position {pos[dup[0]]:.3f} mm ({a} and {b}); "
                          f"{len(dup)} duplicate(s)", folder)
    dk = float(np.median(d))
    if np.any(np.abs(d - dk) > max(0.01 * dk, 1e-3)):
        bad = int(np.argmax(np.abs(d - dk)))
        gap = d[bad]
        if gap > 1.5 * dk:
            raise CtendoError(f"missing slice(s): gap of {gap:.3f} mm between {slices[bad].path.name} "
                              f"and {slices[bad + 1].path.name} (spacing {dk:.3f} mm, about "
                              f"{int(round(gap / dk)) - 1} missing)", folder)
        raise CtendoError(f"non-uniform slice spacing ({gap:.3f} mm vs median {dk:.3f} mm)", folder)
    # in-plane offset between consecutive slices means a sheared (tilted) stack
    step = (slices[-1].ipp - slices[0].ipp) / (len(slices) - 1)
    shear = step - dk * n
    if any(abs(t) > 1e-3 for t in tilts) or np.linalg.norm(shear) > 1e-2 * max(dk, 1.0):
        raise CtendoError(
            f"gantry tilt (GantryDetectorTilt {sorted(tilts)} deg; slice stack sheared by "
            f"{np.linalg.norm(shear):.3f} mm per slice): the voxel grid is not orthogonal. "
            "Resample the series to an orthogonal grid first (e.g. Slicer's 'Resample "
            "Scalar Volume' or dcm2niix, then pass the .nii)", folder)
    dr, dc = (float(v) for v in slices[0].ds.PixelSpacing)
    if not (math.isfinite(dr) and math.isfinite(dc) and dr > 0 and dc > 0):
        raise CtendoError(f"{slices[0].path.name}: PixelSpacing {dr} {dc} is not two positive mm", folder)
    rows, cols = sizes.pop()
    hu = np.empty((len(slices), rows, cols), dtype=np.float32)
    rescale = set()
    for k, s in enumerate(slices):
        hu[k] = _pixels(folder, s)
        rescale.add(_rescale(folder, s))
    check_hu(hu, folder)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2] = dc * X, dr * Y, dk * n
    M[:3, 3] = slices[0].ipp
    info = {"source": "dicom", "path": str(folder), "series_uid": uid, "n_files": len(slices),
            "modality": "CT", "shape_kji": list(hu.shape), "per_slice_rescale": len(rescale) > 1,
            "dropped": dropped}
    return CtVolume(hu, M, info)


def _pixels(folder: Path, s: _Slice) -> np.ndarray:
    ds = s.ds
    rows, cols = int(ds.Rows), int(ds.Columns)
    try:
        if ds.file_meta.TransferSyntaxUID.is_compressed or int(getattr(ds, "SamplesPerPixel", 1)) != 1:
            arr = ds.pixel_array
        else:
            bits = int(ds.BitsAllocated)
            if bits not in (8, 16, 32):
                raise ValueError(f"BitsAllocated {bits}")
            signed = int(getattr(ds, "PixelRepresentation", 0)) == 1
            dt = np.dtype(f"{'<' if ds.file_meta.TransferSyntaxUID.is_little_endian else '>'}"
                          f"{'i' if signed else 'u'}{bits // 8}")
            raw = np.frombuffer(ds.PixelData, dtype=dt, count=rows * cols)
            arr = raw.reshape(rows, cols)
            stored = int(getattr(ds, "BitsStored", bits))
            if stored < bits:  # keep only the stored bits, sign-extended when signed
                mask = (1 << stored) - 1
                a = arr.astype(np.int64) & mask
                if signed:
                    a = np.where(a >= (1 << (stored - 1)), a - (1 << stored), a)
                arr = a
    except Exception as exc:
        raise CtendoError(f"cannot decode pixel data of {s.path.name} ({exc})", folder) from None
    if arr.shape != (rows, cols):
        raise CtendoError(f"{s.path.name}: pixel data shape {arr.shape} != {rows}x{cols}", folder)
    slope, intercept = _rescale(folder, s)
    out = arr.astype(np.float32)
    if slope != 1.0:
        out *= np.float32(slope)
    if intercept != 0.0:
        out += np.float32(intercept)
    return out


# A CT volume's values after rescale: Hounsfield units; beyond this either way the rescale or
# the pixel data is wrong (CT numbers span -1024 to about 3071, extended-range scanners to
# about 30000 for metal).
MAX_ABS_HU = 100_000.0


def _rescale(folder: Path, s: _Slice) -> tuple[float, float]:
    """``(RescaleSlope, RescaleIntercept)`` of a slice (1, 0 when absent), finite and slope != 0."""
    ds = s.ds
    try:
        slope = float(getattr(ds, "RescaleSlope", 1) or 1)
        intercept = float(getattr(ds, "RescaleIntercept", 0) or 0)
    except (TypeError, ValueError):
        raise CtendoError(f"{s.path.name}: RescaleSlope / RescaleIntercept are not numbers", folder) from None
    if not (math.isfinite(slope) and math.isfinite(intercept)) or slope == 0.0:
        raise CtendoError(f"{s.path.name}: RescaleSlope {slope} / RescaleIntercept {intercept} "
                          "must be finite, the slope non-zero", folder)
    return slope, intercept


def check_hu(hu: np.ndarray, path: Path) -> None:
    """Exit-1 error naming ``path`` unless the volume's values are finite, plausible HU."""
    finite = np.isfinite(hu)
    if not finite.all():
        n = int(hu.size - np.count_nonzero(finite))
        raise CtendoError(f"{n} voxels are NaN or Inf (pixel data or rescale broken)", path)
    lo, hi = float(hu.min()), float(hu.max())
    if max(-lo, hi) > MAX_ABS_HU:
        raise CtendoError(f"values {lo:.4g} .. {hi:.4g} are not Hounsfield units (check "
                          "RescaleSlope / RescaleIntercept)", path)
