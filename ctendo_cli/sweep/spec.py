"""The sweep file (``SWEEP.toml``): what to vary and which stages run per case.

Closed-loop study (``kind = "closed-loop"``)::

    name = "closed-loop"
    kind = "closed-loop"
    phantom_seeds = "0-19"          # or a list; each phantom runs the stages run-control needs
    noise_seeds = "same"            # run-control --seed: "same" (each phantom's own seed) or a list / range
    configs = ["calibrated", "faults"]   # names of evaluation/control_eval.py CONFIGS or of [config_args]
    detectors = ["classic", "learned"]   # run-control --detector per run (default: configs/detect.toml's method)
    # solver = "daqp"  max_time_s = 60.0  phantom_args = ["--spacing", "0.8"]  config = "my.toml"

    [config_args]                   # named configurations of your own: extra run-control flags
    slow-camera = ["--fps", "2"]

Cohort (``kind = "cohort"``): every entry of ``ct_dir`` (a DICOM series folder, a folder
holding ``ct/``, or a ``.nii``/``.nii.gz`` file) is a scan: segment-ct, landmarks (proposed by
``ctendo landmarks`` unless the scan has ``landmarks.mrk.json`` beside its CT), plan::

    name = "cohort"
    kind = "cohort"
    ct_dir = "/data/sinus-cts"
    side = "left"
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Literal, Optional, Union

from pydantic import Field, field_validator, model_validator

from ctendo_cli.config import StrictModel, read_toml
from ctendo_cli.errors import CtendoError

MAX_CASES = 100_000


def parse_seeds(value: Union[str, int, list[int]], what: str) -> list[int]:
    """``"0-19"``, ``"1,3,5-7"``, an int or a list of ints -> the list of seeds (each >= 0)."""
    if isinstance(value, int) and not isinstance(value, bool):
        items: list[int] = [value]
    elif isinstance(value, list):
        items = list(value)
    elif isinstance(value, str):
        items = []
        for part in value.split(","):
            a, sep, b = part.strip().partition("-")
            try:
                lo, hi = int(a), int(b) if sep else int(a)
            except ValueError:
                raise ValueError(f"{what}: {value!r} is not a list of seeds (e.g. \"0-19\" or "
                                 "\"1,3,5-7\")") from None
            if hi < lo:
                raise ValueError(f"{what}: range {part!r} runs backwards")
            items.extend(range(lo, hi + 1))
    else:
        raise ValueError(f"{what}: expected seeds, got {type(value).__name__}")
    if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in items):
        raise ValueError(f"{what}: seeds must be integers >= 0")
    if not items or len(items) > MAX_CASES:
        raise ValueError(f"{what}: between 1 and {MAX_CASES} seeds")
    return list(dict.fromkeys(items))


class SweepSpec(StrictModel):
    """A parsed sweep file (see the module docstring)."""

    name: str = Field(min_length=1)
    kind: Literal["closed-loop", "cohort"]
    phantom_seeds: list[int] = [0]
    noise_seeds: Optional[list[int]] = None  # None: each phantom's own seed
    configs: list[str] = ["calibrated"]
    config_args: dict[str, list[str]] = {}
    detectors: list[str] = []
    solver: Optional[str] = None
    max_time_s: Optional[float] = Field(None, gt=0.0)
    phantom_args: list[str] = []
    config: Optional[str] = None
    ct_dir: Optional[str] = None
    side: Literal["left", "right"] = "left"

    @field_validator("phantom_seeds", mode="before")
    @classmethod
    def _phantom_seeds(cls, v):
        return parse_seeds(v, "phantom_seeds")

    @field_validator("noise_seeds", mode="before")
    @classmethod
    def _noise_seeds(cls, v):
        return None if v in (None, "same") else parse_seeds(v, "noise_seeds")

    @field_validator("configs", "detectors")
    @classmethod
    def _unique(cls, v):
        return list(dict.fromkeys(v))

    @model_validator(mode="after")
    def _configs(self):
        from ctendo_cli.evaluation.control_eval import CONFIGS

        known = {**CONFIGS, **self.config_args}
        bad = [c for c in self.configs if c not in known]
        if bad or not self.configs:
            raise ValueError(f"unknown configs {bad} (known: {', '.join(known)}; add your own "
                             "in [config_args])" if bad else "at least one config")
        for name in self.config_args:
            if not re.fullmatch(r"[A-Za-z0-9_.]+(-[A-Za-z0-9_.]+)*", name) or "-seed-" in name:
                raise ValueError(f"config_args: {name!r} is not a usable name (letters, digits, "
                                 "_ . -)")
        for d in self.detectors:
            if not re.fullmatch(r"[A-Za-z0-9_]+", d):
                raise ValueError(f"detectors: {d!r} is not a detect-tip method name")
        return self

    def config_flags(self, name: str) -> list[str]:
        """run-control flags of the named configuration ``name``."""
        from ctendo_cli.evaluation.control_eval import CONFIGS

        return list(self.config_args.get(name, CONFIGS.get(name, [])))


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and check a sweep file; :class:`CtendoError` naming it and the field."""
    from pydantic import ValidationError

    path = Path(path)
    if not path.is_file():
        raise CtendoError("file not found" if not path.exists() else "not a file", path)
    data = read_toml(path)
    try:
        spec = SweepSpec.model_validate(data)
    except ValidationError as exc:
        e = exc.errors()[0]
        where = ".".join(str(p) for p in e["loc"]) or "sweep"
        raise CtendoError(f"{where}: {e['msg']}", path) from None
    if spec.kind == "cohort":
        if not spec.ct_dir:
            raise CtendoError("a cohort sweep needs ct_dir (a folder of CT scans)", path)
        ct = Path(spec.ct_dir)
        if not ct.is_absolute():  # relative to the sweep file, as users write it beside it
            spec.ct_dir = str((path.parent / ct).resolve())
        if not Path(spec.ct_dir).is_dir():
            raise CtendoError(f"ct_dir {spec.ct_dir}: not a folder", path)
    if spec.config is not None:
        c = Path(spec.config)
        spec.config = str(c if c.is_absolute() else (path.parent / c).resolve())
        if not Path(spec.config).is_file():
            raise CtendoError(f"config {spec.config}: file not found", path)
    return spec
