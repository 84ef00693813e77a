"""Ridge filters: where a frame holds a dark line of the scope's width, in units of its noise.

- :func:`bar_response`: a two-sided dark-bar detector (both sides brighter than the centre, at
  any of four orientations), and :func:`tube_snr`, its width-selective form over the local
  noise (:func:`local_noise`): the tube map of the ``heatmap`` method's path evidence
  (:mod:`ctendo_cli.vision.tube_path`) and the ``classic`` method's ridge
  (:mod:`ctendo_cli.vision.ridge_path`);
- :func:`sato_snr`: Sato's multi-scale tubeness (``skimage.filters.sato``'s measure, computed
  with OpenCV's separable filters), the ``classic`` method's other ridge filter.

Images: (h, w) float32, scope dark, on a grid where the scope is ``width_px`` px wide.
"""

from __future__ import annotations

import numpy as np

#: :func:`tube_snr`'s side samples, scope widths out: tubes up to ~2 widths respond.
SIDE_OFFSET = 1.1
#: minus the filter at this offset: a line under ~0.6 widths responds to both (a 2/7 width line
#: at ~1/8).
INNER_OFFSET = 0.3
#: The pre-smoothing, scope widths.
BLUR_WIDTHS = 0.125
#: Tiles of the noise estimate, grid px (quantum noise varies with attenuation).
NOISE_BLOCK_PX = 16


def tube_snr(small: np.ndarray, width_px: float) -> tuple[np.ndarray, np.ndarray]:
    """The width-selective dark-bar response (h, w) of ``small`` (h, w) float32, whose scope is
    ``width_px`` px wide: :func:`bar_response` at :data:`SIDE_OFFSET` widths less the same at
    :data:`INNER_OFFSET` (thin wires answer both), over :func:`local_noise`; and the response
    itself (h, w), in intensity units."""
    import cv2

    g = cv2.GaussianBlur(small, (0, 0), BLUR_WIDTHS * width_px)
    resp = bar_response(g, max(int(round(SIDE_OFFSET * width_px)), 2))
    inner = int(round(INNER_OFFSET * width_px))
    if inner >= 1:
        resp = np.maximum(resp - bar_response(g, inner), 0.0)
    noise = local_noise(small, cv2.GaussianBlur(small, (0, 0), 1.0), NOISE_BLOCK_PX)
    return resp / noise, resp


