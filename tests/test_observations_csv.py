"""2-D observations CSV: exact round trip, grouping by frame and camera, malformed files."""

import numpy as np
import pytest

from core.errors import FileFormatError, InputError
from core.formats.observations_csv import Observations2D, read_observations, write_observations


def make_obs(rng, n=500, names=("left", "right", "top"), marker=True, extra=True):
    frame = np.sort(rng.integers(0, 40, size=n))
    camera = rng.integers(0, len(names), size=n)
    xy = rng.uniform(-0.5, 1279.5, size=(n, 2))
    xy[::37, 1] = np.nan  # NaN coordinates are data too
    kw = {}
    if marker:
        kw["marker"] = np.array([f"m{i % 7}" if i % 3 else "" for i in range(n)], dtype=object)
    if extra:
        kw["extra"] = {
            "area": rng.uniform(1, 50, size=n),
            "note": np.array([f"blob {i}" for i in range(n)], dtype=object),
        }
    return Observations2D(frame=frame, camera=camera, xy=xy, camera_names=list(names), **kw)


@pytest.fixture
def rng(rng_seed):
    return np.random.default_rng(rng_seed)


def assert_same(a: Observations2D, b: Observations2D):
    np.testing.assert_array_equal(a.frame, b.frame)
    np.testing.assert_array_equal(a.xy, b.xy)  # bit-exact, NaN where NaN
    assert [a.camera_names[i] for i in a.camera] == [b.camera_names[i] for i in b.camera]
    if a.marker is None:
        assert b.marker is None
    else:
        assert a.marker.tolist() == b.marker.tolist()
    assert list(a.extra) == list(b.extra)
    for k in a.extra:
        np.testing.assert_array_equal(a.extra[k], b.extra[k])


def test_round_trip_is_exact(tmp_path, rng):
    obs = make_obs(rng)
    path = tmp_path / "obs.csv"
    write_observations(path, obs)
    back = read_observations(path)
    assert_same(obs, back)
    assert back.frame.dtype == np.int64 and back.camera.dtype == np.int64
    assert back.xy.dtype == np.float64 and back.extra["area"].dtype == np.float64
    assert back.extra["note"].dtype == object
    # first-appearance order of the names
    first = [obs.camera_names[i] for i in dict.fromkeys(obs.camera.tolist())]
    assert back.camera_names == first
    header = path.read_text().splitlines()[0]
    assert header == "frame,camera,x,y,marker,area,note"


def test_round_trip_without_marker_and_with_awkward_names(tmp_path, rng):
    names = ('cam "A", left', "b\nc", "plain")
    obs = make_obs(rng, n=50, names=names, marker=False, extra=False)
    path = tmp_path / "obs.csv"
    write_observations(path, obs)
    back = read_observations(path)
    assert back.marker is None and back.extra == {}
    assert sorted(back.camera_names) == sorted(names)
    assert_same(obs, back)


def test_spaces_around_fields_are_ignored(tmp_path):
    path = tmp_path / "obs.csv"
    path.write_text("frame, camera, x, y, marker\n 3, left , 1.5 , 2 , m1 \n")
    obs = read_observations(path)
    assert obs.camera_names == ["left"] and obs.marker.tolist() == ["m1"]
    np.testing.assert_array_equal(obs.frame, [3])
    np.testing.assert_array_equal(obs.xy, [[1.5, 2.0]])


def test_empty_observations_round_trip(tmp_path):
    obs = Observations2D(frame=[], camera=[], xy=np.zeros((0, 2)), camera_names=[])
    write_observations(tmp_path / "e.csv", obs)
    back = read_observations(tmp_path / "e.csv")
    assert len(back) == 0 and back.xy.shape == (0, 2) and back.camera_names == []
    assert list(back.by_camera_frame()) == []


def test_hand_written_file(tmp_path):
    path = tmp_path / "plate.csv"
    path.write_text(
        "x, y ,camera,frame,marker,quality\r\n"
        "10.5,20.25,cam2,0,p1,0.9\r\n"
        "\r\n"
        "11,nan,cam1,0,,\r\n"
        "12.5,22,cam2,1,p3,0.7\r\n"
    )
    obs = read_observations(path)
    assert obs.camera_names == ["cam2", "cam1"]
    np.testing.assert_array_equal(obs.frame, [0, 0, 1])
    np.testing.assert_array_equal(obs.camera, [0, 1, 0])
    np.testing.assert_array_equal(obs.xy, [[10.5, 20.25], [11, np.nan], [12.5, 22]])
    assert obs.marker.tolist() == ["p1", "", "p3"]
    np.testing.assert_array_equal(obs.extra["quality"], [0.9, np.nan, 0.7])


