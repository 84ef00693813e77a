"""Reading frames for ``ctendo detect-tip``: PNG (8/16-bit), NPY (2-D or a 3-D stack), a folder
of PNG/NPY files, an XRAY_FRAMES ``.npz``, or a (multi-frame) DICOM file.

Every reader returns ``[LoadedFrame]`` and raises :class:`CtendoError` naming the file for
anything it cannot use (unreadable, wrong dimensions, empty). A DICOM frame carries its pixel
size in mm (``ImagerPixelSpacing``, the detector's, as a C-arm writes it; else
``PixelSpacing``); the other formats carry none (None).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ctendo_cli.errors import CtendoError


@dataclass
class LoadedFrame:
    """One frame: where it came from (``file`` or ``file[k]``), the image (H, W), mm per px."""

    source: str
    image: np.ndarray
    pixel_mm: float | None = None

IMAGE_SUFFIXES = (".png", ".npy", ".dcm")


def _check(img: np.ndarray, path: Path, what: str) -> np.ndarray:
    if img.ndim != 2:
        raise CtendoError(f"{what}: expected a 2-D image, got shape {img.shape}", path)
    if img.size == 0 or min(img.shape) < 32:
        raise CtendoError(f"{what}: image {img.shape} is empty or smaller than 32x32", path)
    return img


def _read_png(path: Path) -> list[LoadedFrame]:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CtendoError("not a readable PNG image", path)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    return [LoadedFrame(path.name, _check(img, path, "PNG"))]


def _read_npy(path: Path) -> list[LoadedFrame]:
    try:
        a = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise CtendoError(f"not a readable NPY file ({exc.__class__.__name__})", path) from None
    if a.ndim == 3:
        return [LoadedFrame(f"{path.name}[{k}]", _check(a[k], path, f"frame {k}")) for k in range(len(a))]
    return [LoadedFrame(path.name, _check(a, path, "NPY"))]


def _read_npz(path: Path) -> list[LoadedFrame]:
    from ctendo_cli.io.artifacts import XRAY_FRAMES, read_npz

    art = read_npz(path, XRAY_FRAMES)
    imgs = art["images"]
    if imgs.ndim != 3:
        raise CtendoError(f"images: expected (N, H, W), got shape {imgs.shape}", path)
    pix = art.meta.get("pixel_mm_at_iso")
    pix = float(pix) if isinstance(pix, (int, float)) and np.isfinite(pix) and pix > 0 else None
    return [LoadedFrame(f"{path.name}[{k}]", _check(imgs[k], path, f"frame {k}"), pix)
            for k in range(len(imgs))]


def _read_dicom(path: Path) -> list[LoadedFrame]:
    import pydicom

    try:
        ds = pydicom.dcmread(path)
        arr = ds.pixel_array
    except Exception as exc:
        raise CtendoError(f"not a readable DICOM image ({exc.__class__.__name__})", path) from None
    slope = float(getattr(ds, "RescaleSlope", 1.0) or 1.0)
    icpt = float(getattr(ds, "RescaleIntercept", 0.0) or 0.0)
    arr = arr.astype(np.float32) * slope + icpt
    if getattr(ds, "PhotometricInterpretation", "MONOCHROME2") == "MONOCHROME1":
        arr = arr.max() - arr
    pix = _dicom_pixel_mm(ds, path)
    n = int(getattr(ds, "NumberOfFrames", 1) or 1)
    if n > 1 or arr.ndim == 3:
        return [LoadedFrame(f"{path.name}[{k}]", _check(arr[k], path, f"frame {k}"), pix)
                for k in range(arr.shape[0])]
    return [LoadedFrame(path.name, _check(arr, path, "DICOM"), pix)]


def _dicom_pixel_mm(ds, path: Path) -> float | None:
    """The frame's pixel size, mm: the mean of ImagerPixelSpacing (at the detector, as XA/RF
    write it), else PixelSpacing; None where neither is present."""
    for tag in ("ImagerPixelSpacing", "PixelSpacing"):
        v = getattr(ds, tag, None)
        if v is None:
            continue
        try:
            vals = [float(x) for x in v]
        except (TypeError, ValueError):
            raise CtendoError(f"{tag} is not numeric ({v!r})", path) from None
        if len(vals) != 2 or not all(np.isfinite(x) and x > 0 for x in vals):
            raise CtendoError(f"{tag} must be two positive numbers, got {v!r}", path)
        return float(np.mean(vals))
    return None


def load_frames(path: str | Path) -> list[LoadedFrame]:
    """Frames from a file or a folder (PNG/NPY/DICOM files in name order)."""
    p = Path(path)
    if not p.exists():
        raise CtendoError("file not found", p)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file())
        if not files:
            raise CtendoError("folder holds no PNG, NPY or DICOM frames", p)
        out: list[LoadedFrame] = []
        for f in files:
            out += load_frames(f)
        return out
    suf = p.suffix.lower()
    if suf == ".png":
        return _read_png(p)
    if suf == ".npy":
        return _read_npy(p)
    if suf == ".npz":
        return _read_npz(p)
    if suf in (".dcm", ".dicom") or _looks_dicom(p):
        return _read_dicom(p)
    raise CtendoError("unsupported frame file (use PNG, NPY, NPZ frames or DICOM)", p)


def _looks_dicom(p: Path) -> bool:
    try:
        with open(p, "rb") as fh:
            head = fh.read(132)
        return head[128:132] == b"DICM"
    except OSError:
        return False
