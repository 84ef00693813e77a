"""The air cavity an endoscope can use, from a CT volume in HU.

Steps (all on boolean masks; heavy work only inside the body's internal-air bounding box):

1. **Air**: ``HU < threshold_hu`` (default -400), excluding padding outside the scanner's
   field of view (``HU <= fov_padding_hu``).
2. **Outside the body**, coarse: on blocks of ~``coarse_voxel_mm`` (a block is air only if
   all its voxels are, so thin walls never vanish), the tissue is
   closed morphologically with a ball of ``body_closing_mm`` (dilation and erosion by
   Euclidean distance), which plugs the nostrils and other openings narrower than twice
   that radius; air not covered by the closed body and connected to the volume border (or
   to padding) is outside. Internal air gives the crop box.
3. **Outside the body**, fine: in a box around the openings (where internal air comes
   within two coarse blocks of the outside), the same closing at full resolution decides
   where a nostril's plug ends; open air connected to the coarse outside is removed.
4. **Cavity**: the connected component (6-connectivity, so a passage must be at least one
   face wide) that holds the nostril seed (snapped to the nearest air voxel within
   ``seed_search_mm``), or the largest internal component without a seed. Islands are
   dropped; enclosed tissue specks smaller than ``min_hole_mm3`` are filled. No opening
   or erosion is applied, so narrow passages such as the ostium stay open.
5. **Grid**: the result is cropped to the cavity's bounding box plus ``margin_mm``; the
   signed distance field is computed there (:func:`~ctendo_cli.segmentation.distance.signed_distance_mm`).
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from scipy import ndimage

from ctendo_cli import frames
from ctendo_cli.config import StrictModel, load_section
from ctendo_cli.errors import CtendoError
from ctendo_cli.segmentation.distance import signed_distance_mm


class SegmentConfig(StrictModel):
    """``configs/segment.toml``."""

    threshold_hu: float = -400.0
    fov_padding_hu: float = -1500.0
    body_closing_mm: float = 7.0
    skin_closing_mm: float = 15.0
    skin_extension_mm: float = 2.0
    coarse_voxel_mm: float = 3.0
    margin_mm: float = 8.0
    min_hole_mm3: float = 2.0
    seed_search_mm: float = 3.0
    min_opening_mm2: float = 4.0
    ostium_split_radius_mm: float = 4.0
    wall_max_points: int = 300_000
    mesh_max_voxels: int = 6_000_000


def load_segment_config(overrides: dict | None = None) -> SegmentConfig:
    """``configs/segment.toml``, the user's ``[segment]`` table, then flag ``overrides``."""
    return load_section("segment", SegmentConfig, overrides)


@dataclass
class Cavity:
    """A segmented cavity on its cropped grid.

    Attributes
    ----------
    mask : (K, J, I) uint8
        1 = usable air cavity.
    sdf_mm : (K, J, I) float32
        Signed distance to the cavity wall, mm (+ inside).
    ijk_to_lps : (4, 4)
        The crop's voxel index to CT-LPS mm.
    crop_offset_kji : (3,) int
        Index of the crop's first voxel in the source volume (k, j, i).
    source_shape_kji : (3,) int
    volumes_ml : dict
    timing_s : dict
    info : dict
    """

    mask: np.ndarray
    sdf_mm: np.ndarray
    ijk_to_lps: np.ndarray
    crop_offset_kji: np.ndarray
    source_shape_kji: np.ndarray
    volumes_ml: dict[str, float] = field(default_factory=dict)
    timing_s: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)

    def full_mask(self) -> np.ndarray:
        """The mask on the source volume's grid (bool, ``source_shape_kji``)."""
        out = np.zeros(tuple(int(v) for v in self.source_shape_kji), dtype=bool)
        k, j, i = (int(v) for v in self.crop_offset_kji)
        K, J, I = self.mask.shape
        out[k:k + K, j:j + J, i:i + I] = self.mask.astype(bool)
        return out


