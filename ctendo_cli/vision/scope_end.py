"""Where the scope ends along a skeleton path: the branch is cut where a fainter line continues
the scope, or extended along the tube where the mask stops short of the tip
(:func:`find_scope_end`, :func:`scope_end_cuts`), sampling :func:`smooth_frame`.
"""

from __future__ import annotations

import numpy as np

from ctendo_cli.vision.config import DetectConfig
from ctendo_cli.vision.numeric import (
    _bilinear, _median, _norm2, _resample_polyline, _row_norms, _running_median, _segment_lengths,
    _tangents)
from ctendo_cli.vision.preprocess import smooth_frame


def _side_samples(sm: np.ndarray, pts: np.ndarray, nrm: np.ndarray, off: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Centre values and mean of the two side values ``off`` px along the normals."""
    n = len(pts)
    u = np.concatenate([pts[:, 0], pts[:, 0] + off * nrm[:, 0], pts[:, 0] - off * nrm[:, 0]])
    v = np.concatenate([pts[:, 1], pts[:, 1] + off * nrm[:, 1], pts[:, 1] - off * nrm[:, 1]])
    vals = _bilinear(sm, u, v)  # one call for the three lines: the calls' overhead dominates
    return vals[:n], 0.5 * (vals[n:2 * n] + vals[2 * n:])


def _recentre(sm: np.ndarray, pts: np.ndarray, r_px: float, step: float = 1.0) -> np.ndarray:
    """Move each point of a path (M, 2), ``step`` px apart, across the path to the darkest
    sample within one radius (a coarse mask's skeleton can sit on the tube's edge), then
    smooth along it."""
    import cv2

    k = max(int(round(r_px / step)), 2)
    tang = _tangents(pts)
    tang = cv2.blur(tang[:, None, :].astype(np.float32), (1, 4 * k + 1))[:, 0, :].astype(float)
    tang /= np.maximum(_row_norms(tang), 1e-9)
    nrm = np.column_stack([-tang[:, 1], tang[:, 0]])
    offs = np.arange(-np.ceil(r_px + 1), np.ceil(r_px + 1) + 0.1, 1.0)
    uu = pts[:, 0:1] + offs[None, :] * nrm[:, 0:1]
    vv = pts[:, 1:2] + offs[None, :] * nrm[:, 1:2]
    vals = _bilinear(sm, uu, vv)
    shift = offs[np.argmin(vals, axis=1)]
    shift = cv2.blur(shift[:, None].astype(np.float32), (1, 2 * k + 1))[:, 0].astype(float)
    return pts + shift[:, None] * nrm


#: Farthest (px) the path steps sample :func:`smooth_frame` from a path point: the cross-section
#: half-width of :func:`path_sections` (2.2 radii + 3 px) for the 3 mm scope at 0.42 mm/px, and
#: one more pixel for the bilinear neighbours.
SAMPLE_REACH_PX = 12

#: The most :func:`find_scope_end` extends a branch beyond the mask's end, px: a mask can stop
#: where a sharp bend over a dark background loses contrast, several tube diameters short.
MAX_EXTEND_PX = 64.0


def find_scope_end(image: np.ndarray, branch: np.ndarray, config: DetectConfig, *,
                   max_extend_px: float = MAX_EXTEND_PX, smoothed: np.ndarray | None = None,
                   max_eval_px: float = np.inf,
                   extend_box: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """Cut or extend a branch (M, 2) so that it ends where the scope ends (full-res px).

    The scope is the darkest object along its own path: its centre stays at the shaft's level
    (which changes only slowly, e.g. from air into tissue) while its sides are brighter. The
    branch is cut at the first stretch (one tube diameter) where the centre rises above half
    way from the running shaft level to the local background (a fainter line continuing the
    scope: a bone wall, a second instrument), and extended by following the tube (2 px steps,
    re-centred on the cross-section's minimum) when the mask stops short of the tip.
    ``smoothed``: :func:`smooth_frame` of the image, if the caller has it (valid at least
    within :data:`SAMPLE_REACH_PX` of the branch and of ``extend_box``'s inside); the extension
    stays :data:`SAMPLE_REACH_PX` inside ``extend_box`` = (u0, v0, u1, v1) px, end-exclusive
    (default: the whole image).
    """
    return scope_end_cuts(image, branch, config, max_extend_px=max_extend_px, smoothed=smoothed,
                          max_eval_px=max_eval_px, extend_box=extend_box)[0]


def scope_end_cuts(image: np.ndarray, branch: np.ndarray, config: DetectConfig, *,
                   max_extend_px: float = MAX_EXTEND_PX, smoothed: np.ndarray | None = None,
                   max_eval_px: float = np.inf,
                   extend_box: tuple[int, int, int, int] | None = None, rim_exit: bool = False
                   ) -> tuple[np.ndarray, np.ndarray | None]:
    """:func:`find_scope_end`'s path (M', 2), and with ``rim_exit`` the same branch cut as if
    the scope ran along a rim where it was first cut (None where that changes nothing).

    A scope running along a dark rim is darker there (both attenuate), so where it leaves the
    rim it turns lighter, as a fainter line continuing the scope does, and the first path ends
    at the rim's exit. The second does not end where, within :data:`RIM_EXIT_WITHIN_PX`, the
    path regains :data:`RIM_EXIT_DARK` of its median darkness before the cut (the scope's own,
    away from the rim), keeping a tube all along (:func:`_returns_to_shaft`). A rim
    continuing the scope past its tip can do that too: the caller keeps the second path only
    where it passes :func:`verify_scope_path`.
    """
    import cv2

    if len(branch) < 8:
        return branch, None
    r_px = config.scope_radius_mm / config.pixel_mm
    sm = smoothed if smoothed is not None else smooth_frame(image)
    h, w = image.shape
    k = max(int(round(r_px)), 2)
    step = 2.0  # px between evaluated path points
    # Only the far part is examined: the shaft entering from the border is the scope's.
    cum = np.concatenate([[0.0], np.cumsum(_segment_lengths(branch))])
    head = branch[: int(np.searchsorted(cum, cum[-1] - max_eval_px))]
    branch = branch[len(head):]
    if len(head):
        branch = np.vstack([head[-1:], branch])
        head = head[:-1]
    branch = _recentre(sm, _resample_polyline(branch, step), r_px, step)
    kp = max(int(round(k / step)), 2)
    tang = _tangents(branch)
    tang = cv2.blur(tang[:, None, :].astype(np.float32), (1, 2 * kp + 1))[:, 0, :].astype(float)
    tang /= np.maximum(_row_norms(tang), 1e-9)
    nrm = np.column_stack([-tang[:, 1], tang[:, 0]])
    off = 2.2 * r_px
    c, bg = _side_samples(sm, branch, nrm, off)
    margin = off + 1.0
    inside = ((branch[:, 0] > margin) & (branch[:, 0] < w - 1 - margin) & (branch[:, 1] > margin)
              & (branch[:, 1] < h - 1 - margin))
    win = max(int(round(6 * k / step)), 4)
    need = max(int(round(2 * k / step)), 2)
    first = int(np.argmax(inside))
    end = end_exit = len(branch)
    if len(branch) > first + win:
        # Running shaft level: median of the previous ``win`` centre values, at every index.
        levels = _running_median(c[first:len(c) - 1], win)
        ii = np.arange(first + win, len(branch))
        # Running darkness of the shaft against its own sides (bg - c), same windows.
        dark = bg - c
        dlev = _running_median(dark[first:len(c) - 1], win)
        dlev = np.maximum(dlev, 1e-3)
        # A wall or rim that the path runs onto is dark against its own sides too, but its
        # centre is brighter than the scope's and it darkens its surroundings less: the rise
        # of the centre plus the loss of darkness, both in units of the shaft's darkness.
        change = (c[ii] - levels + dlev - dark[ii]) / dlev
        bad = ((c[ii] > levels + 0.5 * (bg[ii] - levels)) | (bg[ii] - c[ii] < 0.25 * (bg[ii] - levels))
               | (change > CUT_CHANGE))
        # A bad stretch after which the path returns to the shaft's level and darkness is a
        # transient (the shaft crossing a bright structure), not the end.
        # Starts (indices into ii) of ``need`` bad samples running, in order.
        starts = np.flatnonzero(np.convolve(bad, np.ones(need), "valid") >= need - 0.5)
        within = int(round(RETURN_WITHIN_PX / step))
        j_end = _first_end(c[ii], bg[ii], dark[ii], bad, levels, dlev, starts, need, within)
        if j_end is not None:
            end = int(ii[j_end])
            if rim_exit:
                exit_dark = (RIM_EXIT_DARK * _median(dark[first:end]),
                             int(round(RIM_EXIT_WITHIN_PX / step)))
                j_exit = _first_end(c[ii], bg[ii], dark[ii], bad, levels, dlev, starts, need,
                                    within, exit_dark)
                end_exit = len(branch) if j_exit is None else int(ii[j_exit])

    def path_to(e: int) -> np.ndarray:
        return _scope_end_path(branch, head, e, c, sm, r_px, win, k, off, margin, max_extend_px,
                               extend_box)

    return path_to(end), (path_to(end_exit) if end_exit != end else None)


def _scope_end_path(branch: np.ndarray, head: np.ndarray, end: int, c: np.ndarray,
                    sm: np.ndarray, r_px: float, win: int, k: int, off: float, margin: float,
                    max_extend_px: float, extend_box: tuple[int, int, int, int] | None
                    ) -> np.ndarray:
    """:func:`scope_end_cuts`' path: ``head`` and the re-centred ``branch`` cut at sample
    ``end``, or extended along the tube past the mask where it was not cut (``c``: the branch's
    centre samples)."""
    h, w = sm.shape
    out = branch[:max(end, 8)]
    if end < len(branch) or len(out) < win:
        return np.vstack([head, out]) if len(head) else out
    # Follow the tube beyond the mask's end while it stays as dark as the shaft.
    level = _median(c[max(len(c) - win, 0):])
    pts = [p for p in out]
    d = out[-1] - out[max(len(out) - 1 - 3 * k, 0)]
    d /= max(_norm2(d), 1e-9)
    misses = 0
    s_lat = np.arange(-(r_px + 2.0), r_px + 2.01, 0.5)
    for _ in range(int(max_extend_px / 2)):
        p = pts[-1] + 2.0 * d
        n = np.array([-d[1], d[0]])
        prof = _bilinear(sm, p[0] + s_lat * n[0], p[1] + s_lat * n[1])
        q = p + s_lat[int(np.argmin(prof))] * n
        if not (margin < q[0] < w - 1 - margin and margin < q[1] < h - 1 - margin):
            break
        if extend_box is not None and not (
                extend_box[0] + SAMPLE_REACH_PX <= q[0] <= extend_box[2] - 1 - SAMPLE_REACH_PX
                and extend_box[1] + SAMPLE_REACH_PX <= q[1] <= extend_box[3] - 1 - SAMPLE_REACH_PX):
            break
        cq, bq = _side_samples(sm, q[None], n[None], off)
        if cq[0] > level + EXTEND_RISE * (bq[0] - level):
            misses += 1
            if misses >= 2:
                break
            continue
        misses = 0
        nd = q - pts[-1]
        nd /= max(_norm2(nd), 1e-9)
        d = 0.7 * d + 0.3 * nd
        d /= _norm2(d)
        pts.append(q)
    return np.vstack([head, np.array(pts)]) if len(head) else np.array(pts)


def _first_end(c: np.ndarray, bg: np.ndarray, dark: np.ndarray, bad: np.ndarray,
               levels: np.ndarray, dlev: np.ndarray, starts: np.ndarray, need: int, within: int,
               rim_exit: tuple[float, int] | None = None) -> int | None:
    """The first of the bad stretches starting at ``starts`` (indices into the (N,) samples of
    :func:`find_scope_end`) that is not a transient (:func:`_returns_to_shaft`), None if all are;
    with ``rim_exit`` = (darkness, within) also not a rim's exit."""
    resume = 0
    for j0 in starts.tolist():
        if j0 < resume:
            continue
        ret = _returns_to_shaft(c, bg, dark, bad, levels[j0], dlev[j0], j0, need, within)
        if ret is None and rim_exit is not None:
            ret = _returns_to_shaft(c, bg, dark, bad, levels[j0], rim_exit[0], j0, need,
                                    rim_exit[1], rim_exit=True)
        if ret is None:
            return j0
        resume = ret + 1
    return None


def _returns_to_shaft(c: np.ndarray, bg: np.ndarray, dark: np.ndarray, bad: np.ndarray,
                      level: float, dlev: float, start: int, need: int, within: int,
                      rim_exit: bool = False) -> int | None:
    """Whether the bad stretch of path samples from ``start`` (the (N,) centre, background,
    darkness and bad flags of :func:`find_scope_end`) is a transient: the index where the path
    is back on the shaft for ``need`` samples running, within ``within`` samples; None if not.

    A transient (the shaft crossing a bright structure) keeps a tube darker than both its sides
    (darkness >= :data:`RETURN_DARK_DURING` of the shaft's ``dlev``) all along the stretch;
    then the centre returns to within :data:`RETURN_RISE` of the way from the shaft's ``level``
    (before the stretch) to the background, with at least :data:`RETURN_DARK` of its darkness.
    A wall or rim past the tip stays fainter than the scope, and a junction with a dark
    structure is not a tube. With ``rim_exit``, back on the shaft means darkness >= ``dlev``
    alone (the scope off a rim it ran along: lighter than over it, as dark as elsewhere).
    """
    stop = start
    while stop < len(bad) and bad[stop]:
        stop += 1
    if dark[start:stop].min() < RETURN_DARK_DURING * dlev:
        return None
    ok = (dark >= dlev if rim_exit else
          (c <= level + RETURN_RISE * (bg - level)) & (dark >= RETURN_DARK * dlev))
    run = 0
    for j in range(stop, min(start + within, len(c))):
        run = run + 1 if ok[j] else 0
        if run >= need:
            return j
    return None


#: :func:`find_scope_end`'s test for the shaft after a bad stretch (see :func:`_returns_to_shaft`).
#: A shaft crossing the bright side of a rim obliquely keeps down to ~0.3 of its darkness there
#: (0.5 cut two such development frames short, 0.2 changes none further).
RETURN_RISE, RETURN_DARK, RETURN_DARK_DURING, RETURN_WITHIN_PX = 0.1, 0.75, 0.3, 80.0

#: :func:`scope_end_cuts`' rim exit: the fraction of the path's median darkness regained, and
#: within how far (px) of the cut (2 of 3 development frames it extends are right; 80 px lets
#: paths run on along rims).
RIM_EXIT_DARK, RIM_EXIT_WITHIN_PX = 0.9, 30.0

#: :func:`find_scope_end` follows the tube past the mask while its centre stays within this
#: fraction of the way from the shaft's level to the background beside it.
EXTEND_RISE = 0.3

#: Cut the branch where the centre's rise plus the darkness lost exceeds this fraction of the
#: shaft's darkness (:func:`find_scope_end`).
CUT_CHANGE = 0.5
