"""Figures of the evaluation report (PNG, matplotlib Agg), after the paper's Fig. 6 and Fig. 10.

Each ``plot_*`` function takes arrays, writes one PNG atomically and returns its path.
matplotlib is imported inside them, so importing this module stays cheap.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ctendo_cli import frames
from ctendo_cli.io.artifacts import atomic_path

_DPI = 130


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out_png: Path) -> Path:
    plt = _pyplot()
    out_png = Path(out_png)
    with atomic_path(out_png) as tmp:
        fig.savefig(tmp, dpi=_DPI, format="png", bbox_inches="tight")
    plt.close(fig)
    return out_png


def _trial_colors(n: int) -> list:
    plt = _pyplot()
    cmap = plt.get_cmap("tab10")
    return [cmap(i % 10) for i in range(n)]


@dataclass(frozen=True)
class PlaneImage:
    """A 2-D image sampled on the plane gamma_p.

    Attributes
    ----------
    image : (ny, nx) float
        Row 0 at ``y_min``.
    extent_mm : (x_min, x_max, y_min, y_max)
        Plane coordinates of the outer pixel edges, mm.
    kind : "ct" (values in HU) or "mask" (1 inside the usable cavity).
    """

    image: np.ndarray
    extent_mm: tuple[float, float, float, float]
    kind: str


def sample_on_plane(volume: np.ndarray, ijk_to_lps: np.ndarray, ct_from_plane: np.ndarray, *,
                    x_range_mm: tuple[float, float], y_range_mm: tuple[float, float],
                    spacing_mm: float, kind: str, order: int = 1) -> PlaneImage:
    """Resample a volume (k, j, i) on the plane z = 0 of the plane frame.

    Parameters
    ----------
    volume : (k, j, i)
        CT in HU or a mask, with its ``ijk_to_lps`` (4, 4).
    ct_from_plane : (4, 4)
        Plane frame in CT-LPS (path.json).
    x_range_mm, y_range_mm
        Plane window, mm.
    spacing_mm
        Pixel size of the resampled image, mm.
    kind
        "ct" or "mask" (a mask is resampled with nearest neighbour).
    order
        Spline order for CT values (1: trilinear).

    Returns
    -------
    PlaneImage
        Outside the volume: -1000 HU (air) for CT, 0 for a mask.
    """
    from scipy.ndimage import map_coordinates

    x0, x1 = x_range_mm
    y0, y1 = y_range_mm
    nx = max(2, int(np.ceil((x1 - x0) / spacing_mm)))
    ny = max(2, int(np.ceil((y1 - y0) / spacing_mm)))
    xs = x0 + (np.arange(nx) + 0.5) * (x1 - x0) / nx
    ys = y0 + (np.arange(ny) + 0.5) * (y1 - y0) / ny
    gx, gy = np.meshgrid(xs, ys)
    pts_plane = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    # ijk_to_lps scales (voxel size), so it needs a general inverse, not frames.invert.
    ijk = frames.apply(np.linalg.inv(ijk_to_lps) @ ct_from_plane, pts_plane)
    coords = np.vstack([ijk[:, 2], ijk[:, 1], ijk[:, 0]])  # (k, j, i) order of the array
    is_mask = kind == "mask"
    vals = map_coordinates(np.asarray(volume, dtype=np.float32), coords,
                           order=0 if is_mask else order, mode="constant",
                           cval=0.0 if is_mask else -1000.0)
    return PlaneImage(vals.reshape(ny, nx), (x0, x1, y0, y1), kind)


def _draw_background(ax, bg: PlaneImage | None) -> None:
    if bg is None:
        return
    if bg.kind == "mask":
        ax.imshow(bg.image > 0.5, cmap="Greys_r", vmin=-0.6, vmax=1.4, origin="lower",
                  extent=bg.extent_mm, interpolation="nearest")
    else:
        ax.imshow(bg.image, cmap="gray", vmin=-1000.0, vmax=1000.0, origin="lower",
                  extent=bg.extent_mm, interpolation="bilinear")


def plot_plane_traces(out_png: str | Path, *, path_plane: np.ndarray, waypoints_plane: np.ndarray,
                      traces_plane: Sequence[np.ndarray], closest_plane: Sequence[np.ndarray],
                      names: Sequence[str], mm_per_px: float,
                      background: PlaneImage | None = None) -> Path:
    """Fig. 10a: planned path, selected waypoints and the true tip traces on gamma_p.

    Parameters
    ----------
    path_plane : (N, 2)
        Planned path in plane coordinates (x, y), mm.
    waypoints_plane : (n, 2)
        The selected waypoints.
    traces_plane : list of (T, 2)
        True tip trace of each trial, projected on the plane.
    closest_plane : list of (n, 2)
        Per trial, the trace point closest to each selected waypoint.
    names : list of str
        Trial labels.
    mm_per_px
        Image scale, for the scale bar.
    background
        CT or cavity mask on the plane.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8.0, 6.4))
    _draw_background(ax, background)
    colors = _trial_colors(len(traces_plane))
    for tr, cp, name, c in zip(traces_plane, closest_plane, names, colors):
        ax.plot(tr[:, 0], tr[:, 1], "-", color=c, lw=1.2, alpha=0.9, label=f"tip, {name}")
        ax.plot(cp[:, 0], cp[:, 1], "x", color=c, ms=7, mew=1.6)
    ax.plot(path_plane[:, 0], path_plane[:, 1], "--", color="red", lw=1.6, label="planned path")
    ax.plot(waypoints_plane[:, 0], waypoints_plane[:, 1], "o", mfc="none", mec="red", ms=11,
            mew=1.8, label="selected waypoints")
    for i, (x, y) in enumerate(waypoints_plane, start=1):
        ax.annotate(str(i), (x, y), xytext=(7, 7), textcoords="offset points", color="red",
                    fontsize=10, fontweight="bold",
                    bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.7))
    ax.plot([], [], "x", color="0.3", ms=7, mew=1.6, label="closest tip point to a waypoint")
    ax.set_aspect("equal")
    pts = np.vstack([path_plane, *traces_plane])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = max(3.0, 0.08 * float(np.max(hi - lo)))
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    # Scale bar in image pixels (the paper reports errors in C-arm image pixels), bottom right.
    bar_mm = 20 * mm_per_px
    x1, y0 = hi[0] + pad * 0.8, lo[1] - pad * 0.7
    for color, lw in (("black", 5.0), ("white", 3.0)):  # readable on dark and light CT
        ax.plot([x1 - bar_mm, x1], [y0, y0], "-", color=color, lw=lw, solid_capstyle="butt")
    ax.text(x1 - bar_mm / 2, y0 + pad * 0.12, f"20 px = {bar_mm:.1f} mm", color="black",
            ha="center", va="bottom", fontsize=8,
            bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.8))
    ax.set_xlabel("x on plane gamma_p (mm, toward the ostium)")
    ax.set_ylabel("y on plane gamma_p (mm)")
    bg = {"ct": "CT resampled on gamma_p", "mask": "cavity mask on gamma_p",
          None: "no background"}[None if background is None else background.kind]
    ax.set_title(f"Planned path and true tip traces ({len(traces_plane)} trial"
                 f"{'s' if len(traces_plane) != 1 else ''}; {bg})")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, framealpha=0.9)
    return _save(fig, out_png)