def _spacing_kji(ijk_to_lps: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.asarray(ijk_to_lps)[:3, :3], axis=0)[::-1].copy()


def _close(tissue: np.ndarray, radius_mm: float, sampling) -> np.ndarray:
    """Morphological closing of ``tissue`` with a ball (Euclidean distance, mm).

    Only the tissue's bounding box grown by the radius plus one voxel is transformed: the
    dilation is empty beyond it, and that empty ring gives every dilated voxel inside the
    box the same nearest empty voxel as the whole grid would (the same result, exactly).
    """
    sp = np.broadcast_to(np.asarray(sampling, dtype=float), (3,))
    bb = _bbox(tissue)
    if bb is None:
        return np.zeros_like(tissue)
    g = np.ceil(radius_mm / sp).astype(int) + 1
    lo = np.maximum(bb[0] - g, 0)
    hi = np.minimum(bb[1] + g, tissue.shape)
    box = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi))
    dil = ndimage.distance_transform_edt(~tissue[box], sampling=sp) <= radius_mm
    out = np.zeros_like(tissue)
    out[box] = ndimage.distance_transform_edt(dil, sampling=sp) > radius_mm
    return out


def _border_touching(mask: np.ndarray, also: np.ndarray | None = None) -> np.ndarray:
    """Components of ``mask`` that touch the array border (or any voxel of ``also``)."""
    lab, n = ndimage.label(mask)
    if n == 0:
        return np.zeros_like(mask)
    ids = set()
    for ax in range(3):
        for idx in (0, -1):
            sl = [slice(None)] * 3
            sl[ax] = idx
            ids.update(np.unique(lab[tuple(sl)]).tolist())
    if also is not None and also.any():
        ids.update(np.unique(lab[also]).tolist())
    ids.discard(0)
    return _labels_in(lab, n, sorted(ids)) if ids else np.zeros_like(mask)


def _labels_in(lab: np.ndarray, n: int, ids) -> np.ndarray:
    """``np.isin(lab, ids)`` for labels ``0..n`` by a lookup table (one gather, no sort)."""
    keep = np.zeros(n + 1, dtype=bool)
    keep[np.asarray(ids, dtype=np.intp)] = True
    keep[0] = False
    return keep[lab]


