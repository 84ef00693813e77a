"""C-arm X-ray frames of the phantom with the endoscope inside (issue #6).

A frame is formed in line-integral space and then as a detector would see it:

1. the digitally reconstructed radiograph (DRR) of the CT: for every pixel, the integral of the
   linear attenuation ``mu = mu_water (1 + HU/1000)`` along the pixel's ray from the source,
   ray-cast once per set-up (:class:`XraySimulator` does it in its constructor);
2. plus the endoscope: a radio-opaque tube of its real radius along its kinematic centerline,
   contributing ``mu_scope * chord`` where ``chord`` is the length of the ray inside the tube
   (a proper tube profile ``2 r sqrt(1 - (d/r)^2)``, with hemispherical ends, stretched by the
   obliquity of the tube against the ray);
3. plus optional occluders (polyps, a second thin instrument, fluid or a partial cover over the
   tip; :class:`Occlusion`);
4. detector blur, quantum noise on the transmitted photon count (Gaussian approximation of
   Poisson), the log transform, and a display window with random contrast, brightness and gamma.

Images are float32 in [0, 1] with attenuation shown dark (the fluoroscopy convention: the scope
is dark on a brighter background). The tip truth is the projection of the centerline's last
point (the centre of the tip's end cap, or of its flat face where ``configs/endoscope.toml``
says ``distal_end = "flat"``), u = column, v = row, in pixels of the full image.

Frames: the centerline comes in the robot base frame; ``carm_from_base`` defaults to the true
``inv(setup.base_from_carm)`` and can be overridden (the closed-loop controller passes its
true geometry). The CT enters through ``ct_from_phantom`` (= ``ct_from_plane`` of path.json).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ctendo_cli import frames
from ctendo_cli.config import StrictModel, load_section
from ctendo_cli.phantom.setup import Setup


class XrayConfig(StrictModel):
    """Simulator settings (``configs/xray.toml``); ranges are drawn per frame."""

    drr_downsample: int = 2
    ray_step_mm: float = 0.6
    mu_water_per_mm: float = 0.02
    scope_mu_per_mm: tuple[float, float] = (0.35, 1.2)
    scope_obliquity_max: float = 4.0
    photons_per_px: tuple[float, float] = (3000.0, 60000.0)
    blur_sigma_px: tuple[float, float] = (0.5, 1.4)
    contrast: tuple[float, float] = (0.7, 1.4)
    brightness: tuple[float, float] = (-0.12, 0.12)
    gamma: tuple[float, float] = (0.8, 1.25)
    p_polyp: float = 0.35
    p_instrument: float = 0.25
    p_fluid: float = 0.3
    p_tip_cover: float = 0.2
    fluid_thickness_mm: tuple[float, float] = (3.0, 12.0)
    tip_cover_mu_mm: tuple[float, float] = (0.2, 0.6)
    instrument_radius_mm: tuple[float, float] = (0.3, 0.6)


def load_xray_config(overrides: dict | None = None) -> XrayConfig:
    """``configs/xray.toml``, the user's ``[xray]`` table, then ``overrides``."""
    return load_section("xray", XrayConfig, overrides)


@dataclass(frozen=True)
class Blob:
    """A smooth elliptical occluder in line-integral space (polyp, fluid, partial cover).

    Its line integral is ``peak * sqrt(1 - rho^2)`` inside the ellipse (an ellipsoid's chord),
    ``rho`` the normalised elliptical radius; ``a_px``/``b_px`` semi-axes, ``angle_rad`` of ``a``
    from the u axis.
    """

    u: float
    v: float
    a_px: float
    b_px: float
    angle_rad: float
    peak: float


@dataclass(frozen=True)
class Instrument:
    """A second, thin radio-opaque instrument: a 2-D polyline (M, 2) px with a constant radius."""

    uv: np.ndarray
    radius_px: float
    radius_mm: float
    mu_per_mm: float


@dataclass(frozen=True)
class Occlusion:
    """Occluders added to one frame (all in image pixels)."""

    blobs: tuple[Blob, ...] = ()
    instruments: tuple[Instrument, ...] = ()
    tip_hidden: bool = False  # a blob that hides the tip entirely (for tracking tests)

    @property
    def kinds(self) -> list[str]:
        return [*(["blob"] * len(self.blobs)), *(["instrument"] * len(self.instruments))]

    @staticmethod
    def hiding_tip(tip_uv: np.ndarray, *, radius_px: float = 16.0, peak: float = 6.0) -> "Occlusion":
        """A dense blob centred on the tip that hides it (contrast above the scope's)."""
        return Occlusion(blobs=(Blob(float(tip_uv[0]), float(tip_uv[1]), radius_px, radius_px,
                                     0.0, peak),), tip_hidden=True)


