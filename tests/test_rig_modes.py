"""The solve modes' one definition (core.rig.modes) and what the rig operators compute without
Blender (core.rig.drive): the static sample, the solve in the armature's space, the live
preview's plan and the figure's marker take."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.errors import FileFormatError, InputError
from core.rig import BoneMapping, Mapping, Skeleton, load_mapping
from core.rig import mapping as mapping_module
from core.rig import markerset as markerset_module
from core.rig.drive import (
    performance_take,
    preview_plan,
    sample_at,
    select_columns,
    solve_take,
    spanning_triple,
    static_sample,
)
from core.rig.figure import load_figure, static_pose
from core.rig.mapping import chain_between
from core.rig.markerset import load_markerset, markers_world
from core.rig.modes import MARKERSET_MODES, SOLVE_MODES, enum_items, solve_mode
from core.synth.gait import walk


@pytest.fixture(scope="module")
def figure():
    return load_figure()


@pytest.fixture(scope="module")
def markerset():
    return load_markerset()


# --- the modes -------------------------------------------------------------------------------


def test_every_view_of_the_modes_comes_from_the_one_definition():
    assert list(SOLVE_MODES) == ["rigid", "aim", "hinge", "interpolate", "fixed"]
    assert MARKERSET_MODES == ("rigid", "hinge", "interpolate", "fixed")
    assert markerset_module.SOLVE_MODES == {"rigid": 3, "hinge": 1, "interpolate": 0,
                                            "fixed": 0}
    assert mapping_module.SOLVE_MODES == {"rigid": (3, None), "aim": (1, 2), "hinge": (1, 1),
                                          "interpolate": (0, 0), "fixed": (0, 0)}
    assert {n: m.needs for n, m in SOLVE_MODES.items()} == {
        "rigid": (), "aim": ("roll",), "hinge": ("axis",), "interpolate": ("between",),
        "fixed": ()}
    items = enum_items()
    assert [i[0] for i in items] == list(SOLVE_MODES)
    assert items[0] == ("rigid", "Rigid", "Three or more markers: a rigid fit")
    assert all(label and description for _, label, description in items)


def test_what_each_mode_takes():
    rigid, aim, hinge = SOLVE_MODES["rigid"], SOLVE_MODES["aim"], SOLVE_MODES["hinge"]
    assert [rigid.takes(n) for n in (2, 3, 9)] == [False, True, True]
    assert [aim.takes(n) for n in (0, 1, 2, 3)] == [False, True, True, False]
    assert (rigid.count_text, aim.count_text, hinge.count_text) == ("at least 3", "1 or 2", "1")
    assert SOLVE_MODES["fixed"].count_text == "0"
    assert [rigid.solved_alone(3), aim.solved_alone(1), aim.solved_alone(2)] == [
        True, False, True]
    assert not any(SOLVE_MODES[m].solved_alone(5) for m in ("hinge", "interpolate", "fixed"))


def test_unknown_modes_are_refused_by_name():
    with pytest.raises(InputError, match="bone 'x' has solve = 'spin'; use one of rigid, aim, "
                                         "hinge, interpolate, fixed"):
        solve_mode("spin", subject="bone 'x'")
    with pytest.raises(FileFormatError, match="use one of rigid, hinge, interpolate, fixed$"):
        solve_mode("aim", subject="segment 'x'", error=FileFormatError, markerset=True)
    assert solve_mode("aim", subject="bone 'x'") is SOLVE_MODES["aim"]


MINIMAL = """
[segments.pelvis]
[segments.hand]
parent = "pelvis"
solve = "{mode}"
axis = "X"
[markers.A]
segment = "pelvis"
position = [0.0, 0.0, 0.0]
[markers.B]
segment = "pelvis"
position = [0.1, 0.0, 0.0]
[markers.C]
segment = "pelvis"
position = [0.0, 0.1, 0.0]
"""


def test_a_marker_set_refuses_aim_and_suggests_the_modes_that_fit(tmp_path):
    path = tmp_path / "ms.toml"
    path.write_text(MINIMAL.format(mode="aim"))
    with pytest.raises(FileFormatError, match="segment 'hand' has solve = 'aim'; use one of "
                                              "rigid, hinge, interpolate, fixed"):
        load_markerset(path)
    path.write_text(MINIMAL.format(mode="hinge"))  # a hinge without its marker
    with pytest.raises(FileFormatError, match="'hinge', which needs at least 1 markers, but it "
                                              "has 0; add markers or set solve = "
                                              '"interpolate" or "fixed"'):
        load_markerset(path)
    path.write_text(MINIMAL.format(mode="rigid"))
    with pytest.raises(FileFormatError, match='has 0; add markers or set solve = '
                                              '"interpolate" or "fixed"'):
        load_markerset(path)
    path.write_text(MINIMAL.format(mode="rigid") + '[markers.D]\nsegment = "hand"\n')
    with pytest.raises(FileFormatError, match='has 1; add markers or set solve = "hinge", '
                                              '"interpolate" or "fixed"'):
        load_markerset(path)


def test_a_mapping_entry_checks_what_its_mode_needs():
    with pytest.raises(InputError, match='only aim bones take; remove it or set solve = "aim"'):
        BoneMapping("x", "hinge", ("A",), roll="B", axis="X")
    with pytest.raises(InputError, match="takes 1 or 2 marker"):
        BoneMapping("x", "aim", ("A", "B", "C"), roll="D")
    with pytest.raises(InputError, match="needs between"):
        BoneMapping("x", "interpolate", between=("a",))
    assert BoneMapping("x", "aim", ("A", "B"), roll="C").all_markers() == ("A", "B", "C")


def test_chains_between_bones(figure):
    parent_of = dict(zip(figure.names, (s.parent for s in figure.segments), strict=True))
    assert chain_between(parent_of, "pelvis", "spine3") == ("spine1", "spine2", "spine3")
    assert chain_between(parent_of, "spine3", "spine3") == ()
    assert chain_between(parent_of, "spine3", "pelvis") is None
    assert chain_between(parent_of, "thigh_L", "toe_L") == ("shin_L", "foot_L", "toe_L")
    skeleton = Skeleton.from_figure(figure)
    assert [skeleton.names[i] for i in skeleton.chain("pelvis", "spine3")] == ["spine1",
                                                                              "spine2"]
    with pytest.raises(InputError, match="'head' is not an ancestor of 'pelvis'"):
        skeleton.chain("head", "pelvis")


# --- the static sample and the solve ------------------------------------------------------------


def test_columns_and_the_static_sample():
    labels = ["A", "B"]
    xyz = np.arange(2 * 2 * 3, dtype=float).reshape(2, 2, 3)
    out = select_columns(labels, xyz, ["B", "Z", "A"])
    np.testing.assert_array_equal(out[:, 0], xyz[:, 1])
    np.testing.assert_array_equal(out[:, 2], xyz[:, 0])
    assert np.isnan(out[:, 1]).all()
    frames = np.array([10.0, 11.0])
    assert sample_at(frames, 11.4, name="t") == 1
    with pytest.raises(InputError, match=r"the static frame 12 is outside 't' \(frames 10–11\)"):
        sample_at(frames, 12, name="t")
    frame, row = static_sample(frames, labels, xyz, 10, want=["B"], name="t")
    assert frame == 10
    np.testing.assert_array_equal(row, xyz[0, [1]])


def test_solve_take_works_in_the_armatures_space(figure, markerset):
    """Markers of a walk seen by an armature placed and turned in the world: the solve,
    calibrated on the rest pose, gives the walk relative to the armature."""
    motion = walk(figure, frames=60, rate=100.0, seed=1)
    placed = np.eye(4)
    placed[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    placed[:3, 3] = [0.4, -0.2, 0.1]
    world = markers_world(markerset, figure, motion.transforms)
    world = world @ placed[:3, :3].T + placed[:3, 3]
    static = markers_world(markerset, figure, static_pose(figure).transforms)[0]
    static = static @ placed[:3, :3].T + placed[:3, 3]
    skeleton = Skeleton.from_figure(figure)
    solution = solve_take(load_mapping("primas_body"), skeleton, markerset.names, world, static,
                          matrix_world=placed)
    assert solution.valid.all() and solution.posed.all()
    np.testing.assert_allclose(solution.world, motion.transforms, atol=1e-9)
    xyz = world.copy()
    xyz[5:8, markerset.index("LFIN")] = np.nan  # the left hand's only marker
    gaps = solve_take(load_mapping("primas_body"), skeleton, markerset.names, xyz, static,
                      matrix_world=placed)
    hand = skeleton.names.index("hand_L")
    assert np.flatnonzero(~gaps.posed[:, hand]).tolist() == [5, 6, 7]
    assert gaps.posed.sum() == gaps.posed.size - 3
    with pytest.raises(InputError, match="the take has no markers \\['LFIN'\\]"):
        keep = [n for n in markerset.names if n != "LFIN"]
        solve_take(load_mapping("primas_body"), skeleton, keep,
                   world[:, [markerset.index(n) for n in keep]],
                   static[[markerset.index(n) for n in keep]])


# --- the live preview's plan ---------------------------------------------------------------------


def test_spanning_triple():
    points = [[0, 0, 0], [0.01, 0, 0], [1, 0, 0], [0, 1, 0]]
    assert spanning_triple(points) == (0, 2, 3)
    assert spanning_triple(points[1:]) == (0, 1, 2)
    with pytest.raises(InputError, match="K >= 3"):
        spanning_triple(points[:2])


def test_the_preview_plan_of_the_figure(figure, markerset):
    skeleton = Skeleton.from_figure(figure)
    rest = markers_world(markerset, figure, figure.rest[None])[0]
    positions = dict(zip(markerset.names, rest, strict=True))
    plan = {p.bone: p for p in preview_plan(load_mapping("primas_body"), skeleton, positions)}
    mapping = load_mapping("primas_body")
    driven = {b.bone for b in mapping.bones if b.markers}
    follow = {b.bone for b in mapping.bones if b.solve == "interpolate"}
    assert set(plan) == driven | follow
    pelvis = plan["pelvis"]
    assert pelvis.kind == "markers" and len(pelvis.markers) == 3
    four = [positions[m] for m in mapping.get("pelvis").markers]
    best = tuple(mapping.get("pelvis").markers[i] for i in spanning_triple(four))
    assert pelvis.markers == best
    hand = plan["hand_L"]
    assert (hand.kind, hand.markers, hand.parent, hand.axis) == ("hinge", ("LFIN",),
                                                                 "forearm_L", "Z")
    assert [(plan[b].kind, plan[b].target) for b in ("spine1", "spine2", "neck")] == [
        ("follow", "spine3"), ("follow", "spine3"), ("follow", "head")]
    assert [plan[b].influence for b in ("spine1", "spine2", "neck")] == pytest.approx(
        [1 / 3, 1 / 2, 1 / 2])
    order = [p.bone for p in preview_plan(mapping, skeleton, positions)]
    assert order.index("spine3") < order.index("spine1")  # the targets are built first


def test_the_preview_plan_of_aims_and_a_bad_mapping(figure):
    skeleton = Skeleton.from_figure(figure)
    labels = ["P1", "P2", "P3", "P4", "K", "R", "A", "B"]
    positions = {n: np.random.default_rng(k).normal(size=3) for k, n in enumerate(labels)}
    mapping = Mapping("m", (
        BoneMapping("pelvis", "aim", ("P1", "P2"), roll="P3"),
        BoneMapping("thigh_L", "aim", ("K",), roll="R"),
        BoneMapping("spine3", "rigid", ("P4", "A", "B")),
    ))
    plan = {p.bone: p for p in preview_plan(mapping, skeleton, positions)}
    assert (plan["pelvis"].kind, plan["pelvis"].markers) == ("markers", ("P1", "P2", "P3"))
    assert (plan["thigh_L"].kind, plan["thigh_L"].markers, plan["thigh_L"].parent) == (
        "aim", ("K", "R"), "pelvis")
    root_aim = Mapping("m", (BoneMapping("pelvis", "aim", ("K",), roll="R"),))
    assert preview_plan(root_aim, skeleton, positions) == []  # a root has no parent to carry it
    with pytest.raises(InputError, match="no markers \\['XYZ'\\]"):
        preview_plan(Mapping("m", (BoneMapping("pelvis", "rigid", ("P1", "P2", "XYZ")),)),
                     skeleton, positions)


def test_the_figures_performance_as_a_take(figure, markerset):
    motion = walk(figure, frames=20, rate=50.0)
    take = performance_take(figure, motion, markerset)
    assert take.labels == list(markerset.names) and take.rate == 50.0
    assert take.metadata["up_axis"] == "+Z"
    np.testing.assert_array_equal(take.xyz, markers_world(markerset, figure, motion.transforms))
