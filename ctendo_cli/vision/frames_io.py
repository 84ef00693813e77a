"""Reading frames for ``ctendo detect-tip``: PNG (8/16-bit), TIFF (8/16-bit or float, one page
per frame: what frame grabbers and other renderers' DRRs write), JPEG, NPY (2-D or a 3-D
stack), a folder of such files, an XRAY_FRAMES ``.npz``, or a (multi-frame) DICOM file.
Colour images are read as grey (OpenCV's luma weights).

:func:`read_frames` returns one :class:`Frame` per image: the image (H, W), where it came from
and, where the file says so (DICOM), the pixel size on the object plane. :func:`load_frames`
is the older ``[(source, image (H, W))]`` form of the same. Every reader raises
:class:`CtendoError` naming the file for anything it cannot use (unreadable, wrong dimensions,
empty, a pixel spacing that is not a positive number).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ctendo_cli.errors import CtendoError

IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".npy", ".dcm")
_RASTER_NAMES = {".png": "PNG", ".jpg": "JPEG", ".jpeg": "JPEG", ".tif": "TIFF", ".tiff": "TIFF"}


@dataclass(frozen=True)
class PixelSize:
    """A pixel's size on the object plane (for a C-arm: at the isocentre), mm.

    ``row_mm`` is the distance between rows (along v), ``col_mm`` between columns (along u),
    in DICOM's PixelSpacing order; ``attribute`` names where in the file they came from.
    """

    row_mm: float
    col_mm: float
    attribute: str
    source: str = "dicom"  # the kind of file: "dicom", or "npz" (simulated frames' metadata)

    @property
    def mm(self) -> float:
        """One size for both axes (the detector assumes square pixels): the mean, mm/px."""
        return 0.5 * (self.row_mm + self.col_mm)

    @property
    def anisotropy(self) -> float:
        """``|row - column| / mean``: 0 for square pixels."""
        return abs(self.row_mm - self.col_mm) / self.mm


@dataclass(frozen=True)
class Frame:
    """One image of a frame file.

    ``source`` is the file name, ``name[k]`` for frame ``k`` of a stack (``index`` = k, None
    for a single-frame file); ``pixel`` the pixel size the file gives, None where it gives none.
    """

    source: str
    image: np.ndarray  # (H, W)
    path: Path
    index: int | None = None
    pixel: PixelSize | None = None


def _check(img: np.ndarray, path: Path, what: str) -> np.ndarray:
    if img.ndim != 2:
        raise CtendoError(f"{what}: expected a 2-D image, got shape {img.shape}", path)
    if img.size == 0 or min(img.shape) < 32:
        raise CtendoError(f"{what}: image {img.shape} is empty or smaller than 32x32", path)
    return img


def _frames(path: Path, images: np.ndarray, what: str, *, stack: bool,
            pixels: list[PixelSize | None] | None = None) -> list[Frame]:
    """The frames of one file: ``images`` (N, H, W) when ``stack``, else one (H, W) image;
    ``pixels`` one pixel size (or None) per frame."""
    px = pixels if pixels is not None else [None] * (len(images) if stack else 1)
    if not stack:
        return [Frame(path.name, _check(images, path, what), path, None, px[0])]
    return [Frame(f"{path.name}[{k}]", _check(images[k], path, f"frame {k}"), path, k, px[k])
            for k in range(len(images))]


def _grey(img: np.ndarray) -> np.ndarray:
    """An OpenCV image (H, W) or (H, W, 3|4) as grey (H, W), its depth kept."""
    import cv2

    if img.ndim == 3 and img.shape[2] in (3, 4):
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    if img.ndim == 3 and img.shape[2] == 1:
        return img[:, :, 0]
    return img


def _read_raster(path: Path) -> list[Frame]:
    """A PNG or JPEG (one frame), or a TIFF (one frame per page), at its own bit depth."""
    import cv2

    what = _RASTER_NAMES[path.suffix.lower()]
    if what == "TIFF":
        try:
            ok, pages = cv2.imreadmulti(str(path), flags=cv2.IMREAD_UNCHANGED)
        except cv2.error:
            ok, pages = False, []
        if not ok or not pages:
            raise CtendoError("not a readable TIFF image", path)
        if len(pages) > 1:
            shapes = {p.shape for p in pages}
            if len(shapes) > 1:
                raise CtendoError(f"TIFF pages differ in size ({sorted(shapes)})", path)
            return _frames(path, np.stack([_grey(p) for p in pages]), what, stack=True)
        img = pages[0]
    else:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise CtendoError(f"not a readable {what} image", path)
    return _frames(path, _grey(img), what, stack=False)


def _read_npy(path: Path) -> list[Frame]:
    try:
        a = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise CtendoError(f"not a readable NPY file ({exc.__class__.__name__})", path) from None
    return _frames(path, a, "NPY", stack=a.ndim == 3)


def _read_npz(path: Path, pixel_sizes: bool) -> list[Frame]:
    from ctendo_cli.io.artifacts import XRAY_FRAMES, read_npz

    return _npz_frames(path, read_npz(path, XRAY_FRAMES), pixel_sizes)


def _npz_frames(path: Path, art, pixel_sizes: bool) -> list[Frame]:
    """The frames of an X-ray frames ``.npz`` (its read artifact ``art``); the pixel size from
    its metadata's ``pixel_mm_at_iso`` (what ``ctendo simulate xray`` records), where present."""
    from ctendo_cli.io.artifacts import finite_array

    imgs = art["images"]
    if imgs.ndim != 3 or len(imgs) == 0:
        raise CtendoError(f"images: expected (N, H, W) with N >= 1, got shape {imgs.shape}", path)
    px = None
    if pixel_sizes and art.meta.get("pixel_mm_at_iso") is not None:
        mm = float(finite_array(path, "__meta__ pixel_mm_at_iso", art.meta["pixel_mm_at_iso"],
                                shape=()))
        if mm <= 0:
            raise CtendoError(f"__meta__ pixel_mm_at_iso {mm} must be > 0 mm", path)
        px = PixelSize(mm, mm, "__meta__ pixel_mm_at_iso", source="npz")
    return _frames(path, imgs, "images", stack=True, pixels=[px] * len(imgs))


