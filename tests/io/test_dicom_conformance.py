"""The phantom's DICOM series conforms to the CT Image IOD (PS3.3 A.3).

Two checks: every Type 1 / Type 2 attribute of the IOD's mandatory modules is present (Type 1
non-empty), always run; and dicom3tools' ``dciodvfy`` reports no ``Error`` on any slice, run
when the binary is on PATH (``make install`` puts it there via apt).
"""

from __future__ import annotations

import shutil
import subprocess

import pydicom
import pytest

from ctendo_cli.io.dicom import CT_IMAGE_STORAGE
from ctendo_cli.phantom.ct_phantom import load_phantom_config, make_phantom
from ctendo_cli.phantom.ct_phantom_io import save_phantom

# (module, keyword, type) for the CT Image IOD's mandatory modules. Conditional (1C/2C)
# attributes are listed where their condition holds for an axial CT Image Storage slice:
# PatientPosition (2C: required for CT Image Storage), PixelData (1C: no float data).
CT_IMAGE_IOD = [
    ("Patient", "PatientName", 2), ("Patient", "PatientID", 2),
    ("Patient", "PatientBirthDate", 2), ("Patient", "PatientSex", 2),
    ("General Study", "StudyInstanceUID", 1), ("General Study", "StudyDate", 2),
    ("General Study", "StudyTime", 2), ("General Study", "ReferringPhysicianName", 2),
    ("General Study", "StudyID", 2), ("General Study", "AccessionNumber", 2),
    ("General Series", "Modality", 1), ("General Series", "SeriesInstanceUID", 1),
    ("General Series", "SeriesNumber", 2), ("General Series", "PatientPosition", 2),
    ("Frame of Reference", "FrameOfReferenceUID", 1),
    ("Frame of Reference", "PositionReferenceIndicator", 2),
    ("General Equipment", "Manufacturer", 2),
    ("General Image", "InstanceNumber", 2),
    ("Image Plane", "PixelSpacing", 1), ("Image Plane", "ImageOrientationPatient", 1),
    ("Image Plane", "ImagePositionPatient", 1), ("Image Plane", "SliceThickness", 2),
    ("Image Pixel", "SamplesPerPixel", 1), ("Image Pixel", "PhotometricInterpretation", 1),
    ("Image Pixel", "Rows", 1), ("Image Pixel", "Columns", 1),
    ("Image Pixel", "BitsAllocated", 1), ("Image Pixel", "BitsStored", 1),
    ("Image Pixel", "HighBit", 1), ("Image Pixel", "PixelRepresentation", 1),
    ("Image Pixel", "PixelData", 1),
    ("CT Image", "ImageType", 1), ("CT Image", "RescaleIntercept", 1),
    ("CT Image", "RescaleSlope", 1), ("CT Image", "KVP", 2),
    ("CT Image", "AcquisitionNumber", 2),
    ("SOP Common", "SOPClassUID", 1), ("SOP Common", "SOPInstanceUID", 1),
]
FILE_META = ["FileMetaInformationVersion", "MediaStorageSOPClassUID",
             "MediaStorageSOPInstanceUID", "TransferSyntaxUID", "ImplementationClassUID"]


@pytest.fixture(scope="module")
def phantom_slices(tmp_path_factory):
    """The slice files of a coarse (1 mm) phantom written by save_phantom."""
    cfg = load_phantom_config({"spacing_mm": 1.0})
    out = tmp_path_factory.mktemp("dcmconf")
    save_phantom(out, make_phantom(0, cfg), seed=0, config=cfg)
    files = sorted((out / "ct").glob("*.dcm"))
    assert len(files) >= 2
    return files


def _empty(v) -> bool:
    return v is None or (not isinstance(v, (int, float)) and len(v) == 0)


def test_every_type1_and_type2_attribute_present(phantom_slices):
    problems = []
    for f in phantom_slices:
        ds = pydicom.dcmread(f)
        for module, kw, typ in CT_IMAGE_IOD:
            if kw not in ds:
                problems.append(f"{f.name}: {module}: Type {typ} {kw} missing")
            elif typ == 1 and _empty(ds[kw].value):
                problems.append(f"{f.name}: {module}: Type 1 {kw} empty")
        for kw in FILE_META:
            if kw not in ds.file_meta or _empty(ds.file_meta[kw].value):
                problems.append(f"{f.name}: file meta {kw} missing or empty")
        # values the IOD constrains
        assert ds.SOPClassUID == CT_IMAGE_STORAGE == ds.file_meta.MediaStorageSOPClassUID
        assert ds.SOPInstanceUID == ds.file_meta.MediaStorageSOPInstanceUID
        assert ds.Modality == "CT" and ds.SamplesPerPixel == 1
        assert ds.PhotometricInterpretation in ("MONOCHROME1", "MONOCHROME2")
        assert ds.BitsAllocated == 16 and 12 <= ds.BitsStored <= 16
        assert ds.HighBit == ds.BitsStored - 1
        assert ds.ImageType[0] in ("ORIGINAL", "DERIVED")
        assert ds.ImageType[1] in ("PRIMARY", "SECONDARY")
        # Laterality (2C) is only needed for a paired body part; HEAD is unpaired
        assert "Laterality" in ds or ds.get("BodyPartExamined") == "HEAD"
    assert not problems, "\n".join(problems[:20])


@pytest.mark.skipif(shutil.which("dciodvfy") is None, reason="dciodvfy (dicom3tools) not on PATH")
def test_dciodvfy_reports_no_errors(phantom_slices):
    errors = []
    for f in phantom_slices:
        r = subprocess.run(["dciodvfy", str(f)], capture_output=True, text=True, timeout=60)
        lines = (r.stdout + r.stderr).splitlines()
        assert any(l.strip() == "CTImage" for l in lines), f"{f.name}: not seen as CTImage: {lines}"
        errors += [f"{f.name}: {l}" for l in lines if l.startswith("Error")]
    assert not errors, "\n".join(errors[:20])
