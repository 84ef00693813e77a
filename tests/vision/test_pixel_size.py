"""detect-tip's pixel size (issue #20, item 4) and overlay names (item 6): multi-frame XA
DICOMs read back with their per-frame pixel size; the precedence --pixel-mm > --image-map >
DICOM > configs/detect.toml as tips.json records it; broken spacings and flags; overlays
named after their source frames."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from ctendo_cli.cli.main import run_captured
from ctendo_cli.errors import CtendoError
from ctendo_cli.io.artifacts import IMAGE_MAP, TIPS, read_json, write_json
from ctendo_cli.vision.config import load_detect_config
from ctendo_cli.vision.frames_io import Frame, load_frames, output_names, read_frames

SIZE = 96  # px: small frames keep the detector fast
XA_SOP = "1.2.840.10008.5.1.4.1.1.12.1"  # X-Ray Angiographic Image Storage
ENHANCED_XA_SOP = "1.2.840.10008.5.1.4.1.1.12.1.1"


def _stack(n: int, seed: int = 0) -> np.ndarray:
    """(n, SIZE, SIZE) uint16 frames, each different (frame k has a bright square at k)."""
    rng = np.random.default_rng(seed)
    a = rng.integers(100, 900, size=(n, SIZE, SIZE)).astype(np.uint16)
    for k in range(n):
        a[k, 10 + 5 * k:20 + 5 * k, 10:20] = 4000
    return a


def _write_xa(path: Path, pixels: np.ndarray, *, photometric: str = "MONOCHROME2",
              slope: float | None = None, intercept: float | None = None, sop: str = XA_SOP,
              shared: tuple | None = None, per_frame: list | None = None,
              patch: tuple[bytes, bytes] | None = None, **attrs) -> Path:
    """A multi-frame DICOM of ``pixels`` (N, H, W) uint16 as a C-arm writes it; ``attrs``:
    more top-level attributes by keyword (PixelSpacing, ImagerPixelSpacing, ...);
    ``shared`` / ``per_frame``: PixelMeasuresSequence > PixelSpacing of the Enhanced
    functional groups (one for all frames / one per frame); ``patch``: (old, new) bytes of
    the written file replaced, for values pydicom refuses to write (text in a number)."""
    from pydicom.dataset import Dataset, FileDataset, FileMetaDataset
    from pydicom.sequence import Sequence
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = sop
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = FileDataset(str(path), {}, file_meta=meta, preamble=b"\0" * 128)
    ds.SOPClassUID, ds.SOPInstanceUID = sop, meta.MediaStorageSOPInstanceUID
    ds.Modality = "XA"
    ds.Rows, ds.Columns = pixels.shape[1:]
    ds.NumberOfFrames = len(pixels)
    ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, photometric
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 0
    if slope is not None:
        ds.RescaleSlope, ds.RescaleIntercept = slope, intercept

    def measures(rc):
        item, m = Dataset(), Dataset()
        m.PixelSpacing = list(rc)
        item.PixelMeasuresSequence = Sequence([m])
        return item

    if shared is not None:
        ds.SharedFunctionalGroupsSequence = Sequence([measures(shared)])
    if per_frame is not None:
        ds.PerFrameFunctionalGroupsSequence = Sequence(
            [measures(rc) if rc is not None else Dataset() for rc in per_frame])
    with warnings.catch_warnings():  # pydicom warns about the invalid values some tests write
        warnings.simplefilter("ignore")
        for key, value in attrs.items():
            setattr(ds, key, value)
        ds.PixelData = pixels.astype("<u2").tobytes()
        ds.save_as(path, enforce_file_format=True)
    if patch is not None:
        data = path.read_bytes()
        assert data.count(patch[0]) == 1 and len(patch[0]) == len(patch[1])
        path.write_bytes(data.replace(*patch))
    return path


def _write_image_map(path: Path, mm_per_px: float) -> Path:
    """An image_map.json whose scale is ``mm_per_px`` everywhere (a scaled identity)."""
    H = np.diag([mm_per_px, mm_per_px, 1.0])
    write_json(path, IMAGE_MAP, {"plane_from_image": H.tolist()})
    return path


def _detect(tmp_path: Path, frames_in: Path, *args: str, out: str = "tips.json"):
    """``ctendo detect-tip`` in this process: (exit code, stderr, tips.json doc or None)."""
    tips = tmp_path / out
    code, err = run_captured(["detect-tip", str(frames_in), "--method", "classic",
                              "--out", str(tips), *args])
    return code, err, (read_json(tips, TIPS) if code == 0 else None)


# ----------------------------------------------------------------------------- reading
@pytest.mark.parametrize("photometric", ["MONOCHROME2", "MONOCHROME1"])
def test_multiframe_xa_reads_back_values_order_and_pixel_size(tmp_path, photometric):
    raw = _stack(4)
    dcm = _write_xa(tmp_path / "run.dcm", raw, photometric=photometric, slope=2.0, intercept=-100.0,
                    ImagerPixelSpacing=[0.3, 0.3], EstimatedRadiographicMagnificationFactor=1.5)
    frames = read_frames(dcm)
    assert [f.source for f in frames] == [f"run.dcm[{k}]" for k in range(4)]
    assert [f.index for f in frames] == [0, 1, 2, 3]
    want = raw.astype(np.float64) * 2.0 - 100.0
    if photometric == "MONOCHROME1":  # low values bright: inverted over the stack
        want = want.max() - want
    got = np.stack([f.image for f in frames])
    np.testing.assert_allclose(got, want)
    for f in frames:
        assert f.pixel.mm == pytest.approx(0.2) and f.pixel.anisotropy == 0.0
        assert "EstimatedRadiographicMagnificationFactor" in f.pixel.attribute
    # the older form: (source, image) pairs, the same images
    pairs = load_frames(dcm)
    assert [s for s, _ in pairs] == [f.source for f in frames]
    np.testing.assert_array_equal(pairs[2][1], frames[2].image)


def test_dicom_pixel_size_order_of_attributes(tmp_path):
    raw = _stack(3)
    # PixelSpacing (at the object) wins over ImagerPixelSpacing; [row, column], their mean
    both = read_frames(_write_xa(tmp_path / "a.dcm", raw, PixelSpacing=[0.2, 0.3],
                                 ImagerPixelSpacing=[0.5, 0.5]))
    assert both[0].pixel.mm == pytest.approx(0.25) and both[0].pixel.attribute == "PixelSpacing"
    assert both[0].pixel.anisotropy == pytest.approx(0.4)
    # ImagerPixelSpacing without a magnification factor: taken as it is
    imager = read_frames(_write_xa(tmp_path / "b.dcm", raw, ImagerPixelSpacing=[0.4, 0.4]))
    assert imager[1].pixel.mm == pytest.approx(0.4) and "no magnification" in imager[1].pixel.attribute
    # Enhanced: a frame's own group, else the shared one, over the top-level attributes
    enh = read_frames(_write_xa(tmp_path / "c.dcm", raw, sop=ENHANCED_XA_SOP, shared=(0.15, 0.15),
                                per_frame=[(0.1, 0.1), None, (0.12, 0.12)], PixelSpacing=[0.9, 0.9]))
    assert [f.pixel.mm for f in enh] == pytest.approx([0.1, 0.15, 0.12])
    assert enh[0].pixel.attribute.startswith("PerFrameFunctionalGroupsSequence[0] > PixelMeasuresSequence")
    assert enh[1].pixel.attribute.startswith("SharedFunctionalGroupsSequence")
    # nothing in the file: no pixel size (PNG, NPY and a bare DICOM alike)
    assert read_frames(_write_xa(tmp_path / "d.dcm", raw))[0].pixel is None
    np.save(tmp_path / "e.npy", raw[0].astype(np.float32))
    assert read_frames(tmp_path / "e.npy")[0].pixel is None


@pytest.mark.parametrize("attrs, attribute", [
    ({"PixelSpacing": [0.0, 0.2]}, "PixelSpacing"),
    ({"PixelSpacing": [float("nan"), 0.2]}, "PixelSpacing"),
    ({"ImagerPixelSpacing": [-0.3, 0.3]}, "ImagerPixelSpacing"),
    ({"ImagerPixelSpacing": [0.3, 0.3], "EstimatedRadiographicMagnificationFactor": 0.0},
     "EstimatedRadiographicMagnificationFactor"),
    ({"PixelSpacing": [9.9, 0.2], "patch": (b"9.9\\0.2", b"abc\\0.2")}, "PixelSpacing"),
    ({"PixelSpacing": [0.2]}, "PixelSpacing"),
])
def test_broken_dicom_spacing_is_an_error_naming_file_and_attribute(tmp_path, attrs, attribute):
    dcm = _write_xa(tmp_path / "bad.dcm", _stack(2), **attrs)
    with pytest.raises(CtendoError) as exc:
        read_frames(dcm)
    assert exc.value.path == dcm and attribute in exc.value.message
    # through the CLI: exit 1, one line naming the file and the attribute, nothing written
    code, err, _ = _detect(tmp_path, dcm)
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1, err
    assert "bad.dcm" in lines[0] and attribute in lines[0]
    assert not (tmp_path / "tips.json").exists()
    # a size given on the command line is used instead of the file's: no error
    assert _detect(tmp_path, dcm, "--pixel-mm", "0.3")[0] == 0


def test_broken_shared_group_spacing_is_an_error(tmp_path):
    dcm = _write_xa(tmp_path / "enh.dcm", _stack(2), sop=ENHANCED_XA_SOP, shared=(0.2, 0.0))
    with pytest.raises(CtendoError, match="SharedFunctionalGroupsSequence > PixelMeasuresSequence"):
        read_frames(dcm)


# ----------------------------------------------------------------------------- precedence
@pytest.fixture()
def xa(tmp_path):
    """A 3-frame XA DICOM at 0.2 mm/px (0.3 mm at the detector, magnification 1.5)."""
    return _write_xa(tmp_path / "xa.dcm", _stack(3), ImagerPixelSpacing=[0.3, 0.3],
                     EstimatedRadiographicMagnificationFactor=1.5)


def _pixel(doc) -> tuple[list[float], str]:
    return [r["pixel_mm"] for r in doc["frames"]], doc["pixel_mm_source"]


def test_precedence_flag_over_image_map_over_dicom_over_config(tmp_path, xa):
    imap = _write_image_map(tmp_path / "image_map.json", 0.31)
    default = load_detect_config().pixel_mm
    code, err, doc = _detect(tmp_path, xa, "--pixel-mm", "0.5", "--image-map", str(imap), out="t1.json")
    assert code == 0, err
    assert _pixel(doc) == ([0.5] * 3, "--pixel-mm")
    assert "pixel size 0.5 mm/px from --pixel-mm" in err
    code, err, doc = _detect(tmp_path, xa, "--image-map", str(imap), out="t2.json")
    assert code == 0, err
    assert _pixel(doc)[0] == pytest.approx([0.31] * 3) and doc["pixel_mm_source"] == "image-map"
    code, err, doc = _detect(tmp_path, xa, out="t3.json")
    assert code == 0, err
    assert _pixel(doc)[0] == pytest.approx([0.2] * 3) and doc["pixel_mm_source"] == "dicom"
    assert "EstimatedRadiographicMagnificationFactor" in err
    np.save(tmp_path / "plain.npy", _stack(1)[0].astype(np.float32))
    code, err, doc = _detect(tmp_path, tmp_path / "plain.npy", out="t4.json")
    assert code == 0, err
    assert _pixel(doc) == ([default], "detect.toml")


def test_detector_takes_the_pixel_size(tmp_path, xa, monkeypatch):
    """The detector of each frame is built with that frame's size, once per size."""
    from ctendo_cli.vision import detector as det_mod

    built = []
    real = det_mod.TipDetector.__init__

    def spy(self, method="classic", *, config=None):
        built.append(config.pixel_mm)
        real(self, method, config=config)

    monkeypatch.setattr(det_mod.TipDetector, "__init__", spy)
    folder = tmp_path / "mixed"
    folder.mkdir()
    _write_xa(folder / "a.dcm", _stack(2), PixelSpacing=[0.25, 0.25])
    _write_xa(folder / "b.dcm", _stack(2), PixelSpacing=[0.35, 0.35])
    np.save(folder / "c.npy", _stack(2).astype(np.float32))
    code, err, doc = _detect(tmp_path, folder)
    assert code == 0, err
    default = load_detect_config().pixel_mm
    assert _pixel(doc) == ([0.25, 0.25, 0.35, 0.35, default, default], "per frame")
    assert [r["pixel_mm_source"] for r in doc["frames"]] == ["dicom"] * 4 + ["detect.toml"] * 2
    assert sorted(built) == sorted([0.25, 0.35, default])
    assert "per frame" in err