# ----------------------------------------------------------------------------- DICOM
def _positive_numbers(ds, keyword: str, count: int, path: Path, where: str = "") -> list[float] | None:
    """``count`` finite positive numbers of the DICOM attribute ``keyword`` of ``ds``, or None
    where it is absent or empty; CtendoError naming the file and the attribute for any other
    value (zero, negative, NaN, text, the wrong number of values). ``where`` prefixes the
    attribute's name in messages (the sequence it sits in)."""
    name = f"{where}{keyword}"
    try:
        value = ds.get(keyword)
    except Exception:  # pydicom converts a DS on access: text in one raises here
        raise CtendoError(f"{name} is not a number", path) from None
    items = [] if value is None else [value] if isinstance(value, (str, bytes, float, int)) else list(value)
    if not items or items == [""]:
        return None
    try:
        nums = [float(v) for v in items]
    except (TypeError, ValueError):
        raise CtendoError(f"{name} {[str(v) for v in items]} is not a number", path) from None
    if len(nums) != count:
        raise CtendoError(f"{name} has {len(nums)} values, expected {count}", path)
    if not all(math.isfinite(x) and x > 0 for x in nums):
        raise CtendoError(f"{name} {nums} must be finite and > 0 mm", path)
    return nums


def _measures_spacing(groups, path: Path, where: str) -> PixelSize | None:
    """PixelSpacing of an Enhanced object's functional group (a Dataset holding
    PixelMeasuresSequence), or None."""
    seq = groups.get("PixelMeasuresSequence") if groups is not None else None
    if not seq:
        return None
    where = f"{where} > PixelMeasuresSequence > "
    rc = _positive_numbers(seq[0], "PixelSpacing", 2, path, where)
    return None if rc is None else PixelSize(rc[0], rc[1], f"{where}PixelSpacing")