def plot_waypoint_rmse(out_png: str | Path, *, errors_mm: np.ndarray, names: Sequence[str],
                       mm_per_px: float, paper_rmse_mm: float, paper_max_px: float) -> Path:
    """Fig. 10b: per selected waypoint, RMSE over trials (bars) and each trial's error (dots).

    Parameters
    ----------
    errors_mm : (trials, n)
        Waypoint errors, mm.
    names : trial labels
    mm_per_px : image scale (right axis in pixels)
    paper_rmse_mm, paper_max_px : the paper's mean RMSE and its "within 3 pixels" bound
    """
    plt = _pyplot()
    errors_mm = np.atleast_2d(errors_mm)
    n_trials, n = errors_mm.shape
    rmse = np.sqrt(np.mean(errors_mm ** 2, axis=0))
    idx = np.arange(1, n + 1)
    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    ax.bar(idx, rmse, width=0.6, color="0.75", edgecolor="0.3",
           label=f"RMSE over {n_trials} trial{'s' if n_trials != 1 else ''}")
    colors = _trial_colors(n_trials)
    offsets = np.linspace(-0.2, 0.2, n_trials) if n_trials > 1 else np.zeros(1)
    for k in range(n_trials):
        ax.plot(idx + offsets[k], errors_mm[k], "o", color=colors[k], ms=5, label=names[k])
    pooled = float(np.sqrt(np.mean(errors_mm ** 2)))
    ax.axhline(pooled, color="black", lw=1.2, label=f"ours: RMSE over all {pooled:.2f} mm")
    ax.axhline(paper_rmse_mm, color="red", ls="--", lw=1.2,
               label=f"paper: average RMSE {paper_rmse_mm:.2f} mm")
    ax.axhline(paper_max_px * mm_per_px, color="red", ls=":", lw=1.2,
               label=f"paper: all errors within {paper_max_px:g} px")
    ax.set_xticks(idx)
    ax.set_xlabel("selected waypoint (1 = nostril end, last = target)")
    ax.set_ylabel("error (mm)")
    ax.set_ylim(0, max(float(errors_mm.max()), paper_rmse_mm, paper_max_px * mm_per_px) * 1.25)
    sec = ax.secondary_yaxis("right", functions=(lambda mm: mm / mm_per_px,
                                                 lambda px: px * mm_per_px))
    sec.set_ylabel(f"error (px, 1 px = {mm_per_px:.3f} mm)")
    ax.set_title("Tip error at the selected waypoints")
    ax.legend(fontsize=8, ncol=2, loc="upper left", framealpha=0.85)
    return _save(fig, out_png)


