"""The Helen Hayes mapping (assets/mappings/helen_hayes.toml) on a real walking trial.

gait-raw.c3d (Vicon, 50 Hz, 142 frames) is a Helen Hayes lower-body walk along +X: SACR,
LASI/RASI, thigh and tibial wands, knee, ankle and toe markers (the heel, KAD and medial
ankle labels are present but never seen). The figure is built in its rest (T-)pose, placed on
the pelvis markers of the calibration frame and solved with ``primas.solve_markers``; the
solver's rest calibration takes each bone's rest to be the subject's posture on that frame,
so joint angles are measured relative to it and only their ranges over the gait cycle are
checked against normal-gait values (knee ~60°, hip ~40°; Perry, Gait Analysis, 1992).
"""

import sys

import numpy as np
import pytest
from scipy.signal import find_peaks
from scipy.spatial.transform import Rotation

from core.formats.markers3d import read_markers
from core.rig import check_mapping, load_mapping
from core.rig.figure import load_figure
from core.rig.solve import Skeleton

pytestmark = pytest.mark.blender

NAME = "PRIMAS figure"
PELVIS = ("LASI", "RASI", "SACR")


def _needs(mapping, skeleton):
    """Bone → every marker its keyed rotation depends on.

    A rigid or two-marker-aim bone is placed by its own markers; any other bone also needs
    its parent's placement; a rotation relative to the parent needs both placements.
    """
    placed, keyed = {}, {}
    for name, parent in zip(skeleton.names, skeleton.parent_names, strict=True):
        entry = mapping.get(name)
        own = set(entry.all_markers())
        alone = entry.solve == "rigid" or (entry.solve == "aim" and len(entry.markers) == 2)
        placed[name] = own if alone or parent is None else own | placed[parent]
        keyed[name] = placed[name] | (placed[parent] if parent else set())
    return keyed


@pytest.fixture
def gait_file(shared_data):
    path = shared_data / "c3d" / "gait-raw.c3d"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    return path


def test_the_mapping_fits_the_file_and_the_figure(gait_file):
    mapping = load_mapping("helen_hayes")
    skeleton = Skeleton.from_figure(load_figure())
    take = read_markers(gait_file)
    check_mapping(mapping, bones=skeleton.names, parents=skeleton.parent_names,
                  labels=take.labels)
    assert set(mapping.markers) <= set(take.labels)
    assert mapping.get("pelvis").markers == PELVIS


def _place_on_pelvis(obj, figure, markers):
    """Put the rest figure's pelvis head on the pelvis markers' centroid, facing their way."""
    lasi, rasi, sacr = markers
    forward = (lasi + rasi) / 2 - sacr
    forward[2] = 0.0
    forward /= np.linalg.norm(forward)
    up = np.array([0.0, 0.0, 1.0])
    rotation = np.column_stack([np.cross(up, forward), -forward, up])  # figure faces -Y
    matrix = np.eye(4)
    matrix[:3, :3] = rotation
    matrix[:3, 3] = np.mean(markers, axis=0) - rotation @ figure.rest[0, :3, 3]
    obj.matrix_world = matrix.T.tolist()  # mathutils takes rows
    return matrix