def _dicom_pixel_sizes(ds, n: int, path: Path) -> list[PixelSize | None]:
    """The pixel size of each of the ``n`` frames of ``ds``, first found of: the per-frame
    functional group, the shared one (both PixelMeasuresSequence > PixelSpacing), PixelSpacing
    (0028,0030), ImagerPixelSpacing (0018,1164) over EstimatedRadiographicMagnificationFactor
    (0018,1114) (ImagerPixelSpacing is at the detector; the magnification brings it to the
    isocentre) where that is given."""
    per_frame = ds.get("PerFrameFunctionalGroupsSequence") or []
    shared = ds.get("SharedFunctionalGroupsSequence") or []
    own = [_measures_spacing(per_frame[k], path, f"PerFrameFunctionalGroupsSequence[{k}]")
           if k < len(per_frame) else None for k in range(n)]
    if all(own):
        return own
    # the fallbacks are read only where a frame needs them (an attribute no frame uses
    # cannot fail the file)
    fallback = _measures_spacing(shared[0], path, "SharedFunctionalGroupsSequence") if shared else None
    fallback = fallback or _top_level_spacing(ds, path)
    return [px or fallback for px in own]


def _top_level_spacing(ds, path: Path) -> PixelSize | None:
    """PixelSpacing, else ImagerPixelSpacing (over the magnification factor), of the dataset."""
    rc = _positive_numbers(ds, "PixelSpacing", 2, path)
    if rc is not None:
        return PixelSize(rc[0], rc[1], "PixelSpacing")
    rc = _positive_numbers(ds, "ImagerPixelSpacing", 2, path)
    if rc is None:
        return None
    mag = _positive_numbers(ds, "EstimatedRadiographicMagnificationFactor", 1, path)
    if mag is None:
        return PixelSize(rc[0], rc[1], "ImagerPixelSpacing (at the detector; no magnification factor)")
    return PixelSize(rc[0] / mag[0], rc[1] / mag[0],
                     "ImagerPixelSpacing / EstimatedRadiographicMagnificationFactor")


def _read_dicom(path: Path, pixel_sizes: bool = True) -> list[Frame]:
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
        arr = arr.max() - arr  # MONOCHROME1: low values are bright; make them the high ones
    n = int(getattr(ds, "NumberOfFrames", 1) or 1)
    stack = n > 1 or arr.ndim == 3
    n_out = arr.shape[0] if stack else 1
    pixels = _dicom_pixel_sizes(ds, n_out, path) if pixel_sizes else None
    return _frames(path, arr, "DICOM", stack=stack, pixels=pixels)


# ----------------------------------------------------------------------------- entry points
def read_frames(path: str | Path, *, pixel_sizes: bool = True) -> list[Frame]:
    """Frames from a file or a folder (its PNG/TIFF/JPEG/NPY/DICOM files in name order), in file
    order.

    ``pixel_sizes=False`` leaves the pixel size unread (the DICOM spacing, the frames file's
    metadata; ``Frame.pixel`` None): for a caller that takes the size from elsewhere, a broken
    spacing it would not use is no error.
    """
    p = Path(path)
    if not p.exists():
        raise CtendoError("file not found", p)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file())
        if not files:
            raise CtendoError("folder holds no PNG, TIFF, JPEG, NPY or DICOM frames", p)
        return [fr for f in files for fr in read_frames(f, pixel_sizes=pixel_sizes)]
    suf = p.suffix.lower()
    if suf in _RASTER_NAMES:
        return _read_raster(p)
    if suf == ".npy":
        return _read_npy(p)
    if suf == ".npz":
        return _read_npz(p, pixel_sizes)
    if suf in (".dcm", ".dicom") or _looks_dicom(p):
        return _read_dicom(p, pixel_sizes)
    raise CtendoError("unsupported frame file (use PNG, TIFF, JPEG, NPY, NPZ frames or DICOM)", p)