def test_non_square_pixels_warn_once(tmp_path):
    dcm = _write_xa(tmp_path / "skew.dcm", _stack(3), PixelSpacing=[0.2, 0.21])
    code, err, doc = _detect(tmp_path, dcm)
    assert code == 0, err
    warns = [ln for ln in err.splitlines() if ln.startswith("warning:")]
    assert len(warns) == 1 and "non-square" in warns[0] and "3 frame(s)" in warns[0]
    assert _pixel(doc)[0] == pytest.approx([0.205] * 3)
    square = _write_xa(tmp_path / "sq.dcm", _stack(1), PixelSpacing=[0.2, 0.2015])  # < 1 %
    code, err, _ = _detect(tmp_path, square, out="t2.json")
    assert code == 0 and "warning" not in err


@pytest.mark.parametrize("value", ["nan", "0", "-1", "inf", "100"])
def test_bad_pixel_mm_flag_exits_2(tmp_path, xa, value):
    code, err, _ = _detect(tmp_path, xa, "--pixel-mm", value)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "--pixel-mm" in lines[0], err
    assert not (tmp_path / "tips.json").exists()


@pytest.mark.parametrize("make, msg", [
    (lambda p: None, "file not found"),
    (lambda p: p.write_text("{not json"), ""),
    (lambda p: _write_image_map(p, 40.0), "outside"),  # a map in the wrong unit
])
def test_bad_image_map_exits_1(tmp_path, xa, make, msg):
    imap = tmp_path / "image_map.json"
    make(imap)
    code, err, _ = _detect(tmp_path, xa, "--image-map", str(imap))
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1 and "image_map.json" in lines[0] and msg in lines[0], err
    assert not (tmp_path / "tips.json").exists()