def plot_error_clearance(out_png: str | Path, *, t_s: Sequence[np.ndarray],
                         path_error_mm: Sequence[np.ndarray], clearance_t_s: Sequence[np.ndarray],
                         clearance_mm: Sequence[np.ndarray], names: Sequence[str],
                         threshold_mm: float) -> Path:
    """Tip-to-path distance (top) and minimum body clearance to the wall (bottom) over time.

    Parameters
    ----------
    t_s, path_error_mm : per trial, (M,) each: the tip trace's times and distances to the path
    clearance_t_s, clearance_mm : per trial, (T,) each
    names : trial labels
    threshold_mm : clearance below which the obstacle constraint is violated (d_o)
    """
    plt = _pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8.0, 6.0), sharex=True)
    colors = _trial_colors(len(t_s))
    for t, e, tc, c_mm, name, col in zip(t_s, path_error_mm, clearance_t_s, clearance_mm, names,
                                          colors):
        ax1.plot(t - tc[0], e, color=col, lw=1.0, label=name)
        # +inf marks ticks with no body point inside the anatomy yet: nothing to draw.
        ax2.plot(tc - tc[0], np.where(np.isfinite(c_mm), c_mm, np.nan), color=col, lw=1.0,
                 label=name)
    ax1.set_ylabel("tip distance to\nplanned path (mm)")
    ax1.set_ylim(bottom=0)
    ax1.set_title("Path-following error and clearance over time")
    ax1.legend(fontsize=8, loc="upper right", ncol=min(5, len(names)))
    ax2.axhline(threshold_mm, color="red", ls="--", lw=1.2,
                label=f"constraint d_o = {threshold_mm:g} mm")
    ax2.axhline(0.0, color="black", lw=0.8)
    ax2.set_ylabel("min clearance of the\nscope body to the wall (mm)")
    ax2.set_xlabel("time since start (s)")
    finite = [c[np.isfinite(c)] for c in clearance_mm]
    lo = min([float(c.min()) for c in finite if c.size] + [threshold_mm, 0.0])
    ax2.set_ylim(bottom=min(lo - 0.2, -0.2))
    handles, labels = ax2.get_legend_handles_labels()
    ax2.legend(handles[-1:], labels[-1:], fontsize=8, loc="upper right")
    return _save(fig, out_png)


