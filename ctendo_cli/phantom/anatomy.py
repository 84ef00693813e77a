"""Seeded synthetic sinonasal anatomy: one nasal passage and the maxillary sinus beside it.

The model is the patient's **left** side in DICOM LPS patient coordinates (mm): +x is the
patient's left (lateral, toward the sinus), +y posterior (the nasal passage runs from the
nostril at the front toward the choana), +z superior. Shapes are built in *anatomy
coordinates*, which are LPS axes translated so that the nostril landmark is the origin and
the landmark plane is close to z = 0; :func:`build_anatomy` then places them in the CT grid.

Parts (adult ranges, drawn from the seed):

* face skin with an external nose; air in front of it is *outside the body* (label 0);
* a nasal vestibule (elliptic tube, opening straight forward through the skin, so the rigid
  scope shaft enters along -y) holding the ``nostril`` landmark 6-7 mm inside the skin;
* the nasal cavity between the septum (x ~ 0) and the lateral wall, nostril to choana
  70-80 mm, with an inferior and a middle turbinate (bone core, mucosa) attached to the
  lateral wall; the inferior meatus and the clefts beside the turbinates are 2-4 mm wide;
  the scope's corridor is the gap *between* the turbinates at z ~ 0 (the middle meatus
  entrance), >= 7 mm high, which is where the landmark plane runs;
* a natural ostium: a short canal (default diameter 6-7 mm) through the lateral nasal wall
  into the upper medial part of the sinus, tilted 0-25 deg posteriorly;
* the maxillary sinus, a rounded box 22-28 (x) by 30-38 (y) by 28-36 (z) mm, 10-20 mL;
* mucosa (soft tissue) and bone walls (+300..+1200 HU) around every air space, optional
  polyps on the sinus wall and mucosal thickening on its floor (label 4);
* ``target``: a point inside the sinus, 10-15 mm beyond the ostium, >= 5 mm from any wall.

Every anatomy is checked before it is returned (:func:`~ctendo_cli.phantom.route_check.check_route`): on the plane through
the three landmarks, a 2-D grid search over the true signed distance finds a connected
route nostril -> ostium -> target with 3-D clearance >= ``required_clearance_mm`` at every
point; the nostril has >= 3 mm clearance and the line from it forward (-y) stays in air; the
target has >= 5 mm. If a draw fails, parameters are re-drawn from the same generator, so a
seed still determines the anatomy.

Labels (``truth.npz``): 0 outside the body, 1 usable air cavity, 2 soft tissue, 3 bone,
4 polyp / mucosal thickening (also the plug of a blocked ostium).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from ctendo_cli.errors import CtendoError
from ctendo_cli.phantom.labels import BONE, CAVITY, LABEL_NAMES, OUTSIDE, POLYP, SOFT  # noqa: F401
from ctendo_cli.phantom.route_check import RouteCheck, check_route


# Extent of the anatomy in anatomy coordinates (mm): (min, max) per axis x, y, z. Every
# structure lies inside; the default field of view is this box.
ANATOMY_BOX_MM = ((-12.0, 64.8), (-14.0, 82.0), (-29.0, 31.0))


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


@dataclass
class AnatomyParams:
    """Every number that shapes one anatomy (mm, deg), as drawn from the seed."""

    # nostril / vestibule
    vestibule_rx: float
    vestibule_rz: float
    nostril_x: float
    vestibule_depth: float       # nostril landmark behind the skin opening
    cheek_y: float               # skin of the cheek, behind the nostril
    nose_tip_z: float
    nose_width_z: float
    # nasal cavity
    nasal_width: float           # septum to lateral wall at the corridor
    nasal_front_y: float
    choana_y: float
    floor_gap: float
    roof_gap: float
    septal_dev: float
    septal_dev_y: float
    septal_dev_z: float
    # inferior turbinate
    it_gap_septum: float
    it_meatus: float
    it_half_thick: float
    it_half_height: float
    it_start_y: float
    it_length: float
    it_gap_plane: float          # its top below z = 0
    # middle turbinate
    mt_gap_septum: float
    mt_half_thick: float
    mt_half_height: float
    mt_start_y: float
    mt_length: float
    mt_gap_plane: float          # its bottom above z = 0
    # ostium
    ostium_y: float
    ostium_angle_deg: float
    ostium_diameter: float
    wall_thickness: float
    # sinus
    sinus_ax: float
    sinus_ay: float
    sinus_az: float
    sinus_dy: float
    sinus_zfrac: float
    # target
    target_dist: float
    target_angle_deg: float
    target_dz: float
    # walls
    mucosa: float
    bone_min: float
    bone_max: float
    piriform_y: float
    # pathology
    polyps: list[tuple[float, float, float, float]] = field(default_factory=list)  # x, y, z, r
    thickening: float = 0.0
    blocked: bool = False

    @property
    def sinus_volume_ml(self) -> float:
        """Volume of the sinus shape before polyps (superellipsoid of exponent SINUS_P)."""
        # V = 8 a b c * Gamma(1+1/p)^3 / Gamma(1+3/p)
        p = SINUS_P
        g = math.gamma(1 + 1 / p) ** 3 / math.gamma(1 + 3 / p)
        return 8 * self.sinus_ax * self.sinus_ay * self.sinus_az * g / 1000.0


SINUS_P = 2.5
_DEBUG = False


def draw_params(rng: np.random.Generator, *, ostium_diameter_mm: tuple[float, float],
                n_polyps: int, thickening_mm: tuple[float, float],
                block_ostium: bool) -> AnatomyParams:
    """Draw one set of anatomy parameters (adult ranges) from ``rng``."""
    rx = _u(rng, 4.6, 5.4)
    it_gap, it_meatus, it_hx = _u(rng, 2.5, 3.5), _u(rng, 2.2, 3.5), _u(rng, 4.0, 5.0)
    mt_gap, mt_hx = _u(rng, 2.2, 3.5), _u(rng, 3.0, 3.8)
    width = max(_u(rng, 13.5, 16.0), it_gap + 2 * it_hx + it_meatus)
    ax, ay, az = _u(rng, 11.0, 14.0), _u(rng, 15.0, 19.0), _u(rng, 14.0, 18.0)
    p = AnatomyParams(
        vestibule_rx=rx, vestibule_rz=_u(rng, 5.6, 7.0),
        nostril_x=rx + _u(rng, 1.2, 2.2), vestibule_depth=_u(rng, 6.0, 7.0),
        cheek_y=_u(rng, 4.0, 8.0), nose_tip_z=_u(rng, 0.0, 3.0), nose_width_z=_u(rng, 14.0, 18.0),
        nasal_width=width, nasal_front_y=_u(rng, 1.0, 3.0), choana_y=_u(rng, 70.0, 78.0),
        floor_gap=_u(rng, 1.5, 2.5), roof_gap=_u(rng, 2.5, 4.0),
        septal_dev=_u(rng, 0.0, 1.2), septal_dev_y=_u(rng, 40.0, 65.0),
        septal_dev_z=_u(rng, -12.0, -4.0),
        it_gap_septum=it_gap, it_meatus=it_meatus, it_half_thick=it_hx,
        it_half_height=_u(rng, 5.0, 6.5), it_start_y=_u(rng, 10.0, 15.0),
        it_length=_u(rng, 45.0, 52.0), it_gap_plane=_u(rng, 3.6, 4.4),
        mt_gap_septum=mt_gap, mt_half_thick=mt_hx, mt_half_height=_u(rng, 5.0, 6.5),
        mt_start_y=_u(rng, 16.0, 22.0), mt_length=_u(rng, 36.0, 44.0),
        mt_gap_plane=_u(rng, 3.8, 4.6),
        ostium_y=_u(rng, 30.0, 38.0), ostium_angle_deg=_u(rng, 0.0, 25.0),
        ostium_diameter=_u(rng, *ostium_diameter_mm), wall_thickness=_u(rng, 2.0, 3.0),
        sinus_ax=ax, sinus_ay=ay, sinus_az=az, sinus_dy=_u(rng, -2.0, 6.0),
        sinus_zfrac=_u(rng, 0.30, 0.42),
        target_dist=_u(rng, 10.0, 15.0), target_angle_deg=_u(rng, -10.0, 15.0),
        target_dz=_u(rng, -1.5, 1.5),
        mucosa=_u(rng, 0.6, 1.0), bone_min=_u(rng, 0.9, 1.3), bone_max=_u(rng, 1.6, 2.4),
        piriform_y=_u(rng, 6.0, 10.0),
        thickening=_u(rng, *thickening_mm), blocked=bool(block_ostium),
    )
    for _ in range(n_polyps):
        # a direction on the sinus wall (not its medial side, where the ostium opens)
        theta = _u(rng, -0.6 * math.pi, 0.6 * math.pi)   # about z, 0 = lateral
        elev = _u(rng, -1.2, 0.4)
        r = _u(rng, 2.0, 3.5)
        p.polyps.append((theta, elev, 0.0, r))
    return p


# ----------------------------------------------------------------------------- geometry


@dataclass
class Geometry:
    """Derived points of one anatomy (anatomy coordinates, mm)."""

    sinus_centre: np.ndarray
    ostium: np.ndarray
    ostium_axis: np.ndarray
    target: np.ndarray
    nostril: np.ndarray
    polyp_centres: np.ndarray  # (P, 3)
    polyp_radii: np.ndarray    # (P,)


def _sinus_surface_point(c: np.ndarray, a: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Point where the ray from the sinus centre along ``direction`` meets its wall."""
    d = direction / np.linalg.norm(direction)
    s = np.sum(np.abs(d / a) ** SINUS_P) ** (-1.0 / SINUS_P)
    return c + s * d


