"""Calibration TOML: exact round trip, aniposelib / Pose2Sim files, malformed input, atomicity."""

import os
import tomllib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import core
from core.camera.model import Camera, CameraSet
from core.errors import FileFormatError, InputError
from core.formats.calibration_toml import (
    calibration_from_dict,
    load_calibration,
    save_calibration,
)


def random_set(rng, n=3, **metadata) -> CameraSet:
    cams = []
    for i in range(n):
        fx = rng.uniform(900, 1800)
        K = [[fx, 0, rng.uniform(600, 680)], [0, fx * rng.uniform(0.99, 1.01), rng.uniform(480, 540)],
             [0, 0, 1]]  # fmt: skip
        dist = rng.normal(scale=[0.1, 0.05, 1e-3, 1e-3, 0.01])
        R = Rotation.random(random_state=rng).as_matrix()
        cams.append(Camera(f"cam{i}", (1280, 1024), K, dist, R, rng.uniform(-5, 5, size=3)))
    return CameraSet(cams, metadata)


@pytest.fixture
def rng(rng_seed):
    return np.random.default_rng(rng_seed)


def assert_same_cameras(a: CameraSet, b: CameraSet, atol=1e-12):
    assert a.names == b.names
    for ca, cb in zip(a, b, strict=True):
        assert ca.size == cb.size
        for field in ("K", "dist", "R", "t"):
            np.testing.assert_allclose(getattr(cb, field), getattr(ca, field), rtol=0, atol=atol)


def test_round_trip_is_exact(tmp_path, rng):
    metadata = dict(
        method="plate",
        reprojection_rms_px=np.array([[0.051, 0.049], [0.06, 0.055], [0.047, 0.05]]),
        observations=np.array([480, 512, 390], dtype=np.int64),
        coverage=np.float64(0.83),
        length_rms_mm=0.12,
        length_bias_mm=-0.01,
        one_in=np.int32(41667),
        rejected={"cam1": [3, 17]},
        note="synthetic",
        adjusted=np.bool_(True),
        not_known=None,
    )
    cs = random_set(rng, **metadata)
    path = tmp_path / "calibration.toml"
    save_calibration(path, cs)
    back = load_calibration(path)
    assert_same_cameras(cs, back)
    md = back.metadata
    assert md["units"] == "m" and md["method"] == "plate" and "T" in md["created"]
    np.testing.assert_array_equal(md["reprojection_rms_px"], metadata["reprojection_rms_px"])
    assert md["observations"] == [480, 512, 390] and md["one_in"] == 41667
    assert md["coverage"] == 0.83 and md["length_bias_mm"] == -0.01
    assert md["rejected"] == {"cam1": [3, 17]} and md["adjusted"] is True
    assert "not_known" not in md
    # saving what was loaded keeps everything, the creation time included
    save_calibration(tmp_path / "again.toml", back)
    again = load_calibration(tmp_path / "again.toml")
    assert_same_cameras(back, again, atol=1e-14)
    assert again.metadata == back.metadata


def test_file_layout_is_what_aniposelib_and_pose2sim_read(tmp_path, rng):
    path = tmp_path / "c.toml"
    save_calibration(path, random_set(rng, n=12))
    doc = tomllib.loads(path.read_text())
    # aniposelib's CameraGroup.load: sorted keys, every one but "metadata" is a camera
    keys = [k for k in sorted(doc) if k != "metadata"]
    assert keys == [f"cam_{i:02d}" for i in range(12)] == [k for k in doc if k != "metadata"]
    for k in keys:
        cam = doc[k]
        assert set(cam) == {"name", "size", "matrix", "distortions", "rotation", "translation",
                            "fisheye"}  # fmt: skip
        assert isinstance(cam["size"][0], int) and len(cam["distortions"]) == 5
        assert cam["fisheye"] is False
    assert doc["metadata"]["units"] == "m" and doc["metadata"]["method"] == "unknown"
    assert load_calibration(path).names == [f"cam{i}" for i in range(12)]
    assert load_calibration(path, order="sorted").names == [f"cam{i}" for i in range(12)]


def test_core_exports_the_loader():
    assert core.load_calibration is load_calibration and core.save_calibration is save_calibration


