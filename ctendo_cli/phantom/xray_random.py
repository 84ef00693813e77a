"""Domain-randomised C-arm frames: the ``generator`` family of the tip detector's evaluation,
and the training frames of its ``heatmap`` nets (and of ``ctendo train-tip``).

Everything a real C-arm and bench vary is drawn per frame, so that a detector trained here has
no single renderer's look to lean on. A frame is composed in line-integral space ``P`` (the sum
of ``mu * length`` along each ray; unit-less) and then imaged:

1. **background** ``P_bg``: a parallel-beam DRR of one of many CT volumes (the anatomy
   phantoms, procedural heads of :mod:`ctendo_cli.phantom.head`, any CT a user passes) seen
   from a random view, zoom, rotation and crop; or a non-anatomical texture (smooth random
   fields, blobs, steps);
2. **the scope**: a tube of the scope's diameter (``configs/endoscope.toml``) along a centreline
   from the kinematic model (shaft, notched bending section, wrist; projected from a random
   3-D pose) or a random smooth 2-D curve, entering from any border; its chord
   ``2 sqrt(r^2 - d^2)`` times an attenuation from faint (~10 % local contrast) to saturating,
   with a hemispherical distal end; sometimes the tip lies in dense bone or beside
   a wall as dark as the scope, or part of the scope is covered; where the displayed frame
   would hide the tip, the scope is drawn darker (:func:`tip_visible`), so every label can be
   seen;
3. **distractors** as dark as or darker than the scope, often crossing it: wires, rings and
   open arcs, leads with beads along them (their wire from unseen to plain), radio-opaque
   markers (spheres, scattered or in a grid), screws (some with a head) and plates, a second
   tube through the frame, collimator and table edges; from none to a crowd per frame
   (:mod:`ctendo_cli.phantom.xray_clutter`);
4. **imaging and display**: photons ``N0 exp(-P)``, vignetting, blur (the detector's in px and
   the focal spot's in mm), Poisson-Gaussian noise, log or linear intensity, a random window,
   gamma, sometimes contrast equalisation (CLAHE), either polarity, 8- or 16-bit quantisation;
   256-1024 px, 0.2-0.8 mm/px.

The truth tip is the centre of the distal end cap (the centreline's last point), in pixels
(u column, v row) of the frame, pixel centres at integers; the mask is the tube's footprint.
All lengths are drawn in mm and converted with the frame's pixel size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ctendo_cli.errors import CtendoError
from ctendo_cli.phantom.drr import parallel_drr, random_view
from ctendo_cli.phantom.xray_clutter import collimate, distractors
from ctendo_cli.phantom.xray_shapes import kinematic_centreline, random_curve_2d, tube_integral

#: Bumped whenever a change draws different frames from the same seed: training caches of
#: generator samples carry it in their key (``train-tip-heatmap --cache-dir``).
GENERATOR_VERSION = 4

# Ranges drawn per frame; lengths in mm unless named _px.
IMAGE_PX = (256, 1024)
PIXEL_MM = (0.2, 0.8)
NO_SCOPE_FRACTION = 0.12
INVERTED_FRACTION = 0.15
SCOPE_INTEGRAL = (0.12, 4.0)       # the scope's peak line integral, log-uniform: 10 % local contrast to near-black
TIP_MARGIN_MM = 6.0                # the tip stays this far inside the frame
PHOTONS = (200.0, 1e5)             # per pixel, log-uniform
# Blur sigma, in quadrature: the detector's own (scintillator spread, pixel aperture) in its
# pixels, and the focal spot's geometric unsharpness in mm at the object. v3 drew one blur in mm
# (0.1-0.7), which at 0.8 mm/px stays under 0.9 px (a quarter of the scope's width), less than a
# real detector spreads at its coarsest binning.
DETECTOR_BLUR_PX = (0.3, 1.5)
FOCAL_BLUR_MM = (0.1, 0.6)
VISIBLE_CONTRAST = 0.04            # the tip's darkness below its surroundings, display range ...
VISIBLE_SNR = 3.0                  # ... and in units of the pixel noise, for a visible tip
VISIBILITY_BOOST = 1.6             # the scope's integral is raised by this factor ...
VISIBILITY_BOOSTS = 4              # ... at most this many times until the tip is visible


@dataclass
class RandomFrame:
    """One training frame: image (H, W) float32 in [0, 1], scope dark unless ``inverted``;
    ``tip_uv`` (2,) px (NaN without scope); ``mask`` (H, W) bool; mm per pixel; the scope's
    width in px; the background's source."""

    image: np.ndarray
    tip_uv: np.ndarray
    mask: np.ndarray
    has_scope: bool
    pixel_mm: float
    width_px: float
    inverted: bool
    source: str


