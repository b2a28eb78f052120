"""2-D ground truth of rendered scenes: probe-ray visibility of marker spheres, truth CSV."""

import numpy as np
import pytest

from core.errors import FileFormatError
from core.synth.image_truth import image_truth, read_image_truth, write_image_truth
from core.synth.scene import scene_cameras, scene_from_dict, scene_markers
from core.synth.sphere_image import sphere_image_centers
from core.synth.sphere_visibility import hidden_fraction, occluder_geometry

CAMERA = np.array([0.0, 0.0, 5.0])


def _parts(shape, dims, T=None):
    return {"p": ((shape, dims), (np.eye(4) if T is None else T)[None])}


def test_a_board_hides_what_is_behind_it_and_nothing_in_front():
    geo = occluder_geometry(_parts("box", (1.0, 1.0, 0.01)), 0)
    X = np.array([[0.0, 0.0, -1.0], [3.0, 0.0, -1.0], [0.0, 0.0, 1.0]])
    assert np.array_equal(hidden_fraction(CAMERA, X, 0.05, geo), [1.0, 0.0, 0.0])


def test_a_capsule_edge_hides_part_of_a_marker():
    geo = occluder_geometry(_parts("capsule", (1.0, 0.05, 0.05)), 0)
    # marker images centred 0.06 m (at the capsule's depth) off the axis: half covered
    X = np.array([[0.0, 0.5, -1.0], [0.072, 0.5, -1.0], [0.3, 0.5, -1.0], [0.0, 1.5, -1.0]])
    h = hidden_fraction(CAMERA, X, 0.05, geo)
    assert h[0] == 1.0 and 0.2 < h[1] < 0.8 and h[2] == 0.0 and h[3] == 0.0


def test_tapered_capsules_follow_their_radii():
    T = np.eye(4)
    T[:3, :3] = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]  # local Y along world X
    geo = occluder_geometry(_parts("capsule", (1.0, 0.2, 0.02), T), 0)
    near_head = [[0.0, 0.15, -0.5]]  # within the 0.2 m head radius (seen from above)
    near_tail = [[1.0, 0.15, -0.5]]  # beside the thin tail
    assert hidden_fraction(CAMERA, near_head, 0.01, geo)[0] == 1.0
    assert hidden_fraction(CAMERA, near_tail, 0.01, geo)[0] == 0.0


def test_markers_hide_markers_and_a_camera_inside_a_marker_sees_nothing():
    geo = occluder_geometry({}, 0)
    X = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    h = hidden_fraction(CAMERA, X, 0.05, geo)
    assert h[0] == 0.0 and h[1] == 1.0 and h[2] == 0.0
    assert hidden_fraction(CAMERA, [CAMERA + 0.01], 0.05, geo)[0] == 1.0


def test_image_truth_rows_and_csv_round_trip(tmp_path):
    scene = scene_from_dict({"cameras": {"ring": {"count": 4}},
                             "objects": [{"type": "scatter", "count": 15, "frames": 2},
                                         {"type": "plate", "poses": 1}]})
    cams = scene_cameras(scene)
    motions = scene_markers(scene, cams)
    truth = image_truth(motions, cams, range(3))
    assert set(truth["frame"]) == {0, 1, 2}
    first = (truth["frame"] == 0) & (truth["camera"] == "cam0")
    X = motions[0][1].markers[0]
    want = sphere_image_centers(cams[0], X, scene.marker_radius)
    names = list(truth["marker"][first])
    idx = [motions[0][1].names.index(n) for n in names]
    assert np.allclose(truth["xy"][first], want[idx])
    assert np.all(truth["hidden"][truth["frame"] < 2] < 1)  # loose markers: no occluders
    plate = truth["frame"] == 2
    seen = {c: truth["hidden"][plate & (truth["camera"] == c)] for c in cams.names}
    # the plate faces two neighbouring cameras; the board hides it from the other two
    assert sum(len(h) == 48 and np.all(h == 0) for h in seen.values()) >= 1
    assert sum(len(h) == 48 and np.all(h == 1) for h in seen.values()) >= 1
    assert np.all(truth["radius_px"] >= truth["minor_px"]) and np.all(truth["minor_px"] > 0)
    write_image_truth(tmp_path / "t.csv", truth)
    back = read_image_truth(tmp_path / "t.csv")
    for key in truth:
        if truth[key].dtype == object:
            assert list(back[key]) == list(truth[key])
        else:
            assert np.allclose(back[key], truth[key], atol=1e-3)
    (tmp_path / "bad.csv").write_text("frame,camera\n")
    with pytest.raises(FileFormatError, match="header"):
        read_image_truth(tmp_path / "bad.csv")