def test_helen_hayes_solves_the_real_walk(addon, bpy_module, empty_scene, gait_file):
    bpy = bpy_module
    importer = sys.modules[f"{addon}.primas_addon.importer"]
    bake = sys.modules[f"{addon}.primas_addon.bake"]
    assert bpy.ops.primas.import_markers(filepath=str(gait_file)) == {"FINISHED"}
    collection = bpy.data.collections[gait_file.stem]
    frames, labels, xyz = importer.collection_positions(collection)
    column = {label: k for k, label in enumerate(labels)}
    mapping = load_mapping("helen_hayes")
    present = np.isfinite(xyz[:, [column[m] for m in mapping.markers]]).all(axis=(1, 2))
    static = int(np.flatnonzero(present)[0])  # the first frame with every mapped marker

    assert bpy.ops.primas.build_figure(name=NAME, animate=False) == {"FINISHED"}
    obj = bpy.data.objects[NAME]
    figure = load_figure()
    pelvis_xyz = xyz[:, [column[m] for m in PELVIS]]
    placed = _place_on_pelvis(obj, figure, pelvis_xyz[static])
    result = bpy.ops.primas.solve_markers(armature=NAME, markers=collection.name,
                                          mapping="helen_hayes",
                                          static_frame=int(frames[static]))
    assert result == {"FINISHED"}

    # Keys: every bone on exactly the frames where its (and its ancestors') markers are seen.
    skeleton = Skeleton.from_figure(figure)
    bag = bake.channelbag_of(obj)
    for name, needed in _needs(mapping, skeleton).items():
        seen = np.isfinite(xyz[:, [column[m] for m in needed]]).all(axis=(1, 2))
        path = f'pose.bones["{name}"].rotation_quaternion'
        keyed, _ = bake.read_fcurve(bag.fcurves.find(path, index=0))
        np.testing.assert_array_equal(keyed, frames[seen], err_msg=name)
    assert present.sum() >= 100  # the whole walk but its last frames (ASIS lost)

    # Evaluate the baked action where every mapped marker is seen.
    rows = np.flatnonzero(present)
    scene = bpy.context.scene
    quats, heads = {n: [] for n in ("thigh_L", "thigh_R", "shin_L", "shin_R")}, []
    for row in rows:
        scene.frame_set(int(frames[row]))
        for name, out in quats.items():
            out.append(np.array(obj.pose.bones[name].rotation_quaternion))
        heads.append(np.array(obj.pose.bones["pelvis"].head))
    flexion = {}  # signed rotation about the bone's local X (the hinge axis), degrees
    for name, q in quats.items():
        wxyz = np.array(q)
        euler = Rotation.from_quat(wxyz[:, [1, 2, 3, 0]]).as_euler("XZY", degrees=True)
        flexion[name] = euler[:, 0]
    ranges = {n: float(np.ptp(a)) for n, a in flexion.items()}
    print("flexion ranges (deg):", {n: round(r, 1) for n, r in ranges.items()})
    for side in "LR":
        assert 45.0 < ranges[f"shin_{side}"] < 80.0, ranges  # knee: ~60° in normal gait
        assert 25.0 < ranges[f"thigh_{side}"] < 60.0, ranges  # hip: ~40° in normal gait
        # Knee flexion dominates the knee's rotation (a hinge, not a tumbling bone); wand
        # markers give the thigh and shank rolls some cross-talk (measured: ~15° at most).
        total = np.degrees(Rotation.from_quat(np.array(quats[f"shin_{side}"])[:, [1, 2, 3, 0]])
                           .magnitude())
        off_axis = np.max(total - np.abs(flexion[f"shin_{side}"]))
        print(f"knee {side}: rotation beyond flexion at most {off_axis:.1f} deg")
        assert off_axis < 20.0

    # The knees swing in turn: a stride of a plausible time, the other knee half a stride
    # later (frames are consecutive here: `present` is one run from the first frame).
    assert np.all(np.diff(rows) == 1)
    peaks = {}
    for side in "LR":
        knee = flexion[f"shin_{side}"]
        knee = knee * np.sign(knee[np.argmax(np.abs(knee))])  # flexion positive
        peaks[side], _ = find_peaks(knee, height=knee.min() + 0.6 * np.ptp(knee), distance=15)
    rate = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    stride = np.concatenate([np.diff(peaks["L"]), np.diff(peaks["R"])]) / rate
    first, second = sorted((peaks["L"], peaks["R"]), key=lambda p: p[0])
    lag = (second[0] - first[0]) / rate
    print(f"knee peaks L {peaks['L']} R {peaks['R']} (frames); strides {stride} s; "
          f"contralateral lag {lag:.2f} s")
    assert min(len(peaks["L"]), len(peaks["R"])) >= 2
    assert np.all((stride > 0.8) & (stride < 1.5))
    assert abs(lag / stride.mean() - 0.5) < 0.1

    # The pelvis follows the markers' progression (~3 m along +X).
    heads = np.array(heads) @ placed[:3, :3].T + placed[:3, 3]
    centroid = pelvis_xyz[rows].mean(axis=1)
    error = np.linalg.norm(heads - centroid, axis=1)
    print(f"pelvis head vs marker centroid: max {1000 * error.max():.1f} mm over "
          f"{np.ptp(centroid[:, 0]):.2f} m of progression")
    assert np.ptp(centroid[:, 0]) > 2.0
    assert error.max() < 0.03
