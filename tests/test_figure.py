"""The built-in figure: definition, Blender bone frames, forward kinematics and the walk."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.errors import FileFormatError, InputError
from core.rig.figure import (
    blender_pose,
    bone_matrices,
    contact_points,
    forward_kinematics,
    load_figure,
    roll_for_axis,
    static_pose,
)
from core.rig.markerset import load_markerset
from core.synth.gait import walk

SEGMENTS = (
    "pelvis spine1 spine2 spine3 neck head clavicle_L upper_arm_L forearm_L hand_L clavicle_R "
    "upper_arm_R forearm_R hand_R thigh_L shin_L foot_L toe_L thigh_R shin_R foot_R toe_R"
).split()


@pytest.fixture(scope="module")
def figure():
    return load_figure()


@pytest.fixture(scope="module")
def take(figure):
    """Six seconds at 100 Hz with the default 90° left turn between 40 % and 80 %."""
    return walk(figure, frames=600, rate=100.0)


def _extra_bones():
    """Bones that exercise every branch of Blender's vec_roll_to_mat3: along -Y exactly,
    just inside and outside its small-angle thresholds, and arbitrary rolls."""
    heads = np.array([[0, 0, 0], [0.1, 0.2, 0.3], [0, 0, 0], [0, 0, 0], [0, 0, 0], [1, -1, 0.5]])
    tails = heads + np.array(
        [
            [0, -1, 0],
            [0.3, 0.4, -0.5],
            [0.002, -1, 0.001],
            [0.15, -1, 0.0],
            [1e-5, -1, 0],
            [-0.2, 0.1, 0.9],
        ]
    )
    rolls = np.array([0.3, -2.0, 1.0, 0.7, -0.4, 3.0])
    return heads, tails, rolls


# --- the definition ---------------------------------------------------------------------------


def test_definition_has_the_issue_segments_and_a_tree(figure):
    assert figure.names == tuple(SEGMENTS)
    assert figure.parents[0] == -1 and np.all(figure.parents[1:] < np.arange(1, len(figure)))
    heights = [s.tail[2] for s in figure.segments if s.name == "head"]
    assert 1.7 < heights[0] + figure.segments[5].radius[1] < 1.9  # a 1.8 m figure
    for s in figure.segments:
        assert 0.01 <= s.radius.min() and s.radius.max() <= 0.12
    # standing on the floor: the sole contact points are at z = 0 in the rest pose
    rest_contacts = contact_points(figure, figure.rest[None])[0]
    assert rest_contacts.shape == (6, 3)
    np.testing.assert_allclose(rest_contacts[:, 2], 0.0, atol=1e-12)


def test_rest_frames_follow_head_tail_roll(figure):
    for i, s in enumerate(figure.segments):
        m = figure.rest[i]
        np.testing.assert_allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-12)
        assert np.linalg.det(m[:3, :3]) == pytest.approx(1.0)
        np.testing.assert_allclose(m[:3, 3], s.head)
        np.testing.assert_allclose(m[:3, 3] + m[:3, 1] * s.length, s.tail, atol=1e-12)
        # the rolls make local Z point forward (-Y) or up (feet, toes), and local X the
        # sagittal hinge axis: +X trunk, -X legs, down (left arm), up (right arm)
        dorsal = s.name.startswith(("foot", "toe"))
        assert m[:3, 2] @ ([0, 0, 1] if dorsal else [0, -1, 0]) > 0.9, s.name
        if s.name.startswith(("clavicle", "upper_arm", "forearm", "hand")):
            hinge = [0, 0, -1] if s.name.endswith("_L") else [0, 0, 1]
        elif s.name.startswith(("thigh", "shin", "foot", "toe")):
            hinge = [-1, 0, 0]
        else:
            hinge = [1, 0, 0]
        assert m[:3, 0] @ hinge > np.cos(np.radians(10)), s.name


def test_roll_for_axis_recalculates_rolls(figure):
    for s in figure.segments:
        hinge = figure.rest[figure.index(s.name), :3, 0]
        difference = roll_for_axis(s.head, s.tail, hinge) - s.roll
        assert abs((difference + np.pi) % (2 * np.pi) - np.pi) < 1e-9, s.name
    with pytest.raises(InputError, match="parallel to the bone"):
        roll_for_axis([0, 0, 0], [0, 0, 1], [0, 0, 2])


def test_roll_turns_about_the_bone_axis():
    heads, tails, rolls = _extra_bones()
    zero = bone_matrices(heads, tails, np.zeros(len(rolls)))
    rolled = bone_matrices(heads, tails, rolls)
    ry = Rotation.from_rotvec(rolls[:, None] * [0, 1, 0]).as_matrix()
    np.testing.assert_allclose(rolled[:, :3, :3], zero[:, :3, :3] @ ry, atol=1e-12)
    # the roll-0 frame is the minimal rotation of +Y onto the bone (away from -Y)
    regular = zero[[1, 3, 5], :3, :3]
    y = regular[:, :, 1]
    axis = np.cross([0, 1, 0], y)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.arccos(np.clip(y[:, 1], -1, 1))
    minimal = Rotation.from_rotvec(axis * angle[:, None]).as_matrix()
    np.testing.assert_allclose(regular, minimal, atol=1e-12)


def test_rest_pose_forward_kinematics_reproduces_the_definition(figure):
    for motion in (static_pose(figure, frames=3),):
        np.testing.assert_allclose(
            motion.transforms, np.broadcast_to(figure.rest, (3, 22, 4, 4)), atol=1e-12
        )
        np.testing.assert_allclose(motion.rotations[..., 3], 1.0)
    eye = np.broadcast_to(np.eye(3), (1, 22, 3, 3))
    w = forward_kinematics(figure, figure.rest[None, 0, :3, 3], eye)[0]
    for i, s in enumerate(figure.segments):
        np.testing.assert_allclose(w[i, :3, 3], s.head, atol=1e-12)
        np.testing.assert_allclose(
            w[i, :3, :3] @ [0, s.length, 0] + w[i, :3, 3], s.tail, atol=1e-12
        )


def test_forward_kinematics_matches_a_per_frame_chain(figure):
    rng = np.random.default_rng(5)
    frames = 7
    quat = Rotation.random(frames * 22, random_state=rng).as_quat().reshape(frames, 22, 4)
    root = rng.normal(size=(frames, 3))
    got = forward_kinematics(figure, root, quat)
    mats = Rotation.from_quat(quat.reshape(-1, 4)).as_matrix().reshape(frames, 22, 3, 3)
    np.testing.assert_allclose(forward_kinematics(figure, root, mats), got, atol=1e-12)
    for f in (0, 6):
        world = []
        for s in range(22):
            basis = np.eye(4)
            basis[:3, :3] = mats[f, s]
            if s == 0:
                w = figure.rest[0] @ basis
                w[:3, 3] = root[f]
            else:  # Blender: parent.matrix @ (parent_rest^-1 @ rest) @ matrix_basis
                p = figure.parents[s]
                w = world[p] @ np.linalg.inv(figure.rest[p]) @ figure.rest[s] @ basis
            world.append(w)
        np.testing.assert_allclose(got[f], np.array(world), atol=1e-12)


def test_forward_kinematics_rejects_bad_shapes(figure):
    with pytest.raises(InputError, match=r"\(F, S, 3, 3\).*got shape \(2, 21, 4\)"):
        forward_kinematics(figure, np.zeros((2, 3)), np.zeros((2, 21, 4)))
    with pytest.raises(InputError, match=r"root_translation must be \(F, 3\)"):
        forward_kinematics(figure, np.zeros(3), np.zeros((1, 22, 4)))


def test_malformed_figure_files_are_refused(tmp_path):
    good = load_figure.__globals__["DEFAULT_FIGURE"].read_text()
    cases = {
        "late_parent": (
            good.replace(
                'parent = "pelvis"\nhead = [0.0, 0.005, 1.06]',
                'parent = "spine2"\nhead = [0.0, 0.005, 1.06]',
            ),
            "not defined before it",
        ),
        "no_roll": (
            good.replace("roll = 0.0\nradius = [0.11, 0.11]", "radius = [0.11, 0.11]"),
            "needs roll",
        ),
        "bad_head": (
            good.replace("head = [0.0, 0.0, 0.95]", "head = [0.0, 0.95]"),
            r"\[segments.pelvis\] head must be 3 finite numbers",
        ),
        "syntax": (good + "\n[segments.x\n", "not valid TOML"),
    }
    for name, (text, message) in cases.items():
        assert text != good, name
        path = tmp_path / f"{name}.toml"
        path.write_text(text)
        with pytest.raises(FileFormatError, match=message):
            load_figure(path)


# --- the walk ---------------------------------------------------------------------------------


def test_walk_is_deterministic_and_rate_consistent(figure, take):
    again = walk(figure, frames=600, rate=100.0)
    np.testing.assert_array_equal(again.transforms, take.transforms)
    other = walk(figure, frames=600, rate=100.0, seed=1)
    assert np.abs(other.transforms - take.transforms).max() > 0.01
    # the same performance sampled twice as fast: every other frame agrees
    fast = walk(figure, frames=1199, rate=200.0)
    np.testing.assert_allclose(fast.transforms[::2], take.transforms, atol=1e-9)
    assert take.rotations.shape == (600, 22, 4) and take.root_translation.shape == (600, 3)
    np.testing.assert_allclose(take.transforms[:, 0, :3, 3], take.root_translation)
    np.testing.assert_allclose(
        forward_kinematics(figure, take.root_translation, take.rotations),
        take.transforms,
        atol=1e-12,
    )


def test_walk_is_smooth(figure, take):
    """C2: the discrete jerk converges as the rate doubles (a jump in acceleration would
    double it with every doubling of the rate)."""
    jerk = []
    for rate in (200.0, 400.0):
        motion = walk(figure, frames=int(6 * rate) - 1, rate=rate)
        points = motion.transforms[..., :3, 3]
        jerk.append(np.abs(np.diff(points, 3, axis=0)).max() * rate**3)
        acc = np.abs(np.diff(points, 2, axis=0)).max() * rate**2
        assert acc < 60.0  # m/s², swinging toes included
    assert jerk[1] < 1.2 * jerk[0] and jerk[0] < 4000.0
    dots = np.einsum("fsi,fsi->fs", take.rotations[1:], take.rotations[:-1])
    assert dots.min() > 0.99  # sign-continuous quaternions, no jumps


def test_feet_stay_on_the_floor_and_are_planted(figure, take):
    contacts = contact_points(figure, take.transforms)
    assert contacts[..., 2].min() > -0.01
    ms = load_markerset()
    from core.rig.markerset import markers_world

    assert markers_world(ms, figure, take.transforms)[..., 2].min() > 0.0
    # the supporting contact barely moves while the pelvis travels at walking speed
    low = contacts[..., 2].argmin(axis=1)
    velocity = np.gradient(contacts, 1 / take.rate, axis=0)
    support_speed = np.linalg.norm(velocity[np.arange(len(low)), low, :2], axis=1)
    assert np.median(support_speed) < 0.05 and np.percentile(support_speed, 90) < 0.2
    # each foot lifts in swing (clearance) and returns
    for side in (slice(0, 3), slice(3, 6)):
        height = contacts[:, side, 2].min(axis=1)
        assert height.max() > 0.05 and (height < 0.005).mean() > 0.4


def test_walk_progresses_forward_and_turns(figure, take):
    root = take.root_translation
    before = slice(0, 230)  # the turn starts at 40 % of the take
    step = root[before][-1] - root[before][0]
    speed = np.linalg.norm(step[:2]) / (229 / take.rate)
    assert 0.9 < speed < 1.5
    assert -step[1] > 0.95 * np.linalg.norm(step[:2])  # towards -Y, the way it faces
    after = slice(490, 600)
    step = root[after][-1] - root[after][0]
    assert step[0] > 0.95 * np.linalg.norm(step[:2])  # a left turn: now towards +X
    forward = take.transforms[:, 0, :3, 2]  # pelvis local Z points forward
    heading = np.degrees(np.unwrap(np.arctan2(forward[:, 1], forward[:, 0]) + np.pi / 2))
    assert abs(heading[:100].mean()) < 3.0
    assert heading[-100:].mean() - heading[:100].mean() == pytest.approx(90.0, abs=3.0)
    assert np.ptp(root[:, 2]) < 0.06  # vertical excursion of the pelvis


def _angle(a, b):
    return np.degrees(np.arccos(np.clip(np.einsum("fi,fi->f", a, b), -1, 1)))


def test_joint_angles_are_those_of_walking(figure, take):
    w = take.transforms
    i = figure.index
    knee = _angle(w[:, i("thigh_L"), :3, 1], w[:, i("shin_L"), :3, 1])
    assert knee.min() < 8 and 55 < knee.max() < 70
    down = -w[:, i("pelvis"), :3, 1]  # pelvis long axis, pointing down
    fwd = w[:, i("pelvis"), :3, 2]
    thigh = w[:, i("thigh_L"), :3, 1]
    hip = np.degrees(
        np.arctan2(np.einsum("fi,fi->f", thigh, fwd), np.einsum("fi,fi->f", thigh, down))
    )
    assert 18 < hip.max() < 32 and -20 < hip.min() < -8
    elbow = _angle(w[:, i("upper_arm_R"), :3, 1], w[:, i("forearm_R"), :3, 1])
    assert 15 < elbow.min() and elbow.max() < 40
    upper = w[:, i("upper_arm_L"), :3, 1]
    arm = np.degrees(
        np.arctan2(np.einsum("fi,fi->f", upper, fwd), np.einsum("fi,fi->f", upper, down))
    )
    assert np.ptp(arm) > 20
    assert np.corrcoef(arm, hip)[0, 1] < -0.8  # the arm swings against the same-side leg
    foot = w[:, i("foot_L"), :3, 1]
    ankle = _angle(w[:, i("shin_L"), :3, 1], foot)
    assert np.ptp(ankle) > 20  # dorsi- and plantar flexion


def test_walk_follows_the_marker_set_solve_rules(figure, take):
    """Unsolved segments move exactly as the marker set's rules say (issue 6 relies on it)."""
    g = take.transforms[..., :3, :3] @ np.swapaxes(figure.rest[:, :3, :3], -1, -2)

    def joint(child):
        parent = figure.parents[figure.index(child)]
        return np.swapaxes(g[:, parent], -1, -2) @ g[:, figure.index(child)]

    for chain in (("spine1", "spine2", "spine3"), ("neck", "head")):
        first = joint(chain[0])
        for name in chain[1:]:
            np.testing.assert_allclose(joint(name), first, atol=1e-12)
        assert Rotation.from_matrix(first).magnitude().max() > np.radians(1.0)
    local = take.matrices
    for side in "LR":
        np.testing.assert_allclose(
            local[:, figure.index(f"clavicle_{side}")],
            np.broadcast_to(np.eye(3), (600, 3, 3)),
            atol=1e-12,
        )
        for name, axis in ((f"hand_{side}", 2), (f"toe_{side}", 0)):
            rotvec = Rotation.from_matrix(local[:, figure.index(name)]).as_rotvec()
            others = np.delete(rotvec, axis, axis=1)
            np.testing.assert_allclose(others, 0.0, atol=1e-12)
            assert np.ptp(rotvec[:, axis]) > np.radians(5.0)


