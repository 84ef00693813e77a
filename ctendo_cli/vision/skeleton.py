"""Step 2, the centerline: ``skimage.morphology.skeletonize`` of a mask component as a pixel
graph, and its paths from the entry.

The main branch is the geodesic path from the skeleton pixel nearest the border (the entry) to
the farthest skeleton end (the paper's rule: farthest from the entry, fewest neighbours);
alternative paths lead to the darkest other ends and from other entry candidates, and on a
skeleton with loops the routes follow the darkest pixels (:func:`_darkest_routes`).
"""

from __future__ import annotations

import numpy as np


_NEIGH = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def _skeleton_graph(comp: np.ndarray, min_pixels: int = 3):
    """Skeleton of a component (h, w) bool as a graph: rows vs, columns us (K,), degrees (K,)
    and the 8-neighbour lists (K lists of ascending pixel indices); None for fewer than
    ``min_pixels`` (at least 3) skeleton pixels. (Plain lists: a skeleton has a few hundred
    pixels, for which a Python breadth-first search beats building a sparse matrix for scipy.)"""
    from skimage.morphology import skeletonize

    sk = skeletonize(comp)
    vs, us = np.nonzero(sk)
    if len(vs) < max(min_pixels, 3):
        return None
    nb = np.sort(_neighbour_table(vs, us), axis=1)
    deg = (nb >= 0).sum(axis=1)
    # Sorted, so the -1 (no neighbour) entries come first.
    neighbours = [row[8 - d:] for row, d in zip(nb.tolist(), deg.tolist())]
    return vs, us, deg, neighbours


def _neighbour_table(vs: np.ndarray, us: np.ndarray) -> np.ndarray:
    """(K, 8) indices of each pixel's 8-neighbours among the pixels ``vs``, ``us`` (K,), in
    :data:`_NEIGH` order, -1 where there is none."""
    wp = int(us.max()) + 3  # a padded index grid: the neighbours of every pixel exist
    idx = np.full((int(vs.max()) + 3) * wp, -1, dtype=np.int64)
    flat = (vs + 1) * wp + us + 1
    idx[flat] = np.arange(len(vs))
    return idx.take(flat[:, None] + np.array([dv * wp + du for dv, du in _NEIGH]))


def _bfs(neighbours: list[list[int]], source: int) -> tuple[np.ndarray, np.ndarray]:
    """Unweighted geodesic distances (K,) (-1: unreachable) and parents (K,) (-1: none) from
    ``source`` over neighbour lists (the first-found parent, as scipy's breadth-first search)."""
    n = len(neighbours)
    dist, par = [-1] * n, [-1] * n
    dist[source] = 0
    queue = [source]
    for i in queue:  # the loop also visits what is appended while it runs: a FIFO queue
        d = dist[i] + 1
        for j in neighbours[i]:
            if dist[j] < 0:
                dist[j] = d
                par[j] = i
                queue.append(j)
    return np.array(dist, dtype=float), np.array(par, dtype=np.int64)


def _entries(cost: np.ndarray, us: np.ndarray, vs: np.ndarray, *, slack: float = 2.0,
             spacing: float = 10.0, max_n: int = 3) -> list[int]:
    """Entry candidates among skeleton pixels (K,): least ``cost`` first, then other pixels
    within ``slack`` of it at least ``spacing`` px from those chosen (a contour that also
    reaches the border can hold the least-cost pixel, the scope another)."""
    near = np.flatnonzero(cost <= cost.min() + slack)
    near = near[np.argsort(cost[near], kind="stable")]
    out: list[int] = []
    apart: list[list[bool]] = []  # per chosen pixel: is each of near far enough from it
    for a, i in enumerate(near.tolist()):
        if all(far[a] for far in apart):
            out.append(i)
            if len(out) >= max_n:
                break
            apart.append((np.hypot(us[near] - us[i], vs[near] - vs[i]) > spacing).tolist())
    return out


def _skeleton_branch(comp: np.ndarray, entry_cost: np.ndarray | None, n_paths: int = 1,
                     dark: np.ndarray | None = None, n_entries: int = 1, min_length: float = 0.0):
    """Main branch (M, 2) (u, v), entry -> tip, of one component's skeleton (component pixels).

    Entry: the skeleton pixel of least ``entry_cost`` (per pixel of the crop: the distance to the
    image border, or to the end of another piece the component continues). Tip: among skeleton
    ends (one neighbour), the one geodesically farthest from the entry (ties: fewest neighbours,
    as in the paper). With ``n_paths`` > 1 a list: the main branch, then paths to the darkest
    other ends (grey levels ``dark`` of the crop), then the same from up to ``n_entries - 1``
    other entry candidates (:func:`_entries`).

    ``min_length`` (crop px): None at once when the skeleton has too few pixels for any path
    that long (a path of M pixels is at most (M - 1) sqrt(2) long), for callers that drop
    shorter paths; most small pieces at the border end here, before the graph is built.
    """
    # (1 - 1e-9): a path exactly that long is kept, whatever the rounding.
    reach = np.ceil(min_length / np.sqrt(2.0) * (1.0 - 1e-9)) if min_length > 0 else 0.0
    g = _skeleton_graph(comp, min_pixels=int(reach) + 1)
    if g is None:
        return None
    vs, us, deg, graph = g
    if entry_cost is not None:
        entries = _entries(entry_cost[vs, us], us, vs, max_n=max(n_entries, 1))
    else:
        ends0 = np.flatnonzero(deg <= 1)
        entries = [int(ends0[0]) if len(ends0) else 0]
    routes = (_darkest_routes(entries, vs, us, dark) if dark is not None and _has_loop(vs, us, deg)
              else [None] * len(entries))
    paths = []
    for entry, route in zip(entries, routes):
        paths += _paths_from(entry, vs, us, deg, graph, n_paths, dark, route)
    if not paths:
        return None
    return paths if n_paths > 1 else paths[0]


