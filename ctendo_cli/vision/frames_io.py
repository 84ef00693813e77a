"""Reading frames for ``ctendo detect-tip``: PNG (8/16-bit), NPY (2-D or a 3-D stack), a folder
of PNG/NPY files, an XRAY_FRAMES ``.npz``, or a (multi-frame) DICOM file.

Every reader returns ``[(source, image (H, W))]`` and raises :class:`CtendoError` naming the
file for anything it cannot use (unreadable, wrong dimensions, empty).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ctendo_cli.errors import CtendoError

IMAGE_SUFFIXES = (".png", ".npy", ".dcm")


def _check(img: np.ndarray, path: Path, what: str) -> np.ndarray:
    if img.ndim != 2:
        raise CtendoError(f"{what}: expected a 2-D image, got shape {img.shape}", path)
    if img.size == 0 or min(img.shape) < 32:
        raise CtendoError(f"{what}: image {img.shape} is empty or smaller than 32x32", path)
    return img


def _read_png(path: Path) -> list[tuple[str, np.ndarray]]:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CtendoError("not a readable PNG image", path)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    return [(path.name, _check(img, path, "PNG"))]


def _read_npy(path: Path) -> list[tuple[str, np.ndarray]]:
    try:
        a = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise CtendoError(f"not a readable NPY file ({exc.__class__.__name__})", path) from None
    if a.ndim == 3:
        return [(f"{path.name}[{k}]", _check(a[k], path, f"frame {k}")) for k in range(len(a))]
    return [(path.name, _check(a, path, "NPY"))]


def _read_npz(path: Path) -> list[tuple[str, np.ndarray]]:
    from ctendo_cli.io.artifacts import XRAY_FRAMES, read_npz

    art = read_npz(path, XRAY_FRAMES)
    imgs = art["images"]
    if imgs.ndim != 3 or len(imgs) == 0:
        raise CtendoError(f"images: expected (N, H, W) with N >= 1, got shape {imgs.shape}", path)
    return [(f"{path.name}[{k}]", _check(imgs[k], path, f"frame {k}")) for k in range(len(imgs))]


def _read_dicom(path: Path) -> list[tuple[str, np.ndarray]]:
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
    n = int(getattr(ds, "NumberOfFrames", 1) or 1)
    if n > 1 or arr.ndim == 3:
        return [(f"{path.name}[{k}]", _check(arr[k], path, f"frame {k}")) for k in range(arr.shape[0])]
    return [(path.name, _check(arr, path, "DICOM"))]


def load_frames(path: str | Path) -> list[tuple[str, np.ndarray]]:
    """Frames from a file or a folder (PNG/NPY/DICOM files in name order)."""
    p = Path(path)
    if not p.exists():
        raise CtendoError("file not found", p)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file())
        if not files:
            raise CtendoError("folder holds no PNG, NPY or DICOM frames", p)
        out: list[tuple[str, np.ndarray]] = []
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
