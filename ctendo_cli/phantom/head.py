"""Procedural whole-head CT for the tip detector's randomised X-ray training generator.

Axes and units: LPS millimetres -- x toward the patient's left, y posterior, z superior. The
result is a :class:`~ctendo_cli.io.dicom.CtVolume`: ``hu`` (K, J, I) float32 Hounsfield units
(slice k along +z, row j along +y, column i along +x) and a diagonal ``ijk_to_lps``
(isotropic ``spacing_mm``) whose origin puts LPS (0, 0, 0) near the centre of the brain case.
The grid covers x in [-100, 100], y in [-108, 102], z in [-160, 70] mm (vertex to about C5).

The head is a painter's composition of analytic shapes (ellipsoids, plates, tubes along
curves, Voronoi air cells), each given by an approximate signed distance ``d`` (mm, negative
inside) and drawn with partial-volume coverage ``clip(0.5 - d / h, 0, 1)``, so thin walls of
1-2 mm survive at 1.5 mm voxels. Sizes, positions, shapes and densities are drawn from ``rng``;
the whole head is also scaled by 0.93-1.0 and shifted by up to 3 mm. Materials (HU): air
-1000, fat -120..-80, soft tissue 30..50, brain 25..40, cancellous bone 200..500, cortical
bone 800..1600, dentine 1300..1700, enamel 2000..3000; then Gaussian noise (sigma 10 HU).

Meant to look like a head on radiographs (vault, skull base, orbits, sinuses, nasal cavity,
teeth, mandible, cervical spine C1-C5, airway), not to be anatomically exact. ``info`` gives
``nostril_lps`` (the outer opening of the left nostril, in air) and ``maxillary_sinus_lps``
(the centre of the left maxillary sinus, in air) for placing an endoscope.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ctendo_cli.io.dicom import CtVolume

_GRID = ((-100.0, 100.0), (-108.0, 102.0), (-160.0, 70.0))  # x, y, z extents, LPS mm
AIR = -1000.0


def _ell_d(x, y, z, c, r, c_low: float | None = None):
    """Approximate signed distance to an axis-aligned ellipsoid (``c_low``: z semi-axis below c)."""
    cz = float(r[2]) if c_low is None else np.where(z > c[2], r[2], c_low).astype(np.float32)
    X, Y, Z = (x - float(c[0])) / float(r[0]), (y - float(c[1])) / float(r[1]), (z - float(c[2])) / cz
    g = X * X + Y * Y + Z * Z - 1.0
    grad = 2.0 * np.sqrt((X / float(r[0])) ** 2 + (Y / float(r[1])) ** 2 + (Z / cz) ** 2) + 1e-6
    return np.maximum(g / grad, -float(min(r))), (X, Y, Z)


class _Head:
    def __init__(self, rng: np.random.Generator, h: float):
        self.rng = rng
        n = [int(round((b - a) / h)) + 1 for a, b in _GRID]
        self.origin = np.array([a for a, _ in _GRID])
        self.s = float(rng.uniform(0.93, 1.0))
        self.t = rng.uniform(-3.0, 3.0, 3)
        lin = [a + h * np.arange(m) for (a, _), m in zip(_GRID, n)]
        self.ax = [((v - t) / self.s).astype(np.float32) for v, t in zip(lin, self.t)]
        self.ha = h / self.s  # voxel size in anatomical mm
        self.hu = np.full((n[2], n[1], n[0]), AIR, np.float32)

    def lps(self, p) -> np.ndarray:
        return self.s * np.asarray(p, float) + self.t

    def box(self, lo, hi):
        sl = [slice(int(np.searchsorted(a, lo_)), int(np.searchsorted(a, hi_, "right")))
              for a, lo_, hi_ in zip(self.ax, lo, hi)]
        x, y, z = (a[s] for a, s in zip(self.ax, sl))
        return (sl[2], sl[1], sl[0]), x[None, None, :], y[None, :, None], z[:, None, None]

    def paint(self, sl, d, value: float) -> None:
        sub = self.hu[sl]
        a = np.clip(0.5 - np.broadcast_to(d, sub.shape) / self.ha, 0.0, 1.0)
        m = a > 0
        sub[m] += a[m] * (np.float32(value) - sub[m])

    def ell(self, c, r, value: float | None = None, pad: float = 3.0):
        c, r = np.asarray(c, float), np.asarray(r, float)
        sl, x, y, z = self.box(c - r - pad, c + r + pad)
        d, _ = _ell_d(x, y, z, c, r)
        if value is not None:
            self.paint(sl, d, value)
        return sl, d, (x, y, z)

    def bone(self, sl, d, cortex: float = 1.5, dense: tuple[float, float] = (900, 1500)) -> None:
        """Cortical shell of thickness ``cortex`` around a cancellous core."""
        self.paint(sl, d, self.rng.uniform(*dense))
        self.paint(sl, d + cortex, self.rng.uniform(200, 500))

    def tube(self, pts, hw, hh, up=(0.0, 0.0, 1.0), closed: bool = False):
        """Distance to a tube along a polyline with elliptic cross-section: half-width ``hw``
        along ``tangent x up'``, half-height ``hh`` along ``up'`` (``up`` made normal)."""
        pts = np.asarray(pts, float)
        L = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
        s = np.linspace(0.0, L[-1], int(L[-1] / 0.4) + 2)
        P = np.stack([np.interp(s, L, pts[:, k]) for k in range(3)], 1)
        hw, hh = (np.interp(s, L, np.broadcast_to(np.asarray(v, float), L.shape)) for v in (hw, hh))
        T = np.gradient(P, axis=0)
        T /= np.linalg.norm(T, axis=1, keepdims=True)
        B = np.asarray(up, float) - (T @ np.asarray(up, float))[:, None] * T
        B /= np.linalg.norm(B, axis=1, keepdims=True) + 1e-9
        N = np.cross(T, B)
        rm = float(max(hw.max(), hh.max())) + 2.0 * self.ha
        sl, x, y, z = self.box(P.min(0) - rm, P.max(0) + rm)
        shape = np.broadcast_shapes(x.shape, y.shape, z.shape)
        g = np.stack(np.broadcast_arrays(x, y, z), -1).reshape(-1, 3).astype(float)
        dist, i = cKDTree(P).query(g, distance_upper_bound=rm)
        ok = np.isfinite(dist)
        i = i[ok]
        r = g[ok] - P[i]
        a, b, c = (r * T[i]).sum(1), (r * N[i]).sum(1), (r * B[i]).sum(1)
        w, v = hw[i], hh[i]
        dd = ((b / w) ** 2 + (c / v) ** 2 - 1.0) / (2 * np.sqrt((b / w**2) ** 2 + (c / v**2) ** 2) + 1e-6)
        dd = np.maximum(dd, -np.minimum(w, v))
        if not closed:
            dd = np.where((i == 0) | (i == len(P) - 1), np.maximum(dd, np.abs(a) - 0.2), dd)
        d = np.full(g.shape[0], rm, np.float32)
        d[ok] = dd
        return sl, d.reshape(shape)

    def cells(self, c, r, spacing: float, wall: float = 0.8) -> None:
        """A bony labyrinth of air cells (ethmoid, mastoid): Voronoi cells with thin walls."""
        sl, d, (x, y, z) = self.ell(c, r)
        self.paint(sl, d, self.rng.uniform(300, 600))
        axes = [np.linspace(-1, 1, n) * (ri - spacing / 2) if n > 1 else np.zeros(1)
                for n, ri in ((int(2 * ri / spacing), ri) for ri in r)]
        seeds = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3) + np.asarray(c)
        seeds += self.rng.uniform(-0.3, 0.3, seeds.shape) * spacing
        p = np.stack(np.broadcast_arrays(x, y, z), -1)
        D = np.partition(np.linalg.norm(p[..., None, :] - seeds.astype(np.float32), axis=-1),
                         1, axis=-1)
        self.paint(sl, np.maximum(d + wall, wall / 2 - (D[..., 1] - D[..., 0]) / 2), AIR)


def _arch(W: float, D: float, y0: float, t):
    t = np.asarray(t, float)
    return W * t, y0 + D * t * t


def procedural_head(rng: np.random.Generator, *, spacing_mm: float = 1.5) -> CtVolume:
    """A random whole-head CT (see the module docstring); about 0.5-1 s at 1.5 mm."""
    H = _Head(rng, float(spacing_mm))
    u = rng.uniform
    soft, brain = u(30, 50), u(25, 40)
    sl0, X, Y, Z = H.box((-1e9,) * 3, (1e9,) * 3)  # the whole grid

    # --- envelope: cranium, face, neck (soft tissue with a subcutaneous fat band) ------
    va = np.array([u(66, 72), u(80, 86), u(58, 63)])
    vc, c_low, sk = np.array([0.0, 12.0, -8.0]), u(68, 74), u(4, 7)
    d_vault, (VX, VY, VZ) = _ell_d(X, Y, Z, vc, va, c_low)
    d_env = np.minimum(_ell_d(X, Y, Z, vc, va + sk, c_low + sk)[0],
                       _ell_d(X, Y, Z, (0, -30, -84), (u(58, 64), u(50, 54), u(50, 56)))[0])
    neck = np.array([u(52, 58), u(48, 54)])
    d_neck = _ell_d(X, Y, np.float32(0), (0, 18, 0), (neck[0], neck[1], 1e6))[0]
    d_env = np.minimum(d_env, np.maximum(d_neck, Z + 70))
    extras = [((0, -42, -50), (62, 40, 32)), ((0, -5, -60), (66, 55, 30)),  # mid-face, temples
              ((0, 25, -75), (62, 55, 35)), ((-44, -38, -66), (22, 32, 24)),  # upper neck, cheeks
              ((44, -38, -66), (22, 32, 24)), ((0, -80, -100), (u(20, 26), u(7, 10), 14)),  # lips
              ((0, -70, -136), (u(18, 23), u(11, 14), 11))]  # chin
    for c, r in extras:
        sl, d, _ = H.ell(c, np.asarray(r) * u(0.95, 1.05))
        np.minimum(d_env[sl], d, out=d_env[sl])
    H.paint(sl0, d_env, soft)
    tf = u(2, 6)
    H.paint(sl0, np.maximum(d_env + 2, -(d_env + 2 + tf)), u(-120, -80))
    lob = np.array([0.0, -84.0 - u(0, 5), -74.0 + u(-3, 3)])
    H.paint(*H.tube([(0, -66, -30), (0, lob[1] + 4, lob[2] + 2)], [4, 10], [6, 12], up=(1, 0, 0)), soft)
    lr = np.array([u(13, 16), u(9, 11), u(8, 10)])
    H.ell(lob, lr, soft)

    # --- brain case: brain, vault shell (outer table, diploe, inner table), skull base ---
    zb = np.interp(Y, [-200, -25, -15, -5, 15, 28, 40, 62, 200],
                   np.array([-26, -26, -34, -44, -50, -64, -72, -64, -40]) + u(-2, 2))
    zb = (zb + u(3, 6) * np.clip((-10 - Y) / 10, 0, 1) * np.exp(-((np.abs(X) - 28) / 14) ** 2)
          - u(6, 12) * np.exp(-((Y - 5) / 15) ** 2) * (X / 55) ** 2).astype(np.float32)
    coef = rng.normal(0, 0.8, 6)
    t_v = np.clip(u(5, 7.5) + coef[0] * VX + coef[1] * VY + coef[2] * VZ + coef[3] * VX * VY
                  + coef[4] * VY * VZ + coef[5] * (VX * VX - VZ * VZ), 4.0, 9.0)
    H.paint(sl0, np.maximum(d_vault + t_v, zb - Z), brain)
    shell = np.maximum(np.maximum(d_vault, -d_vault - t_v), zb - Z)
    H.paint(sl0, shell, u(1100, 1600))
    to, ti = u(1.5, 2.5), u(1.0, 1.5)
    H.paint(sl0, np.maximum(np.maximum(d_vault + to, -d_vault - t_v + ti), zb - Z), u(250, 500))
    tp = u(2.5, 4.5)
    fm = (np.sqrt((X / 15) ** 2 + ((Y - 36) / 17) ** 2) - 1) * 15
    H.bone(sl0, np.maximum(np.maximum(np.abs(Z - zb) - tp / 2, d_vault), -fm))
    del d_env, d_neck, t_v, shell, fm
    for sx in (-1, 1):
        H.paint(*H.tube([(sx * 12, 12, -52), (sx * 40, 30, -58), (sx * 47, 36, -64)], 7, 9), u(1300, 1600))
        H.cells((sx * 47, 38, -68), (6, 8, 9), 4.0)  # mastoid air cells
        H.bone(*H.ell((sx * 47, -55, -60), (8, 12, 9))[:2])  # zygoma
        H.bone(*H.tube([(sx * 47, -48, -60), (sx * 55, -20, -58), (sx * 55, 2, -57)], 2.5, 5))
    H.bone(*H.tube([(0, 0, -42), (0, 22, -76)], 5, 10, up=(1, 0, 0)))  # clivus
    H.bone(*H.ell((0, -8, -50), (16, 14, 13))[:2])  # sphenoid body
    H.ell((0, -5, -38), (8, 6.5, 6), u(1000, 1400))  # sella turcica: cortical cup ...
    H.ell((0, -5, -36), (6.5, 5, 5), brain)  # ... holding the pituitary

    # --- face skeleton: orbits, frontal bone, nasal bones, maxilla, palate --------------
    for sx in (-1, 1):
        oc = np.array([sx * 32 + u(-2, 2), -52.0, -38 + u(-2, 2)])
        sl, d, (x, y, z) = H.ell(oc, (u(16, 18), 22, u(15, 17)))
        H.paint(sl, np.maximum(np.maximum(d, -d - 1.5), -64 - y), u(800, 1200))
        H.paint(sl, d + 1.5, u(-100, -60))  # orbital fat
        H.ell(oc + (0, -10, 0), (12, 12, 12), u(5, 15))  # globe
        ring = [oc + (18 * np.cos(a), -12 + 7 * max(sx * np.cos(a), 0), 17 * np.sin(a))
                for a in np.linspace(0, 2 * np.pi, 25)]
        H.paint(*H.tube(ring, 2.0, 3.0, up=(0, 1, 0), closed=True), u(1000, 1500))
    H.bone(*H.ell((0, -64, -14), (u(20, 26), 9, u(12, 16)))[:2], cortex=2.0)  # glabella
    H.paint(*H.tube([(0, -69, -28), (0, -77, -52)], 1.2, 7, up=(1, 0, 0)), u(900, 1300))  # nasal bones
    zp, zo = -88 + u(-2, 2), -104 + u(-2, 2)
    uW, uD = u(25, 28), u(32, 36)
    ax, ay = _arch(uW, uD, -72, np.linspace(-1.25, 1.25, 21))
    H.bone(*H.tube(np.column_stack([ax, ay, np.full_like(ax, zo + 13)]), 6, 8))  # alveolar process
    sl, x, y, z = H.box((-40, -75, zp - 5), (40, -5, zp + 5))
    H.bone(sl, np.maximum(np.maximum(np.abs(z - zp) - 2.5, -72 + uD * (x / uW) ** 2 + 3 - y), y + 8))

    # --- mandible (body, symphysis, rami, condyles, coronoids), hyoid ------------------
    gap = u(0, 3)
    lW, lD = uW - 2, uD - 2
    bx, by = _arch(lW + 2, lD, -71, np.linspace(-1.15, 1.15, 17))
    ang = [np.array([sx * u(44, 48), 0.0, -128 - gap]) for sx in (-1, 1)]
    body = np.vstack([ang[0], np.column_stack([bx, by, np.full_like(bx, -122 - gap)]), ang[1]])
    jaw = (1300, 1600)
    H.bone(*H.tube(body, 5.5, 12), cortex=3.0, dense=jaw)
    H.bone(*H.ell((0, -73, -127 - gap), (14, 6, 9))[:2], cortex=2.5, dense=jaw)
    for a in ang:
        sx = np.sign(a[0])
        H.bone(*H.tube([a + (0, -2, 2), (sx * 49, 0, -80)], 3, 14, up=(0, 1, 0)), cortex=2.0, dense=jaw)
        H.bone(*H.tube([(sx * 49, 2, -84), (sx * 50, 4, -62)], 3, 5, up=(0, 1, 0)))
        H.bone(*H.tube([(sx * 48, -8, -84), (sx * 50, -14, -64)], 2.5, 4, up=(0, 1, 0)))
        H.bone(*H.ell((sx * 50, 4, -62), (9, 4.5, 4))[:2])
    hx, hy = _arch(18, 16, -24, np.linspace(-1, 1, 9))
    H.paint(*H.tube(np.column_stack([hx, hy, np.full_like(hx, -140.0)]), 2.5, 4), u(800, 1200))

    # --- cervical spine: C1 ring and lateral masses, C2 (dens) to C5 -------------------
    z1 = -86 + u(-2, 2)
    ring = [(20 * np.cos(a), 30 + 18 * np.sin(a), z1) for a in np.linspace(0, 2 * np.pi, 33)]
    H.bone(*H.tube(ring, 3, 4.5, closed=True), cortex=1.2)
    for sx in (-1, 1):
        H.bone(*H.ell((sx * 17, 26, z1), (7, 9, 7))[:2])
        H.bone(*H.tube([(sx * 20, 26, z1), (sx * 34, 30, z1)], 3, 3))
    pitch = u(13.5, 15)
    for k in range(4):  # C2..C5
        zc = z1 - 20 if k == 0 else z1 - 38 - (k - 1) * pitch
        hz = 8.0 if k == 0 else u(5.5, 6.5)
        sl, x, y, z = H.box((-40, -5, zc - 12), (40, 75, zc + 12))
        dv = np.maximum(_ell_d(x, y, np.float32(0), (0, 22, 0), (u(8, 10), u(7, 9), 1e6))[0], np.abs(z - zc) - hz)
        H.bone(sl, dv, cortex=1.2)
        H.paint(sl, np.maximum(dv, np.abs(np.abs(z - zc) - hz + 0.9) - 0.9), u(1000, 1400))  # endplates
        ring = [(12 * np.cos(a), 38 + 10 * np.sin(a), zc) for a in np.linspace(0, 2 * np.pi, 29)]
        H.bone(*H.tube(ring, 2.5, 4, closed=True), cortex=1.0)
        H.bone(*H.tube([(0, 47, zc), (0, 62 + (5 if k == 0 else 0), zc - 6)], 2.5, 3.5 + (1 if k == 0 else 0)))
        for sx in (-1, 1):
            H.bone(*H.ell((sx * 15, 33, zc), (5, 6, 8))[:2], cortex=1.0)
            H.bone(*H.tube([(sx * 8, 24, zc), (sx * 24, 28, zc)], 3, 3))
        if k == 0:
            H.bone(*H.tube([(0, 20, zc + hz - 1), (0, 20, zc + hz + 15)], 5, 5, up=(0, 1, 0)))  # dens

    # --- teeth: enamel crowns, dentine, roots; upper and lower rows -------------------
    widths = [8.5, 6.5, 7.5, 7.0, 6.5, 10.0, 9.5, 9.0][: 7 + int(u() < 0.5)]
    bl = [7.0, 6.5, 8.0, 9.0, 9.5, 11.0, 10.5, 10.0]
    enamel, dentine = u(2000, 2900), u(1300, 1700)
    for W, D, y0, zsign in ((uW, uD, -72, 1), (lW, lD, -70, -1)):
        tt = np.linspace(0, 1.5, 300)
        tx, ty = _arch(W, D, y0, tt)
        arc = np.r_[0, np.cumsum(np.hypot(np.diff(tx), np.diff(ty)))]
        pos = np.cumsum(widths) - np.asarray(widths) / 2
        zt = zo - (0 if zsign > 0 else gap)
        for sx in (-1, 1):
            for k, p in enumerate(pos):
                if u() < 0.04:
                    continue  # a missing tooth
                hc = (5.5 if k < 3 else 4.0) * u(0.9, 1.1)  # crown half-height
                c = np.array([sx * np.interp(p, arc, tx), np.interp(p, arc, ty), zt + zsign * hc])
                r = (widths[k] + bl[k]) / 4 * u(0.9, 1.05)
                root = u(10, 12) + (4 if k == 2 else 0)
                for f, zr_ in ((0.6, 0.0), (0.4, 0.5)):  # a root tapering to its apex
                    H.ell(c + (0, 0, zsign * (hc - 1 + (root / 2 + 1) * (1 + zr_))),
                          (f * r, f * r, (root / 2 + 1) * (1 - zr_ / 2)), dentine)
                H.ell(c, (r, r, hc), min(enamel + u(-100, 100), 3000))
                H.ell(c + (0, 0, zsign * 0.8), (r - 1.4, r - 1.4, hc - 1.3), dentine)

    # --- air: ethmoid cells, nasal cavity (septum, turbinates), sinuses, nostrils, pharynx
    w0 = u(11, 14)
    for sx in (-1, 1):
        H.cells((sx * 9, -45, -38), (5.5, u(17, 21), 10), u(4.5, 6.5))
    zf, zr0, yf, yb = zp + 2.5, -30.0, -70.0, -6.0
    sl, x, y, z = H.box((-20, yf - 2, zf - 2), (20, yb + 2, zr0 + 2))
    wz = w0 * (1 - 0.65 * np.clip((z - zf) / (zr0 - zf), 0, 1))
    zr = zr0 - 25 * np.clip((y + 30) / 24, 0, 1)
    dn = np.maximum(np.maximum(np.abs(x) - wz, np.maximum(zf - z, z - zr)), np.maximum(yf - y, y - yb))
    H.paint(sl, dn, AIR)
    dev = u(-3, 3) * np.sin(np.pi * (y - yf) / (yb - yf)) * np.sin(np.pi * np.clip((z - zf) / (zr0 - zf), 0, 1))
    H.paint(sl, np.maximum(np.abs(x - dev) - u(0.8, 1.4), dn - 1), u(300, 700))  # septum

    def w_at(zz: float) -> float:
        return w0 * (1 - 0.65 * (zz - zf) / (zr0 - zf))

    sinus = None
    for sx in (-1, 1):
        turb = [(-78, -42, (3.5, u(20, 25), 5)), (-62, -38, (3.0, u(15, 19), 4.5))]
        if u() < 0.6:
            turb.append((-48, -26, (2.5, u(8, 11), 3.5)))
        for zt, yt, r in turb:
            c = np.array([sx * (w_at(zt) - r[0] + 1), yt, zt])
            H.ell(c, r, soft + 10)
            H.ell(c, np.asarray(r) * 0.45, u(250, 450))
        sr = np.array([u(10, 13), u(14, 18), u(11, 13.5)])
        sc = np.array([sx * (w_at(-66) + 1.5 + sr[0]), -46 + u(-3, 3), -66 + u(-2, 2)])
        H.ell(sc, sr + 1.5, u(800, 1200))
        H.ell(sc, sr, AIR)
        H.paint(*H.tube([sc + (-sx * 0.75 * sr[0], 4, 7), (sx * (w_at(-68) - 1), sc[1] + 4, -68)], 2, 2), AIR)
        H.ell((sx * u(4, 9), -64, -12 + u(-2, 3)), (u(4, 8), u(3.5, 5), u(6, 10)), AIR)  # frontal
        if sx > 0:
            sinus = sc
    H.ell((0, -8 + u(-2, 2), -50), (u(9, 13), u(8, 11), u(7, 10)), AIR)  # sphenoid sinus
    xn = u(6, 8)
    n0 = np.array([xn, lob[1], lob[2] - lr[2] * np.sqrt(1 - (xn / lr[0]) ** 2)])
    for sx in (-1, 1):
        m = np.array([sx, 1, 1])
        H.paint(*H.tube([m * (n0 + (0, -1, -5)), m * (n0 + (0, 2, 5)), m * (xn + 2, -70, n0[2] + 8),
                         m * (xn + 2, -60, n0[2] + 6)], 4, 4, up=(1, 0, 0)), AIR)
    pz = [-64, -80, -110, -140, -170]
    H.paint(*H.tube([(0, -2, pz[0]), (0, 2, pz[1]), (0, 3, pz[2]), (0, 3, pz[3]), (0, 4, pz[4])],
                    [u(8, 11), u(11, 15), u(10, 14), u(8, 11), 7], [6, 6, u(4, 7), u(4, 6), 5],
                    up=(0, 1, 0)), AIR)

    H.hu += rng.standard_normal(H.hu.shape, dtype=np.float32) * np.float32(10.0)
    h = float(spacing_mm)
    M = np.diag([h, h, h, 1.0])
    M[:3, 3] = H.origin
    info = {"procedural_head": True, "nostril_lps": H.lps(n0), "maxillary_sinus_lps": H.lps(sinus),
            "scale": H.s, "spacing_mm": h}
    return CtVolume(hu=H.hu, ijk_to_lps=M, info=info)