def _with_breaks(points: np.ndarray, *, factor: float = 4.0) -> np.ndarray:
    """Points (P, d) with a NaN row wherever a step is over ``factor`` x the median step, so a
    line plot joins consecutive poses of one sweep and not the jumps between sweeps."""
    p = np.asarray(points, dtype=float)
    if len(p) < 3:
        return p
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    med = float(np.median(step[step > 0])) if np.any(step > 0) else 0.0
    cut = np.flatnonzero(step > factor * med) + 1 if med > 0 else np.zeros(0, int)
    return np.insert(p, cut, np.nan, axis=0)


def plot_kinematics(out_png: str | Path, *, tip_measured: np.ndarray, tip_model: np.ndarray,
                    wrist_measured: np.ndarray | None, wrist_model: np.ndarray | None,
                    tip_rmse_mm: float, wrist_rmse_mm: float | None,
                    paper_tip_rmse_mm: float, paper_wrist_rmse_mm: float,
                    tip_uncompensated: np.ndarray | None = None,
                    frame: str = "endoscope base") -> Path:
    """Fig. 6: kinematic (model) vs measured trajectories of the tip and the wrist joints.

    Panels: (a) 3-D tip trajectory, (b) 3-D wrist trajectory, (c) tip trajectory on the x-y
    plane. Points are (P, 3) mm in ``frame``, in the order the poses were commanded;
    ``tip_uncompensated`` (P, 3) is the model without compensation, drawn faintly when given.
    """
    plt = _pyplot()
    fig = plt.figure(figsize=(16.0, 5.4))
    ax_a = fig.add_subplot(1, 3, 1, projection="3d")
    ax_b = fig.add_subplot(1, 3, 2, projection="3d")
    ax_c = fig.add_subplot(1, 3, 3)
    fig.subplots_adjust(wspace=0.45)
    styles = {
        "meas": dict(color="tab:blue", lw=0.0, marker=".", ms=3.5, label="measured (stereo camera)"),
        "model": dict(color="tab:orange", lw=1.0, label="kinematic model (compensated)"),
        "raw": dict(color="0.55", lw=0.8, ls="--", label="model without compensation"),
    }

    def draw(ax, meas, model, unc, dims):
        if unc is not None:
            ax.plot(*_with_breaks(unc)[:, dims].T, **styles["raw"])
        ax.plot(*_with_breaks(model)[:, dims].T, **styles["model"])
        ax.plot(*meas[:, dims].T, **styles["meas"])

    for ax, meas, model, unc, title in (
            (ax_a, tip_measured, tip_model, tip_uncompensated,
             f"(a) endoscope tip, 3-D\nRMSE {tip_rmse_mm:.2f} mm (paper {paper_tip_rmse_mm:.2f})"),
            (ax_b, wrist_measured, wrist_model, None,
             "(b) wrist joints, 3-D\n" + ("no wrist measurements" if wrist_rmse_mm is None else
                                          f"RMSE {wrist_rmse_mm:.2f} mm (paper "
                                          f"{paper_wrist_rmse_mm:.2f})"))):
        if meas is not None and model is not None:
            draw(ax, meas, model, unc, [0, 1, 2])
            ax.legend(fontsize=7, loc="upper left")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
        ax.set_title(title, fontsize=10)
    draw(ax_c, tip_measured, tip_model, tip_uncompensated, [0, 1])
    ax_c.set_aspect("equal", adjustable="datalim")
    ax_c.set_xlabel("x (mm)")
    ax_c.set_ylabel("y (mm)")
    ax_c.set_title("(c) endoscope tip, x-y plane", fontsize=10)
    ax_c.legend(fontsize=7, loc="upper right")
    fig.suptitle(f"Kinematics verification: {len(tip_measured)} poses (frame: {frame})")
    return _save(fig, out_png)
