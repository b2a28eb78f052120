"""``primas detect`` on real image files, in-process and as the console script (and the
``primas demo`` argument check; the demo itself is in ``test_demo.py``)."""

import csv
import io
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.cli import main
from core.detect.masks import StaticMask
from core.detect.processor import detect_file, detect_markers
from core.errors import InputError
from core.synth.disks import disk_coverage

TRUTH = np.array([[30.3, 40.6], [100.1, 60.2], [70.7, 20.4]])
SHAPE = (90, 140)


def _primas() -> str:
    found = Path(sys.executable).parent / "primas"
    if found.exists():
        return str(found)
    which = shutil.which("primas")
    if which is None:
        pytest.skip("the primas console script is not installed")
    return which


def _coverage():
    return disk_coverage(SHAPE, TRUTH, 4.0)


def _write(path, image):
    assert cv2.imwrite(str(path), image)
    return path


def _rows(text):
    rows = list(csv.reader(io.StringIO(text)))
    header, body = rows[0], rows[1:]
    return header, np.array([[float(v) for v in r] for r in body]).reshape(len(body), len(header))


def _sorted_xy(values):
    return values[np.argsort(values[:, 0]), :2]


def _truth_sorted():
    return TRUTH[np.argsort(TRUTH[:, 0])]


def test_console_script_prints_csv_of_an_8bit_png(tmp_path):
    path = _write(tmp_path / "cam.png", np.rint(_coverage() * 204).astype(np.uint8))
    res = subprocess.run([_primas(), "detect", str(path)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    header, values = _rows(res.stdout)
    assert header[:5] == ["x", "y", "area", "radius", "border"]
    assert len(values) == 3
    assert np.max(np.abs(_sorted_xy(values) - _truth_sorted())) < 0.02
    # the same as the library on the same pixels
    lib = detect_markers(cv2.imread(str(path), cv2.IMREAD_UNCHANGED))
    assert np.allclose(_sorted_xy(values), lib.xy[np.argsort(lib.xy[:, 0])], atol=1e-4)
    assert header[5:] == [k for k in lib.quality if k not in ("area", "radius", "border")]


def test_console_script_reports_a_missing_file_without_traceback(tmp_path):
    res = subprocess.run([_primas(), "detect", str(tmp_path / "none.png")],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 1
    assert "does not exist" in res.stderr and "Traceback" not in res.stderr
    assert res.stdout == ""


def test_unreadable_file_is_an_error(tmp_path, capsys):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"this is not an image")
    assert main(["detect", str(bad)]) == 1
    assert "cannot read" in capsys.readouterr().err
    assert main(["detect", str(tmp_path)]) == 1  # a folder


@pytest.mark.parametrize("method", ["centroid", "interpolated", "weighted"])
def test_16bit_png_and_threshold_in_raw_counts(tmp_path, capsys, method):
    img = np.rint(_coverage() * 0.8 * 65535).astype(np.uint16)
    path = _write(tmp_path / "cam16.png", img)
    assert cv2.imread(str(path), cv2.IMREAD_UNCHANGED).dtype == np.uint16
    assert main(["detect", str(path), "--method", method, "--threshold", str(0.4 * 65535)]) == 0
    _, values = _rows(capsys.readouterr().out)
    tol = 0.2 if method == "centroid" else 0.02
    assert np.max(np.abs(_sorted_xy(values) - _truth_sorted())) < tol
    # a threshold above every pixel finds nothing: header only, a note on stderr
    assert main(["detect", str(path), "--method", method, "--threshold", "65535"]) == 0
    cap = capsys.readouterr()
    assert cap.out.strip().startswith("x,y") and len(cap.out.strip().splitlines()) == 1
    assert "no pixel is above" in cap.err


def test_tiff_and_bgr_colour(tmp_path, capsys):
    grey = np.rint(_coverage() * 204).astype(np.uint8)
    colour = np.zeros(SHAPE + (3,), np.uint8)
    colour[..., 2] = grey  # red only, in OpenCV's BGR order: luma 0.299 x grey
    path = _write(tmp_path / "colour.tif", colour)
    assert main(["detect", str(path), "--method", "centroid", "--threshold", str(0.299 * 102)]) == 0
    _, values = _rows(capsys.readouterr().out)
    assert len(values) == 3
    # read as RGB instead, the red channel would weigh 0.114 and nothing would pass
    assert main(["detect", str(path), "--threshold", str(0.2 * 204)]) == 0
    assert len(_rows(capsys.readouterr().out)[1]) == 3
    assert main(["detect", str(path), "--threshold", str(0.12 * 204)]) == 0
    assert len(_rows(capsys.readouterr().out)[1]) == 3
    assert main(["detect", str(path), "--threshold", str(0.3 * 204)]) == 0
    assert len(_rows(capsys.readouterr().out)[1]) == 0


def test_default_threshold_is_half_the_maximum(tmp_path, capsys):
    img = np.rint(_coverage() * 204).astype(np.uint8)
    img[5, 5] = 90  # a faint spot below half the maximum (102)
    path = _write(tmp_path / "cam.png", img)
    assert main(["detect", str(path), "--method", "centroid"]) == 0
    assert len(_rows(capsys.readouterr().out)[1]) == 3
    assert main(["detect", str(path), "--method", "centroid", "--threshold", "80"]) == 0
    assert len(_rows(capsys.readouterr().out)[1]) == 4


def test_filters_selection_and_mask_options(tmp_path, capsys):
    img = np.rint(np.minimum(_coverage() + disk_coverage(SHAPE, [[120.0, 80.0]], 1.5), 1) * 204)
    path = _write(tmp_path / "cam.png", img.astype(np.uint8))
    assert main(["detect", str(path), "--method", "centroid"]) == 0
    header, every = _rows(capsys.readouterr().out)
    assert len(every) == 4
    area = every[:, header.index("area")]
    assert main(["detect", str(path), "--min-area", "20"]) == 0
    assert len(_rows(capsys.readouterr().out)[1]) == 3
    assert main(["detect", str(path), "--max-area", "20"]) == 0
    assert len(_rows(capsys.readouterr().out)[1]) == int((area <= 20).sum()) == 1
    for mode in ("above", "neighbours", "boundary"):
        # the model fit uses whatever pixels the selection mode stores
        assert main(["detect", str(path), "--method", "model", "--selection", mode,
                     "--min-area", "20"]) == 0
        _, v = _rows(capsys.readouterr().out)
        assert np.max(np.abs(_sorted_xy(v) - _truth_sorted())) < 0.02, mode
        # and the mode reaches the estimator: the CLI equals the library for each mode
        assert main(["detect", str(path), "--selection", mode, "--min-area", "20"]) == 0
        _, v = _rows(capsys.readouterr().out)
        lib = detect_markers(img.astype(np.uint8), selection=mode, min_area=20)
        assert np.allclose(_sorted_xy(v), lib.xy[np.argsort(lib.xy[:, 0])], atol=1e-4), mode
    empty = np.zeros(SHAPE, np.uint8)
    empty[int(TRUTH[0, 1]), int(TRUTH[0, 0])] = 255  # a static reflection where marker 0 is
    mask_path = StaticMask.learn([empty], grow=1).save(tmp_path / "mask.npz")
    assert main(["detect", str(path), "--min-area", "20", "--mask", str(mask_path)]) == 0
    cap = capsys.readouterr()
    _, v = _rows(cap.out)
    assert len(v) == 2 and np.min(np.abs(v[:, 0] - TRUTH[0, 0])) > 10
    assert "static reflections" in cap.err
    assert main(["detect", str(path), "--mask", str(tmp_path / "none.npz")]) == 1
    small = StaticMask.from_pixels(np.zeros((10, 10), bool)).save(tmp_path / "small.png")
    assert main(["detect", str(path), "--mask", str(small)]) == 1
    assert "learn the mask" in capsys.readouterr().err


def test_border_flag_and_drop_border(tmp_path, capsys):
    cov = disk_coverage(SHAPE, [[1.0, 40.0], [70.3, 40.2]], 3.0)
    path = _write(tmp_path / "edge.png", np.rint(cov * 204).astype(np.uint8))
    assert main(["detect", str(path), "--method", "centroid"]) == 0
    header, v = _rows(capsys.readouterr().out)
    assert sorted(v[:, header.index("border")].tolist()) == [0.0, 1.0]
    assert main(["detect", str(path), "--method", "centroid", "--drop-border"]) == 0
    assert len(_rows(capsys.readouterr().out)[1]) == 1


def test_detect_file_is_what_the_command_prints(tmp_path, capsys):
    grey = np.rint(_coverage() * 204).astype(np.uint8)
    colour = np.zeros(SHAPE + (3,), np.uint8)
    colour[..., 2] = grey  # red only, in OpenCV's BGR order: luma 0.299 x grey
    path = _write(tmp_path / "colour.png", colour)
    level = 0.299 * 102
    found = detect_file(path, method="centroid", threshold=level)
    assert len(found) == 3 and found.method == "centroid" and found.threshold == level
    assert main(["detect", str(path), "--method", "centroid", "--threshold", str(level)]) == 0
    assert capsys.readouterr().out == found.to_csv()
    empty = np.zeros(SHAPE, np.uint8)
    empty[int(TRUTH[0, 1]), int(TRUTH[0, 0])] = 255  # a static reflection where marker 0 is
    mask_path = StaticMask.learn([empty], grow=1).save(tmp_path / "mask.npz")
    masked = detect_file(path, mask=mask_path, method="centroid", threshold=level)
    assert len(masked) == 2 and any("static reflections" in n for n in masked.notes)
    deep = _write(tmp_path / "deep.png", (grey.astype(np.uint16) * 16))  # 12-bit data
    assert len(detect_file(deep, bits=12)) == 3
    with pytest.raises(InputError, match="bits"):
        detect_file(deep, bits=4)


def test_bad_options(tmp_path, capsys):
    path = _write(tmp_path / "cam.png", np.rint(_coverage() * 204).astype(np.uint8))
    with pytest.raises(SystemExit):
        main(["detect", str(path), "--method", "nope"])
    assert main(["detect", str(path), "--min-area", "0"]) == 1
    assert main(["detect", str(path), "--min-area", "10", "--max-area", "5"]) == 1
    assert main(["detect", str(path), "--threshold", "nan"]) == 1
    assert main(["detect", str(path), "--bits", "4"]) == 1  # values above the 4-bit range
    assert main(["detect", str(path), "--fit-budget", "1"]) == 1  # interpolated has none
    assert main(["detect", str(path), "--method", "model", "--fit-budget", "-1"]) == 1
    assert "fit_budget" in capsys.readouterr().err


def test_fit_budget_option_reaches_the_estimator(tmp_path, capsys):
    """``--fit-budget 0``: no fits, every marker left at its cheap centre and flagged, and
    a note saying so; the default fits them all."""
    path = _write(tmp_path / "cam.png", np.rint(_coverage() * 204).astype(np.uint8))
    for method in ("model", "bewri"):
        assert main(["detect", str(path), "--method", method, "--fit-budget", "0"]) == 0
        out = capsys.readouterr()
        header, values = _rows(out.out)
        assert len(values) == 3 and np.all(values[:, header.index("fitted")] == 0)
        assert "not refined" in out.err and "fit_budget" in out.err
        assert main(["detect", str(path), "--method", method]) == 0
        header, values = _rows(capsys.readouterr().out)
        assert np.all(values[:, header.index("fitted")] == 1)


def test_demo_checks_its_arguments_before_any_work(tmp_path, capsys):
    # the end-to-end demo itself is tested in tests/test_demo.py
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out), "--fig3-samples", "-1"]) == 1
    assert "--fig3-samples" in capsys.readouterr().err and not out.exists()