ANIPOSE_FILE = """\
[cam_0]
name = "A"
size = [ 1920, 1080,]
matrix = [ [ 1500.5, 0.0, 959.5,], [ 0.0, 1502.0, 539.5,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.21, 0.09, 0.0, 0.0, 0.0,]
rotation = [ 0.1, -0.2, 0.05,]
translation = [ 120.0, -35.5, 2400.0,]

[cam_1]
name = "B"
size = [ 1920, 1080,]
matrix = [ [ 1490.0, 0.0, 961.0,], [ 0.0, 1490.0, 541.0,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.2, 0.0, 0.0, 0.0, 0.0,]
rotation = [ 0.0, 1.2, 0.0,]
translation = [ -800.0, 10.0, 2000.0,]

[cam_10]
name = "K"
size = [ 640, 480,]
matrix = [ [ 500.0, 0.0, 319.5,], [ 0.0, 500.0, 239.5,], [ 0.0, 0.0, 1.0,],]
distortions = [ 0.0, 0.0, 0.0, 0.0, 0.0,]
rotation = [ 0.0, 0.0, 0.0,]
translation = [ 0.0, 0.0, 1000.0,]

[cam_2]
name = "C"
size = [ 640, 480,]
matrix = [ [ 500.0, 0.0, 319.5,], [ 0.0, 500.0, 239.5,], [ 0.0, 0.0, 1.0,],]
distortions = [ 0.0, 0.0, 0.0, 0.0, 0.0,]
rotation = [ 0.0, 0.0, 0.0,]
translation = [ 0.0, 0.0, 1500.0,]

[metadata]
adjusted = true
error = 0.66
"""


def test_aniposelib_file_loads_in_file_or_sorted_order_and_mm(tmp_path):
    path = tmp_path / "calibration.toml"
    path.write_text(ANIPOSE_FILE)
    cs = load_calibration(path, units="mm")
    assert cs.names == ["A", "B", "K", "C"]
    assert load_calibration(path, order="sorted").names == ["A", "B", "K", "C"]
    np.testing.assert_allclose(cs["A"].t, [0.12, -0.0355, 2.4], rtol=1e-15)
    np.testing.assert_allclose(cs["A"].rvec, [0.1, -0.2, 0.05], atol=1e-15)
    np.testing.assert_array_equal(cs["A"].K, [[1500.5, 0, 959.5], [0, 1502, 539.5], [0, 0, 1]])
    assert cs["A"].size == (1920, 1080) and cs["A"].dist[0] == -0.21
    assert cs.metadata == {"adjusted": True, "error": 0.66, "units": "m", "source_units": "mm"}
    # without a units keyword and without [metadata] units the file is taken as metres
    np.testing.assert_allclose(load_calibration(path)["A"].t, [120.0, -35.5, 2400.0])


def test_order_sorted_follows_aniposelib():
    reordered = ANIPOSE_FILE.replace("[cam_0]", "[cam_3]")  # sorted: cam_1, cam_10, cam_2, cam_3
    doc = tomllib.loads(reordered)
    assert calibration_from_dict(doc).names == ["A", "B", "K", "C"]
    assert calibration_from_dict(doc, order="sorted").names == ["B", "K", "C", "A"]
    with pytest.raises(InputError, match="order must be one of file, sorted"):
        calibration_from_dict(doc, order="name")


POSE2SIM_FILE = """\
[cam_01]
name = "cam_01"
size = [ 1088.0, 1920.0]
matrix = [ [ 1676.7, 0.0, 543.3], [ 0.0, 1675.9, 962.1], [ 0.0, 0.0, 1.0]]
distortions = [ -0.0456, 0.0911, -0.0011, 0.0003]
rotation = [ 1.6708, 1.1283, -0.7082]
translation = [ 0.6093, 0.5469, 5.3512]
fisheye = false

[front]
name = "front"
size = [ 1088.0, 1920.0]
matrix = [ [ 1681.2, 0.0, 541.0], [ 0.0, 1680.7, 958.5], [ 0.0, 0.0, 1.0]]
distortions = [ -0.0412, 0.0621, -0.0005, 0.0002]
rotation = [ 1.1755, 1.8473, -1.2373]
translation = [ -0.2214, 0.9172, 3.6311]
fisheye = false

[capture_volume]
size = [ 2.0, 2.0, 2.0]

[metadata]
adjusted = false
error = 0.0
"""


def test_pose2sim_file_loads(tmp_path):
    path = tmp_path / "Calib_scene.toml"
    path.write_text(POSE2SIM_FILE)
    cs = load_calibration(path)
    assert cs.names == ["cam_01", "front"]
    cam = cs["cam_01"]
    assert cam.size == (1088, 1920)
    np.testing.assert_array_equal(cam.dist, [-0.0456, 0.0911, -0.0011, 0.0003, 0.0])
    np.testing.assert_allclose(cam.t, [0.6093, 0.5469, 5.3512])
    np.testing.assert_allclose(cam.rvec, [1.6708, 1.1283, -0.7082], atol=1e-12)
    assert cs.metadata["adjusted"] is False and cs.metadata["units"] == "m"


