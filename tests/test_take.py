"""The in-memory take, the up-axis rotation, unique labels and the marker-file dispatch."""

import numpy as np
import pytest

from core.errors import FileFormatError, InputError
from core.formats.markers3d import SUPPORTED, read_markers, write_markers
from core.take import Analog, Event, ForcePlatform, Take, unique_labels, up_axis_rotation


def _take(n_frames=4, n_markers=3, **kwargs):
    xyz = np.arange(n_frames * n_markers * 3, dtype=float).reshape(n_frames, n_markers, 3)
    return Take(xyz=xyz, labels=[f"m{i}" for i in range(n_markers)], rate=50.0, **kwargs)


def test_defaults_and_gaps():
    xyz = np.ones((3, 2, 3))
    xyz[1, 0, 2] = np.nan  # one NaN coordinate makes the whole sample missing
    take = Take(xyz=xyz, labels=["a", "b"], rate=10, first_frame=5)
    assert np.isnan(take.xyz[1, 0]).all()
    np.testing.assert_array_equal(take.valid(), [[True, True], [False, True], [True, True]])
    assert np.isnan(take.residual[1, 0]) and take.residual[0, 0] == 0
    np.testing.assert_array_equal(take.frame_numbers(), [5, 6, 7])
    np.testing.assert_allclose(take.frame_times(), [0.0, 0.1, 0.2])
    assert take.camera_mask is None and take.cameras.dtype == np.int64


def test_select_markers_reorders_every_array():
    take = _take(residual=np.arange(12.0).reshape(4, 3), camera_mask=np.full((4, 3), 3))
    sub = take.select_markers(["m2", "m0"])
    assert sub.labels == ["m2", "m0"]
    np.testing.assert_array_equal(sub.xyz, take.xyz[:, [2, 0]])
    np.testing.assert_array_equal(sub.residual, take.residual[:, [2, 0]])
    assert sub.camera_mask.shape == (4, 2)
    with pytest.raises(InputError, match="no markers"):
        take.select_markers(["zz"])


def test_marker_labels_skip_model_outputs():
    take = _take(metadata={"non_marker_labels": ["m1"]})
    assert take.marker_labels() == ["m0", "m2"]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(xyz=np.zeros((4, 3))), r"\(F, K, 3\); got shape \(4, 3\)"),
        (dict(labels=["a", "a", "b"]), "unique"),
        (dict(labels=["a", "b"]), "one entry per marker"),
        (dict(rate=0), "positive"),
        (dict(residual=np.zeros((4, 2))), r"residual must have shape \(4, 3\)"),
        (dict(cameras=np.full((4, 3), 1.5)), "integers"),
    ],
)
def test_invalid_input_names_the_problem(kwargs, message):
    args = dict(xyz=np.zeros((4, 3, 3)), labels=["a", "b", "c"], rate=10)
    args.update(kwargs)
    with pytest.raises(InputError, match=message):
        Take(**args)


def test_unique_labels():
    assert unique_labels(["RKNE", "LKNE", "RKNE", "", "RKNE_2"]) == [
        "RKNE",
        "LKNE",
        "RKNE_3",
        "M004",
        "RKNE_2",
    ]


def test_unique_labels_never_collide_and_are_stable():
    labels = ["A", "A", "A_2", "", "A", "M004", "", "A_3"]
    unique = unique_labels(labels)
    assert unique == ["A", "A_4", "A_2", "M004_2", "A_5", "M004", "M007", "A_3"]
    assert len(set(unique)) == len(labels)
    first = [i for i, lab in enumerate(labels) if lab and labels.index(lab) == i]
    assert [unique[i] for i in first] == [labels[i] for i in first]  # the first keeps its name
    assert unique_labels(unique) == unique  # unique labels stay as they are
    assert unique_labels(labels) == unique  # the same labels, the same names
    assert not any("." in name for name in unique)  # never like Blender's ".001"