def derive_geometry(p: AnatomyParams) -> Geometry:
    """Ostium, sinus centre, target and polyp centres of parameters ``p``."""
    phi = math.radians(p.ostium_angle_deg)
    axis = np.array([math.cos(phi), math.sin(phi), 0.0])
    wall_x = p.nasal_width
    # centre of the canal where it crosses the wall (t / 2 into the wall along the axis)
    ostium = np.array([wall_x, p.ostium_y, 0.0]) + (p.wall_thickness / 2.0 / axis[0]) * axis
    sz = -p.sinus_zfrac * p.sinus_az
    # the sinus's medial wall at the ostium's height sits wall_thickness beyond the nasal wall
    a = np.array([p.sinus_ax, p.sinus_ay, p.sinus_az])
    sy = p.ostium_y + p.sinus_dy
    rel = np.array([0.0, (p.ostium_y - sy) / a[1], (0.0 - sz) / a[2]])
    half_x = a[0] * max(1e-3, 1 - np.sum(np.abs(rel[1:]) ** SINUS_P)) ** (1 / SINUS_P)
    sx = wall_x + p.wall_thickness + half_x + (p.ostium_y - p.ostium_y) * 0
    centre = np.array([sx, sy, sz])
    psi = phi + math.radians(p.target_angle_deg)
    psi = min(max(psi, 0.0), math.radians(30.0))
    target = ostium + p.target_dist * np.array([math.cos(psi), math.sin(psi), 0.0])
    target[2] += p.target_dz
    nostril = np.array([p.nostril_x, 0.0, 0.0])
    cs, rs = [], []
    for theta, elev, _, r in p.polyps:
        d = np.array([math.cos(theta) * math.cos(elev), math.sin(theta) * math.cos(elev),
                      math.sin(elev)])
        wall = _sinus_surface_point(centre, a, d)
        cs.append(wall - 0.35 * r * d)
        rs.append(r)
    return Geometry(centre, ostium, axis, target, nostril,
                    np.array(cs, dtype=float).reshape(-1, 3), np.array(rs, dtype=float))