def test_grouping_by_frame_and_camera(rng):
    obs = make_obs(rng, n=2000)
    order = ["top", "left", "right", "side"]  # "side" has no points
    seen = 0
    frames = []
    for f, per_cam in obs.by_camera_frame(order):
        frames.append(f)
        assert len(per_cam) == 4 and per_cam[3].shape == (0, 2)
        by_name = obs.points_by_camera(f, order)
        for i, name in enumerate(order):
            sel = (obs.frame == f) & (np.array(obs.camera_names + ["side"])[obs.camera] == name)
            np.testing.assert_array_equal(per_cam[i], obs.xy[sel])  # file order within camera
            np.testing.assert_array_equal(by_name[i], obs.xy[sel])
            seen += len(per_cam[i])
    assert seen == len(obs)
    assert frames == obs.frames().tolist() == sorted(set(obs.frame.tolist()))
    # default order = camera_names; a frame that does not exist gives empty arrays
    assert [a.shape for a in obs.points_by_camera(10_000)] == [(0, 2)] * 3
    sub = obs.for_frame(obs.frames()[1])
    assert np.all(sub.frame == obs.frames()[1]) and sub.camera_names == obs.camera_names
    assert sub.marker.shape == (len(sub),) and sub.extra["area"].shape == (len(sub),)


def test_reorder_cameras(rng):
    obs = make_obs(rng, n=300)
    re = obs.reorder_cameras(["right", "extra", "top", "left"])
    assert re.camera_names == ["right", "extra", "top", "left"]
    assert [re.camera_names[i] for i in re.camera] == [obs.camera_names[i] for i in obs.camera]
    with pytest.raises(InputError, match="not among right, top: left; rename them"):
        obs.reorder_cameras(["right", "top"])
    with pytest.raises(InputError, match="not among front: left, right, top"):
        obs.points_by_camera(0, ["front"])
    with pytest.raises(InputError, match="unique"):
        obs.reorder_cameras(["left", "left", "right", "top"])


@pytest.mark.parametrize(
    "text, message",
    [
        ("frame,cam,x,y\n0,a,1,2\n", "line 1: the header lacks camera"),
        ("frame,camera,x\n0,a,1\n", "line 1: the header lacks y"),
        ("frame,camera,x,y,x\n0,a,1,2,3\n", "column names must be unique"),
        ("", "the header lacks frame, camera, x, y"),
        ("frame,camera,x,y\n0,a,1,2\n1,a,1\n", "line 3: 3 fields, but the header has 4"),
        ("frame,camera,x,y\n0,a,1,2\n1,a,1,2,5\n", "line 3: 5 fields, but the header has 4"),
        ("frame,camera,x,y\n0,a,1,2\n\n1,a,1\n", "line 4: 3 fields"),
        ("frame,camera,x,y\n0,a,1,2\n1,a,abc,2\n", "line 3: x must be a number .or nan.; got 'abc'"),
        ("frame,camera,x,y\n0,a,1,\n", "line 2: y must be a number .or nan.; got ''"),
        ("frame,camera,x,y\n0,a,1,2\n1.5,a,1,2\n", "line 3: frame must be an integer; got '1.5'"),
        ("frame,camera,x,y\n0,a,1,2\n1,,1,2\n", "line 3: empty camera name"),
        ('frame,camera,x,y\n0,"a,b",1,2\n1,a,1\n', "line 3: 3 fields"),
        ('frame,camera,x,y\n0,"a,b",1,2\n1,a,x,2\n', "line 3: x must be a number"),
    ],
)  # fmt: skip
def test_malformed_files_raise_with_line_numbers(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(FileFormatError, match=message) as info:
        read_observations(path)
    assert str(path) in str(info.value)


def test_binary_file_raises(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_bytes(b"\xff\xfe\x00\x81frame")
    with pytest.raises(FileFormatError, match="bad.csv is not UTF-8 text") as info:
        read_observations(path)
    assert isinstance(info.value, InputError)  # a file that cannot be read as text


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(xy=np.zeros((3, 3))), r"xy must have shape \(N, 2\); got shape \(3, 3\)"),
        (dict(frame=[0, 1]), r"frame must have shape \(3,\) like xy; got shape \(2,\)"),
        (dict(frame=[0, 1.5, 2]), "frame must hold integers"),
        (dict(camera=[0, 1, 2]), "camera indices must be in 0..1"),
        (dict(camera_names=["a", "a"]), "camera_names must be unique"),
        (dict(marker=["a"]), r"marker must have shape \(3,\)"),
        (dict(extra={"q": [1, 2]}), r"extra column 'q' must have shape \(3,\)"),
        (dict(extra={"x": [1, 2, 3]}), "clashes with a standard column"),
    ],
)
def test_observations_validate_their_arrays(kw, message):
    args = dict(frame=[0, 0, 1], camera=[0, 1, 0], xy=np.zeros((3, 2)), camera_names=["a", "b"])
    args.update(kw)
    with pytest.raises(InputError, match=message):
        Observations2D(**args)


def test_arrays_are_read_only(rng):
    obs = make_obs(rng, n=10)
    with pytest.raises(ValueError):
        obs.xy[0, 0] = 1.0


def test_failed_write_leaves_existing_file_untouched(tmp_path, rng, monkeypatch):
    path = tmp_path / "obs.csv"
    write_observations(path, make_obs(rng, n=20))
    before = path.read_bytes()
    import os

    def failing_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk full"):
        write_observations(path, make_obs(rng, n=30))
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["obs.csv"]
    with pytest.raises(InputError, match="needs Observations2D"):
        write_observations(path, {"frame": []})