def sato_snr(small: np.ndarray, width_px: float, sigmas: tuple[float, ...], edge_weight: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """Sato's tubeness of ``small`` (h, w) float32 (:func:`hessian_tubeness`, the max over
    ``sigmas`` scope widths, each at least 0.5 px) over :func:`local_noise`; and the tubeness
    itself (h, w)."""
    import cv2

    resp = None
    for k in sigmas:
        r = hessian_tubeness(small, max(float(k) * width_px, 0.5), edge_weight)
        resp = r if resp is None else np.maximum(resp, r, out=resp)
    noise = local_noise(small, cv2.GaussianBlur(small, (0, 0), 1.0), NOISE_BLOCK_PX)
    return resp / noise, resp


def hessian_tubeness(g: np.ndarray, sigma: float, edge_weight: float = 0.0) -> np.ndarray:
    """Sato's 2-D tubeness of a dark line (H, W) float32 at scale ``sigma`` px:
    ``sigma**2 * max(l1, 0)``, ``l1`` the larger eigenvalue of the Hessian of ``g`` (H, W)
    float32 blurred by ``sigma``, less ``edge_weight * sigma * |grad|`` (zero on a line's axis,
    as large as the tubeness on the dark side of a step edge), at least 0.

    Without the edge term this is ``skimage.filters.sato(g, [sigma], black_ridges=True)`` to a
    few per cent of its peak (finite differences of the blurred frame for its Gaussian
    derivatives; ``tests/vision/test_ridge_path.py`` checks it), at a fiftieth of its cost on the
    classic method's grid (``benchmarks/bench_ridge.py``).
    """
    import cv2

    b = cv2.GaussianBlur(g, (0, 0), sigma)
    # Second differences [1, -2, 1] and the central mixed difference (Sobel's ksize=1 kernels).
    dxx = cv2.Sobel(b, cv2.CV_32F, 2, 0, ksize=1)
    dyy = cv2.Sobel(b, cv2.CV_32F, 0, 2, ksize=1)
    dxy = cv2.Sobel(b, cv2.CV_32F, 1, 1, ksize=1)
    dxy *= 0.25
    half_tr = cv2.add(dxx, dyy)
    half_tr *= 0.5
    half_diff = cv2.subtract(dxx, dyy)
    half_diff *= 0.5
    l1 = cv2.magnitude(half_diff, dxy)
    l1 += half_tr
    out = np.maximum(l1, 0.0, out=l1)
    out *= sigma * sigma
    if edge_weight > 0:
        grad = cv2.magnitude(cv2.Sobel(b, cv2.CV_32F, 1, 0, ksize=1), cv2.Sobel(b, cv2.CV_32F, 0, 1, ksize=1))
        grad *= 0.5 * sigma * edge_weight
        out -= grad
        np.maximum(out, 0.0, out=out)
    return out


def bar_response(g: np.ndarray, d: int) -> np.ndarray:
    """Dark-bar response (H, W): max over 4 directions of min(side_+, side_-) - centre, at least 0.

    The two samples ``d`` px either side of a pixel along a direction must both be brighter
    than it, so step edges (one bright side) give ~0 and only thin dark lines (width < ~2d)
    respond, at any orientation.
    """
    import cv2

    h, w = g.shape
    pad = cv2.copyMakeBorder(g, d, d, d, d, cv2.BORDER_REPLICATE)
    e = int(round(d / np.sqrt(2.0)))
    out = tmp = None  # one temporary for all directions (fresh arrays cost page faults)
    for du, dv in ((d, 0), (0, d), (e, e), (e, -e)):
        a = pad[d + dv:d + dv + h, d + du:d + du + w]
        b = pad[d - dv:d - dv + h, d - du:d - du + w]
        # cv2 reads the strided views of the padded image 3x faster than numpy.
        if out is None:
            out = cv2.min(a, b)
        else:
            tmp = cv2.min(a, b, dst=tmp)
            out = cv2.max(out, tmp, dst=out)
    # The centre is subtracted once, after the max: x - g rounds monotonically in x, so this
    # equals the max of the per-direction differences.
    np.subtract(out, g, out=out)
    return np.maximum(out, 0.0, out=out)


def local_noise(image: np.ndarray, blurred: np.ndarray, block: int) -> np.ndarray:
    """Noise std (H, W) of ``image`` (H, W) from its high-pass against ``blurred`` (its
    sigma-1 blur), per ``block`` x ``block`` tile (:func:`_block_noise`), interpolated back to
    full size."""
    import cv2

    noise = _block_noise(cv2.absdiff(image, blurred), block)
    return cv2.resize(noise, (image.shape[1], image.shape[0]), interpolation=cv2.INTER_LINEAR)


def _block_noise(abs_hp: np.ndarray, block: int) -> np.ndarray:
    """Noise std of a high-pass image, from its absolute value ``abs_hp`` (H, W) (a work array:
    overwritten), in ``block`` x ``block`` tiles (H // block, W // block).

    Mean absolute value times sqrt(pi / 2) (the Gaussian relation), in two passes: the second
    clips ``abs_hp`` at twice the first pass's tile value, so the strong edges of a dark scope do
    not inflate the noise (and the threshold) of the tiles it crosses.
    """
    import cv2

    h, w = abs_hp.shape
    hb, wb = max(h // block, 1), max(w // block, 1)
    a = np.ascontiguousarray(abs_hp[: hb * block, : wb * block])
    t = cv2.resize(a, (wb, hb), interpolation=cv2.INTER_AREA)
    # Clipped in place, the cap broadcast over each tile (no full-size cap image).
    tiles = a.reshape(hb, a.shape[0] // hb, wb, a.shape[1] // wb)
    np.minimum(tiles, (2.0 * t)[:, None, :, None], out=tiles)
    t = cv2.resize(a, (wb, hb), interpolation=cv2.INTER_AREA)
    return (1.2533 * 1.1 * t).astype(np.float32) + 1e-4