def test_missing_name_falls_back_to_table_name(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(POSE2SIM_FILE.replace('name = "front"\n', ""))
    assert load_calibration(path).names == ["cam_01", "front"]


def test_units_from_metadata_and_override(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(POSE2SIM_FILE.replace("[metadata]\n", '[metadata]\nunits = "cm"\n'))
    np.testing.assert_allclose(load_calibration(path)["front"].t, [-0.002214, 0.009172, 0.036311])
    np.testing.assert_allclose(
        load_calibration(path, units="m")["front"].t, [-0.2214, 0.9172, 3.6311]
    )
    with pytest.raises(InputError, match="units must be one of m, cm, mm; got 'inch'"):
        load_calibration(path, units="inch")
    path.write_text(POSE2SIM_FILE.replace("[metadata]\n", '[metadata]\nunits = "ft"\n'))
    with pytest.raises(FileFormatError, match="units = 'ft' is not one of m, cm, mm"):
        load_calibration(path)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda s: s.replace("translation = [ -0.2214, 0.9172, 3.6311]\n", ""),
         r"\[front\] has no 'translation'"),
        (lambda s: s.replace("[ 0.0, 0.0, 1.0]]\ndistortions = [ -0.0412",
                             "]\ndistortions = [ -0.0412"),
         r"\[front\] matrix must have shape \(3, 3\); got shape \(2, 3\)"),
        (lambda s: s.replace("[ 0.0, 1680.7, 958.5]", "[ 0.0, 1680.7]"),
         r"\[front\] matrix must be numbers"),
        (lambda s: s.replace("rotation = [ 1.1755", "rotation = [ nan"),
         r"\[front\] rotation must be finite"),
        (lambda s: s.replace("translation = [ 0.6093", "translation = [ inf"),
         r"\[cam_01\] translation must be finite"),
        (lambda s: s.replace("distortions = [ -0.0412, 0.0621, -0.0005, 0.0002]",
                             "distortions = [ -0.0412, 0.0621]"),
         r"\[front\] distortions must have shape \(4,\) or \(5,\)"),
        (lambda s: s.replace('size = [ 1088.0, 1920.0]\nmatrix = [ [ 1681.2',
                             'size = [ 1088.5, 1920.0]\nmatrix = [ [ 1681.2'),
         r"\[front\] size must be two positive integers"),
        (lambda s: s.replace('size = [ 1088.0, 1920.0]\nmatrix = [ [ 1681.2',
                             'size = [ "1088", "1920"]\nmatrix = [ [ 1681.2'),
         r"\[front\] size must be numbers"),
        (lambda s: s.replace("[ 0.0, 0.0, 1.0]]\ndistortions = [ -0.0412",
                             "[ 0.0, 0.0, 2.0]]\ndistortions = [ -0.0412"),
         r"\[front\]: camera 'front': K must be"),
        (lambda s: s.replace('name = "front"', 'name = "cam_01"'), "repeated: cam_01"),
        (lambda s: s.replace("fisheye = false\n\n[capture", "fisheye = true\n\n[capture"),
         r"\[front\] is a fisheye camera"),
        (lambda s: "[metadata]\nerror = 1.0\n", "no camera tables found"),
        (lambda s: "this is not TOML at all\n{]", "not valid TOML"),
        (lambda s: s.replace("[front]", "[front"), "not valid TOML"),
    ],
)  # fmt: skip
def test_malformed_files_raise_file_format_error(tmp_path, edit, message):
    path = tmp_path / "bad.toml"
    text = edit(POSE2SIM_FILE)
    assert text != POSE2SIM_FILE
    path.write_text(text)
    with pytest.raises(FileFormatError, match=message) as info:
        load_calibration(path)
    assert str(path) in str(info.value)


def test_binary_file_raises_file_format_error(tmp_path):
    path = tmp_path / "image.toml"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00")
    with pytest.raises(FileFormatError, match="image.toml is not UTF-8 text") as info:
        load_calibration(path)
    assert isinstance(info.value, InputError)  # a file that cannot be read as text


def test_failed_save_leaves_existing_file_untouched(tmp_path, rng, monkeypatch):
    path = tmp_path / "calibration.toml"
    good = random_set(rng, method="dlt")
    save_calibration(path, good)
    before = path.read_bytes()
    os.chmod(path, 0o640)

    with pytest.raises(InputError, match=r"metadata entry metadata.solver is a object"):
        save_calibration(path, good.replace(solver=object()))
    with pytest.raises(InputError, match="holds None inside a list"):
        save_calibration(path, good.replace(per_camera=[1.0, None]))
    with pytest.raises(InputError, match="TOML table keys must be strings"):
        save_calibration(path, good.replace(by_index={3: 1.0}))

    def failing_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk full"):
        save_calibration(path, random_set(rng))
    monkeypatch.undo()

    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.toml"], "no temp files"
    save_calibration(path, random_set(rng))
    assert path.read_bytes() != before and (path.stat().st_mode & 0o777) == 0o640


def test_save_rejects_non_camera_sets(tmp_path):
    with pytest.raises(InputError, match="needs a CameraSet"):
        save_calibration(tmp_path / "x.toml", [1, 2])
