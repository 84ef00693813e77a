"""Distractors of the randomised X-ray generator (:mod:`ctendo_cli.phantom.xray_random`), in
line-integral space: wires, rings and open arcs, leads with beads, radio-opaque markers, screws
and plates, a second tube through the frame (:func:`distractors`), and collimator leaves or a
table edge (:func:`collimate`). Lengths are drawn in mm and converted with the frame's pixel
size.
"""

from __future__ import annotations

import numpy as np

from ctendo_cli.phantom.xray_shapes import polyline_canvas, random_curve_2d, tube_integral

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
            p += dark * polyline_canvas(shape, [px], rng.uniform(0.2, 1.0) / pixel_mm)
        elif kind == "ring":
            ax = rng.uniform(2, 30, 2) / pixel_mm
            arc = rng.random() < ARC_FRACTION
            t0 = rng.uniform(0, 2 * np.pi)
            t = t0 + np.linspace(0, rng.uniform(*ARC_SPAN_RAD) if arc else 2 * np.pi, 120)
            a = rng.uniform(0, np.pi)
            e = np.column_stack([ax[0] * np.cos(t), ax[1] * np.sin(t)])
            R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
            p += dark * polyline_canvas(shape, [e @ R.T + c], rng.uniform(0.2, 1.2) / pixel_mm, not arc)
        elif kind == "lead":
            curve = random_curve_2d(rng, rng.uniform(40, 200))
            px = (curve - curve[0]) / pixel_mm + c
            p += dark * rng.uniform(*LEAD_WIRE_DARKNESS) * polyline_canvas(shape, [px], rng.uniform(0.1, 0.8) / pixel_mm)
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
