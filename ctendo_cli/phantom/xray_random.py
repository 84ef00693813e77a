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
   (:data:`DISTRACTOR_RATE`);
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
# Clutter: the mean number of distractors, log-uniform per frame, so some frames are nearly
# clean and some crowded with the ends of wires, arcs, leads and screws (the distractors a
# local look takes for a tip); at a fixed mean of 1.6 the heat-map nets, trained on these
# frames, were most sure of exactly such ends on renderers they had not seen (issue #20).
DISTRACTOR_RATE = (0.8, 6.0)
ARC_FRACTION = 0.5                 # rings drawn as open arcs (two ends each) ...
ARC_SPAN_RAD = (1.0, 5.0)          # ... over this much of the ellipse
LEAD_BEAD_STEP = (3.0, 10.0)       # bead spacing of an ECG lead, beads along its whole length
LEAD_WIRE_DARKNESS = (0.0, 0.6)    # the lead's wire, over its beads' darkness: from unseen (beads alone) to plain
# Radio-opaque markers (registration fiducials, BBs, electrodes): spheres scattered or in a grid,
# none with a tube behind it. v2 had no isolated dark disc, and the nets trained on it took the
# beads of a lead whose wire was faint, one by one, for tips (issue #20, dev frames, seed 1).
MARKER_DIAMETER_MM = (1.0, 5.0)
MARKER_COUNT = (1, 12)
MARKER_SPREAD_MM = (4.0, 40.0)     # a group's radius (scattered) or grid pitch times its side
SCREW_HEAD_FRACTION = 0.5          # screws with a head (a disc at one end)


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


# ------------------------------------------------------------------------------ curves
def kinematic_centreline(rng: np.random.Generator, endoscope) -> np.ndarray:
    """(N, 3) mm: a random pose of the endoscope model, mount -> tip, tip at the origin frame.

    A straight shaft, the notched section bent by random yaw and pitch within the bend limit,
    the wrist's two joints within theirs (``EndoscopeConfig``); each step 0.5 mm.
    """
    step = 0.5
    pts = [np.zeros(3)]
    R = np.eye(3)

    def advance(length: float) -> None:
        for _ in range(max(int(round(length / step)), 1)):
            pts.append(pts[-1] + R[:, 2] * (length / max(int(round(length / step)), 1)))

    def rot(axis: int, ang: float) -> np.ndarray:
        c, s = np.cos(ang), np.sin(ang)
        m = np.eye(3)
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
        return m

    advance(rng.uniform(20.0, endoscope.shaft_length_mm))
    lim = np.deg2rad(endoscope.bend_limit_deg) * 1.1
    yaw, pitch = rng.uniform(-lim, lim) * rng.random(), rng.uniform(-lim, lim) * rng.random() ** 2
    n = endoscope.n_notch_pairs * 2
    for _ in range(n):
        R = R @ rot(1, yaw / n) @ rot(0, pitch / n)
        advance(endoscope.flexible_length_mm / n)
    advance(endoscope.wrist_d_c_mm)
    wl = np.deg2rad(endoscope.wrist_limit_deg)
    R = R @ rot(0, rng.uniform(-wl, wl)) @ rot(1, rng.uniform(-wl, wl))
    advance(endoscope.wrist_d_f_mm)
    return np.array(pts)


def random_curve_2d(rng: np.random.Generator, length_mm: float) -> np.ndarray:
    """(N, 2) mm: a smooth curve from the origin along +x with a random curvature profile
    (straight shaft, then up to ~150 deg of total turn, sometimes S-shaped), 0.5 mm steps."""
    n = max(int(length_mm / 0.5), 4)
    s = np.linspace(0, 1, n)
    k = np.zeros(n)
    start = rng.uniform(0.3, 0.95)
    for _ in range(int(rng.integers(1, 4))):
        c, wid = rng.uniform(start, 1.0), rng.uniform(0.03, 0.3)
        k += rng.normal(0, 1) * np.exp(-0.5 * ((s - c) / wid) ** 2)
    k *= (s > start)
    total = rng.uniform(0, 2.6)
    if np.abs(k).sum() > 0:
        k *= total / (np.abs(k).sum() / n * 1.0) / n
    th = np.cumsum(k)
    return np.column_stack([np.cumsum(np.cos(th)), np.cumsum(np.sin(th))]) * (length_mm / n)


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