# ----------------------------------------------------------------------------- overlay names
def _frame(path: str, index=None) -> Frame:
    return Frame(Path(path).name, np.zeros((32, 32)), Path(path), index)


def test_output_names_follow_sources_unique_and_safe():
    names = output_names([_frame("d/a.png"), _frame("d/frames.npz", 3), _frame("d/a.npy"),
                          _frame("d/A.png"), _frame("d/we ird/é.x$y.png"), _frame("d/.hidden.png"),
                          _frame("d/frames.npz", 12345)])
    assert names == ["a_overlay.png", "frames_0003_overlay.png", "a_overlay_0002.png",
                     "A_overlay_0003.png", "_.x_y_overlay.png", "hidden_overlay.png",
                     "frames_12345_overlay.png"]
    assert len({n.casefold() for n in names}) == len(names)


def test_overlays_named_after_frames(tmp_path):
    folder = tmp_path / "in"
    folder.mkdir()
    _write_xa(folder / "run.dcm", _stack(2), PixelSpacing=[0.3, 0.3])
    np.save(folder / "still.npy", _stack(1)[0].astype(np.float32))
    np.save(folder / "run.npy", _stack(1)[0].astype(np.float32))  # no stack: its own name
    code, err, doc = _detect(tmp_path, folder, "--overlays", str(tmp_path / "ov"))
    assert code == 0, err
    want = ["run_0000_overlay.png", "run_0001_overlay.png", "run_overlay.png", "still_overlay.png"]
    assert sorted(p.name for p in (tmp_path / "ov").iterdir()) == sorted(want)
    assert [r["overlay"] for r in doc["frames"]] == want
    assert json.loads((tmp_path / "tips.json").read_text())["frames"][0]["source"] == "run.dcm[0]"