@dataclass
class XrayFrame:
    """One simulated frame.

    Attributes
    ----------
    image : (H, W) float32 in [0, 1], attenuation dark
    tip_uv : (2,) px (u column, v row); NaN when the frame has no scope
    mask : (H, W) bool, pixels whose ray passes through the scope tube
    tip_visible : bool, whether the tip projects inside the image
    params : dict, the per-frame draws (noise, blur, contrast, ...)
    """

    image: np.ndarray
    tip_uv: np.ndarray
    mask: np.ndarray
    tip_visible: bool = True
    params: dict = field(default_factory=dict)


def _uniform(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


def _log_uniform(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(np.exp(rng.uniform(np.log(lo_hi[0]), np.log(lo_hi[1]))))


def compute_drr(mu_volume: np.ndarray, ijk_from_carm: np.ndarray, carm, *, downsample: int = 2,
                ray_step_mm: float = 0.6, chunk_rays: int = 8192) -> np.ndarray:
    """Line integrals (H, W) float32 of a (k, j, i) attenuation volume (1/mm) along C-arm rays.

    Rays go from the source through the pixel centres; they are cast on a grid ``downsample``
    times coarser (at the centres of ``downsample x downsample`` pixel blocks) and the result
    is upsampled bicubically, which the low spatial frequencies of a DRR allow.

    Parameters
    ----------
    mu_volume : (k, j, i) float32, linear attenuation per mm (0 = air)
    ijk_from_carm : (4, 4), voxel index (i, j, k) from C-arm coordinates (mm)
    carm : :class:`~ctendo_cli.phantom.setup.CArm`
    """
    import cv2
    from scipy.ndimage import map_coordinates

    s = int(downsample)
    w, h = carm.width_px, carm.height_px
    wl, hl = -(-w // s), -(-h // s)
    uu, vv = np.meshgrid(s * np.arange(wl) + (s - 1) / 2.0, s * np.arange(hl) + (s - 1) / 2.0)
    source, dirs = carm.rays(np.column_stack([uu.ravel(), vv.ravel()]))
    R, t = ijk_from_carm[:3, :3], ijk_from_carm[:3, 3]
    o_ijk = R @ source + t
    d_ijk = dirs @ R.T  # voxel steps per mm of ray
    shape_ijk = np.array(mu_volume.shape[::-1], dtype=float)  # (ni, nj, nk)
    # Slab intersection with the voxel box [-0.5, n - 0.5] per axis, to bound the samples.
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = (-0.5 - o_ijk) / d_ijk
        tb = (shape_ijk - 0.5 - o_ijk) / d_ijk
    t_near = np.nanmax(np.minimum(ta, tb), axis=1)
    t_far = np.nanmin(np.maximum(ta, tb), axis=1)
    hit = t_far > t_near
    drr_low = np.zeros(len(dirs), dtype=np.float32)
    if np.any(hit):
        t0, t1 = float(t_near[hit].min()), float(t_far[hit].max())
        n_samples = max(int(np.ceil((t1 - t0) / ray_step_mm)), 1)
        ts = t0 + (np.arange(n_samples) + 0.5) * ((t1 - t0) / n_samples)
        step = (t1 - t0) / n_samples
        vol = np.ascontiguousarray(mu_volume, dtype=np.float32)
        idx = np.flatnonzero(hit)
        for c0 in range(0, len(idx), chunk_rays):
            sel = idx[c0:c0 + chunk_rays]
            pts = o_ijk[None, None, :] + ts[None, :, None] * d_ijk[sel][:, None, :]  # (r, n, 3) ijk
            coords = pts.reshape(-1, 3)[:, ::-1].T  # (k, j, i) order for map_coordinates
            vals = map_coordinates(vol, coords, order=1, mode="constant", cval=0.0,
                                   output=np.float32, prefilter=False)
            drr_low[sel] = vals.reshape(len(sel), n_samples).sum(axis=1) * step
    drr_low = drr_low.reshape(hl, wl)
    if s == 1:
        return drr_low
    up = cv2.resize(drr_low, (wl * s, hl * s), interpolation=cv2.INTER_CUBIC)[:h, :w]
    return np.maximum(up, 0.0).astype(np.float32)


def _distal_end() -> str:
    """``configs/endoscope.toml``'s distal end shape: "hemisphere" or "flat"."""
    from ctendo_cli.kinematics.endoscope_config import load_endoscope_config

    return load_endoscope_config().distal_end


def add_tube(acc: np.ndarray, uv: np.ndarray, radius_px: np.ndarray, radius_mm: float,
             mu_per_mm: float, obliquity: np.ndarray | None = None,
             mask: np.ndarray | None = None, *, flat_end: bool = False) -> None:
    """Add a tube's line integral ``mu * chord`` to ``acc`` (H, W) in place.

    The ends are hemispherical caps (the distance to the centerline's end points); with
    ``flat_end`` the last end is a flat face across the projected axis at the last point
    (exact where the scope lies parallel to the detector).

    Parameters
    ----------
    uv : (n, 2) projected centerline, px
    radius_px : (n,) projected radius at each centerline point, px
    radius_mm : the tube's radius, mm
    mu_per_mm : its linear attenuation
    obliquity : (n - 1,) chord stretch per segment (1 / sin of the axis-ray angle), or None
    mask : (H, W) bool, set True where the ray passes through the tube
    """
    import cv2

    h, w = acc.shape
    uv = np.asarray(uv, dtype=np.float64)
    rpx = np.broadcast_to(np.asarray(radius_px, dtype=np.float64), (len(uv),))
    margin = float(rpx.max()) + 2.0
    # Drop segments entirely outside the image (the shaft comes from far outside).
    a, b = uv[:-1], uv[1:]
    lo, hi = np.minimum(a, b) - margin, np.maximum(a, b) + margin
    keep = (hi[:, 0] >= 0) & (lo[:, 0] <= w - 1) & (hi[:, 1] >= 0) & (lo[:, 1] <= h - 1)
    if not np.any(keep):
        return
    seg = np.flatnonzero(keep)
    band = np.zeros((h, w), dtype=np.uint8)
    thick = int(2 * np.ceil(margin) + 1)
    shift = 4  # cv2 fixed-point sub-pixel bits
    for i in seg:
        p0 = tuple(int(round(x * (1 << shift))) for x in np.clip(a[i], -4 * w, 4 * w))
        p1 = tuple(int(round(x * (1 << shift))) for x in np.clip(b[i], -4 * w, 4 * w))
        cv2.line(band, p0, p1, 1, thickness=thick, lineType=cv2.LINE_8, shift=shift)
    vv, uu = np.nonzero(band)
    if len(uu) == 0:
        return
    P = np.column_stack([uu, vv]).astype(np.float32)
    A = a[seg].astype(np.float32)
    AB = (b[seg] - a[seg]).astype(np.float32)
    L2 = np.maximum((AB * AB).sum(axis=1), 1e-12)
    # (M, S) distances of band pixels to every kept segment; take the nearest.
    px = P[:, 0:1] - A[None, :, 0]
    py = P[:, 1:2] - A[None, :, 1]
    tt = np.clip((px * AB[None, :, 0] + py * AB[None, :, 1]) / L2[None, :], 0.0, 1.0)
    dx = px - tt * AB[None, :, 0]
    dy = py - tt * AB[None, :, 1]
    d2 = dx * dx + dy * dy
    j = np.argmin(d2, axis=1)
    rows = np.arange(len(P))
    d = np.sqrt(d2[rows, j])
    tj = tt[rows, j]
    beyond = None
    if flat_end and seg[-1] == len(uv) - 2:
        # past the last point along the last segment: outside a flat face
        t_last = (px[:, -1] * AB[-1, 0] + py[:, -1] * AB[-1, 1]) / L2[-1]
        beyond = (j == len(seg) - 1) & (t_last > 1.0)
    r_here = (rpx[seg][j] * (1.0 - tj) + rpx[seg + 1][j] * tj).astype(np.float32)
    q = 1.0 - (d / r_here) ** 2
    inside = q > 0.0
    if beyond is not None:
        inside &= ~beyond
    chord = np.zeros_like(d)
    chord[inside] = 2.0 * radius_mm * np.sqrt(q[inside])
    if obliquity is not None:
        chord *= np.asarray(obliquity, dtype=np.float32)[seg][j]
    acc[vv, uu] += (mu_per_mm * chord).astype(acc.dtype)
    if mask is not None:
        mask[vv[inside], uu[inside]] = True


def add_blob(acc: np.ndarray, blob: Blob) -> None:
    """Add a smooth elliptical occluder's line integral to ``acc`` (H, W) in place."""
    h, w = acc.shape
    r = max(blob.a_px, blob.b_px) + 1.0
    u0, u1 = int(max(np.floor(blob.u - r), 0)), int(min(np.ceil(blob.u + r), w - 1))
    v0, v1 = int(max(np.floor(blob.v - r), 0)), int(min(np.ceil(blob.v + r), h - 1))
    if u1 < u0 or v1 < v0:
        return
    uu, vv = np.meshgrid(np.arange(u0, u1 + 1, dtype=np.float32) - blob.u,
                         np.arange(v0, v1 + 1, dtype=np.float32) - blob.v)
    c, s = np.cos(blob.angle_rad), np.sin(blob.angle_rad)
    x = (c * uu + s * vv) / blob.a_px
    y = (-s * uu + c * vv) / blob.b_px
    q = np.maximum(1.0 - x * x - y * y, 0.0)
    acc[v0:v1 + 1, u0:u1 + 1] += (blob.peak * np.sqrt(q)).astype(acc.dtype)


def random_occlusion(rng: np.random.Generator, config: XrayConfig, tip_uv: np.ndarray | None,
                     size_wh: tuple[int, int], pixel_mm: float) -> Occlusion:
    """Draw occluders for one frame: each kind appears with its configured probability.

    Partial covers and fluid sit near the tip (``tip_uv``; none if the frame has no scope) but
    are thinner than the scope, so the tip stays visible; :meth:`Occlusion.hiding_tip` makes
    the frames where it does not.
    """
    w, h = size_wh
    blobs: list[Blob] = []
    instruments: list[Instrument] = []
    if rng.random() < config.p_polyp:
        for _ in range(int(rng.integers(1, 4))):
            blobs.append(Blob(_uniform(rng, (0, w)), _uniform(rng, (0, h)), _uniform(rng, (8, 30)),
                              _uniform(rng, (6, 24)), _uniform(rng, (0, np.pi)),
                              _uniform(rng, (0.08, 0.4))))
    has_tip = tip_uv is not None and np.all(np.isfinite(tip_uv))
    if has_tip and rng.random() < config.p_fluid:
        off = rng.normal(0.0, 6.0, 2)
        blobs.append(Blob(float(tip_uv[0] + off[0]), float(tip_uv[1] + off[1]),
                          _uniform(rng, (10, 32)), _uniform(rng, (8, 26)), _uniform(rng, (0, np.pi)),
                          config.mu_water_per_mm * _uniform(rng, config.fluid_thickness_mm)))
    if has_tip and rng.random() < config.p_tip_cover:
        off = rng.normal(0.0, 3.0, 2)
        rad = _uniform(rng, (4, 10))
        blobs.append(Blob(float(tip_uv[0] + off[0]), float(tip_uv[1] + off[1]), rad,
                          rad * _uniform(rng, (0.6, 1.0)), _uniform(rng, (0, np.pi)),
                          _uniform(rng, config.tip_cover_mu_mm)))
    if rng.random() < config.p_instrument:
        instruments.append(_random_instrument(rng, config, w, h, pixel_mm))
    return Occlusion(tuple(blobs), tuple(instruments))


def _random_instrument(rng: np.random.Generator, config: XrayConfig, w: int, h: int,
                       pixel_mm: float) -> Instrument:
    """A thin wire entering from a random border along a gently curving path."""
    side = int(rng.integers(4))
    t = rng.uniform(0.1, 0.9)
    start = [(t * w, -5.0), (w + 5.0, t * h), (t * w, h + 5.0), (-5.0, t * h)][side]
    heading = [np.pi / 2, np.pi, -np.pi / 2, 0.0][side] + rng.uniform(-0.6, 0.6)
    length = rng.uniform(80, 320)
    n = 40
    curv = rng.uniform(-0.006, 0.006)
    ang = heading + curv * np.linspace(0, length, n)
    ds = length / (n - 1)
    steps = np.column_stack([np.cos(ang), np.sin(ang)]) * ds
    uv = np.vstack([start, start + np.cumsum(steps[:-1], axis=0)])
    r_mm = _uniform(rng, config.instrument_radius_mm)
    return Instrument(uv, r_mm / pixel_mm, r_mm, _uniform(rng, (0.5, 1.5)))


class XraySimulator:
    """Renders C-arm frames of one phantom set-up; the DRR is ray-cast once here.

    Parameters
    ----------
    ct : object with ``hu`` (k, j, i) and ``ijk_to_lps`` (4, 4) (a ``CtVolume``)
    setup : the true bench geometry (:func:`~ctendo_cli.phantom.setup.default_setup`)
    ct_from_phantom : (4, 4), ``ct_from_plane`` of path.json
    config : :class:`XrayConfig` (default ``configs/xray.toml``)
    """

    def __init__(self, ct, setup: Setup, ct_from_phantom: np.ndarray, *,
                 config: XrayConfig | None = None) -> None:
        self.config = config if config is not None else load_xray_config()
        self.setup = setup
        self.carm = setup.carm
        self.distal_end = _distal_end()
        self.ct_from_phantom = np.asarray(ct_from_phantom, dtype=float)
        t0 = time.perf_counter()
        hu = np.asarray(ct.hu, dtype=np.float32)
        mu = np.maximum(self.config.mu_water_per_mm * (1.0 + hu / 1000.0), 0.0).astype(np.float32)
        ct_from_carm = self.ct_from_phantom @ setup.phantom_from_carm
        ijk_from_carm = np.linalg.inv(np.asarray(ct.ijk_to_lps, dtype=float)) @ ct_from_carm
        self.drr = compute_drr(mu, ijk_from_carm, self.carm, downsample=self.config.drr_downsample,
                               ray_step_mm=self.config.ray_step_mm)
        self.drr_time_s = time.perf_counter() - t0
        self._set_window()

    @classmethod
    def from_drr(cls, drr: np.ndarray, setup: Setup, *, config: XrayConfig | None = None
                 ) -> "XraySimulator":
        """A simulator over a given background (H, W) of line integrals (e.g. a cached DRR)."""
        self = cls.__new__(cls)
        self.config = config if config is not None else load_xray_config()
        self.setup = setup
        self.carm = setup.carm
        self.distal_end = _distal_end()
        self.ct_from_phantom = None
        self.drr = np.ascontiguousarray(drr, dtype=np.float32)
        if self.drr.shape != (setup.carm.height_px, setup.carm.width_px):
            raise ValueError(f"drr shape {self.drr.shape} does not match the C-arm image size")
        self.drr_time_s = 0.0
        self._set_window()
        return self

    def _set_window(self) -> None:
        # Display window from the background: low attenuation bright, and room for the scope.
        lo, hi = np.percentile(self.drr, [0.5, 99.5])
        self.window = (float(lo), float(max(hi, lo + 0.5)) + 1.0)

    @property
    def size_wh(self) -> tuple[int, int]:
        return self.carm.width_px, self.carm.height_px

    def project_base(self, points_base: np.ndarray, carm_from_base: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) and C-arm coordinates (N, 3) of base-frame points (N, 3)."""
        T = frames.invert(self.setup.base_from_carm) if carm_from_base is None else carm_from_base
        p_carm = frames.apply(T, np.asarray(points_base, dtype=float))
        return self.carm.project(p_carm), p_carm

    def render(self, centerline_base: np.ndarray | None, radius_mm: float,
               rng: np.random.Generator, *, occlusion: Occlusion | None = None, scope: bool = True,
               carm_from_base: np.ndarray | None = None, randomize: bool = True) -> XrayFrame:
        """One frame with the scope along ``centerline_base`` (n, 3) mm, base frame, mount->tip.

        ``scope=False`` (or ``centerline_base=None``) renders the phantom without a scope.
        ``randomize=False`` uses the middle of every configured range (a fixed imaging chain);
        noise is still drawn from ``rng``.
        """
        cfg = self.config
        h, w = self.drr.shape
        mid = (lambda r: 0.5 * (r[0] + r[1]))
        draw = (lambda r: _uniform(rng, r)) if randomize else mid
        acc = self.drr.copy()
        mask = np.zeros((h, w), dtype=bool)
        tip_uv = np.full(2, np.nan)
        params: dict = {}
        tip_visible = False
        if scope and centerline_base is not None:
            uv, p_carm = self.project_base(centerline_base, carm_from_base)
            sid = self.carm.source_to_iso_mm
            px_per_mm = sid / ((sid - p_carm[:, 2]) * self.carm.pixel_mm_at_iso)
            d3 = np.diff(p_carm, axis=0)
            d3 /= np.maximum(np.linalg.norm(d3, axis=1, keepdims=True), 1e-12)
            # The ray runs (nearly) along -z of the C-arm frame near the field's centre.
            sin_a = np.sqrt(np.maximum(1.0 - d3[:, 2] ** 2, 0.0))
            obliq = np.minimum(1.0 / np.maximum(sin_a, 1e-6), cfg.scope_obliquity_max)
            mu = draw(cfg.scope_mu_per_mm)
            add_tube(acc, uv, radius_mm * px_per_mm, radius_mm, mu, obliq, mask,
                     flat_end=self.distal_end == "flat")
            tip_uv = uv[-1].copy()
            tip_visible = bool(0 <= tip_uv[0] <= w - 1 and 0 <= tip_uv[1] <= h - 1)
            params["scope_mu_per_mm"] = mu
        if occlusion is not None:
            for b in occlusion.blobs:
                add_blob(acc, b)
            for ins in occlusion.instruments:
                add_tube(acc, ins.uv, np.full(len(ins.uv), ins.radius_px), ins.radius_mm,
                         ins.mu_per_mm)
            params["occluders"] = occlusion.kinds
            params["tip_hidden"] = occlusion.tip_hidden
        image = self._detector(acc, rng, draw, params, randomize)
        return XrayFrame(image, tip_uv, mask, tip_visible, params)

    def _detector(self, acc: np.ndarray, rng: np.random.Generator, draw, params: dict,
                  randomize: bool) -> np.ndarray:
        import cv2

        cfg = self.config
        sigma = draw(cfg.blur_sigma_px)
        photons = (_log_uniform(rng, cfg.photons_per_px) if randomize
                   else float(np.sqrt(cfg.photons_per_px[0] * cfg.photons_per_px[1])))
        contrast, brightness, gamma = draw(cfg.contrast), draw(cfg.brightness), draw(cfg.gamma)
        params.update(blur_sigma_px=sigma, photons_per_px=photons, contrast=contrast,
                      brightness=brightness, gamma=gamma)
        acc = cv2.GaussianBlur(acc, (0, 0), sigma)
        # Transmitted photons N0 exp(-p); quantum noise ~ sqrt(N) (Gaussian form of Poisson).
        trans = np.exp(-acc)
        noise = rng.standard_normal(acc.shape, dtype=np.float32)
        trans += noise * np.sqrt(trans / photons)
        np.maximum(trans, 1.0 / photons, out=trans)
        p = -np.log(trans)
        lo, hi = self.window
        img = (hi - p) * (contrast / (hi - lo)) + (0.5 - 0.5 * contrast + brightness)
        np.clip(img, 0.0, 1.0, out=img)
        cv2.pow(img, gamma, img)
        return img.astype(np.float32, copy=False)


# ----------------------------------------------------------------------------- scope shapes
def resample_centerline(points: np.ndarray, n: int = 64, *, tip_fraction: float = 0.75,
                        tip_length_mm: float = 40.0) -> np.ndarray:
    """Resample a polyline (M, 3) mount->tip to ``n`` points by arc length.

    ``tip_fraction`` of the points go to the last ``tip_length_mm`` (where the scope bends and
    the detector looks); the rest span the (straight) shaft.
    """
    pts = np.asarray(points, dtype=float)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    n_tip = int(round(n * tip_fraction)) if total > tip_length_mm else n
    split = max(total - tip_length_mm, 0.0)
    s_new = np.concatenate([np.linspace(0.0, split, n - n_tip, endpoint=False),
                            np.linspace(split, total, n_tip)]) if n_tip < n else np.linspace(0, total, n)
    return np.column_stack([np.interp(s_new, s, pts[:, k]) for k in range(3)])


def _arc(start: np.ndarray, direction: np.ndarray, bend_axis: np.ndarray, length: float,
         angle: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Points (n, 3) of a circular arc from ``start`` tangent to ``direction``, and the end tangent.

    The tangent turns by ``angle`` rad about ``bend_axis`` (perpendicular to ``direction``).
    """
    from scipy.spatial.transform import Rotation

    ss = np.linspace(0.0, length, n)
    pts = [start]
    d = direction
    for k in range(1, n):
        rot = Rotation.from_rotvec(bend_axis * angle * (ss[k] - ss[k - 1]) / max(length, 1e-9))
        d_mid = Rotation.from_rotvec(bend_axis * angle * (ss[k] - ss[k - 1]) / max(length, 1e-9) / 2
                                     ).apply(d)
        pts.append(pts[-1] + d_mid * (ss[k] - ss[k - 1]))
        d = rot.apply(d)
    return np.array(pts), d


def random_centerline_phantom(rng: np.random.Generator, *, n: int = 64,
                              tip_box_mm: tuple[tuple[float, float], ...] = ((5, 75), (-35, 35), (-8, 8)),
                              shaft_out_mm: float = 180.0) -> np.ndarray:
    """A plausible random endoscope shape (n, 3) in the phantom frame, mount->tip, mm.

    A straight rigid shaft comes from outside the face through the nostril (the phantom origin,
    with a few mm of play) heading roughly along +x (toward the ostium) with a small elevation,
    then a circular-arc bend of the notched section (random plane and angle), then a short wrist
    with its own small bend. Shapes whose tip leaves ``tip_box_mm`` are redrawn.
    """
    for _ in range(200):
        entry = rng.uniform(-3.0, 3.0, 3)
        yaw, pitch = rng.uniform(-0.45, 0.45), rng.uniform(-0.2, 0.2)
        d0 = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
        inside = rng.uniform(5.0, 55.0)
        shaft = np.array([entry - shaft_out_mm * d0, entry + inside * d0])
        perp = np.cross(d0, rng.normal(size=3))
        perp /= np.linalg.norm(perp)
        # Mostly in-plane bends (the scope works in gamma_p): bias the bend axis toward z.
        axis = np.cross(d0, np.array([0.0, 0.0, 1.0])) * rng.uniform(-0.3, 0.3) + np.array([0, 0, 1.0])
        axis = axis - d0 * (axis @ d0)
        axis = axis / np.linalg.norm(axis) * (1 if rng.random() < 0.5 else -1)
        axis = axis + 0.3 * perp
        axis -= d0 * (axis @ d0)
        axis /= np.linalg.norm(axis)
        arc_pts, d1 = _arc(shaft[-1], d0, axis, rng.uniform(8.0, 30.0), rng.uniform(0.0, 1.8), 16)
        w_axis = np.cross(d1, rng.normal(size=3))
        w_axis /= np.linalg.norm(w_axis)
        wrist, _ = _arc(arc_pts[-1], d1, w_axis, rng.uniform(3.0, 10.0), rng.uniform(-0.6, 0.6), 6)
        pts = np.vstack([shaft, arc_pts[1:], wrist[1:]])
        tip = pts[-1]
        if all(lo <= tip[k] <= hi for k, (lo, hi) in enumerate(tip_box_mm)):
            return resample_centerline(pts, n)
    raise RuntimeError("could not draw a scope shape inside the tip box")


def path_centerline_phantom(waypoints_plane: np.ndarray, s_tip_mm: float, *, n: int = 64,
                            shaft_out_mm: float = 180.0) -> np.ndarray:
    """The scope lying along the planned path up to arc length ``s_tip_mm`` (n, 3), phantom frame.

    ``waypoints_plane`` (N, 2) is ``path.json``'s plane polyline (z = 0) from the nostril; the
    rigid shaft continues straight back out of the nostril along the path's first direction.
    """
    wp = np.column_stack([np.asarray(waypoints_plane, dtype=float), np.zeros(len(waypoints_plane))])
    seg = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    s_tip = float(np.clip(s_tip_mm, min(1.0, s[-1]), s[-1]))
    keep = s < s_tip
    tip = np.array([np.interp(s_tip, s, wp[:, k]) for k in range(3)])
    body = np.vstack([wp[keep], tip])
    d0 = body[1] - body[0]
    d0 /= np.linalg.norm(d0)
    pts = np.vstack([body[0] - shaft_out_mm * d0, body])
    return resample_centerline(pts, n)
