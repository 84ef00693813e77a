"""The shape prior that picks the scope's component: long, line-like, entering from the image
border (or from clipped white air), with a rigid shaft; each candidate carries its main branch
and alternative paths (:func:`_candidates`, full-resolution px).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ctendo_cli.vision.config import DetectConfig
from ctendo_cli.vision.numeric import _norm2, _segment_lengths
from ctendo_cli.vision.skeleton import _skeleton_branch
from ctendo_cli.vision.verify import _straight_start


@dataclass
class _Candidate:
    label: int
    touches_border: bool
    length_px: float  # skeleton length, full-res px
    score: float
    branch: np.ndarray  # (M, 2) (u, v) full-res px, entry -> tip
    alternates: list = field(default_factory=list)  # paths to other skeleton ends


def _border_distance(shape: tuple[int, int], box: tuple[int, int, int, int] | None = None
                     ) -> np.ndarray:
    """Distance (h, w) px of each pixel of the mask grid to the image border (0 on it).

    With ``box`` = (x0, y0, width, height) only that box (height, width) (what a component's
    crop reads, without building the whole grid).
    """
    h, w = shape
    x0, y0, bw, bh = box if box is not None else (0, 0, w, h)
    rows, cols = np.arange(y0, y0 + bh), np.arange(x0, x0 + bw)
    dv = np.minimum(rows, h - 1 - rows).astype(float)
    du = np.minimum(cols, w - 1 - cols).astype(float)
    return np.minimum(dv[:, None], du[None, :])


def _saturation_distance(small: np.ndarray, box: tuple[int, int, int, int] | None = None,
                         margin: int = 8) -> np.ndarray:
    """Distance (h, w) px of the mask grid to the image border or to saturated white.

    ``small``: the normalised frame, blurred, at the mask's resolution. Air outside the head is
    often clipped to white, which hides the shaft there, so the visible scope then starts at
    the edge of that region instead of at the border. (Only for pieces that do not reach the
    border: along a shaft visible in the air every pixel is near the white, which would make
    any of them the entry.)

    With ``box`` = (x0, y0, width, height) only that box (bh, bw), computed over the box grown
    by ``margin`` px: exact up to ``margin`` px, which is all the entry test and the entry
    ranking read (distances <= 2 px and within a few px of the least), at a fraction of the cost.
    Without saturated white in that region it is the exact distance to the border
    (:func:`_border_distance`) instead of the chamfer estimate, with no image work.
    """
    import cv2

    H, W = small.shape
    x0, y0, bw, bh = box if box is not None else (0, 0, W, H)
    X0, Y0 = max(x0 - margin, 0), max(y0 - margin, 0)
    X1, Y1 = min(x0 + bw + margin, W), min(y0 + bh + margin, H)
    # The image border, where it lies inside the region.
    rows = [i for i in (0, Y1 - Y0 - 1) if (Y0 + i) in (0, H - 1)]
    cols = [j for j in (0, X1 - X0 - 1) if (X0 + j) in (0, W - 1)]
    sat = small[Y0:Y1, X0:X1] >= SATURATED
    if not sat.any():  # the usual case (and then only the border can be near)
        if not rows and not cols:
            return np.full((bh, bw), float(margin + max(bw, bh)))  # nothing within the margin
        return _border_distance((H, W), (x0, y0, bw, bh))
    free = np.ones((Y1 - Y0, X1 - X0), dtype=np.uint8)
    free[rows, :] = 0
    free[:, cols] = 0
    # Only sizeable white regions (open the small specks that noise leaves at the clip).
    sat = cv2.morphologyEx(sat.view(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    free[sat > 0] = 0
    if free.all():
        return np.full((bh, bw), float(margin + max(bw, bh)))  # nothing within the margin
    dist = cv2.distanceTransform(free, cv2.DIST_L2, 3).astype(float)
    return dist[y0 - Y0:y0 - Y0 + bh, x0 - X0:x0 - X0 + bw]


#: A piece entering from saturated white must reach this far (full-res px) from the white: the
#: scope's shaft can hide in white air and show from where the head begins, but a piece lying
#: in the white (a polyp, a wire in the air) cannot be that scope (what shows against the white
#: there would show the shaft too), and it stays within its own half-width of the white.
WHITE_REACH_PX = 24.0

#: Normalised grey level (after a sigma-1 blur) treated as clipped white: the scope is invisible
#: there, so the edge of such a region counts as the field's border for the entry.
SATURATED = 0.985


def _whole_frame(shape: tuple[int, ...]) -> bool:
    """Whether a frame of ``shape`` is a whole C-arm frame rather than a small region of
    interest around the tip (which may show only the bent end: no rigid shaft from the border,
    and less of the scope than ``min_whole_path_mm``)."""
    return min(shape) >= 256


def _candidates(mask: np.ndarray, scale: float, full_shape: tuple[int, int],
                config: DetectConfig, prior_uv: np.ndarray | None, max_n: int = 3,
                image: np.ndarray | None = None, blurred: np.ndarray | None = None
                ) -> list[_Candidate]:
    """Components of ``mask`` ranked by the shape prior, each with its main branch (full res).

    A component that does not reach the border is joined to a border-reaching one when it
    continues that one's free end (gap <= 30 px, directions within ~40 deg): an occluder or a
    low-contrast stretch (e.g. the skin line) can break the scope's mask in two.
    ``image``: the normalised full frame; ``blurred``: that frame at the mask's resolution
    blurred with sigma 1 (made here from ``image`` when not given).
    """
    import cv2

    m = mask.astype(np.uint8)
    # BBDT: the default's (Spaghetti's) labels at half the cost (see ClassicSegmenter.segment).
    n, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(m, 8, cv2.CV_32S, cv2.CCL_BBDT)
    h, w = m.shape
    small = blurred if blurred is not None and blurred.shape == (h, w) else None
    if small is None and image is not None:
        small = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA) if image.shape != (h, w) else image
        small = cv2.GaussianBlur(small, (0, 0), 1.0)
    pieces = []
    order = np.argsort(-stats[1:, cv2.CC_STAT_AREA]) + 1 if n > 1 else []
    for lab in order[:6]:
        x0, y0, bw, bh, area = stats[lab]
        if max(bw, bh) * scale < 0.3 * config.min_length_px:
            continue
        crop = labels[y0:y0 + bh, x0:x0 + bw] == lab
        # Only a box within 2 px of the border can hold a pixel that is.
        near = min(x0, y0, w - x0 - bw, h - y0 - bh) <= 2
        bdist = _border_distance((h, w), (x0, y0, bw, bh)) if near or small is None else None
        if small is not None and (bdist is None or bdist[crop].min() > 2):
            bdist = _saturation_distance(small, (int(x0), int(y0), int(bw), int(bh)))
            if bdist[crop].max() * scale < WHITE_REACH_PX:
                bdist = np.maximum(bdist, 3.0)  # lies in the white: no entry from it
        pieces.append((int(lab), (x0, y0), crop, bool(bdist[crop].min() <= 2), bdist))
    whole = _whole_frame(full_shape)
    out: list[_Candidate] = []
    border_branches = []
    unlinked = []
    alternates: dict[int, list] = {}
    for lab, (x0, y0), crop, touches, bdist in pieces:
        if not touches:
            continue
        dark = None if small is None else small[y0:y0 + crop.shape[0], x0:x0 + crop.shape[1]]
        paths = _skeleton_branch(crop, bdist, n_paths=1 + config.alternate_paths, dark=dark,
                                 n_entries=config.entry_candidates,
                                 min_length=config.min_length_px / scale if whole else 0.0)
        paths = paths if isinstance(paths, list) or paths is None else [paths]
        if paths is None:
            continue
        paths = [(pth + [x0, y0] + 0.5) * scale - 0.5 for pth in paths]
        if whole:
            # The rigid-shaft prior per path: a contour merged with the scope can own the
            # entry or the farthest end while another path is the scope.
            paths = [pth for pth in paths if _straight_start(pth, config, scale)
                     and _segment_lengths(pth).sum() >= config.min_length_px]
            if not paths:
                continue
        border_branches.append(paths[0])
        alternates[len(border_branches) - 1] = paths[1:]
    # Branches that passed the prior above (those not joined below need no second test).
    tested = list(border_branches) if whole else []
    for lab, (x0, y0), crop, touches, bdist in pieces:
        if touches:
            continue
        for k, bb in enumerate(border_branches):
            end = (bb[-1] + 0.5) / scale - 0.5  # analysis px
            back = bb[max(len(bb) - 8, 0)]
            d_end = bb[-1] - back
            # The distance to the piece's box bounds the distance to its pixels from below:
            # most pieces are far from the end (the margin covers rounding).
            gap_u = max(x0 - end[0], end[0] - (x0 + crop.shape[1] - 1), 0.0)
            gap_v = max(y0 - end[1], end[1] - (y0 + crop.shape[0] - 1), 0.0)
            if float(np.hypot(gap_u, gap_v)) * scale > 30.0 + 1e-6:
                continue
            yy = np.arange(y0, y0 + crop.shape[0])[:, None]
            xx = np.arange(x0, x0 + crop.shape[1])[None, :]
            cost = np.hypot(xx - end[0], yy - end[1])
            if cost[crop].min() * scale > 30.0:
                continue
            br = _skeleton_branch(crop, cost)
            if br is None or len(br) < 3:
                continue
            br = (br + [x0, y0] + 0.5) * scale - 0.5
            d_new = br[min(5, len(br) - 1)] - br[0]
            gap = br[0] - bb[-1]
            cosang = float(d_end @ d_new) / (_norm2(d_end) * _norm2(d_new) + 1e-9)
            gap_ok = _norm2(gap) < 6.0 or float(gap @ d_end) > 0.6 * _norm2(gap) * _norm2(d_end)
            if cosang > 0.75 and gap_ok:
                border_branches[k] = np.vstack([bb, br])
                unlinked.append(bb)  # still a candidate if the joined piece is not the scope
                break
    for ib, br in enumerate(border_branches + unlinked):
        length = float(_segment_lengths(br).sum())
        if length < config.min_length_px or (whole and not any(br is t for t in tested)
                                              and not _straight_start(br, config, scale)):
            continue
        score = length * (0.8 if any(br is u for u in unlinked) else 1.0)
        if prior_uv is not None and np.all(np.isfinite(prior_uv)):
            score /= 1.0 + float(np.linalg.norm(br[-1] - prior_uv)) / 20.0
        alt = alternates.get(ib, []) if ib < len(border_branches) else []
        out.append(_Candidate(0, True, length, score, br, alt))
    out.sort(key=lambda c: -c.score)
    return out[:max_n]
