"""Marker sets: the built-in primas_body set on the figure, and refusing malformed files."""

import re

import numpy as np
import pytest

from core.errors import FileFormatError, InputError
from core.rig.figure import load_figure
from core.rig.markerset import DEFAULT_MARKERSET, SOLVE_MODES, load_markerset, markers_world
from core.synth.gait import walk


@pytest.fixture(scope="module")
def figure():
    return load_figure()


@pytest.fixture(scope="module")
def markerset():
    return load_markerset()


@pytest.fixture(scope="module")
def trajectories(figure, markerset):
    return markers_world(markerset, figure, walk(figure, frames=400, rate=100.0).transforms)


def _mirror(name):
    if name.startswith(("L", "R")) and name[1:] and name[0] + name[1:] != name[1:]:
        return {"L": "R", "R": "L"}[name[0]] + name[1:]
    return name


def _mirror_segment(name):
    return re.sub(r"_([LR])$", lambda m: "_" + {"L": "R", "R": "L"}[m.group(1)], name)


def test_the_set_fits_the_figure(figure, markerset):
    assert 35 <= len(markerset) <= 50
    assert markerset.segments == figure.names
    assert markerset.parents == tuple(s.parent for s in figure.segments)
    assert np.all(np.isfinite(markerset.positions))
    for seg, mode in zip(markerset.segments, markerset.solve, strict=True):
        count = len(markerset.markers_of(seg))
        assert count >= SOLVE_MODES[mode], seg
        if mode == "rigid":  # not collinear: a well-defined rotation
            p = markerset.positions[markerset.markers_of(seg)]
            assert np.linalg.svd(p - p.mean(axis=0), compute_uv=False)[1] > 0.02, seg
    rigid = {s for s, m in zip(markerset.segments, markerset.solve, strict=True) if m == "rigid"}
    assert rigid == {
        "pelvis", "spine3", "head",
        *(f"{seg}_{side}" for seg in ("upper_arm", "forearm", "thigh", "shin", "foot")
          for side in "LR"),
    }  # fmt: skip
    assert {"LASI", "RASI", "LPSI", "RPSI", "C7", "CLAV", "STRN", "RBAK"} <= set(markerset.names)
    # declared distances agree with the nominal positions
    for (i, j), d, tol in zip(
        markerset.pairs, markerset.distances, markerset.tolerances, strict=True
    ):
        assert abs(np.linalg.norm(markerset.positions[i] - markerset.positions[j]) - d) <= tol


def test_markers_sit_on_the_skin(figure, markerset):
    """Every marker lies outside every segment's occluding body (rounded cones) in the rest
    pose, 2-20 cm from its own bone axis (limbs 2-8 cm, the trunk more)."""
    world = markers_world(markerset, figure, figure.rest[None])[0]
    for name, seg, p in zip(markerset.names, markerset.segment_of, world, strict=True):
        for s in figure.segments:
            axis = s.tail - s.head
            u = np.clip((p - s.head) @ axis / (axis @ axis), 0.0, 1.0)
            gap = np.linalg.norm(p - s.head - u * axis) - (s.radius[0] + u * np.diff(s.radius)[0])
            assert gap > 0.005, f"{name} is inside the body of {s.name} by {-gap:.3f} m"
            if s.name == seg:
                off_axis = np.linalg.norm(np.cross(p - s.head, axis)) / np.linalg.norm(axis)
                assert 0.02 <= off_axis <= 0.2 or name.endswith("HEE"), name