# ----------------------------------------------------------------------------- rasterising


@dataclass
class Grid:
    """Voxel centres of the anatomy box: x (1,1,I), y (1,J,1), z (K,1,1) in anatomy mm."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    spacing_mm: float

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.z.shape[0], self.y.shape[1], self.x.shape[2])


def _tube(g: Grid, p0: np.ndarray, p1: np.ndarray, radius: float) -> np.ndarray:
    """Voxels within ``radius`` of the segment p0-p1."""
    d = p1 - p0
    L2 = float(d @ d)
    rx, ry, rz = g.x - p0[0], g.y - p0[1], g.z - p0[2]
    t = np.clip((rx * d[0] + ry * d[1] + rz * d[2]) / L2, 0.0, 1.0)
    return (rx - t * d[0]) ** 2 + (ry - t * d[1]) ** 2 + (rz - t * d[2]) ** 2 <= radius ** 2


def _ellipsoid(g: Grid, c, a, p: float = 2.0) -> np.ndarray:
    return (np.abs((g.x - c[0]) / a[0]) ** p + np.abs((g.y - c[1]) / a[1]) ** p
            + np.abs((g.z - c[2]) / a[2]) ** p) <= 1.0


def skin_y(p: AnatomyParams, x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """y of the skin surface (mm) over (x, z): cheek plane with the external nose in front."""
    nose = np.exp(-(np.asarray(x) / 17.0) ** 6) * np.exp(
        -((np.asarray(z) - p.nose_tip_z) / p.nose_width_z) ** 2)
    nose0 = math.exp(-(p.nostril_x / 17.0) ** 6) * math.exp(-(p.nose_tip_z / p.nose_width_z) ** 2)
    proj = (p.cheek_y + p.vestibule_depth) / nose0   # skin at y = -vestibule_depth at the nostril
    return p.cheek_y - proj * nose


@dataclass
class Rasterised:
    labels: np.ndarray        # (K, J, I) uint8
    envelope: np.ndarray      # (K, J, I) bool, air spaces before turbinates / polyps
    skin_outside: np.ndarray  # (K, J, I) bool, in front of the skin


def rasterise(p: AnatomyParams, geo: Geometry, g: Grid, rng: np.random.Generator) -> Rasterised:
    """Label volume of one anatomy on grid ``g`` (the anatomy box)."""
    x, y, z = g.x, g.y, g.z
    # --- nasal cavity envelope: rounded box between septum and lateral wall
    it_top = -p.it_gap_plane
    it_cz = it_top - p.it_half_height
    floor_z = it_cz - p.it_half_height - p.floor_gap
    mt_bot = p.mt_gap_plane
    mt_cz = mt_bot + p.mt_half_height
    roof_z = mt_cz + p.mt_half_height + p.roof_gap
    dev = p.septal_dev * np.exp(-((y - p.septal_dev_y) / 12.0) ** 2
                                - ((z - p.septal_dev_z) / 8.0) ** 2)
    lat = p.nasal_width - np.clip(z - (mt_cz + p.mt_half_height), 0.0, None) * 1.5
    cx, hx = (dev + lat) / 2.0, (lat - dev) / 2.0
    cz, hz = (floor_z + roof_z) / 2.0, (roof_z - floor_z) / 2.0
    cy, hy = (p.nasal_front_y + p.choana_y) / 2.0, (p.choana_y - p.nasal_front_y) / 2.0
    nasal = (np.abs((x - cx) / hx) ** 6 + np.abs((z - cz) / hz) ** 3) + np.abs((y - cy) / hy) ** 8 <= 1.0
    # --- vestibule: elliptic tube along y, opening forward through the skin
    vest = ((((x - p.nostril_x) / p.vestibule_rx) ** 2 + (z / p.vestibule_rz) ** 2) <= 1.0) & (
        y <= p.it_start_y)
    # --- ostium canal and sinus
    r_os = p.ostium_diameter / 2.0
    c0 = np.array([p.nasal_width, p.ostium_y, 0.0]) - (2.5 / geo.ostium_axis[0]) * geo.ostium_axis
    c1 = geo.ostium + (p.wall_thickness + 4.0) * geo.ostium_axis
    canal = _tube(g, c0, c1, r_os)
    a = np.array([p.sinus_ax, p.sinus_ay, p.sinus_az])
    sinus = _ellipsoid(g, geo.sinus_centre, a, SINUS_P)
    envelope = nasal | vest | canal | sinus
    outside = y < skin_y(p, x, z)

    labels = np.full(g.shape, SOFT, dtype=np.uint8)
    # --- bone shell around the air spaces, behind the piriform aperture
    d_out = ndimage.distance_transform_edt(~envelope, sampling=g.spacing_mm)
    coarse = rng.uniform(0.0, 1.0, size=(4, 5, 4))
    frac = ndimage.zoom(coarse, np.array(g.shape) / np.array(coarse.shape), order=1)
    bone_t = p.bone_min + (p.bone_max - p.bone_min) * frac[: g.shape[0], : g.shape[1], : g.shape[2]]
    bone = (d_out > p.mucosa) & (d_out <= p.mucosa + bone_t) & (y > p.piriform_y)
    labels[bone] = BONE
    # --- turbinates: bone core in a mucosal cover, attached to the lateral wall
    tissue = np.zeros(g.shape, dtype=bool)
    core = np.zeros(g.shape, dtype=bool)
    it_cx = p.it_gap_septum + p.it_half_thick
    it_c = (it_cx, p.it_start_y + p.it_length / 2, it_cz)
    it_a = (p.it_half_thick, p.it_length / 2, p.it_half_height)
    tissue |= _ellipsoid(g, it_c, it_a)
    core |= _ellipsoid(g, it_c, [max(0.5, v - p.mucosa - 0.3) for v in it_a])
    # lamina from the turbinate to the lateral wall, below its top (the meatus stays open under it)
    lam_y = (y >= p.it_start_y + 0.15 * p.it_length) & (y <= p.it_start_y + 0.85 * p.it_length)
    tissue |= lam_y & (x >= it_cx) & (x <= p.nasal_width + 0.5) & (z >= it_cz + 0.15 * p.it_half_height) & (
        z <= it_cz + 0.55 * p.it_half_height)
    mt_cx = p.mt_gap_septum + p.mt_half_thick
    mt_c = (mt_cx, p.mt_start_y + p.mt_length / 2, mt_cz)
    mt_a = (p.mt_half_thick, p.mt_length / 2, p.mt_half_height)
    tissue |= _ellipsoid(g, mt_c, mt_a)
    core |= _ellipsoid(g, mt_c, [max(0.5, v - p.mucosa - 0.3) for v in mt_a])
    lam_y = (y >= p.mt_start_y + 0.2 * p.mt_length) & (y <= p.mt_start_y + 0.8 * p.mt_length)
    tissue |= lam_y & (np.abs(x - mt_cx) <= 0.9) & (z >= mt_cz)
    tissue &= ~vest  # the vestibule stays open
    # --- pathology
    pathology = np.zeros(g.shape, dtype=bool)
    for c, r in zip(geo.polyp_centres, geo.polyp_radii):
        pathology |= _ellipsoid(g, c, (r, r, r))
    if p.thickening > 0:
        floor_s = geo.sinus_centre[2] - p.sinus_az
        pathology |= sinus & (z <= floor_s + p.thickening + 0.15 * np.abs(x - geo.sinus_centre[0]) * 0)
    if p.blocked:
        plug = canal & ~nasal & ~sinus
        plug = ndimage.binary_dilation(plug, iterations=max(1, int(round(1.0 / g.spacing_mm)))) & canal
        pathology |= plug
    pathology &= envelope
    air = envelope & ~tissue & ~pathology
    labels[envelope & tissue] = SOFT
    labels[envelope & tissue & core] = BONE
    labels[pathology] = POLYP
    labels[air] = CAVITY
    labels[outside] = OUTSIDE
    # keep only the air spaces reachable from the nostril (and the sinus, when blocked);
    # isolated pockets become soft tissue, so truth and image agree
    cav = labels == CAVITY
    comp, _ = ndimage.label(cav)
    keep_ids = set()
    for pt in (geo.nostril, geo.target):
        ijk = _index_of(g, pt)
        if ijk is not None and comp[ijk] > 0:
            keep_ids.add(int(comp[ijk]))
    keep = np.isin(comp, sorted(keep_ids)) if keep_ids else np.zeros_like(cav)
    labels[cav & ~keep] = SOFT
    return Rasterised(labels, envelope, outside)


def _index_of(g: Grid, pt: np.ndarray) -> tuple[int, int, int] | None:
    i = int(round((pt[0] - g.x[0, 0, 0]) / g.spacing_mm))
    j = int(round((pt[1] - g.y[0, 0, 0]) / g.spacing_mm))
    k = int(round((pt[2] - g.z[0, 0, 0]) / g.spacing_mm))
    K, J, I = g.shape
    if 0 <= i < I and 0 <= j < J and 0 <= k < K:
        return (k, j, i)
    return None


# ----------------------------------------------------------------------------- the phantom


@dataclass
class Anatomy:
    """One synthetic anatomy on its CT grid.

    Attributes
    ----------
    labels : (K, J, I) uint8
        Truth labels (see module docstring).
    ijk_to_lps : (4, 4)
        Voxel index (i, j, k, 1) to CT-LPS mm.
    landmarks_lps : dict
        ``nostril``, ``ostium``, ``target``: (3,) CT-LPS mm.
    params : AnatomyParams
    check : RouteCheck
    attempts : int
        Draws needed until the route check passed.
    bone_field : (K, J, I) float32
        0..1 density of bone voxels (for the HU synthesis).
    """

    labels: np.ndarray
    ijk_to_lps: np.ndarray
    landmarks_lps: dict[str, np.ndarray]
    params: AnatomyParams
    check: RouteCheck | None
    attempts: int
    spacing_mm: float
    anatomy_to_lps: np.ndarray  # (3,) offset: lps = anatomy + offset

    def volumes_ml(self) -> dict[str, float]:
        vox_ml = self.spacing_mm ** 3 / 1000.0
        counts = np.bincount(self.labels.ravel(), minlength=5)
        return {LABEL_NAMES[k]: float(counts[k] * vox_ml) for k in LABEL_NAMES}


def default_size(spacing_mm: float) -> tuple[int, int, int]:
    """(NI, NJ, NK) voxels covering the anatomy box at ``spacing_mm``."""
    return tuple(int(math.ceil((hi - lo) / spacing_mm)) for lo, hi in ANATOMY_BOX_MM)  # type: ignore


def build_anatomy(seed: int, *, spacing_mm: float = 0.6, size: tuple[int, int, int] | None = None,
                  ostium_diameter_mm: tuple[float, float] = (6.0, 7.0), n_polyps: int = 1,
                  thickening_mm: tuple[float, float] = (0.0, 2.5), block_ostium: bool = False,
                  required_clearance_mm: float = 2.5, clearance_margin_mm: float = 0.15,
                  max_attempts: int = 25) -> Anatomy:
    """Build a checked anatomy for ``seed`` on a CT grid.

    Parameters
    ----------
    seed
        Everything random is drawn from ``numpy.random.default_rng(seed)``.
    spacing_mm
        Isotropic voxel size.
    size
        (NI, NJ, NK) voxels; default covers :data:`ANATOMY_BOX_MM`. A larger grid widens the
        field of view around the same anatomy (more head tissue, more air in front).
    ostium_diameter_mm
        Range the ostium diameter is drawn from (equal ends fix it).
    block_ostium
        Close the ostium with soft tissue (an anatomy without a route; the route check is
        skipped, only the nostril and target clearances are reported).
    required_clearance_mm, clearance_margin_mm
        The route must keep ``required + margin`` mm of clearance in the true field, so a
        segmentation within a voxel still meets ``required``.

    Raises
    ------
    CtendoError
        If the grid is smaller than the anatomy or no valid anatomy is found.
    """
    rng = np.random.default_rng(seed)
    need = default_size(spacing_mm)
    if size is None:
        size = need
    size = tuple(int(v) for v in size)  # type: ignore
    if any(s < n for s, n in zip(size, need)):
        fov = [round((hi - lo), 1) for lo, hi in ANATOMY_BOX_MM]
        raise CtendoError(f"grid {size[0]}x{size[1]}x{size[2]} at {spacing_mm} mm is smaller than "
                          f"the anatomy ({fov[0]} x {fov[1]} x {fov[2]} mm needs at least "
                          f"{need[0]}x{need[1]}x{need[2]} voxels)")
    # box grid (anatomy coordinates); the full grid places the box: centred in x and z,
    # toward the anterior edge in y so that the air in front of the face grows with the FOV
    box_n = need
    full = np.array(size)
    off_vox = np.array([(full[0] - box_n[0]) // 2, min(full[1] - box_n[1], (full[1] - box_n[1]) // 6),
                        (full[2] - box_n[2]) // 2])
    box_lo = np.array([lo for lo, _ in ANATOMY_BOX_MM])
    h = float(spacing_mm)
    # LPS: the full grid is centred on (0, 0, 0); anatomy -> LPS is a translation
    origin_lps = -(full - 1) * h / 2.0
    anatomy_to_lps = origin_lps + off_vox * h - box_lo
    ijk_to_lps = np.eye(4)
    ijk_to_lps[:3, :3] = np.eye(3) * h
    ijk_to_lps[:3, 3] = origin_lps
    gx = box_lo[0] + h * np.arange(box_n[0])
    gy = box_lo[1] + h * np.arange(box_n[1])
    gz = box_lo[2] + h * np.arange(box_n[2])
    g = Grid(gx[None, None, :], gy[None, :, None], gz[:, None, None], h)

    last_reasons: list[str] = []
    for attempt in range(1, max_attempts + 1):
        p = draw_params(rng, ostium_diameter_mm=ostium_diameter_mm, n_polyps=n_polyps,
                        thickening_mm=thickening_mm, block_ostium=block_ostium)
        if not (10.0 <= p.sinus_volume_ml <= 20.0):
            last_reasons = [f"sinus volume {p.sinus_volume_ml:.1f} mL outside 10-20 mL"]
            if _DEBUG:
                print(attempt, last_reasons)
            continue
        geo = derive_geometry(p)
        r = rasterise(p, geo, g, rng)
        box_ijk_to_lps = np.eye(4)
        box_ijk_to_lps[:3, :3] = np.eye(3) * h
        box_ijk_to_lps[:3, 3] = box_lo + anatomy_to_lps
        lm = {"nostril": geo.nostril + anatomy_to_lps, "ostium": geo.ostium + anatomy_to_lps,
              "target": geo.target + anatomy_to_lps}
        chk = check_route(r.labels, box_ijk_to_lps, h, lm,
                          required_clearance_mm=required_clearance_mm + clearance_margin_mm)
        if block_ostium:
            # no route by design: keep the nostril and target conditions only
            bad = [s for s in chk.reasons if s.startswith(("nostril", "target", "the line"))]
            chk = RouteCheck(not bad, bad, chk.nostril_clearance_mm, chk.ostium_clearance_mm,
                             chk.target_clearance_mm, chk.bottleneck_clearance_mm,
                             chk.required_clearance_mm)
        if not chk.ok:
            last_reasons = chk.reasons
            if _DEBUG:
                print(attempt, chk.reasons)
            continue
        labels = _place(r.labels, p, g, full, off_vox, box_lo, h)
        return Anatomy(labels, ijk_to_lps, lm, p, chk, attempt, h, anatomy_to_lps)
    raise CtendoError(f"no valid anatomy for seed {seed} in {max_attempts} draws "
                      f"(last: {'; '.join(last_reasons)})")


def _place(box_labels: np.ndarray, p: AnatomyParams, g: Grid, full: np.ndarray,
           off_vox: np.ndarray, box_lo: np.ndarray, h: float) -> np.ndarray:
    """Embed the anatomy box in the full grid: soft tissue behind the skin, air in front."""
    NI, NJ, NK = (int(v) for v in full)
    if (NI, NJ, NK) == tuple(box_labels.shape[::-1]):
        return box_labels
    xs = box_lo[0] + h * (np.arange(NI) - off_vox[0])
    ys = box_lo[1] + h * (np.arange(NJ) - off_vox[1])
    zs = box_lo[2] + h * (np.arange(NK) - off_vox[2])
    sk = skin_y(p, xs[None, :], zs[:, None])          # (K, I)
    labels = np.empty((NK, NJ, NI), dtype=np.uint8)
    for k in range(NK):  # row-wise keeps the temporary small for big grids
        labels[k] = np.where(ys[:, None] < sk[k][None, :], OUTSIDE, SOFT)
    kb, jb, ib = box_labels.shape
    labels[off_vox[2]:off_vox[2] + kb, off_vox[1]:off_vox[1] + jb,
           off_vox[0]:off_vox[0] + ib] = box_labels
    return labels
