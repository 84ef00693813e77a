"""Each frame's pixel size on the plane the scope moves in, mm/px, and where it came from.

First found of: a size the user gives for every frame (``--pixel-mm``); the image map's
local scale at the frame's centre (``--image-map``); the frame file's own
(:attr:`~ctendo_cli.vision.frames_io.Frame.pixel`: DICOM spacing, a frames ``.npz``'s
recorded size); the configured default (``configs/detect.toml: pixel_mm``).
"""

from __future__ import annotations

from pathlib import Path

from ctendo_cli.errors import CtendoError

#: Accepted pixel sizes, mm/px on the scope's plane: a C-arm at the isocentre gives about
#: 0.1-1; a value outside this range is a wrong unit or a wrong file, not a scale to trust.
PIXEL_MM_RANGE = (0.05, 5.0)


def in_range(mm: float, what: str, path: Path | None) -> float:
    """``mm`` (mm/px) when finite and within :data:`PIXEL_MM_RANGE`, else CtendoError naming
    ``path`` and ``what`` it came from. Rounded to 1e-6 mm so that frames of one scale share
    one detector."""
    lo, hi = PIXEL_MM_RANGE
    if not (lo <= mm <= hi):  # also NaN
        raise CtendoError(f"pixel size {mm:.4g} mm/px from {what} is outside {lo}..{hi} mm/px", path)
    return round(float(mm), 6)


def pixel_sizes(frames: list, *, pixel_mm: float | None, image_map: Path | None,
                default_mm: float) -> list[tuple[float, str]]:
    """``(mm/px, source)`` for each of ``frames`` (:class:`~ctendo_cli.vision.frames_io.Frame`).
    Sources: "--pixel-mm", "image-map", the frame's own ("dicom", "npz"), "detect.toml"."""
    if pixel_mm is not None:
        return [(round(float(pixel_mm), 6), "--pixel-mm")] * len(frames)
    if image_map is not None:
        from ctendo_cli.calibration.image_map import load_image_map

        imap = load_image_map(image_map)  # names the file when missing or broken
        out = []
        for f in frames:
            h, w = f.image.shape
            centre = ((w - 1) / 2.0, (h - 1) / 2.0)  # (u, v) px
            out.append((in_range(imap.mm_per_pixel(centre), "the image map at the image centre",
                                 image_map), "image-map"))
        return out
    return [(in_range(f.pixel.mm, f.pixel.attribute, f.path), f.pixel.source)
            if f.pixel is not None else (round(float(default_mm), 6), "detect.toml") for f in frames]


def pixel_source(sizes: list[tuple[float, str]]) -> str:
    """tips.json's ``pixel_mm_source``: the frames' one source, or "per frame"."""
    sources = {src for _, src in sizes}
    return sources.pop() if len(sources) == 1 else "per frame"