def test_markers_are_rigid_on_their_segments_over_the_walk(markerset, trajectories):
    assert trajectories.shape == (400, len(markerset), 3)
    for seg in markerset.segments:
        idx = markerset.markers_of(seg)
        if len(idx) < 2:
            continue
        d = np.linalg.norm(trajectories[:, idx, None] - trajectories[:, None, idx], axis=3)
        np.testing.assert_allclose(d, np.broadcast_to(markerset.rigid_distances(seg), d.shape),
                                   atol=1e-9, rtol=0)  # fmt: skip
    pairs, nominal = markerset.rigid_pairs()
    assert len(pairs) == sum(
        len(markerset.markers_of(s)) * (len(markerset.markers_of(s)) - 1) // 2
        for s in markerset.segments
    )
    d = np.linalg.norm(trajectories[:, pairs[:, 0]] - trajectories[:, pairs[:, 1]], axis=2)
    np.testing.assert_allclose(d, np.broadcast_to(nominal, d.shape), atol=1e-9, rtol=0)
    # and the markers do move: a walk, not a still frame
    assert np.ptp(trajectories[..., 1], axis=0).min() > 0.5


def test_left_right_mirror_labellings_are_distinguishable(markerset):
    """Swapping L and R labels changes some intra-segment distance by more than 1 cm on every
    limb segment (distances cannot see reflections, so the placement must differ)."""
    names = set(markerset.names)
    differences = {}
    for seg in markerset.segments:
        if not seg.endswith("_L"):
            continue
        left = [markerset.names[i] for i in markerset.markers_of(seg)]
        if len(left) < 2:
            continue
        right = [_mirror(n) for n in left]
        assert set(right) <= names and all(
            markerset.segment_of[markerset.index(n)] == _mirror_segment(seg) for n in right
        )
        dl = markerset.rigid_distances(seg)
        order = [markerset.index(n) for n in right]
        pr = markerset.positions[order]
        dr = np.linalg.norm(pr[:, None] - pr[None], axis=2)
        differences[seg] = np.abs(dl - dr).max()
    assert set(differences) == {"upper_arm_L", "forearm_L", "thigh_L", "shin_L", "foot_L"}
    assert min(differences.values()) > 0.01, differences
    # the thorax carries an unpaired marker
    thorax = [markerset.names[i] for i in markerset.markers_of("spine3")]
    assert any(_mirror(n) not in names for n in thorax)


def test_markers_world_checks_its_inputs(figure, markerset):
    with pytest.raises(InputError, match=r"\(F, 22, 4, 4\).*got shape \(22, 4, 4\)"):
        markers_world(markerset, figure, figure.rest)
    one = markers_world(markerset, figure, figure.rest[None])
    i = markerset.index("LASI")
    np.testing.assert_allclose(one[0, i], [0.12, -0.115, 1.0], atol=1e-4)
    with pytest.raises(InputError, match="no marker 'LXYZ'"):
        markerset.index("LXYZ")


MINIMAL = """
[segments.pelvis]
[segments.thigh_L]
parent = "pelvis"
solve = "hinge"
axis = "X"

[markers.A]
segment = "pelvis"
position = [0.1, 0.0, 0.0]
[markers.B]
segment = "pelvis"
position = [0.0, 0.1, 0.0]
[markers.C]
segment = "pelvis"
position = [0.0, 0.0, 0.1]
[markers.D]
segment = "thigh_L"
"""