def _bbox(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    idx = [np.nonzero(np.any(mask, axis=tuple(a for a in range(3) if a != ax)))[0]
           for ax in range(3)]
    if any(len(v) == 0 for v in idx):
        return None
    return np.array([v[0] for v in idx]), np.array([v[-1] + 1 for v in idx])


def segment_cavity(hu: np.ndarray, ijk_to_lps: np.ndarray, *, nostril_lps: np.ndarray | None = None,
                   landmarks_lps: dict[str, np.ndarray] | None = None,
                   config: SegmentConfig | None = None,
                   step: Callable[[str], None] | None = None,
                   beside_sdf: Callable[[np.ndarray, np.ndarray], None] | None = None) -> Cavity:
    """Segment the usable air cavity of a CT volume.

    Parameters
    ----------
    hu : (K, J, I) float
        Hounsfield units.
    ijk_to_lps : (4, 4)
        Voxel index (i, j, k, 1) to CT-LPS mm.
    nostril_lps : (3,), optional
        Seed of the cavity (CT-LPS mm); default the largest internal air component.
    landmarks_lps : dict, optional
        ``ostium`` / ``target`` (CT-LPS mm): used to report connectivity and split the volume
        into nasal passage / ostium / sinus.
    config : SegmentConfig
    step : callable, optional
        Called with the name of each step (progress display).
    beside_sdf : callable, optional
        Called with the final ``mask`` (K, J, I) uint8 and its ``ijk_to_lps`` while the
        signed distance field is computed on another thread (work that needs only the
        mask, e.g. surfaces). ``timing_s["sdf_s"]`` is the wall time of that last step.

    Raises
    ------
    CtendoError
        No air inside the body, or a seed that is not in the air.
    """
    cfg = config or SegmentConfig()
    tick = step or (lambda name: None)
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    hu = np.asarray(hu)
    if hu.ndim != 3 or min(hu.shape) < 3:
        raise CtendoError(f"expected a 3-D volume of at least 3 voxels per axis, got {hu.shape}")
    sp = _spacing_kji(ijk_to_lps)
    vox_ml = float(np.prod(sp)) / 1000.0
    shape = np.array(hu.shape)

    # --- 1-2: coarse outside-the-body mask and the internal air's box
    tick("finding the body")
    f = np.maximum(1, np.rint(cfg.coarse_voxel_mm / sp)).astype(int)
    # a coarse voxel is air only if all of its voxels are (thin walls never vanish): its
    # largest HU is below the threshold and its smallest above the padding. Block max/min
    # of the HU are one read of the volume each and no full-size boolean temporaries; the
    # full-resolution thresholds are only taken inside the crop below.
    hu_min = float(np.min(hu))
    has_pad = not hu_min > cfg.fov_padding_hu  # NaN HU: take the careful path
    air_c = _block_reduce(hu, f, np.maximum) < cfg.threshold_hu
    if has_pad:
        # fmin: a NaN voxel does not hide padding beside it (np.maximum above keeps NaN,
        # so a block holding one is never air, as voxel-wise thresholds would say)
        min_c = _block_reduce(hu, f, np.fmin)
        air_c &= min_c > cfg.fov_padding_hu
        pad_c = min_c <= cfg.fov_padding_hu
    else:
        pad_c = np.zeros_like(air_c)
    sp_c = sp * f
    closed_c = _close(~air_c & ~pad_c, cfg.body_closing_mm, sp_c)
    outside_c = _border_touching(~closed_c, also=pad_c)
    internal_c = air_c & ~outside_c
    bb = _bbox(internal_c)
    if bb is None:
        raise CtendoError("no air inside the body at threshold "
                          f"{cfg.threshold_hu:g} HU (is this a CT of the head?)")
    timing["body_s"] = time.perf_counter() - t0

    # --- 3: crop, full-resolution closing near the skin, the outside removed
    t1 = time.perf_counter()
    tick("segmenting the air")
    pad_vox = np.ceil((cfg.body_closing_mm + cfg.margin_mm) / sp).astype(int) + 2 * f
    lo = np.maximum(bb[0] * f - pad_vox, 0)
    hi = np.minimum(bb[1] * f + pad_vox, shape)
    if nostril_lps is not None:
        seed_kji = np.rint(frames.apply(np.linalg.inv(ijk_to_lps),
                                        np.asarray(nostril_lps, float).reshape(1, 3))[0][::-1]
                           ).astype(int)
        if np.any(seed_kji < 0) or np.any(seed_kji >= shape):
            raise CtendoError("the nostril landmark lies outside the CT volume")
        lo = np.minimum(lo, np.maximum(seed_kji - pad_vox, 0))
        hi = np.maximum(hi, np.minimum(seed_kji + pad_vox + 1, shape))
    crop = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi))
    hu_crop = hu[crop]
    if has_pad:
        air = (hu_crop < cfg.threshold_hu) & (hu_crop > cfg.fov_padding_hu)
        pad = hu_crop <= cfg.fov_padding_hu
    else:  # every voxel is above the padding level
        air = hu_crop < cfg.threshold_hu
        pad = np.zeros_like(air)
    # coarse outside, on the crop's voxels (the coarse block each voxel belongs to)
    idx = [np.minimum(np.arange(int(a), int(b)) // f[ax], outside_c.shape[ax] - 1)
           for ax, (a, b) in enumerate(zip(lo, hi))]
    out_up = outside_c[np.ix_(*idx)]
    # open air: the coarse outside everywhere, and at full resolution (closing) in a box
    # around the openings, where internal air comes within two blocks of the outside
    open_air = out_up.copy()
    contact_c = ndimage.binary_dilation(internal_c, iterations=2) & outside_c
    cb = _bbox(contact_c)
    if cb is not None:
        m_c = np.ceil(cfg.body_closing_mm / sp).astype(int) + 2 * f
        blo = np.maximum(cb[0] * f - m_c - lo, 0)
        bhi = np.minimum(cb[1] * f + m_c - lo, hi - lo)
        box = tuple(slice(int(a), int(b)) for a, b in zip(blo, bhi))
        closed = _close(~air[box] & ~pad[box], cfg.body_closing_mm, sp)
        open_air[box] = air[box] & ~closed
        info_box = [blo.tolist(), bhi.tolist()]
    else:
        info_box = None
    outside = _border_touching_seeded(open_air, out_up | pad)
    cand = air & ~outside
    timing["air_s"] = time.perf_counter() - t1

    # --- 4: the seeded component, islands out, specks filled
    t2 = time.perf_counter()
    tick("keeping the connected cavity")
    lab, n = ndimage.label(cand)
    if n == 0:
        raise CtendoError("no air inside the body after removing the air outside it")
    info: dict[str, Any] = {"crop_lo_kji": lo.tolist(), "crop_hi_kji": hi.tolist(),
                            "coarse_factor_kji": f.tolist(), "opening_box_kji": info_box}
    if nostril_lps is not None:
        s_local = seed_kji - lo
        comp = int(lab[tuple(s_local)])
        if comp == 0:
            comp, moved = _snap_seed(lab, s_local, cfg.seed_search_mm, sp)
            if comp == 0:
                hv = float(hu[tuple(seed_kji)])
                raise CtendoError(f"the nostril landmark is not in the air cavity (HU {hv:.0f} "
                                  f"there, no air within {cfg.seed_search_mm} mm): check the "
                                  "landmark or --threshold-hu")
            info["seed_moved_mm"] = moved
        info["seed"] = "nostril landmark"
    else:
        counts = np.bincount(lab.ravel())
        counts[0] = 0
        comp = int(np.argmax(counts))
        info["seed"] = "largest internal air component"
    cavity = lab == comp
    cavity = _extend_to_skin(cavity, air, pad, outside, sp, cfg, info)
    info["openings"] = _openings(cavity, outside & ~cavity, lo, ijk_to_lps, sp, cfg.min_opening_mm2)
    info["islands_dropped"] = int(n - 1)
    islands_ml = float((cand & ~cavity).sum()) * vox_ml
    # enclosed tissue specks
    hole_lab, nh = ndimage.label(~cavity)
    if nh > 1:
        sizes = np.bincount(hole_lab.ravel())
        border = set(np.unique(np.concatenate([
            hole_lab[0].ravel(), hole_lab[-1].ravel(), hole_lab[:, 0].ravel(),
            hole_lab[:, -1].ravel(), hole_lab[:, :, 0].ravel(), hole_lab[:, :, -1].ravel()])).tolist())
        small = [i for i in range(1, nh + 1)
                 if i not in border and sizes[i] * vox_ml * 1000.0 < cfg.min_hole_mm3]
        if small:
            cavity |= _labels_in(hole_lab, nh, small)
        info["specks_filled"] = len(small)
    timing["components_s"] = time.perf_counter() - t2

    # --- 5: final grid and signed distance
    t3 = time.perf_counter()
    tick("signed distance field")
    bb2 = _bbox(cavity)
    assert bb2 is not None
    m_vox = np.ceil(cfg.margin_mm / sp).astype(int) + 1
    lo2 = np.maximum(bb2[0] - m_vox, 0)
    hi2 = np.minimum(bb2[1] + m_vox, cavity.shape)
    sub2 = tuple(slice(int(a), int(b)) for a, b in zip(lo2, hi2))
    mask = cavity[sub2]
    offset = lo + lo2
    M = np.asarray(ijk_to_lps, dtype=float).copy()
    M[:3, 3] = frames.apply(ijk_to_lps, offset[::-1].astype(float)[None])[0]
    volumes = {"cavity": float(mask.sum()) * vox_ml, "islands_dropped": islands_ml,
               "outside_air_in_crop": float(outside.sum()) * vox_ml}
    result = Cavity(mask.astype(np.uint8), np.empty((0, 0, 0), np.float32), M,
                    offset.astype(np.int64), shape.astype(np.int64), volumes, timing, info)
    # the field is the longest step and scipy's transform releases the GIL: what needs
    # only the mask (regions, the caller's surfaces) runs beside it
    with ThreadPoolExecutor(max_workers=1) as ex:
        sdf = ex.submit(signed_distance_mm, mask, sp)
        if landmarks_lps:
            _regions(result, landmarks_lps, cfg)
        if beside_sdf is not None:
            beside_sdf(result.mask, M)
        result.sdf_mm = sdf.result()
    timing["sdf_s"] = time.perf_counter() - t3
    timing["segment_total_s"] = time.perf_counter() - t0
    return result


def _extend_to_skin(cavity: np.ndarray, air: np.ndarray, pad: np.ndarray, outside: np.ndarray,
                    sp: np.ndarray, cfg: SegmentConfig, info: dict) -> np.ndarray:
    """Move the cut at an opening (nostril) from the small closing's plug out to the skin.

    The ``body_closing_mm`` plug sits a few mm inside an opening (erosion rounds it in);
    a closing with the larger ``skin_closing_mm`` ball spans the opening nearly flat at the
    skin. Air that the large closing covers, that is open air for the small one, and that
    lies within ``skin_extension_mm`` of the cavity is given back to the cavity. Only a
    box around where the cavity meets the outside is processed.
    """
    if cfg.skin_closing_mm <= 0 or cfg.skin_extension_mm <= 0:
        return cavity
    contact = ndimage.binary_dilation(cavity) & outside
    bb = _bbox(contact)
    if bb is None:
        return cavity
    m = np.ceil((cfg.skin_closing_mm + cfg.skin_extension_mm) / sp).astype(int) + 2
    lo = np.maximum(bb[0] - m, 0)
    hi = np.minimum(bb[1] + m, cavity.shape)
    box = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi))
    with ThreadPoolExecutor(max_workers=1) as ex:  # independent transforms, GIL released
        near = ex.submit(lambda: ndimage.distance_transform_edt(~cavity[box], sampling=sp)
                         <= cfg.skin_extension_mm)
        closed_big = _close(~air[box] & ~pad[box], cfg.skin_closing_mm, sp)
        near = near.result()
    ext = closed_big & outside[box] & near
    grown = cavity.copy()
    grown[box] |= ext
    # keep only what is connected to the cavity
    lab, n = ndimage.label(grown[box])
    ids = np.unique(lab[cavity[box]])
    grown[box] = _labels_in(lab, n, ids[ids > 0])
    info["skin_extension_ml"] = float((grown & ~cavity).sum()) * float(np.prod(sp)) / 1000.0
    return grown


