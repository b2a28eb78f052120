"""TRC files: OpenSim's example walk, round trips, units, gaps, Y-up and malformed files."""

import numpy as np
import pytest

from core.errors import FileFormatError, InputError
from core.formats.trc import read_trc, write_trc
from core.take import Take, up_axis_rotation


def test_reads_the_opensim_walk(shared_data):
    path = shared_data / "trc" / "subject01_walk1.trc"
    take = read_trc(path)
    assert take.xyz.shape == (151, 41, 3)
    assert take.rate == 60.0 and take.first_frame == 1
    assert take.labels[:3] == ["R.ASIS", "L.ASIS", "V.Sacral"]
    assert take.metadata["source_units"] == "mm" and take.metadata["up_axis"] == "+Y"
    # first row of the file, in mm: 617.247620 1055.275020 170.781980
    np.testing.assert_allclose(take.xyz[0, 0], [0.61724762, 1.05527502, 0.17078198], atol=1e-12)
    # the Time column is rounded (0.017 for frame 2); times come from the rate
    np.testing.assert_allclose(take.frame_times()[:3], [0, 1 / 60, 2 / 60])
    # compare every coordinate with an independent parse of the text
    rows = path.read_text().splitlines()[6:]
    values = np.array([[float(v) for v in r.split("\t")[2:] if v] for r in rows if r.strip()])
    np.testing.assert_allclose(take.xyz.reshape(151, -1) * 1000, values, rtol=1e-15)


def test_round_trip_of_the_opensim_walk(shared_data, tmp_path):
    take = read_trc(shared_data / "trc" / "subject01_walk1.trc")
    write_trc(tmp_path / "walk.trc", take)
    back = read_trc(tmp_path / "walk.trc")
    np.testing.assert_array_equal(back.xyz, take.xyz)
    assert back.labels == take.labels and back.rate == take.rate
    assert back.metadata["source_units"] == "m"


def _z_up_take(rng):
    xyz = rng.uniform(-2, 2, (50, 4, 3))
    xyz[rng.random((50, 4)) < 0.2] = np.nan
    xyz[:, 3] = np.nan
    xyz[10, 3] = [0.1, 0.2, 0.3]  # the last marker mostly missing: trailing empty fields
    return Take(xyz=xyz, labels=["A", "B", "C", "D"], rate=119.88, first_frame=3)


def test_round_trip_with_gaps_units_and_axes(tmp_path, rng_seed):
    take = _z_up_take(np.random.default_rng(rng_seed))
    for units in ("m", "mm"):
        path = tmp_path / f"gaps-{units}.trc"
        write_trc(path, take, units=units)
        back = read_trc(path)
        assert back.first_frame == 3 and back.rate == pytest.approx(119.88)
        np.testing.assert_array_equal(back.valid(), take.valid())
        # written Y-up: turning both to Z-up gives the same coordinates
        turned = back.xyz @ up_axis_rotation(back.metadata).T
        np.testing.assert_allclose(turned, take.xyz, rtol=1e-14, atol=1e-15)
        # +Z (Blender) -> +Y (OpenSim): (x, y, z) -> (x, z, -y)
        valid = take.valid()
        np.testing.assert_allclose(
            back.xyz[valid], take.xyz[valid][:, [0, 2, 1]] * [1, 1, -1], atol=1e-15
        )
    write_trc(tmp_path / "raw.trc", take, up_axis=None)
    np.testing.assert_array_equal(read_trc(tmp_path / "raw.trc").xyz, take.xyz)


def test_header_is_opensims(tmp_path):
    take = _z_up_take(np.random.default_rng(1))
    write_trc(tmp_path / "h.trc", take)
    lines = (tmp_path / "h.trc").read_text().split("\n")
    assert lines[0] == "PathFileType\t4\t(X/Y/Z)\th.trc"
    assert lines[1].split("\t") == [
        "DataRate",
        "CameraRate",
        "NumFrames",
        "NumMarkers",
        "Units",
        "OrigDataRate",
        "OrigDataStartFrame",
        "OrigNumFrames",
    ]
    assert lines[2].split("\t") == ["119.88", "119.88", "50", "4", "m", "119.88", "3", "50"]
    assert lines[3] == "Frame#\tTime\tA\t\t\tB\t\t\tC\t\t\tD\t\t\t"
    assert lines[4].startswith("\t\tX1\tY1\tZ1\tX2")
    assert lines[5] == "" and lines[6].startswith("3\t0.000000\t")


def test_malformed_files_are_refused(tmp_path, shared_data):
    good = (shared_data / "trc" / "subject01_walk1.trc").read_text().split("\n")
    cases = {
        "first.trc": (["hello"] + good[1:], "PathFileType"),
        "units.trc": (good[:2] + [good[2].replace("mm", "furlong")] + good[3:], "Units"),
        "rate.trc": (good[:2] + ["x" + good[2]] + good[3:], "DataRate"),
        "value.trc": (good[:7] + [good[7].replace("617", "6x7", 1)] + good[8:], "line 8"),
        "long.trc": (good[:6] + [good[6] + "\t1\t2\t3"] + good[7:], "line 7"),
        "empty.trc": (good[:6], "no data rows"),
    }
    for name, (lines, message) in cases.items():
        (tmp_path / name).write_text("\n".join(lines))
        with pytest.raises(FileFormatError, match=message):
            read_trc(tmp_path / name)
    take = Take(xyz=np.zeros((1, 1, 3)), labels=["a\tb"], rate=1)
    with pytest.raises(InputError, match="tabs"):
        write_trc(tmp_path / "bad.trc", take)