def test_a_minimal_file_loads_without_positions(tmp_path):
    path = tmp_path / "ms.toml"
    path.write_text(MINIMAL + '\n[[distances]]\na = "A"\nb = "B"\ntolerance = 0.001\n')
    ms = load_markerset(path)
    assert ms.name == "ms" and ms.names == ("A", "B", "C", "D")
    assert ms.solve == ("rigid", "hinge") and ms.options["thigh_L"] == {"axis": "X"}
    assert np.isnan(ms.positions[3]).all()
    np.testing.assert_allclose(ms.distances, [np.sqrt(0.02)])
    np.testing.assert_allclose(ms.rigid_distances("pelvis")[0, 1], np.sqrt(0.02))


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.replace('segment = "thigh_L"', 'segment = "shin_L"'),
         r"marker 'D' is on the unknown segment 'shin_L'"),
        (lambda t: t + '[markers.A]\nsegment = "pelvis"\n',
         r"not valid TOML \(a marker or segment defined twice\?\)"),
        (lambda t: t.replace("[markers.C]\nsegment = \"pelvis\"", "[markers.C]\nsegment = \"thigh_L\""),
         r"segment 'pelvis' is solved as 'rigid', which needs at least 3 markers, but it has 2"),
        (lambda t: t.replace('parent = "pelvis"', 'parent = "hips"'),
         r"segment 'thigh_L' names the parent 'hips'"),
        (lambda t: t.replace("[0.0, 0.1, 0.0]", "[0.0, 0.1]"),
         r"marker 'B' position must be \[x, y, z\]"),
        (lambda t: t.replace('solve = "hinge"', 'solve = "kabsch"'),
         r"solve = 'kabsch'; use one of rigid, hinge, interpolate, fixed"),
        (lambda t: t.replace('axis = "X"', 'axis = "W"'),
         r"hinge segment 'thigh_L' needs axis"),
        (lambda t: t.replace("[0.0, 0.1, 0.0]", "[0.2, 0.0, 0.0]").replace("0.0, 0.0, 0.1", "0.3, 0.0, 0.0"),
         r"rigid segment 'pelvis' are \(nearly\) collinear"),
        (lambda t: t + '[[distances]]\na = "A"\nb = "Q"\ntolerance = 0.01\n',
         r"\[\[distances\]\] entry 1 needs a and b naming two different markers"),
        (lambda t: t + '[[distances]]\na = "A"\nb = "B"\n',
         r"\(A-B\) needs tolerance"),
        (lambda t: t + '[[distances]]\na = "A"\nb = "D"\ntolerance = 0.01\n',
         r"has no distance and the markers have no nominal positions"),
        (lambda t: t.replace("[segments.pelvis]", "[segments.pelvis]\nparent = \"thigh_L\""),
         r"segment 'pelvis' names the parent 'thigh_L', which is not defined before it"),
        (lambda t: t.replace("[segments.pelvis]\n", "").replace('parent = "pelvis"\n', ""),
         r"marker 'A' is on the unknown segment 'pelvis'"),
    ],
)  # fmt: skip
def test_malformed_files_are_refused_with_a_reason(tmp_path, edit, message):
    text = edit(MINIMAL)
    assert text != MINIMAL
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(FileFormatError, match=message) as info:
        load_markerset(path)
    assert str(path) in str(info.value)


def test_missing_file_and_missing_positions(tmp_path, figure):
    with pytest.raises(InputError, match="marker-set file .*absent.toml does not exist"):
        load_markerset(tmp_path / "absent.toml")
    path = tmp_path / "ms.toml"
    path.write_text(MINIMAL)
    ms = load_markerset(path)
    with pytest.raises(InputError, match="without a nominal position cannot be placed: D"):
        markers_world(ms, figure, figure.rest[None])
    assert DEFAULT_MARKERSET.is_file()


def test_markers_stay_apart_and_outside_the_body_while_walking(figure, markerset):
    """Over the walk no two markers come closer than 4 cm (separate blobs in the images) and
    no marker enters any segment's occluding body (issue 7's black mesh)."""
    motion = walk(figure, frames=300, rate=50.0)
    x = markers_world(markerset, figure, motion.transforms)
    d = np.linalg.norm(x[:, :, None] - x[:, None], axis=3)
    d[:, np.arange(len(markerset)), np.arange(len(markerset))] = np.inf
    assert d.min() > 0.04
    for k, s in enumerate(figure.segments):
        head = motion.transforms[:, k, :3, 3]
        axis = motion.transforms[:, k, :3, 1] * s.length
        u = np.einsum("fmi,fi->fm", x - head[:, None], axis) / (axis * axis).sum(1)[:, None]
        u = np.clip(u, 0.0, 1.0)
        radius = s.radius[0] + u * (s.radius[1] - s.radius[0])
        gap = np.linalg.norm(x - head[:, None] - u[..., None] * axis[:, None], axis=2) - radius
        assert gap.min() > 0.0, f"a marker enters the body of {s.name}"
