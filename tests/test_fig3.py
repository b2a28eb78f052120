"""Fig. 3 simulation: files, sane and ordered numbers, helpers for matching to the truth."""

import csv

import numpy as np
import pytest

from core.cli import main
from core.demo.fig3 import disk_grid, fig3_rows, match_centres, rms_errors, scatter_disks, simulate
from core.errors import InputError


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig3")
    code = main(["fig3", "--out", str(out), "--samples", "40", "--radii", "2,5",
                 "--methods", "centroid,interpolated,weighted", "--bits", "1,2,8"])
    assert code == 0
    with open(out / "fig3.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return out, rows


def test_files_are_written(small_run):
    out, rows = small_run
    assert list(rows[0]) == ["method", "bits", "radius", "rms_x", "rms_y", "rms", "n"]
    assert len(rows) == 3 * 2 * 3
    assert (out / "fig3.png").stat().st_size > 10_000
    assert (out / "fig3.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "fig3.md").read_text()
    assert "### 8-bit" in md and "| radius | centroid | interpolated | weighted |" in md
    assert md.count("| 5 | ") == 3  # one row per radius in each bit-depth table


def _value(rows, method, bits, radius, key="rms"):
    (row,) = [r for r in rows if r["method"] == method and int(r["bits"]) == bits
              and float(r["radius"]) == radius]
    return float(row[key])


def test_numbers_are_sane(small_run):
    _, rows = small_run
    for r in rows:
        assert int(r["n"]) == 40
        assert 0 < float(r["rms"]) < 0.25
        rx, ry = float(r["rms_x"]), float(r["rms_y"])
        assert float(r["rms"]) == pytest.approx(np.sqrt((rx * rx + ry * ry) / 2), abs=2e-6)
    # more bits help the grey estimators, never the comparator-only centroid
    for radius in (2.0, 5.0):
        c = [_value(rows, "centroid", b, radius) for b in (1, 2, 8)]
        assert c[0] == c[1] == c[2]
        for m in ("interpolated", "weighted"):
            e = [_value(rows, m, b, radius) for b in (1, 2, 8)]
            assert e[0] > e[1] > e[2], (m, radius, e)
    assert _value(rows, "interpolated", 8, 5.0) < 0.25 * _value(rows, "centroid", 1, 5.0)
    # 1-bit grey estimators see only 0/1 values: they are the centroid (paper: curve S1)
    assert _value(rows, "weighted", 1, 5.0) == pytest.approx(_value(rows, "centroid", 1, 5.0), rel=1e-6)
    # the 1-bit centroid error is a tenth of a pixel or less at radius >= 2 (paper fig. 3)
    assert 0.03 < _value(rows, "centroid", 1, 5.0) < 0.1


def test_digital_comparator_changes_the_binary_curve_at_low_bit_depths():
    analogue = simulate(["centroid"], radius=4.0, bits=[1, 2], samples=60, comparator="analogue")
    digital = simulate(["centroid"], radius=4.0, bits=[1, 2], samples=60, comparator="digital")
    assert analogue[0]["rms"] == analogue[1]["rms"] == digital[0]["rms"]
    assert digital[1]["rms"] != digital[0]["rms"]


def test_disk_grid_and_matching():
    shape, centres = disk_grid(30, 3.0, rng=1)
    assert centres.shape == (30, 2)
    assert np.all(centres >= 3) and np.all(centres[:, 0] < shape[1] - 3) and np.all(centres[:, 1] < shape[0] - 3)
    d = np.hypot(*(centres[:, None] - centres[None]).transpose(2, 0, 1))
    assert np.min(d + np.eye(30) * 99) >= 2 * 3 + 6 - 1
    found = centres[::-1] + 0.01
    m = match_centres(found, centres)
    assert np.array_equal(m, np.arange(30)[::-1])
    stats = rms_errors(np.vstack([found[:-1], [[500.0, 500.0]]]), centres)
    assert stats["n"] == 29 and stats["missed"] == 1
    assert stats["rms_x"] == pytest.approx(0.01) and stats["rms_y"] == pytest.approx(0.01)
    # one found centre between two truths is given to the nearer only
    assert match_centres([[0.4, 0.0]], [[0.0, 0.0], [1.0, 0.0]], max_distance=1).tolist() == [0, -1]
    assert match_centres(np.zeros((0, 2)), centres).tolist() == [-1] * 30


def test_scatter_disks_keeps_them_apart():
    xy = scatter_disks((200, 300), 25, np.linspace(2, 6, 25), rng=3, gap=4)
    r = np.linspace(2, 6, 25)
    d = np.hypot(*(xy[:, None] - xy[None]).transpose(2, 0, 1))
    need = r[:, None] + r[None] + 4
    assert np.all((d >= need) | np.eye(25, dtype=bool))
    assert np.all(xy[:, 0] - r >= 3) and np.all(xy[:, 0] + r <= 299 - 3)
    with pytest.raises(InputError, match="could not place"):
        scatter_disks((20, 20), 50, 5.0, rng=0, max_tries=2000)


def test_bad_arguments():
    with pytest.raises(InputError, match="unknown estimator"):
        fig3_rows(["nope"], radii=[2], bits=[1], samples=2)
    with pytest.raises(InputError, match="comparator"):
        simulate(["centroid"], radius=2, bits=1, comparator="x")
    assert main(["fig3", "--out", "/tmp/never", "--methods", "nope"]) == 1
    assert main(["fig3", "--out", "/tmp/never", "--radii", "0,2"]) == 1
