"""Writing a phantom: DICOM series, landmarks, truth and report, all or nothing."""

from __future__ import annotations

import hashlib
from pathlib import Path

from ctendo_cli.io.artifacts import (PHANTOM_REPORT, TRUTH, Manifest, StagedOutputs, sha256_file,
                                     write_json, write_npz)
from ctendo_cli.io.dicom import write_ct_series
from ctendo_cli.io.slicer import write_fiducials
from ctendo_cli.phantom.anatomy import LABEL_NAMES
from ctendo_cli.phantom.ct_phantom import Phantom, PhantomConfig


def save_phantom(out_dir: str | Path, ph: Phantom, *, seed: int, config: PhantomConfig,
                 progress=None) -> dict[str, Path]:
    """Write ``ct/``, ``landmarks.mrk.json``, ``truth.npz`` and ``phantom.json`` in ``out_dir``.

    The DICOM folder is written beside its target and swapped in only after every other
    file was written, so a failure leaves the previous outputs untouched.
    """
    out = Path(out_dir)
    a = ph.anatomy
    targets = {"ct": out / "ct", "landmarks": out / "landmarks.mrk.json",
               "truth": out / "truth.npz", "phantom_json": out / "phantom.json"}
    m = Manifest.start("phantom", config=config, seed=seed, deterministic=True)
    with StagedOutputs() as st:
        p_lm = st.path(targets["landmarks"])
        p_truth = st.path(targets["truth"])
        p_json = st.path(targets["phantom_json"])
        ct_dir = st.folder(targets["ct"])
        write_ct_series(ct_dir, ph.hu, a.ijk_to_lps, uid_seed=f"ctendo-phantom-{seed}-"
                        f"{config.model_dump_json()}",
                        rescale_intercept=config.ct.rescale_intercept,
                        series_description=f"ctendo phantom seed {seed}", progress=progress)
        write_fiducials(p_lm, a.landmarks_lps, name="landmarks")
        # outputs under their final names; the DICOM folder by content. truth.npz is
        # recorded by the hash of its label array (zip members carry a timestamp)
        m.outputs["ct"] = sha256_file(ct_dir)
        m.outputs[targets["landmarks"].name] = sha256_file(p_lm)
        m.outputs["truth.npz:labels"] = hashlib.sha256(a.labels.tobytes()).hexdigest()
        write_npz(p_truth, TRUTH, {"labels": a.labels, "ijk_to_lps": a.ijk_to_lps},
                  meta={"frame": "ct-lps", "units": "mm",
                        "labels": {str(k): v for k, v in LABEL_NAMES.items()},
                        "landmarks_lps": a.landmarks_lps, "seed": seed}, manifest=m)
        write_json(p_json, PHANTOM_REPORT, ph.report(seed), manifest=m)
    return targets

