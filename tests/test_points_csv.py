"""Points CSV (frame,marker,x,y,z,residual,cameras): round trips, layout, unlabelled rows,
rates and malformed files."""

import numpy as np
import pytest

from core.errors import FileFormatError
from core.formats.points_csv import COLUMNS, DEFAULT_RATE, read_points_csv, write_points_csv
from core.take import Take


def _take(rng, n_frames=40, n_markers=5):
    xyz = rng.normal(size=(n_frames, n_markers, 3))
    xyz[rng.random((n_frames, n_markers)) < 0.2] = np.nan
    xyz[:2] = np.nan  # empty first frames: the range must survive
    xyz[-1] = np.nan
    residual = rng.uniform(0, 1, (n_frames, n_markers))
    residual[rng.random((n_frames, n_markers)) < 0.1] = np.nan  # unknown
    cameras = rng.integers(2, 8, (n_frames, n_markers))
    labels = ["LASI", "17", "a,b", 'say "hi"', "RKNE"][:n_markers]
    return Take(
        xyz=xyz, labels=labels, rate=100.0, first_frame=11, residual=residual, cameras=cameras
    )


def test_round_trip_is_exact(tmp_path, rng_seed):
    take = _take(np.random.default_rng(rng_seed))
    path = tmp_path / "points.csv"
    write_points_csv(path, take)
    back = read_points_csv(path, rate=100.0)
    assert back.labels == take.labels
    assert back.first_frame == 11 and back.n_frames == take.n_frames
    np.testing.assert_array_equal(back.xyz, take.xyz)
    np.testing.assert_array_equal(back.residual, take.residual)
    np.testing.assert_array_equal(back.cameras, take.cameras)
    assert back.rate == 100.0 and "rate_assumed" not in back.metadata


def test_layout_is_long_format(tmp_path):
    xyz = np.array([[[0.5, 0.25, 1.0], [np.nan] * 3], [[0.5, 0.25, 1.125], [1.0, 2.0, 3.0]]])
    take = Take(
        xyz=xyz,
        labels=["A", "7"],
        rate=50,
        residual=[[0.2, 0], [0.0, 1.5]],
        cameras=[[3, 0], [0, 2]],
    )
    write_points_csv(tmp_path / "p.csv", take)
    assert (tmp_path / "p.csv").read_text().splitlines() == [
        ",".join(COLUMNS),
        "1,A,0.5,0.25,1.0,0.2,3",
        "1,7,nan,nan,nan,nan,0",
        "2,A,0.5,0.25,1.125,0.0,0",
        "2,7,1.0,2.0,3.0,1.5,2",
    ]


def test_reads_free_column_order_unlabelled_points_and_time(tmp_path):
    (tmp_path / "p.csv").write_text(
        "marker,z,y,x,frame,time,cameras,residual\n"
        "A,3,2,1,5,0.10,4,0.5\n"
        ",9,8,7,5,0.10,2,0.25\n"
        "B,6,5,4,7,0.14,3,\n"
    )
    take = read_points_csv(tmp_path / "p.csv")
    assert take.labels == ["A", "B"] and take.first_frame == 5 and take.n_frames == 3
    assert take.rate == pytest.approx(50.0)
    np.testing.assert_array_equal(take.xyz[0, 0], [1, 2, 3])
    np.testing.assert_array_equal(take.xyz[2, 1], [4, 5, 6])
    assert not take.valid()[1].any()
    assert np.isnan(take.residual[2, 1]) and take.cameras[2, 1] == 3
    unlabelled = take.metadata["unlabelled"]
    np.testing.assert_array_equal(unlabelled["xyz"], [[7, 8, 9]])
    np.testing.assert_array_equal(unlabelled["frame"], [5])
    write_points_csv(tmp_path / "q.csv", take)
    again = read_points_csv(tmp_path / "q.csv", rate=take.rate)
    np.testing.assert_array_equal(again.metadata["unlabelled"]["xyz"], [[7, 8, 9]])
    np.testing.assert_array_equal(again.xyz, take.xyz)


def test_without_time_the_rate_is_assumed(tmp_path):
    (tmp_path / "p.csv").write_text("frame,marker,x,y,z\n0,A,1,2,3\n")
    take = read_points_csv(tmp_path / "p.csv")
    assert take.rate == DEFAULT_RATE and take.metadata["rate_assumed"]
    assert np.isnan(take.residual[0, 0]) and take.cameras[0, 0] == 0


def test_y_up_takes_are_written_z_up(tmp_path):
    take = Take(xyz=[[[1.0, 2.0, 3.0]]], labels=["A"], rate=1, metadata={"up_axis": "+Y"})
    write_points_csv(tmp_path / "p.csv", take)
    back = read_points_csv(tmp_path / "p.csv", rate=1)
    np.testing.assert_array_equal(back.xyz[0, 0], [1.0, -3.0, 2.0])
    assert back.metadata["up_axis"] == "+Z"


@pytest.mark.parametrize(
    "text, message",
    [
        ("frame,x,y,z\n1,1,2,3\n", "lacks marker"),
        ("frame,marker,x,y,z\n1,A,1,2\n", "line 2: 4 fields"),
        ("frame,marker,x,y,z\n1.5,A,1,2,3\n", "line 2: frame must be an integer"),
        ("frame,marker,x,y,z\n1,A,1,two,3\n", "line 2: y must be a number"),
        ("frame,marker,x,y,z\n1,A,1,2,3\n1,A,1,2,3\n", "line 3: marker 'A' appears twice"),
        ("frame,marker,x,y,z\n", "no data rows"),
    ],
)
def test_malformed_files_are_refused(tmp_path, text, message):
    (tmp_path / "bad.csv").write_text(text)
    with pytest.raises(FileFormatError, match=message):
        read_points_csv(tmp_path / "bad.csv")