def _openings(cavity: np.ndarray, outside: np.ndarray, lo: np.ndarray, ijk_to_lps: np.ndarray,
              sp: np.ndarray, min_area_mm2: float) -> list[dict[str, Any]]:
    """Where the cavity opens to the air outside the body (the nostrils, at the skin).

    An opening is a connected (26) set of cavity voxels with a face on the outside air. Its
    faces' oriented areas sum to a vector whose length is the opening's cross-section
    (projected along its direction, so a staircase of voxel faces is not counted three
    times over) and whose direction points out of the body. Returns, largest first and
    those of at least ``min_area_mm2``: ``centre_lps`` (mean of the voxels' centres, CT-LPS
    mm), ``outward_lps`` (unit vector), ``area_mm2`` and ``n_voxels``. ``lo`` (k, j, i) is
    the crop's first voxel.
    """
    cav = cavity.astype(bool)
    area_kji = np.zeros((3,) + cav.shape, np.float32)  # oriented face areas, mm^2
    contact = np.zeros(cav.shape, bool)
    face_mm2 = (sp[1] * sp[2], sp[0] * sp[2], sp[0] * sp[1])
    for ax in range(3):
        for sign in (-1, 1):
            nb = np.zeros_like(outside)
            src = [slice(None)] * 3
            dst = [slice(None)] * 3
            if sign > 0:  # the neighbour at +1 along ax
                dst[ax], src[ax] = slice(0, -1), slice(1, None)
            else:
                dst[ax], src[ax] = slice(1, None), slice(0, -1)
            nb[tuple(dst)] = outside[tuple(src)]
            face = cav & nb
            area_kji[ax][face] += sign * face_mm2[ax]
            contact |= face
    lab, n = ndimage.label(contact, structure=np.ones((3, 3, 3), bool))
    if n == 0:
        return []
    ids = np.arange(1, n + 1)
    counts = ndimage.sum(contact, lab, ids)
    centres_kji = np.array(ndimage.center_of_mass(contact, lab, ids), float).reshape(-1, 3)
    vec_kji = np.stack([ndimage.sum(area_kji[ax], lab, ids) for ax in range(3)], axis=1)
    areas = np.linalg.norm(vec_kji, axis=1)
    M = np.asarray(ijk_to_lps, float)
    out = []
    for k in np.argsort(areas)[::-1]:
        if areas[k] < min_area_mm2:
            break
        centre = frames.apply(M, (centres_kji[k] + lo)[::-1][None])[0]
        # face normals counted along the grid's axes (k, j, i), turned into LPS by the
        # grid's unit axis vectors (the columns of the linear part act on i, j, k)
        axes = M[:3, :3] / np.linalg.norm(M[:3, :3], axis=0)
        outward = axes @ vec_kji[k][::-1]
        out.append({"centre_lps": centre.tolist(),
                    "outward_lps": (outward / np.linalg.norm(outward)).tolist(),
                    "area_mm2": float(areas[k]), "n_voxels": int(counts[k])})
    return out