# ------------------------------------------------------------------------------ backgrounds
class BackgroundBank:
    """DRRs of CT volumes from several views, sampled per frame at any pixel size.

    ``volumes``: ``[(name, CtVolume)]``; each is projected from ``views_per_volume`` random
    views (lateral, oblique, AP) at ``drr_pixel_mm`` once, here.
    """

    def __init__(self, volumes, rng: np.random.Generator, *, views_per_volume: int = 4,
                 drr_pixel_mm: float = 0.6) -> None:
        self.drr_pixel_mm = float(drr_pixel_mm)
        self.drrs: list[tuple[str, np.ndarray]] = []
        kinds = ("lateral", "lateral", "oblique", "ap", "any")
        for name, vol in volumes:
            for k in range(views_per_volume):
                view = random_view(rng, kinds[k % len(kinds)])
                self.drrs.append((f"{name}/{k}", parallel_drr(vol, view, pixel_mm=self.drr_pixel_mm)))
        if not self.drrs:
            raise CtendoError("the background bank has no CT volume")

    def sample(self, rng: np.random.Generator, size_wh: tuple[int, int], pixel_mm: float
               ) -> tuple[str, np.ndarray]:
        """A (H, W) float32 line-integral crop at ``pixel_mm``: random DRR, zoom, rotation, shift."""
        import cv2

        name, drr = self.drrs[int(rng.integers(len(self.drrs)))]
        w, h = size_wh
        zoom = self.drr_pixel_mm / pixel_mm * rng.uniform(0.8, 1.25)  # frame px per DRR px
        ang = rng.uniform(-180, 180) if rng.random() < 0.5 else rng.uniform(-20, 20)
        # A random DRR point at the frame centre, biased to where there is anatomy.
        ys, xs = np.nonzero(drr > 0.3 * drr.max())
        if len(xs):
            j = int(rng.integers(len(xs)))
            c = np.array([xs[j], ys[j]], float) + rng.normal(0, 10, 2)
        else:
            c = np.array(drr.shape[::-1], float) / 2
        m = cv2.getRotationMatrix2D((float(c[0]), float(c[1])), ang, zoom)
        m[:, 2] += np.array([w / 2.0, h / 2.0]) - c
        out = cv2.warpAffine(drr, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        return name, out * rng.uniform(0.5, 1.6)


def smooth_field(rng: np.random.Generator, shape: tuple[int, int], scale_px: float) -> np.ndarray:
    """Zero-mean, unit-std Gaussian random field (H, W) with correlation length ``scale_px``."""
    import cv2

    h, w = shape
    f = max(scale_px / 4.0, 1.0)
    small = rng.normal(size=(max(int(h / f), 4), max(int(w / f), 4))).astype(np.float32)
    small = cv2.GaussianBlur(small, (0, 0), max(scale_px / f, 0.5))
    out = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    return (out - out.mean()) / (out.std() + 1e-6)


def texture_background(rng: np.random.Generator, shape: tuple[int, int], pixel_mm: float) -> np.ndarray:
    """A non-anatomical line-integral image: multi-scale smooth fields, blobs and steps."""
    import cv2

    h, w = shape
    p = np.zeros(shape, np.float32)
    for scale_mm, amp in ((60.0, 0.6), (20.0, 0.4), (6.0, 0.15)):
        p += rng.uniform(0.0, amp) * smooth_field(rng, shape, scale_mm / pixel_mm)
    for _ in range(int(rng.integers(0, 6))):
        blob = np.zeros(shape, np.float32)
        c = (int(rng.integers(w)), int(rng.integers(h)))
        ax = tuple(int(max(rng.uniform(3, 40) / pixel_mm, 2)) for _ in range(2))
        cv2.ellipse(blob, c, ax, rng.uniform(0, 180), 0, 360, 1.0, -1)
        p += rng.uniform(-0.8, 1.5) * cv2.GaussianBlur(blob, (0, 0), rng.uniform(0.5, 4.0) / pixel_mm)
    if rng.random() < 0.4:
        n = rng.normal(size=2)
        yy, xx = np.mgrid[0:h, 0:w]
        side = (xx - w * rng.random()) * n[0] + (yy - h * rng.random()) * n[1] > 0
        p += rng.uniform(-1.0, 1.0) * cv2.GaussianBlur(side.astype(np.float32), (0, 0), 1.5)
    return p - p.min() + rng.uniform(0.5, 3.0)  # soft tissue under everything


# ------------------------------------------------------------------------------ the scope in the frame
def place_in_frame(rng: np.random.Generator, curve_mm: np.ndarray, size_wh: tuple[int, int],
                   pixel_mm: float) -> np.ndarray | None:
    """(N, 2) px of a curve (mount -> tip, mm) rotated and moved so that its tip lies inside the
    frame with a margin and it crosses a border (entering from outside); None if it cannot."""
    w, h = size_wh
    m = TIP_MARGIN_MM / pixel_mm
    for _ in range(20):
        tip = np.array([rng.uniform(m, w - 1 - m), rng.uniform(m, h - 1 - m)])
        a = rng.uniform(0, 2 * np.pi)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        if rng.random() < 0.5:
            R = R @ np.diag([1.0, -1.0])
        px = (curve_mm - curve_mm[-1]) @ R.T / pixel_mm + tip
        inside = (px[:, 0] > -0.5) & (px[:, 0] < w - 0.5) & (px[:, 1] > -0.5) & (px[:, 1] < h - 0.5)
        if not inside[0] and inside[-1]:
            first_in = int(np.flatnonzero(~inside)[-1])  # the last point outside: keep the rest
            return px[max(first_in - 2, 0):]
    return None


# ------------------------------------------------------------------------------ imaging
def tip_visible(img: np.ndarray, tip: np.ndarray, mask: np.ndarray, radius_px: float) -> bool:
    """Whether the tip (u, v) of a scope of ``radius_px`` is darker than its surroundings (2-3.5
    radii away, off the scope's ``mask``) by :data:`VISIBLE_CONTRAST` of the display range and
    :data:`VISIBLE_SNR` times the pixel noise (from neighbour differences), in ``img`` (H, W)
    with the scope dark."""
    h, w = img.shape
    r = max(float(radius_px), 1.0)
    x0, x1 = int(max(tip[0] - 4 * r, 0)), int(min(tip[0] + 4 * r + 1, w))
    y0, y1 = int(max(tip[1] - 4 * r, 0)), int(min(tip[1] + 4 * r + 1, h))
    sub = img[y0:y1, x0:x1]
    yy, xx = np.mgrid[y0:y1, x0:x1]
    d = np.hypot(xx - tip[0], yy - tip[1])
    core = d <= max(0.5 * r, 1.0)
    ring = (d >= 2 * r) & (d <= 3.5 * r) & ~mask[y0:y1, x0:x1]
    if ring.sum() < 8 or not core.any():
        return True  # nothing to compare against at a border: keep the frame as drawn
    contrast = float(np.median(sub[ring]) - sub[core].mean())
    noise = float(np.std(np.diff(sub, axis=1))) / np.sqrt(2.0)
    return contrast >= max(VISIBLE_CONTRAST, VISIBLE_SNR * noise)


def image_chain(rng: np.random.Generator, p: np.ndarray, pixel_mm: float) -> np.ndarray:
    """Photons, vignetting, blur, Poisson-Gaussian noise, log or linear, window, gamma,
    sometimes CLAHE, quantisation: (H, W) float32 in [0, 1], attenuation dark."""
    import cv2

    h, w = p.shape
    n0 = float(np.exp(rng.uniform(*np.log(PHOTONS))))
    i = np.exp(-(p - np.percentile(p, 1.0)).clip(0, 30)).astype(np.float32) * n0
    if rng.random() < 0.4:
        yy, xx = np.mgrid[0:h, 0:w]
        r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / (0.25 * (w * w + h * h))
        i *= (1.0 - rng.uniform(0.1, 0.5) * r2).astype(np.float32)
    sigma_px = float(np.hypot(rng.uniform(*DETECTOR_BLUR_PX), rng.uniform(*FOCAL_BLUR_MM) / pixel_mm))
    i = cv2.GaussianBlur(i, (0, 0), sigma_px)
    i = rng.poisson(np.maximum(i, 0)).astype(np.float32) + rng.normal(0, rng.uniform(0, 3), i.shape).astype(np.float32)
    if rng.random() < 0.7:
        y = np.log(n0) - np.log(np.maximum(i, 0.5))  # attenuation bright here, flipped below
        y = -y
    else:
        y = i
    lo, hi = np.percentile(y, [rng.uniform(0, 8), rng.uniform(92, 100)])
    y = np.clip((y - lo) / max(hi - lo, 1e-6), 0, 1)
    y = y ** rng.uniform(0.6, 1.6)
    if rng.random() < 0.2:
        clahe = cv2.createCLAHE(clipLimit=rng.uniform(1.5, 4.0), tileGridSize=(8, 8))
        y = clahe.apply((y * 65535).astype(np.uint16)).astype(np.float32) / 65535.0
    levels = 255.0 if rng.random() < 0.5 else 4095.0
    return (np.round(y * levels) / levels).astype(np.float32)


# ------------------------------------------------------------------------------ frames
class RandomXray:
    """Draws :class:`RandomFrame` s; ``bank`` (:class:`BackgroundBank` or None) supplies DRR
    backgrounds for ``drr_fraction`` of the frames, textures the rest."""

    def __init__(self, bank: BackgroundBank | None, *, drr_fraction: float = 0.7,
                 no_scope_fraction: float = NO_SCOPE_FRACTION) -> None:
        from ctendo_cli.kinematics.endoscope_config import load_endoscope_config

        self.bank = bank
        self.drr_fraction = float(drr_fraction) if bank is not None else 0.0
        self.no_scope_fraction = float(no_scope_fraction)
        self.endoscope = load_endoscope_config()

    def frame(self, rng: np.random.Generator, *, size_wh: tuple[int, int] | None = None,
              pixel_mm: float | None = None) -> RandomFrame:
        if size_wh is None:
            w = int(rng.integers(IMAGE_PX[0], IMAGE_PX[1] + 1))
            size_wh = (w, int(np.clip(w * rng.uniform(0.6, 1.0), IMAGE_PX[0], IMAGE_PX[1])))
            if rng.random() < 0.5:
                size_wh = size_wh[::-1]
        w, h = size_wh
        pix = float(pixel_mm if pixel_mm is not None else np.exp(rng.uniform(*np.log(PIXEL_MM))))
        if rng.random() < self.drr_fraction:
            source, p = self.bank.sample(rng, (w, h), pix)
        else:
            source, p = "texture", texture_background(rng, (h, w), pix)
        radius_px = 0.5 * self.endoscope.scope_diameter_mm / pix
        has_scope = bool(rng.random() >= self.no_scope_fraction)
        centre = self._centreline(rng, (w, h), pix) if has_scope else None
        has_scope = centre is not None
        level = float(np.exp(rng.uniform(*np.log(SCOPE_INTEGRAL))))
        mask = np.zeros((h, w), bool)
        tip = np.full(2, np.nan)
        scope = np.zeros((h, w), np.float32)
        if has_scope:
            centre_px, gain = centre
            tip = centre_px[-1].copy()
            chord, mask = tube_integral((h, w), centre_px, radius_px, chord_gain=gain)
            scope = chord / (2 * radius_px)
            self._hard_tip(rng, p, tip, radius_px, level, pix)
        p = p + distractors(rng, (h, w), pix, centre[0] if has_scope else None, level)
        if rng.random() < 0.35:
            p = collimate(rng, p)
        # A label must be visible: where clutter, the window or noise hide the tip, the same
        # scene and imaging chain are drawn again with a darker scope, a few times at most.
        chain_seed = int(rng.integers(2 ** 63))
        for _ in range(VISIBILITY_BOOSTS + 1):
            img = image_chain(np.random.default_rng(chain_seed), p + level * scope, pix)
            if not has_scope or tip_visible(img, tip, mask, radius_px):
                break
            level *= VISIBILITY_BOOST
        inverted = bool(rng.random() < INVERTED_FRACTION)
        if inverted:
            img = 1.0 - img
        return RandomFrame(img, tip, mask, has_scope, pix, 2 * radius_px, inverted, source)

    def _centreline(self, rng: np.random.Generator, size_wh, pix: float):
        """``(centre (N, 2) px, chord gain (N,))`` of a scope entering from a border, or None."""
        for _ in range(10):
            if rng.random() < 0.5:
                c3 = kinematic_centreline(rng, self.endoscope) @ random_view(rng, "any").T
                seg = np.diff(c3, axis=0)
                # Foreshortening: a tube tilted against the image plane is shorter in the image
                # and its chord along the ray longer (capped as a real tube's end view would be).
                tilt = np.linalg.norm(seg[:, :2], axis=1) / np.maximum(np.linalg.norm(seg, axis=1), 1e-9)
                gain = np.minimum(1.0 / np.maximum(np.append(tilt, tilt[-1]), 1e-3), 3.0)
                curve = c3[:, :2]
                if np.linalg.norm(curve[-1] - curve[-min(len(curve), 20)]) < 2.0:
                    continue  # seen end-on: no visible tip direction
            else:
                curve = random_curve_2d(rng, rng.uniform(30, 250))
                gain = np.ones(len(curve))
            if rng.random() < 0.3:  # denser distal part (metal wrist, camera)
                gain = gain * np.where(np.arange(len(curve)) > len(curve) - rng.integers(5, 30),
                                       rng.uniform(1.0, 1.8), 1.0)
            px = place_in_frame(rng, curve, size_wh, pix)
            if px is not None:
                return px, gain[len(gain) - len(px):]
        return None

    def _hard_tip(self, rng: np.random.Generator, p: np.ndarray, tip: np.ndarray, radius_px: float,
                  level: float, pix: float) -> None:
        """Sometimes put the tip into dense bone, beside a wall as dark as the scope, or under a
        partial cover (in place)."""
        import cv2

        r = rng.random()
        if r > 0.35:
            return
        blob = np.zeros(p.shape, np.float32)
        c = tip + rng.normal(0, 2 * radius_px, 2)
        if r < 0.12:  # dense bone around the tip
            ax = tuple(int(max(rng.uniform(2, 12) / pix, 2)) for _ in range(2))
            cv2.ellipse(blob, (int(c[0]), int(c[1])), ax, rng.uniform(0, 180), 0, 360, 1.0, -1)
            p += level * rng.uniform(0.5, 2.0) * cv2.GaussianBlur(blob, (0, 0), rng.uniform(0.5, 3.0) / pix)
        elif r < 0.25:  # a wall beside the tip: a dark band touching it
            a = rng.uniform(0, np.pi)
            n = np.array([np.cos(a), np.sin(a)])
            off = c + n * radius_px * rng.uniform(1.0, 2.5)
            d = np.array([-n[1], n[0]]) * 4 * max(p.shape)
            cv2.line(blob, tuple(int(x) for x in off - d), tuple(int(x) for x in off + d), 1.0,
                     max(int(rng.uniform(1, 4) / pix), 1))
            p += level * rng.uniform(0.7, 1.5) * cv2.GaussianBlur(blob, (0, 0), 0.8)
        else:  # a partial cover over the tip (soft tissue, fluid)
            cv2.circle(blob, (int(c[0]), int(c[1])), int(max(rng.uniform(2, 8) / pix, 2)), 1.0, -1)
            p += level * rng.uniform(0.2, 0.8) * cv2.GaussianBlur(blob, (0, 0), 2.0 / pix)


def default_volumes(rng: np.random.Generator, *, n_heads: int = 6, anatomy_seeds=(), ct_paths=()):
    """``[(name, CtVolume)]`` for the background bank: procedural heads, anatomy phantoms at
    1 mm, and CTs read from ``ct_paths`` (DICOM folders or NIfTI files)."""
    from ctendo_cli.phantom.head import procedural_head

    vols = [(f"head-{k}", procedural_head(np.random.default_rng(rng.integers(2 ** 31))))
            for k in range(n_heads)]
    for s in anatomy_seeds:
        from ctendo_cli.io.dicom import CtVolume
        from ctendo_cli.phantom.anatomy import build_anatomy
        from ctendo_cli.phantom.ct_image import synthesize_hu

        try:
            a = build_anatomy(int(s), spacing_mm=1.0)
        except CtendoError:
            continue  # no valid anatomy for this seed at this spacing
        vols.append((f"anatomy-{s}", CtVolume(synthesize_hu(a.labels, np.random.default_rng(int(s))),
                                              a.ijk_to_lps)))
    for path in ct_paths:
        from ctendo_cli.io.dicom import read_ct

        vols.append((f"ct:{path}", read_ct(path)))
    return vols
