"""The graph of named rigid frames: store measured/estimated edges, compose any transform by name.

Each edge is a :class:`~ctendo_cli.frames.FrameTransform` ``to_from_from``. :meth:`FrameGraph.get`
finds the shortest chain of edges (breadth-first, each edge usable in either direction, an
edge walked backwards contributes its exact rigid inverse) and multiplies it out, so
``graph.get("base", "carm")`` is ``base_from_endo @ endo_from_phantom @ phantom_from_carm``
when those are the stored edges.

A graph holds at most one edge per pair of frames (a second one, in either direction, would
make the answer depend on the route): :meth:`FrameGraph.add` refuses it.

``frames.json`` (schema ``ctendo.frames/1``, written by ``ctendo register``) stores the edges as
``"transforms": [{"from": "phantom", "to": "base", "matrix": [[4x4]]}, ...]``;
``FrameGraph.from_json(path).get("base", "phantom")`` reads it back.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.frames import FrameTransform
from ctendo_cli.io.artifacts import FRAMES, finite_array, read_json


class FrameGraph:
    """Rigid transforms between named frames (mm), composed on demand.

    >>> g = FrameGraph([FrameTransform("base", "endo", A), FrameTransform("endo", "phantom", B)])  # doctest: +SKIP
    >>> g.get("phantom", "base")  # inv(A @ B)                                          # doctest: +SKIP
    """

    def __init__(self, transforms: Iterable[FrameTransform] = ()) -> None:
        self._edges: dict[tuple[str, str], FrameTransform] = {}  # (to, from) -> transform
        for t in transforms:
            self.add(t)

    def add(self, transform: FrameTransform, *, replace: bool = False) -> None:
        """Add the edge ``transform.to_frame <- transform.from_frame``.

        Raises ``ValueError`` for a non-rigid matrix, a self-loop, or a second edge between the
        same two frames (unless ``replace``, which drops the old one first).
        """
        a, b = transform.to_frame, transform.from_frame
        if a == b:
            raise ValueError(f"{transform.name}: a transform from a frame to itself")
        if not frames.is_rigid(transform.matrix, tol=1e-6):
            raise ValueError(f"{transform.name}: not a rigid transform")
        existing = [k for k in ((a, b), (b, a)) if k in self._edges]
        if existing and not replace:
            raise ValueError(f"{transform.name}: the graph already holds "
                             f"{self._edges[existing[0]].name}")
        for k in existing:
            del self._edges[k]
        self._edges[(a, b)] = transform

    @property
    def frames(self) -> list[str]:
        """Sorted names of every frame in the graph."""
        return sorted({f for k in self._edges for f in k})

    @property
    def transforms(self) -> list[FrameTransform]:
        """The stored edges, in insertion order."""
        return list(self._edges.values())

    def _neighbours(self, frame: str) -> list[tuple[str, FrameTransform]]:
        """(next frame, transform next_from_frame) for every edge touching ``frame``."""
        out = []
        for (a, b), t in self._edges.items():
            if b == frame:
                out.append((a, t))
            elif a == frame:
                out.append((b, t.inv()))
        return out

    def chain(self, to_frame: str, from_frame: str) -> list[FrameTransform]:
        """The edges (oriented, first applied last) whose product is ``to_from_from``.

        Raises :class:`CtendoError` when a frame is unknown or the two are not connected.
        """
        known = self.frames
        for f in (to_frame, from_frame):
            if f not in known:
                raise CtendoError(f"no frame {f!r} in the frame graph (frames: {', '.join(known)})")
        if to_frame == from_frame:
            return []
        # BFS from from_frame; parent[f] = (previous frame, f_from_previous).
        parent: dict[str, tuple[str, FrameTransform] | None] = {from_frame: None}
        queue = deque([from_frame])
        while queue:
            f = queue.popleft()
            if f == to_frame:
                break
            for g, g_from_f in self._neighbours(f):
                if g not in parent:
                    parent[g] = (f, g_from_f)
                    queue.append(g)
        if to_frame not in parent:
            raise CtendoError(f"frames {from_frame!r} and {to_frame!r} are not connected in the "
                              "frame graph")
        steps: list[FrameTransform] = []
        f = to_frame
        while parent[f] is not None:
            prev, t = parent[f]  # type: ignore[misc]
            steps.append(t)
            f = prev
        return steps  # [to_from_x, x_from_y, ..., z_from_from]

    def get_transform(self, to_frame: str, from_frame: str) -> FrameTransform:
        """``to_frame <- from_frame`` as a :class:`FrameTransform` (identity for equal names)."""
        out = FrameTransform(to_frame, to_frame, np.eye(4))
        for t in self.chain(to_frame, from_frame):
            out = out @ t
        return FrameTransform(to_frame, from_frame, out.matrix)

    def get(self, to_frame: str, from_frame: str) -> np.ndarray:
        """The (4, 4) matrix ``to_from_from``: ``p_to = get(to, from) @ p_from``."""
        return self.get_transform(to_frame, from_frame).matrix

    def to_json_payload(self) -> dict[str, Any]:
        """``{"transforms": [{"from", "to", "matrix"}, ...]}`` for a FRAMES artifact."""
        return {"transforms": [t.to_dict() for t in self._edges.values()]}

    @classmethod
    def from_payload(cls, doc: dict[str, Any], path: str | Path | None = None) -> "FrameGraph":
        """Build from a FRAMES document's ``transforms`` list; :class:`CtendoError` on bad entries."""
        items = doc.get("transforms")
        if not isinstance(items, list):
            raise CtendoError("'transforms' must be a list of {from, to, matrix}", path)
        g = cls()
        for k, item in enumerate(items):
            if not isinstance(item, dict) or not {"from", "to", "matrix"} <= set(item):
                raise CtendoError(f"transforms[{k}] needs 'from', 'to' and 'matrix'", path)
            m = finite_array(path or "", f"transforms[{k}].matrix", item["matrix"], shape=(4, 4))
            try:
                g.add(FrameTransform(str(item["to"]), str(item["from"]), m))
            except ValueError as exc:
                raise CtendoError(f"transforms[{k}]: {exc}", path) from None
        return g

    @classmethod
    def from_json(cls, path: str | Path) -> "FrameGraph":
        """Read ``frames.json`` (schema ``ctendo.frames/1``) written by ``ctendo register``."""
        return cls.from_payload(read_json(path, FRAMES), path)