# ------------------------------------------------------------------------------ rendering
def tube_integral(shape: tuple[int, int], centre_px: np.ndarray, radius_px: float, *,
                  chord_gain: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(chord (H, W) float32 in px, footprint (H, W) bool)`` of a tube along ``centre_px``
    (N, 2), the last point the centre of its distal end.

    The chord is ``2 sqrt(r^2 - d^2)`` with ``d`` the distance to the densely resampled
    centreline, so the end is a hemisphere.
    ``chord_gain`` (N,) scales it per centreline point (foreshortening, denser parts).
    """
    from scipy.spatial import cKDTree

    h, w = shape
    seg = np.linalg.norm(np.diff(centre_px, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    ss = np.arange(0.0, s[-1], 0.25)
    ss = np.append(ss, s[-1])
    dense = np.column_stack([np.interp(ss, s, centre_px[:, k]) for k in range(2)])
    gain = np.interp(ss, s, chord_gain) if chord_gain is not None else None
    inside = ((dense[:, 0] > -radius_px - 2) & (dense[:, 0] < w + radius_px + 2)
              & (dense[:, 1] > -radius_px - 2) & (dense[:, 1] < h + radius_px + 2))
    chord = np.zeros(shape, np.float32)
    mask = np.zeros(shape, bool)
    if not inside.any():
        return chord, mask
    lo = np.maximum(np.floor(dense[inside].min(0) - radius_px - 1), 0).astype(int)
    hi = np.minimum(np.ceil(dense[inside].max(0) + radius_px + 2), [w, h]).astype(int)
    vv, uu = np.mgrid[lo[1]:hi[1], lo[0]:hi[0]]
    q = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
    tree = cKDTree(dense)
    d, idx = tree.query(q, distance_upper_bound=radius_px + 0.5)
    near = np.isfinite(d)
    d, idx, q = d[near], idx[near], q[near]
    c = 2.0 * np.sqrt(np.maximum(radius_px ** 2 - d ** 2, 0.0))
    if gain is not None:
        c *= gain[idx]
    qi = q.astype(int)
    chord[qi[:, 1], qi[:, 0]] = c
    mask[qi[:, 1], qi[:, 0]] = d <= radius_px
    return chord, mask


def _polyline_canvas(shape: tuple[int, int], pts_px: list[np.ndarray], thickness_px: float,
                     closed: bool = False) -> np.ndarray:
    """Anti-aliased line drawing (H, W) float32 in [0, 1] at 4x supersampling."""
    import cv2

    h, w = shape
    s = 4
    canvas = np.zeros((h * s, w * s), np.uint8)
    t = max(int(round(thickness_px * s)), 1)
    for p in pts_px:
        q = np.round((np.asarray(p) + 0.5) * s - 0.5).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(canvas, [q], closed, 255, t, cv2.LINE_AA)
    return cv2.resize(canvas, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0


def distractors(rng: np.random.Generator, shape: tuple[int, int], pixel_mm: float,
                scope_px: np.ndarray | None, level: float) -> np.ndarray:
    """Line integrals (H, W) of wires, rings, leads, markers, screws, plates and a second tube, as dark
    as the scope (``level``, its peak integral) or darker; they pass over the scope's shaft
    and tip region half the time."""
    import cv2

    h, w = shape
    p = np.zeros(shape, np.float32)

    def anchor() -> np.ndarray:
        if scope_px is not None and rng.random() < 0.6:
            k = int(rng.integers(max(len(scope_px) - 1, 1)))
            return scope_px[k] + rng.normal(0, 3.0 / pixel_mm, 2)
        return np.array([rng.uniform(0, w), rng.uniform(0, h)])

    rate = float(np.exp(rng.uniform(*np.log(DISTRACTOR_RATE))))
    for _ in range(int(rng.poisson(rate))):
        kind = rng.choice(["wire", "ring", "lead", "marker", "screw", "plate", "tube"],
                          p=[0.27, 0.22, 0.11, 0.12, 0.11, 0.07, 0.10])
        dark = level * rng.uniform(0.7, 2.5)
        c = anchor()
        if kind == "wire":
            curve = random_curve_2d(rng, rng.uniform(30, 250)) * rng.choice([-1, 1])
            a = rng.uniform(0, 2 * np.pi)
            R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
            px = (curve - curve[len(curve) // 2]) @ R.T / pixel_mm + c
            p += dark * _polyline_canvas(shape, [px], rng.uniform(0.2, 1.0) / pixel_mm)
        elif kind == "ring":
            ax = rng.uniform(2, 30, 2) / pixel_mm
            arc = rng.random() < ARC_FRACTION
            t0 = rng.uniform(0, 2 * np.pi)
            t = t0 + np.linspace(0, rng.uniform(*ARC_SPAN_RAD) if arc else 2 * np.pi, 120)
            a = rng.uniform(0, np.pi)
            e = np.column_stack([ax[0] * np.cos(t), ax[1] * np.sin(t)])
            R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
            p += dark * _polyline_canvas(shape, [e @ R.T + c], rng.uniform(0.2, 1.2) / pixel_mm, not arc)
        elif kind == "lead":
            curve = random_curve_2d(rng, rng.uniform(40, 200))
            px = (curve - curve[0]) / pixel_mm + c
            p += dark * rng.uniform(*LEAD_WIRE_DARKNESS) * _polyline_canvas(shape, [px], rng.uniform(0.1, 0.8) / pixel_mm)
            step = max(int(rng.uniform(*LEAD_BEAD_STEP) / 0.5), 1)  # the curve's points are 0.5 mm apart
            r_bead = rng.uniform(0.6, 2.0) / pixel_mm
            beads = np.zeros(shape, np.float32)
            for b in px[int(rng.integers(step)):: step]:
                cv2.circle(beads, tuple(int(x) for x in b), max(int(r_bead), 1), 1.0, -1)
            p += dark * cv2.GaussianBlur(beads, (0, 0), 0.6)
        elif kind == "marker":
            p += dark * _markers(rng, shape, c, pixel_mm)
        elif kind in ("screw", "plate"):
            size = (rng.uniform(2, 5), rng.uniform(8, 25)) if kind == "screw" else \
                (rng.uniform(5, 12), rng.uniform(20, 60))
            box = ((float(c[0]), float(c[1])), (size[0] / pixel_mm, size[1] / pixel_mm), rng.uniform(0, 180))
            blob = np.zeros(shape, np.float32)
            cv2.fillPoly(blob, [cv2.boxPoints(box).astype(np.int32)], 1.0)
            if kind == "screw" and rng.random() < SCREW_HEAD_FRACTION:
                a = np.deg2rad(box[2])
                end = c + 0.5 * size[1] / pixel_mm * np.array([-np.sin(a), np.cos(a)]) * rng.choice([-1, 1])
                r_head = max(int(size[0] * rng.uniform(0.7, 1.2) / pixel_mm), 1)
                cv2.circle(blob, tuple(int(x) for x in end), r_head, 1.0, -1)
            if kind == "plate":  # holes along the plate
                for t in np.linspace(-0.35, 0.35, int(rng.integers(2, 6))):
                    a = np.deg2rad(box[2])
                    q = c + t * size[1] / pixel_mm * np.array([-np.sin(a), np.cos(a)])
                    cv2.circle(blob, tuple(int(x) for x in q), max(int(size[0] * 0.25 / pixel_mm), 1), 0.0, -1)
            p += dark * rng.uniform(0.6, 1.5) * cv2.GaussianBlur(blob, (0, 0), 0.6)
        else:  # a second tube straight through the frame (no end inside it)
            a = rng.uniform(0, np.pi)
            d = np.array([np.cos(a), np.sin(a)]) * 2 * (w + h)
            chord, _ = tube_integral(shape, np.array([c - d, c + d]), rng.uniform(0.5, 1.3) * 1.5 / pixel_mm)
            p += dark * chord / max(chord.max(), 1e-6)
    return p


def _markers(rng: np.random.Generator, shape: tuple[int, int], centre_px: np.ndarray,
             pixel_mm: float) -> np.ndarray:
    """A group of radio-opaque spheres around ``centre_px`` (2,): their chords over their
    diameter (H, W) float32, 1 through a sphere's centre; scattered or on a square grid
    (:data:`MARKER_COUNT`, :data:`MARKER_DIAMETER_MM`, :data:`MARKER_SPREAD_MM`)."""
    h, w = shape
    k = int(rng.integers(MARKER_COUNT[0], MARKER_COUNT[1] + 1))
    spread = rng.uniform(*MARKER_SPREAD_MM) / pixel_mm
    if rng.random() < 0.5:
        side = int(np.ceil(np.sqrt(k)))
        a = rng.uniform(0, np.pi)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        g = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:k] - (side - 1) / 2
        pts = centre_px + (g * spread / max(side, 1)) @ R.T
    else:
        pts = centre_px + rng.uniform(-spread, spread, (k, 2))
    out = np.zeros(shape, np.float32)
    for q in pts:
        r = 0.5 * rng.uniform(*MARKER_DIAMETER_MM) / pixel_mm
        u0, v0 = int(np.floor(q[0] - r - 1)), int(np.floor(q[1] - r - 1))
        u1, v1 = int(np.ceil(q[0] + r + 2)), int(np.ceil(q[1] + r + 2))
        uc, vc = max(u0, 0), max(v0, 0)
        uu, vv = np.meshgrid(np.arange(uc, min(u1, w)), np.arange(vc, min(v1, h)))
        if uu.size == 0:
            continue
        d2 = (uu - q[0]) ** 2 + (vv - q[1]) ** 2
        chord = np.sqrt(np.clip(r * r - d2, 0.0, None)) / max(r, 0.5)
        out[vc:vc + chord.shape[0], uc:uc + chord.shape[1]] += chord.astype(np.float32)
    return out


def collimate(rng: np.random.Generator, p: np.ndarray) -> np.ndarray:
    """Collimator leaves (very dense) or a table edge (a step) near the borders, in place."""
    h, w = p.shape
    yy, xx = np.mgrid[0:h, 0:w]
    for _ in range(int(rng.integers(1, 3))):
        side = int(rng.integers(4))
        depth = rng.uniform(0.02, 0.15) * (w if side < 2 else h)
        tilt = rng.uniform(-0.15, 0.15)
        coord = [xx, w - 1 - xx, yy, h - 1 - yy][side]
        other = [yy, yy, xx, xx][side]
        region = coord < depth + tilt * (other - other.mean())
        p[region] += rng.uniform(3.0, 8.0) if rng.random() < 0.7 else rng.uniform(0.3, 1.0)
    return p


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
