"""Bone solve from markers (pure numpy): the built-in figure's walk recovered from its own
marker trajectories, gaps, calibration on a moving frame, the modes, and mapping files."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.errors import FileFormatError, InputError
from core.rig import (
    BoneMapping,
    Mapping,
    Skeleton,
    calibrate,
    load_mapping,
    mapping_from_markerset,
    save_mapping,
    solve,
)
from core.rig.figure import forward_kinematics, load_figure, static_pose
from core.rig.markerset import load_markerset, markers_world
from core.rig.solve import kabsch
from core.synth.gait import walk

FRAMES = 600


@pytest.fixture(scope="module")
def performance():
    figure, markerset = load_figure(), load_markerset()
    motion = walk(figure, frames=FRAMES, rate=100.0, seed=3)
    xyz = markers_world(markerset, figure, motion.transforms)
    static = markers_world(markerset, figure, static_pose(figure).transforms)[0]
    return figure, markerset, motion, xyz, static


def _errors(figure, solution, motion):
    """Per bone: max angle (deg) and max head distance (m) of the re-posed figure."""
    fk = forward_kinematics(figure, solution.world[:, 0, :3, 3], solution.rotations)
    rel = np.swapaxes(motion.transforms[..., :3, :3], -1, -2) @ fk[..., :3, :3]
    angle = np.degrees(Rotation.from_matrix(rel.reshape(-1, 3, 3)).magnitude())
    angle = angle.reshape(rel.shape[:2]).max(axis=0)
    dist = np.linalg.norm(fk[..., :3, 3] - motion.transforms[..., :3, 3], axis=-1).max(axis=0)
    return dict(zip(figure.names, angle, strict=True)), dict(zip(figure.names, dist, strict=True))


@pytest.mark.parametrize("name", ["primas_body", "plugin_gait"])
def test_ready_mappings_follow_the_walk(performance, name):
    figure, markerset, motion, xyz, static = performance
    mapping = load_mapping(name)
    cal = calibrate(mapping, Skeleton.from_figure(figure), markerset.names, static)
    solution = solve(cal, xyz)
    assert solution.valid.all()
    angle, dist = _errors(figure, solution, motion)
    # Plug-in Gait has no toe marker: its toes stay at rest while the walk bends them
    skip = {"toe_L", "toe_R"} if name == "plugin_gait" else set()
    for bone in figure.names:
        if bone in skip:
            assert angle[bone] > 5.0
            continue
        assert angle[bone] < 0.5, (bone, angle[bone])
        assert dist[bone] < 1e-3, (bone, dist[bone])
    assert max(angle[b] for b in figure.names if b not in skip) < 1e-6
    root = figure.rest[0]
    expected = (motion.root_translation - root[:3, 3]) @ root[:3, :3]
    np.testing.assert_allclose(solution.root_location, expected, atol=1e-9)


def test_the_primas_body_asset_is_the_marker_set(performance):
    _, markerset, *_ = performance
    assert load_mapping("primas_body") == mapping_from_markerset(markerset, rig="primas_figure")


def test_gaps_leave_the_dependent_bones_unsolved(performance):
    figure, markerset, motion, xyz, static = performance
    xyz = xyz.copy()
    col = {n: i for i, n in enumerate(markerset.names)}
    xyz[100:150, col["LASI"]] = np.nan  # three pelvis markers left: still a rigid fit
    xyz[200:210, [col["LASI"], col["RPSI"]]] = np.nan  # two left: the pelvis is lost
    xyz[300:305, col["LFIN"]] = np.nan  # a hinge marker gone: only that hand
    cal = calibrate(load_mapping("primas_body"), Skeleton.from_figure(figure), markerset.names,
                    static)
    solution = solve(cal, xyz)
    names = list(figure.names)
    assert solution.valid[100:150].all()
    lost = ["pelvis", "spine1", "spine2"]  # the root and the chain interpolated from it
    assert not solution.valid[200:210][:, [names.index(b) for b in lost]].any()
    # bones solved from their own markers alone (or from those) survive the pelvis gap
    for bone in ("spine3", "head", "neck", "clavicle_L", "thigh_R", "forearm_L", "hand_R"):
        assert solution.valid[200:210, names.index(bone)].all()
    assert not solution.valid[300:305, names.index("hand_L")].any()
    assert solution.valid[300:305, names.index("hand_R")].all()
    # but a rotation relative to a lost parent is unknown
    assert np.isnan(solution.rotations[200:210, names.index("thigh_L")]).all()
    assert np.isfinite(solution.rotations[200:210, names.index("shin_L")]).all()
    good = solution.valid.all(axis=1)
    assert good.sum() == FRAMES - 10 - 5
    fk = forward_kinematics(figure, solution.world[good, 0, :3, 3], solution.rotations[good])
    np.testing.assert_allclose(fk, motion.transforms[good], atol=1e-9)


def test_calibration_on_a_moving_frame(performance):
    figure, markerset, motion, xyz, _ = performance
    frame = 250
    cal = calibrate(load_mapping("primas_body"), Skeleton.from_figure(figure), markerset.names,
                    xyz[frame], static_transforms=motion.transforms[frame])
    solution = solve(cal, xyz)
    np.testing.assert_allclose(solution.world, motion.transforms, atol=1e-9)


def test_two_marker_aim_on_the_root_and_noise(performance, rng_seed):
    figure, markerset, motion, xyz, static = performance
    base = load_mapping("primas_body")
    bones = [BoneMapping("pelvis", "aim", ("LASI", "RASI"), roll="LPSI")]
    mapping = Mapping("aim", tuple(bones) + base.bones[1:])
    cal = calibrate(mapping, Skeleton.from_figure(figure), markerset.names, static)
    np.testing.assert_allclose(solve(cal, xyz).world, motion.transforms, atol=1e-9)
    # 1 mm of marker noise: rigid fits stay within a degree or so, never exactly
    noisy = xyz + np.random.default_rng(rng_seed).normal(0.0, 1e-3, xyz.shape)
    cal = calibrate(base, Skeleton.from_figure(figure), markerset.names, static)
    angle, dist = _errors(figure, solve(cal, noisy), motion)
    assert 0.01 < angle["pelvis"] < 1.5 and dist["pelvis"] < 3e-3


def test_kabsch_matches_a_known_rotation(rng_seed):
    rng = np.random.default_rng(rng_seed)
    local = rng.normal(size=(5, 3))
    rot = Rotation.random(20, random_state=rng_seed).as_matrix()
    t = rng.normal(size=(20, 3))
    observed = np.einsum("fij,kj->fki", rot, local) + t[:, None]
    observed[3, :3] = np.nan  # two points left: not solvable
    observed[4, 0] = np.nan  # four left: exact
    r, tt, ok = kabsch(local, observed)
    assert not ok[3] and np.isnan(r[3]).all()
    keep = ok.copy()
    np.testing.assert_allclose(r[keep], rot[keep], atol=1e-10)
    np.testing.assert_allclose(tt[keep], t[keep], atol=1e-10)
    assert np.allclose(np.linalg.det(r[keep]), 1.0)


def test_absent_markers_and_bones_are_named(performance):
    figure, markerset, _, _, static = performance
    mapping = load_mapping("primas_body")
    bad = Mapping("bad", mapping.bones + (BoneMapping("tail", "hinge", ("TAIL1",), axis="X"),))
    labels = [n if n != "LKNE" else "LKNEE" for n in markerset.names]
    with pytest.raises(InputError) as info:
        calibrate(bad, Skeleton.from_figure(figure), labels, static)
    message = str(info.value)
    assert "'tail'" in message and "'TAIL1'" in message and "'LKNE'" in message
    missing = static.copy()
    missing[markerset.index("RHEE")] = np.nan
    with pytest.raises(InputError, match="static frame lacks the markers.*RHEE"):
        calibrate(mapping, Skeleton.from_figure(figure), markerset.names, missing)


def test_structural_errors(performance):
    figure, markerset, _, _, static = performance
    skel = Skeleton.from_figure(figure)
    base = load_mapping("primas_body")
    fixed_root = Mapping("m", (BoneMapping("pelvis", "fixed"),) + base.bones[1:])
    with pytest.raises(InputError, match="root bone 'pelvis'"):
        calibrate(fixed_root, skel, markerset.names, static)
    entries = [replace(b, solve="fixed", markers=()) if b.bone == "spine3" else b
               for b in base.bones]
    with pytest.raises(InputError, match="interpolates up to 'spine3'"):
        calibrate(Mapping("m", tuple(entries)), skel, markerset.names, static)
    entries = [replace(b, between=("spine3", "head")) if b.bone == "spine1" else b
               for b in base.bones]
    with pytest.raises(InputError, match="'spine3' is not an ancestor of 'head' with 'spine1'"):
        calibrate(Mapping("m", tuple(entries)), skel, markerset.names, static)
    entries = [replace(b, between=("spine1", "spine3")) if b.bone == "spine2" else b
               for b in base.bones]
    with pytest.raises(InputError, match="'spine2' lies between \\['pelvis', 'spine3'\\]"):
        calibrate(Mapping("m", tuple(entries)), skel, markerset.names, static)
    with pytest.raises(InputError, match="takes at least 3"):
        BoneMapping("x", "rigid", ("A", "B"))
    with pytest.raises(InputError, match="needs roll"):
        Mapping("m", (BoneMapping("x", "aim", ("A",)),))
    with pytest.raises(InputError, match="twice"):
        Mapping("m", (BoneMapping("x"), BoneMapping("x")))


def test_mapping_files_round_trip_and_refuse_bad_ones(tmp_path):
    mapping = load_mapping("plugin_gait")
    path = tmp_path / "mine.toml"
    save_mapping(path, replace(mapping, name="my rig"), header="my own\nsecond line")
    back = load_mapping(path)
    assert back.bones == mapping.bones and back.name == "my rig"
    assert path.read_text().startswith("# my own\n# second line\n")
    odd = Mapping("odd", (BoneMapping("upper arm.L", "hinge", ('M "1"',), axis="X"),))
    save_mapping(path, odd)
    assert load_mapping(path) == odd
    cases = {
        "[bones.a]\nsolve = \"spin\"\n": "solve = 'spin'",
        "[bones.a]\nsolve = \"rigid\"\nmarkers = [\"A\", \"B\"]\n": "takes at least 3",
        "[bones.a]\nsolve = \"hinge\"\nmarkers = [\"A\"]\n": "needs axis",
        "[bones.a]\nsolve = \"fixed\"\nmarker = [\"A\"]\n": "unknown keys \\['marker'\\]",
        "[mapping]\nname = \"x\"\n": "no \\[bones.NAME\\] tables",
        "[bones.a\n": "not valid TOML",
        "[bones.a]\nsolve = \"rigid\"\nmarkers = \"A B C\"\n": "must be a list of names",
    }
    for text, message in cases.items():
        path.write_text(text)
        with pytest.raises(FileFormatError, match=message):
            load_mapping(path)
    with pytest.raises(InputError, match="mapping file .*absent.toml does not exist"):
        load_mapping(tmp_path / "absent.toml")