def _block_reduce(a: np.ndarray, f: np.ndarray, op) -> np.ndarray:
    """The ufunc ``op`` (np.logical_and, np.maximum, ...) over blocks of ``f`` voxels.

    One axis at a time: the block's first members are copied, the others folded in place
    from strided views (no padding copies); a partial block at the far end is reduced over
    the voxels it has. Returns a new array (``a`` when ``f`` is all ones: a copy).
    """
    out = a
    for ax in range(3):
        n = int(f[ax])
        if n == 1:
            continue
        sl = [slice(None)] * 3
        sl[ax] = slice(0, None, n)
        acc = out[tuple(sl)].copy()
        for r in range(1, n):
            sl[ax] = slice(r, None, n)
            v = out[tuple(sl)]
            if v.shape[ax] == 0:
                break
            head = [slice(None)] * 3
            head[ax] = slice(0, v.shape[ax])  # the last block may lack this member
            dst = acc[tuple(head)]
            op(dst, v, out=dst)
        out = acc
    return out if out is not a else a.copy()


def _block_all(mask: np.ndarray, f: np.ndarray) -> np.ndarray:
    return _block_reduce(mask, f, np.logical_and)


def _block_any(mask: np.ndarray, f: np.ndarray) -> np.ndarray:
    return _block_reduce(mask, f, np.logical_or)