def test_the_take_carries_analog_platforms_and_events():
    analog = Analog(samples=np.arange(40.0).reshape(20, 2), labels=["Fz", "EMG"], rate=250.0,
                    units=["N", "V"])
    platform = ForcePlatform(type=2, corners=np.zeros((4, 3)), origin=[0, 0, -0.04],
                             channels=[0])
    events = [Event(label="Foot Off", context="Left", time=0.06),
              Event(label="Foot Strike", context="Left", time=0.02)]
    take = _take(analog=analog, force_platforms=[platform], events=events, first_frame=3)
    assert [e.label for e in take.events] == ["Foot Strike", "Foot Off"]  # in time order
    np.testing.assert_allclose(take.event_frames(), [2.0, 4.0])  # 1 + time * rate
    assert take.events[0].name == "Left Foot Strike" and Event(label="", time=0).name == "event"
    np.testing.assert_allclose(take.analog.times()[:3], [0, 0.004, 0.008])
    assert take.analog.scales is None and list(take.analog.offsets) == [0, 0]
    sub = take.select_markers(["m1"])
    assert sub.analog is take.analog and sub.force_platforms == take.force_platforms
    assert sub.events == take.events
    with pytest.raises(InputError, match="one entry per analog channel"):
        Analog(samples=np.zeros((3, 2)), labels=["a"], rate=10)
    with pytest.raises(InputError, match="positive number of Hz"):
        Analog(samples=np.zeros((3, 1)), labels=["a"], rate=0)
    with pytest.raises(InputError, match="units must have one entry per channel"):
        Analog(samples=np.zeros((3, 1)), labels=["a"], rate=1, units=["V", "V"])
    with pytest.raises(InputError, match="0-based"):
        ForcePlatform(type=2, corners=np.zeros((4, 3)), origin=np.zeros(3), channels=[-1])
    with pytest.raises(InputError, match="uses analog channels"):
        _take(analog=analog, force_platforms=[ForcePlatform(
            type=2, corners=np.zeros((4, 3)), origin=np.zeros(3), channels=[2])])
    with pytest.raises(InputError, match="core.take.Event"):
        _take(events=["heel strike"])


@pytest.mark.parametrize("axis", ["+X", "-X", "+Y", "-Y", "+Z", "-Z"])
def test_up_axis_rotation_maps_the_vertical_to_z(axis):
    rotation = up_axis_rotation({"up_axis": axis})
    vertical = np.zeros(3)
    vertical["XYZ".index(axis[1])] = 1.0 if axis[0] == "+" else -1.0
    np.testing.assert_allclose(rotation @ vertical, [0, 0, 1])
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3))
    assert np.linalg.det(rotation) == pytest.approx(1.0)


def test_up_axis_rotation_of_opensim_y_up():
    # OpenSim: X forward, Y up, Z right -> Blender: X forward, Z up, Y left
    np.testing.assert_allclose(up_axis_rotation("+Y") @ [1, 2, 3], [1, -3, 2])
    np.testing.assert_allclose(up_axis_rotation({"y_screen": "+Y"}), up_axis_rotation("Y"))
    np.testing.assert_allclose(up_axis_rotation({}), np.eye(3))
    with pytest.raises(InputError, match="one of"):
        up_axis_rotation("up")


@pytest.mark.parametrize("suffix", sorted(SUPPORTED))
def test_markers_dispatch_by_extension(tmp_path, suffix):
    take = _take(n_frames=6, residual=np.full((6, 3), 0.5), cameras=np.full((6, 3), 3))
    path = tmp_path / f"take{suffix.upper()}"
    write_markers(path, take)
    back = read_markers(path, **({"rate": 50.0} if suffix == ".csv" else {}))
    assert back.labels == take.labels and back.rate == take.rate
    np.testing.assert_allclose(
        back.xyz @ up_axis_rotation(back.metadata).T, take.xyz, rtol=1e-6, atol=1e-9
    )
    assert back.metadata["source_format"] == suffix[1:]


def test_markers_refuse_unknown_extensions(tmp_path):
    with pytest.raises(FileFormatError, match=r"\.c3d, \.trc, \.csv"):
        read_markers(tmp_path / "take.bvh")
    with pytest.raises(InputError, match="unknown extension"):
        write_markers(tmp_path / "take.fbx", _take())
    with pytest.raises(FileNotFoundError):
        read_markers(tmp_path / "absent.c3d")