def _has_loop(vs: np.ndarray, us: np.ndarray, deg: np.ndarray) -> bool:
    """Whether a (connected) skeleton of pixels ``vs``, ``us`` (K,) with 8-neighbour degrees
    ``deg`` (K,) closes a loop larger than the 3-pixel ones of its own junctions.

    The graph's cycle rank is E - V + 1; three mutually adjacent pixels (a 2 x 2 block holding
    three of them) add one small cycle, a full 2 x 2 block three. An error only costs time or
    falls back to the fewest-pixel route (:func:`_paths_from`).
    """
    rank = int(deg.sum()) // 2 - len(vs) + 1
    if rank <= 0:
        return False
    sk = np.zeros((int(vs.max()) + 2, int(us.max()) + 2), np.uint8)
    sk[vs, us] = 1
    block = sk[:-1, :-1] + sk[1:, :-1] + sk[:-1, 1:] + sk[1:, 1:]
    return rank > int((block == 3).sum()) + 3 * int((block == 4).sum())


def _paths_from(entry: int, vs: np.ndarray, us: np.ndarray, deg: np.ndarray, graph, n_paths: int,
                dark: np.ndarray | None, routes: np.ndarray | None = None) -> list[np.ndarray]:
    """Skeleton paths (M, 2) (u, v) from skeleton pixel ``entry``: to the paper's end (the
    farthest, fewest neighbours), then to up to ``n_paths - 1`` other ends, darkest first.

    Ends are ranked by geodesic (pixel-count) distance; the route to each is the fewest-pixel
    one, or the parents ``routes`` (K,) give it (:func:`_darkest_routes`, on a skeleton with
    loops)."""
    dist, parent = _bfs(graph, entry)
    ends = np.flatnonzero((deg <= 1) & (dist >= 0) & (np.arange(len(vs)) != entry))
    pool = ends if len(ends) else np.flatnonzero(dist >= 0)
    far = dist[pool].max()
    cand = pool[dist[pool] >= far - 1.0]
    tip = int(cand[np.argmin(deg[cand])])
    # The paper's rule gives the main end; the next farthest ends are kept as alternatives
    # (a bone wall merged with the scope can be the geodesically longest path).
    rest = pool[pool != tip]
    if dark is not None and len(rest):
        # Alternatives: the darkest ends (the scope's core is the darkest thing), then the farthest.
        order = np.lexsort((-dist[rest], dark[vs[rest], us[rest]]))
    else:
        order = np.argsort(-dist[rest]) if len(rest) else np.array([], dtype=int)
    others = [int(e) for e in rest[order]][: max(n_paths - 1, 0)]
    paths = []
    if routes is not None:
        parent = routes
    par = parent.tolist()
    uv = np.column_stack([us, vs]).astype(np.float64)
    main: list[int] = []
    at: dict[int, int] = {}  # pixel -> its index on the main path (entry first)
    for end in [tip] + others:
        path, j = [end], par[end]
        # The routes form one tree from the entry: another end's path joins the main one at
        # its first pixel on it and shares the rest (the shaft), which is not walked again.
        while j >= 0 and j not in at:
            path.append(j)
            j = par[j]
        path = main[: at[j] + 1] + path[::-1] if j >= 0 else path[::-1]
        if not main:
            main = path
            at = {p: i for i, p in enumerate(main)}
        if len(path) >= 3:
            paths.append(uv[path])
    return paths


def _darkest_routes(entries: list[int], vs: np.ndarray, us: np.ndarray, dark: np.ndarray
                    ) -> np.ndarray:
    """Parents (E, K) of the least-cost routes from each of the skeleton pixels ``entries``
    (pixels ``vs``, ``us`` (K,), 8-neighbours joined): each step costs its length times the
    mean grey level (``dark``, the crop's) of its two pixels plus :data:`ROUTE_GREY_FLOOR`.
    Where a rim or wall merged with the scope closes a loop, the fewest-pixel route can cut
    across on it; the scope is the darkest route."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    n = len(vs)
    nb = _neighbour_table(vs, us)
    step = np.hypot(*np.array(_NEIGH, dtype=float).T)
    ok = nb >= 0
    rows = np.broadcast_to(np.arange(n)[:, None], nb.shape)[ok]
    cols = nb[ok]  # row by row, as CSR wants
    g = dark[vs, us].astype(np.float64) + ROUTE_GREY_FLOOR
    w = np.broadcast_to(step[None, :], nb.shape)[ok] * 0.5 * (g[rows] + g[cols])
    indptr = np.concatenate([[0], np.cumsum(ok.sum(axis=1))])
    # Row-major already, and both directions of every step are in it: directed is the same
    # search without scipy's symmetrising copy.
    _, pred = dijkstra(csr_matrix((w, cols, indptr), shape=(n, n)), directed=True,
                       indices=entries, return_predecessors=True)
    pred = pred.astype(np.int64).reshape(len(entries), n)
    pred[pred < 0] = -1
    return pred


#: Grey level added to every pixel's in :func:`_darkest_routes` (a black-clipped scope would
#: otherwise cost nothing, and any detour on it be free).
ROUTE_GREY_FLOOR = 0.05