def _border_touching_seeded(mask: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """Components of ``mask`` holding any voxel of ``seeds``."""
    lab, n = ndimage.label(mask)
    if n == 0:
        return np.zeros_like(mask)
    ids = np.unique(lab[seeds & mask])
    ids = ids[ids > 0]
    return _labels_in(lab, n, ids) if len(ids) else np.zeros_like(mask)


def _snap_seed(lab: np.ndarray, s: np.ndarray, radius_mm: float, sp: np.ndarray):
    r = np.ceil(radius_mm / sp).astype(int)
    lo = np.maximum(s - r, 0)
    hi = np.minimum(s + r + 1, lab.shape)
    win = lab[tuple(slice(int(a), int(b)) for a, b in zip(lo, hi))]
    pts = np.argwhere(win > 0)
    if len(pts) == 0:
        return 0, None
    d = np.linalg.norm((pts + lo - s) * sp, axis=1)
    best = int(np.argmin(d))
    if d[best] > radius_mm:
        return 0, None
    return int(win[tuple(pts[best])]), float(d[best])


def _voxel_of(c: Cavity, p_lps: np.ndarray) -> tuple[int, int, int] | None:
    kji = np.rint(frames.apply(np.linalg.inv(c.ijk_to_lps),
                               np.asarray(p_lps, float).reshape(1, 3))[0][::-1])
    kji = kji.astype(int)
    if np.any(kji < 0) or np.any(kji >= c.mask.shape):
        return None
    return tuple(int(v) for v in kji)  # type: ignore[return-value]


def _regions(c: Cavity, landmarks_lps: dict[str, np.ndarray], cfg: SegmentConfig) -> None:
    """Connectivity of the landmarks and nasal / ostium / sinus volumes (with an ostium)."""
    sp = _spacing_kji(c.ijk_to_lps)
    vox_ml = float(np.prod(sp)) / 1000.0
    mask = c.mask.astype(bool)
    conn: dict[str, bool] = {}
    for name in ("nostril", "ostium", "target"):
        if name in landmarks_lps:
            v = _voxel_of(c, landmarks_lps[name])
            conn[name] = bool(v is not None and mask[v])
    c.info["landmarks_in_cavity"] = conn
    if "ostium" not in landmarks_lps:
        return
    # cut a ball around the ostium: the rest falls into the nasal side and the sinus side
    o = np.asarray(landmarks_lps["ostium"], float)
    kk, jj, ii = np.indices(mask.shape, sparse=True)
    pts_ijk_o = frames.apply(np.linalg.inv(c.ijk_to_lps), o.reshape(1, 3))[0]
    d2 = (((ii - pts_ijk_o[0]) * sp[2]) ** 2 + ((jj - pts_ijk_o[1]) * sp[1]) ** 2
          + ((kk - pts_ijk_o[2]) * sp[0]) ** 2)
    ball = d2 <= cfg.ostium_split_radius_mm ** 2
    rest = mask & ~ball
    lab, n = ndimage.label(rest)
    if n < 2:
        c.volumes_ml["ostium_region"] = float((mask & ball).sum()) * vox_ml
        c.info["regions"] = "the ostium ball does not separate the cavity"
        return
    counts = np.bincount(lab.ravel())
    counts[0] = 0
    nasal_id = None
    if "nostril" in landmarks_lps:
        v = _voxel_of(c, landmarks_lps["nostril"])
        if v is not None and lab[v] > 0:
            nasal_id = int(lab[v])
    sinus_id = None
    if "target" in landmarks_lps:
        v = _voxel_of(c, landmarks_lps["target"])
        if v is not None and lab[v] > 0:
            sinus_id = int(lab[v])
    order = list(np.argsort(counts)[::-1])
    if nasal_id is None:
        nasal_id = int(next(i for i in order if i != sinus_id))
    if sinus_id is None or sinus_id == nasal_id:
        sinus_id = int(next(i for i in order if i != nasal_id))
    c.volumes_ml["nasal_passage"] = float(counts[nasal_id]) * vox_ml
    c.volumes_ml["sinus"] = float(counts[sinus_id]) * vox_ml
    c.volumes_ml["ostium_region"] = float((mask & ball).sum()) * vox_ml
    other = float(rest.sum() - counts[nasal_id] - counts[sinus_id]) * vox_ml
    if other > 0:
        c.volumes_ml["other"] = other
