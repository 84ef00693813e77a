"""Plug-in segmenters: prompt-driven foundation models (e.g. the paper's LISA) from local weights.

Protocol (what a plug-in implements; nothing is downloaded by ctendo):

- a class constructed as ``Cls(weights=PATH_OR_NONE, prompt=TEXT)``; ``weights`` is the local
  file or folder the user gives with ``--segmenter-weights`` (``detect.toml: plugin_weights``),
  ``prompt`` the text prompt (default :data:`DEFAULT_PROMPT`, the paper's);
- an attribute ``name`` (str) and a method ``segment(image) -> mask``: ``image`` is the
  normalised frame (H, W) float32 in [0, 1], scope dark; the mask is (h, w) bool or float
  probabilities at the same or a reduced resolution with the same aspect ratio.

ctendo then runs the paper's steps 2 and 3 (skeleton, endpoint, sub-pixel refinement) on it.
Register a plug-in either by path, ``--segmenter my_pkg.lisa:LisaSegmenter``, or by an entry
point in the group ``ctendo.segmenters`` of the plug-in's package
(``[project.entry-points."ctendo.segmenters"] lisa = "my_pkg.lisa:LisaSegmenter"``) and
``--segmenter lisa``.
"""

from __future__ import annotations

import importlib
from importlib import metadata

from ctendo_cli.errors import CtendoError

ENTRY_POINT_GROUP = "ctendo.segmenters"
DEFAULT_PROMPT = ("Please segment the L shape thin and long catheter, going from right to center "
                  "of the image")


def _resolve(spec: str):
    if ":" in spec:
        mod_name, _, attr = spec.partition(":")
        try:
            mod = importlib.import_module(mod_name)
        except ImportError as exc:
            raise CtendoError(f"cannot import segmenter module {mod_name!r} ({exc})") from None
        cls = getattr(mod, attr, None)
        if cls is None:
            raise CtendoError(f"module {mod_name!r} has no {attr!r}")
        return cls
    eps = [ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP) if ep.name == spec]
    if not eps:
        raise CtendoError(f"no segmenter {spec!r}: give 'module:Class' or install a package with "
                          f"an entry point in group {ENTRY_POINT_GROUP}")
    return eps[0].load()


def load_plugin(spec: str, weights: str | None = None, *, prompt: str = DEFAULT_PROMPT):
    """Instantiate the plug-in ``spec`` ('module:Class' or an entry-point name) and check it."""
    if not spec:
        raise CtendoError("method 'plugin' needs --segmenter module:Class (or detect.toml plugin)")
    cls = _resolve(spec)
    try:
        seg = cls(weights=weights, prompt=prompt)
    except CtendoError:
        raise
    except Exception as exc:
        raise CtendoError(f"segmenter {spec!r} failed to load ({exc.__class__.__name__}: {exc})",
                          weights) from None
    if not callable(getattr(seg, "segment", None)):
        raise CtendoError(f"segmenter {spec!r} has no segment(image) method")
    if not hasattr(seg, "name"):
        seg.name = spec
    return seg