def read_labelled(path: str | Path, truth: str | Path | None = None, *, pixel_sizes: bool = True
                  ) -> tuple[list[Frame], np.ndarray, np.ndarray]:
    """Frames with their true tips: ``(frames (N) as :func:`read_frames` gives them, tip_uv
    (N, 2) px, NaN where no scope; has_scope (N,) bool)``. The truth comes from ``truth``, a
    tips JSON (``ctendo.tips``, the file ``detect-tip`` writes, e.g. corrected by hand: per
    frame, in order, ``u``, ``v`` and ``found``, false where no scope is in view; a ``source``
    given must name the same frame), else from ``path`` itself where it is an X-ray frames
    ``.npz`` (``tip_uv``, ``has_scope``; the file read once). :class:`CtendoError` naming the
    file where the truth does not fit the frames or there is none."""
    from ctendo_cli.io.artifacts import XRAY_FRAMES, finite_array, read_npz

    p = Path(path)
    if truth is not None:
        frames = read_frames(p, pixel_sizes=pixel_sizes)
        return (frames, *_json_truth(truth, frames, p.name))
    if p.suffix.lower() != ".npz":
        raise CtendoError("no truth: give a tips JSON of the true tips, or an X-ray frames .npz with "
                          "tip_uv and has_scope", p)
    art = read_npz(p, XRAY_FRAMES)
    frames = _npz_frames(p, art, pixel_sizes)
    n = len(frames)
    has = np.asarray(art["has_scope"], bool).reshape(-1)
    if len(has) != n:
        raise CtendoError(f"has_scope holds {len(has)} values for {n} frames", p)
    tips = finite_array(p, "tip_uv", np.where(has[:, None], art["tip_uv"], 0.0), shape=(n, 2))
    return frames, np.where(has[:, None], tips, np.nan), has


def _json_truth(truth: str | Path, frames: list[Frame], name: str) -> tuple[np.ndarray, np.ndarray]:
    """:func:`read_labelled`'s truth from a tips JSON for ``frames`` (of the file ``name``)."""
    from ctendo_cli.io.artifacts import TIPS, finite_array, read_json

    n = len(frames)
    rows = read_json(truth, TIPS)["frames"]
    if not isinstance(rows, list) or len(rows) != n:
        raise CtendoError(f"holds {len(rows) if isinstance(rows, list) else 'no list of'} frames, "
                          f"{name} holds {n}", truth)
    tips, has = np.full((n, 2), np.nan), np.zeros(n, bool)
    for k, (r, fr) in enumerate(zip(rows, frames)):
        if not isinstance(r, dict) or not isinstance(r.get("found"), bool):
            raise CtendoError(f"frames[{k}]: needs 'found' (true or false)", truth)
        if "source" in r and r["source"] != fr.source:
            raise CtendoError(f"frames[{k}] is {r['source']!r}, the frames file's is {fr.source!r}", truth)
        if r["found"]:
            has[k] = True
            tips[k] = finite_array(truth, f"frames[{k}] u, v", [r.get("u"), r.get("v")], shape=(2,))
    return tips, has


def load_frames(path: str | Path) -> list[tuple[str, np.ndarray]]:
    """``[(source, image (H, W))]`` of :func:`read_frames` (no pixel sizes)."""
    return [(f.source, f.image) for f in read_frames(path)]


def _looks_dicom(p: Path) -> bool:
    try:
        with open(p, "rb") as fh:
            head = fh.read(132)
        return head[128:132] == b"DICM"
    except OSError:
        return False


# ----------------------------------------------------------------------------- output names
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")
_MAX_STEM = 96  # characters of the source's stem kept (file names stay far below 255 bytes)


def output_names(frames: list[Frame], tag: str = "overlay", ext: str = ".png") -> list[str]:
    """One file name per frame, after its source: ``a.png`` -> ``a_<tag><ext>``, frame k of
    ``frames.npz`` -> ``frames_<kkkk>_<tag><ext>`` (k: 4 digits or more).

    Characters other than ASCII letters, digits, ``.``, ``_`` and ``-`` become ``_`` (and a
    leading ``.`` is dropped, so no name is hidden). Names are unique, also on case-insensitive
    file systems: a name already taken (by ``a.npy`` beside ``a.png`` in one folder) gets the
    frame's index in the run appended, ``a_<tag>_<iiii><ext>``; no first-choice name ends so.
    """
    taken: set[str] = set()
    out = []
    for i, fr in enumerate(frames):
        stem = _UNSAFE.sub("_", fr.path.stem)[:_MAX_STEM].lstrip(".") or "frame"
        if fr.index is not None:
            stem += f"_{fr.index:04d}"
        name = f"{stem}_{tag}{ext}"
        if name.casefold() in taken:
            name = f"{stem}_{tag}_{i:04d}{ext}"
        taken.add(name.casefold())
        out.append(name)
    return out