def test_a_failing_frame_is_still_one_line(tmp_path):
    """The pixel size note comes once the frames are done: an error stays the only line."""
    img = _stack(1)[0].astype(np.float32)
    img[5, 5] = np.nan
    np.save(tmp_path / "nan.npy", img)
    code, err, _ = _detect(tmp_path, tmp_path / "nan.npy", "--pixel-mm", "0.3")
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1 and "nan.npy" in lines[0], err


def _write_frames_npz(path: Path, meta: dict) -> Path:
    """An X-ray frames .npz (what `simulate xray` writes) of 2 frames with ``meta``."""
    from ctendo_cli.io.artifacts import XRAY_FRAMES, write_npz

    imgs = _stack(2).astype(np.float32) / 4000.0
    write_npz(path, XRAY_FRAMES, {"images": imgs, "tip_uv": np.full((2, 2), np.nan),
                                  "has_scope": np.zeros(2, bool), "masks": np.zeros(imgs.shape, bool),
                                  "centerlines_base": np.zeros((2, 4, 3))}, meta=meta)
    return path


def test_frames_npz_gives_its_pixel_size(tmp_path):
    npz = _write_frames_npz(tmp_path / "frames.npz", {"pixel_mm_at_iso": 0.3})
    code, err, doc = _detect(tmp_path, npz)
    assert code == 0, err
    assert _pixel(doc) == ([0.3, 0.3], "npz")
    code, err, doc = _detect(tmp_path, npz, "--pixel-mm", "0.5", out="flag.json")
    assert _pixel(doc) == ([0.5, 0.5], "--pixel-mm")
    plain = _write_frames_npz(tmp_path / "plain.npz", {})
    code, err, doc = _detect(tmp_path, plain, out="plain.json")
    assert _pixel(doc)[1] == "detect.toml"


@pytest.mark.parametrize("value", [-1.0, 0.0, "x", True])
def test_frames_npz_with_a_broken_pixel_size_exits_1(tmp_path, value):
    npz = _write_frames_npz(tmp_path / "frames.npz", {"pixel_mm_at_iso": value})
    code, err, _ = _detect(tmp_path, npz)
    assert code == 1 and "pixel_mm_at_iso" in err and "frames.npz" in err
    assert len(err.strip().splitlines()) == 1