def test_walk_rejects_bad_arguments(figure):
    with pytest.raises(InputError, match="frames must be a positive integer"):
        walk(figure, frames=0)
    with pytest.raises(InputError, match="turn_start < turn_end"):
        walk(figure, frames=10, turn_start=0.8, turn_end=0.2)
    with pytest.raises(InputError, match="rate"):
        static_pose(figure, rate=-1.0)
    one = walk(figure, frames=1)
    assert one.transforms.shape == (1, 22, 4, 4)


# --- against Blender --------------------------------------------------------------------------


@pytest.mark.blender
def test_rest_frames_equal_blender_bone_matrices(figure, bpy_module):
    bpy = bpy_module
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    arm = bpy.data.armatures.new("primas_figure")
    obj = bpy.data.objects.new("primas_figure", arm)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    heads, tails, rolls = _extra_bones()
    bpy.ops.object.mode_set(mode="EDIT")
    for s in figure.segments:
        bone = arm.edit_bones.new(s.name)
        bone.head, bone.tail, bone.roll = s.head, s.tail, s.roll
        if s.parent:
            bone.parent = arm.edit_bones[s.parent]
    for k, (h, t, r) in enumerate(zip(heads, tails, rolls, strict=True)):
        bone = arm.edit_bones.new(f"extra{k}")
        bone.head, bone.tail, bone.roll = h, t, r
    bpy.ops.object.mode_set(mode="OBJECT")
    got = np.array([np.array(arm.bones[s.name].matrix_local) for s in figure.segments])
    np.testing.assert_allclose(got, figure.rest, atol=1e-6)
    extra = np.array([np.array(arm.bones[f"extra{k}"].matrix_local) for k in range(len(rolls))])
    # near -Y, Blender's float32 arithmetic in θ = 1 + y loses digits (≈ 1e-7 / θ)
    np.testing.assert_allclose(extra, bone_matrices(heads, tails, rolls), atol=1e-5)
    np.testing.assert_allclose(
        extra[[0, 1, 5]], bone_matrices(heads, tails, rolls)[[0, 1, 5]], atol=1e-6
    )
    # and posing: Blender's pose matrices equal our forward kinematics
    motion = walk(figure, frames=60, rate=100.0)
    frame = 45
    location, quaternions = blender_pose(figure, motion)
    for i, s in enumerate(figure.segments):
        pb = obj.pose.bones[s.name]
        pb.rotation_mode = "QUATERNION"
        pb.rotation_quaternion = quaternions[frame, i]
        if i == 0:
            pb.location = location[frame]
    bpy.context.view_layer.update()
    posed = np.array([np.array(obj.pose.bones[s.name].matrix) for s in figure.segments])
    np.testing.assert_allclose(posed, motion.transforms[frame], atol=1e-5)
