"""The segment-ct stage: read the CT, segment, write cavity.npz / PLYs / VTK / segment.json."""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ctendo_cli.errors import CtendoError
from ctendo_cli.io.artifacts import (CAVITY, SEGMENT_REPORT, Manifest, StagedOutputs, sha256_file,
                                     write_json, write_npz)
from ctendo_cli.io.dicom import read_ct
from ctendo_cli.segmentation.airway import Cavity, load_segment_config, segment_cavity
from ctendo_cli.segmentation.surface import cavity_mesh, wall_points


def run_segment(ct_path: str | Path, out_dir: str | Path, *, landmarks_path: str | Path | None = None,
                series_uid: str | None = None, overrides: dict | None = None,
                progress: Callable | None = None, status: Callable | None = None,
                note: Callable[[str], None] | None = None,
                warn: Callable[[str], None] | None = None) -> dict[str, Path]:
    """Read ``ct_path``, segment it and write the five outputs in ``out_dir`` (all or none).

    Work that does not depend on the previous step runs beside it on a second thread:
    hashing the inputs for the manifest while the CT is read (hashlib and file reads release
    the GIL), importing the PLY writer's library while segmenting, the wall points and
    mesh while the signed distance field is computed, and the PLY files while cavity.npz
    is compressed. The outputs are the same bytes as
    one step after the other would write.
    """
    from ctendo_cli.io.slicer import read_labelled_points

    note = note or (lambda s: None)
    warn = warn or (lambda s: None)
    status = status or (lambda s: nullcontext())
    cfg = load_segment_config(overrides)
    t0 = time.perf_counter()
    landmarks: dict[str, np.ndarray] = {}
    if landmarks_path is not None:
        landmarks = read_labelled_points(landmarks_path)
        if "nostril" not in landmarks:
            raise CtendoError("no control point labelled 'nostril' (needed as the seed); labels: "
                              + ", ".join(sorted(landmarks)), landmarks_path)
    inputs = [ct_path] + ([landmarks_path] if landmarks_path else [])
    with ThreadPoolExecutor(max_workers=1) as pool:
        manifest = pool.submit(Manifest.start, "segment-ct", inputs=inputs, config=cfg)
        prog = (lambda it: progress(it, "reading CT")) if progress is not None else None
        ct = read_ct(ct_path, series_uid=series_uid, progress=prog)
        t_read = time.perf_counter() - t0
        writers = pool.submit(_import_ply_writers)
        surf: dict[str, Any] = {}

        def surfaces(mask: np.ndarray, ijk_to_lps: np.ndarray) -> None:
            t = time.perf_counter()
            surf["walls"] = wall_points(mask, ijk_to_lps, max_points=cfg.wall_max_points)
            surf["verts"], surf["faces"] = cavity_mesh(mask, ijk_to_lps,
                                                       max_voxels=cfg.mesh_max_voxels)
            surf["time_s"] = time.perf_counter() - t

        with status("segmenting"):
            cav = segment_cavity(ct.hu, ct.ijk_to_lps,
                                 nostril_lps=landmarks.get("nostril"),
                                 landmarks_lps=landmarks or None, config=cfg,
                                 beside_sdf=surfaces)
        del ct.hu
        conn = cav.info.get("landmarks_in_cavity", {})
        for name in ("ostium", "target"):
            if name in conn and not conn[name]:
                warn(f"the {name} landmark is not inside the segmented cavity (blocked ostium, "
                     "or a threshold too low?)")
        out = Path(out_dir)
        targets = {"cavity": out / "cavity.npz", "walls": out / "walls.ply",
                   "walls_vtk": out / "walls.vtk", "mesh": out / "cavity_mesh.ply",
                   "segment_json": out / "segment.json"}
        m = manifest.result()
        ply = writers.result()
        t2 = time.perf_counter()
        with StagedOutputs() as st:
            tmp = {k: st.path(v) for k, v in targets.items()}
            plys = pool.submit(_write_surfaces, ply, surf, tmp["walls"], tmp["mesh"],
                               tmp["walls_vtk"])
            write_npz(tmp["cavity"], CAVITY,
                      {"mask": cav.mask, "sdf_mm": cav.sdf_mm, "ijk_to_lps": cav.ijk_to_lps,
                       "crop_offset_kji": cav.crop_offset_kji,
                       "source_shape_kji": cav.source_shape_kji},
                      meta={"frame": "ct-lps", "units": "mm",
                            "sdf": "+ inside the cavity; wall half a voxel beyond the outermost "
                                   "voxel centre (scipy EDT difference moved toward zero by h/2)",
                            "crop": "mask/sdf_mm cover the cavity box plus margin_mm; "
                                    "crop_offset_kji locates it in the source CT grid",
                            "threshold_hu": cfg.threshold_hu, "source": str(ct_path),
                            "openings": cav.info.get("openings", [])},
                      manifest=m)
            m.outputs[targets["cavity"].name] = sha256_file(tmp["cavity"])
            plys.result()
            for key in ("walls", "walls_vtk", "mesh"):
                m.outputs[targets[key].name] = sha256_file(tmp[key])
            t_write = time.perf_counter() - t2
            timing = {"read_s": t_read, **cav.timing_s, "surfaces_s": surf["time_s"],
                      "write_s": t_write, "total_s": time.perf_counter() - t0}
            m.wall_time_s = timing["total_s"]
            report: dict[str, Any] = {
                "volumes_ml": cav.volumes_ml, "timing_s": timing, "frame": "ct-lps",
                "units": "mm", "source": ct.info, "grid_shape_kji": list(cav.mask.shape),
                "crop_offset_kji": cav.crop_offset_kji,
                "n_wall_points": int(len(surf["walls"])),
                "mesh": {"vertices": int(len(surf["verts"])),
                         "faces": int(len(surf["faces"]))},
                "min_sdf_mm": float(cav.sdf_mm.min()), "max_sdf_mm": float(cav.sdf_mm.max()),
                **cav.info,
            }
            write_json(tmp["segment_json"], SEGMENT_REPORT, report, manifest=m)
    note(f"cavity {cav.volumes_ml['cavity']:.1f} mL on a {'x'.join(map(str, cav.mask.shape[::-1]))} "
         f"grid in {timing['total_s']:.1f} s (reading {t_read:.1f} s)")
    return targets


def _import_ply_writers():
    """The PLY module with open3d loaded (its import is ~0.5 s: done beside the segmentation)."""
    from ctendo_cli.io import ply

    ply._o3d()
    return ply


def _write_surfaces(ply, surf: dict[str, Any], walls_path: Path, mesh_path: Path,
                    walls_vtk_path: Path) -> None:
    """walls.ply, walls.vtk (the same points as vertices, visible in Slicer) and cavity_mesh.ply."""
    ply.write_point_cloud(walls_path, surf["walls"])
    ply.write_vtk_points(walls_vtk_path, surf["walls"], what="cavity wall points")
    ply.write_mesh(mesh_path, surf["verts"], surf["faces"])


def read_cavity_full_mask(cavity_npz) -> np.ndarray:
    """The mask of a cavity.npz artifact on its source CT grid (bool)."""
    a = cavity_npz
    c = Cavity(a["mask"], a["sdf_mm"], a["ijk_to_lps"], a["crop_offset_kji"],
               a["source_shape_kji"])
    return c.full_mask()
