"""``primas demo``: the scores against known answers, failure handling, and the quick run."""

import json

import numpy as np
import pytest

from core.cli import main
from core.demo import report
from core.demo.scoring import score_bones, score_markers
from core.demo.setup import demo_scene
from core.errors import CalibrationError
from core.rig import Solution
from core.session.takes import solve_bones
from core.take import Take


def _truth(frames=20, markers=5, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, (frames, markers, 3)) + np.linspace(0, 1, frames)[:, None, None]


def test_score_markers_counts_labels_misses_and_errors():
    truth = _truth()
    names = [f"figure.M{j}" for j in range(5)]
    rng = np.random.default_rng(1)
    xyz = truth + rng.normal(0, 1e-4, truth.shape)
    xyz[0:3, 4] = np.nan  # not reconstructed
    xyz[5:10, [0, 1]] = xyz[5:10, [1, 0]]  # two labels swapped for 5 frames
    ghost = np.full((20, 1, 3), 9.0)  # an unlabelled track far from every marker
    take = Take(xyz=np.concatenate([xyz, ghost], axis=1),
                labels=[f"M{j}" for j in range(5)] + ["track_7"], rate=100.0)
    s = score_markers(take, names, truth)
    assert s["marker_frames"] == 100 and s["reconstructed"] == 97
    assert s["correct"] == 97 - 10 and s["wrong"] == 10
    assert s["labelled_fraction"] == pytest.approx(87 / 97)
    assert s["reconstructed_fraction"] == pytest.approx(0.97)
    assert s["marker_rms_mm"] == pytest.approx(0.1 * np.sqrt(3), rel=0.15)
    assert s["labelled_per_frame"][7] == pytest.approx(0.6)


def test_score_markers_refuses_a_truth_of_another_shape():
    take = Take(xyz=_truth(), labels=[f"M{j}" for j in range(5)], rate=100.0)
    with pytest.raises(Exception, match=r"\(20, 4, 3\)"):
        score_markers(take, [f"M{j}" for j in range(4)], _truth()[:, :4, :2])


def _rot_z(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def test_score_bones_measures_the_angle_between_solved_and_true_bones():
    F, S = 10, 3
    truth = np.tile(np.eye(4), (F, S, 1, 1))
    world = truth.copy()
    world[:, 1, :3, :3] = _rot_z(2.0)  # bone 1 off by 2 deg every frame
    world[4, 2, :3, :3] = _rot_z(-5.0)  # bone 2 off by 5 deg once
    valid = np.ones((F, S), bool)
    valid[9, 0] = False
    world[9, 0] = np.nan
    sol = Solution(world, valid, np.zeros((F, S, 4)), np.zeros((F, 3)))
    s = score_bones(sol, truth, ["a", "b", "c"])
    assert s["bone_error_max_deg"] == pytest.approx(5.0)
    assert s["bone_error_deg"] == pytest.approx(np.sqrt((10 * 4 + 25) / 29))
    assert s["per_bone_rms_deg"]["b"] == pytest.approx(2.0)
    assert s["solved_fraction"] == pytest.approx(29 / 30)


def test_summary_has_the_issue_keys_and_checks_the_targets(tmp_path):
    values = {"calibration_one_in": 5000.0, "marker_rms_mm": 0.3, "labelled_fraction": 0.995,
              "bone_error_deg": 0.5, "bone_error_max_deg": 3.5, "seconds": 100.0}
    report.write_summary(tmp_path / "summary.json", values, size="full")
    doc = json.loads((tmp_path / "summary.json").read_text())
    assert all(doc[k] == values[k] for k in report.SUMMARY_KEYS)
    met = {k: v["met"] for k, v in doc["targets"].items()}
    assert met == {"calibration_one_in": False, "marker_rms_mm": True, "labelled_fraction": True,
                   "bone_error_deg": True, "bone_error_max_deg": False, "seconds": True}
    assert report.check_targets(values, "quick")["calibration_one_in"]["met"]


def test_quick_scene_is_the_small_session():
    quick, full = demo_scene(quick=True), demo_scene()
    size = {o.type: o.frames for o in quick.objects}
    assert quick.cameras["ring"]["count"] == 4 and full.cameras["ring"]["count"] == 6
    assert size == {"plate": 3 * 4, "wand": 60, "lframe": 1, "figure": 40}
    assert {o.type: o.frames for o in full.objects} == {"plate": 5 * 6, "wand": 200,
                                                        "lframe": 1, "figure": 150}


@pytest.mark.parametrize("quick", [True, False])
def test_figure_markers_image_at_2_5_px_or_more_in_every_camera(quick):
    """Issue 8: markers sized to image at a radius of at least 2.5 px — the minor
    semi-axis of every figure marker's sphere image, every frame, every camera that sees
    it inside the image."""
    from core.synth.scene import scene_cameras, scene_markers
    from core.synth.sphere_image import sphere_image_axes

    scene = demo_scene(quick=quick)
    cameras = scene_cameras(scene)
    (motion,) = [m for o, m in scene_markers(scene, cameras) if o.type == "figure"]
    X = motion.markers.reshape(-1, 3)
    smallest = []
    for cam in cameras:
        axes, xy = sphere_image_axes(cam, X, motion.radius), cam.project(X)
        inside = ((xy >= 0) & (xy < cam.size)).all(axis=1) & np.isfinite(axes).all(axis=1)
        assert inside.sum() > 0.3 * len(X)
        smallest.append(axes[inside, 1].min())
    assert 2.5 <= min(smallest) < 4.0


def _disks(centres, radius, *, shape=(60, 80), full=50000.0):
    from core.synth.disks import disk_coverage

    return np.rint(full * disk_coverage(shape, centres, radius)).astype(np.uint16), full


@pytest.mark.parametrize("radius", [2.5, 3.0, 4.5])
def test_whole_blobs_keeps_whole_disks_and_drops_cut_and_touching_ones(radius):
    from core.detect.shape import blob_shapes, whole_blobs

    centres = np.array([[15.3, 20.7], [50.2, 20.1], [50.2 + 2 * radius + 0.4, 20.1],
                        [30.4, 45.4]])
    image, full = _disks(centres, radius)
    cut = image.copy()
    cut[:, 31:] = 0  # the last disk is half hidden behind an edge at x = 30.5
    cut[:35] = image[:35]
    shapes = blob_shapes(cut, centres, low=0.1 * full, full=full)
    assert shapes["roundness"][0] > 0.97 and abs(shapes["fill"][0] - 1) < 0.03
    assert shapes["radius"][0] == pytest.approx(radius, rel=0.05)
    assert shapes["shared"].tolist() == [False, True, True, False]
    assert shapes["roundness"][3] < 0.7
    assert whole_blobs(cut, centres, low=0.1 * full, full=full).tolist() == [True, False,
                                                                            False, False]


def test_solve_bones_leaves_a_bone_unsolved_rather_than_posing_it_from_a_bad_marker():
    from core.rig import load_mapping
    from core.rig.figure import load_figure
    from core.rig.markerset import load_markerset, markers_world
    from core.synth.gait import walk

    figure, markerset = load_figure(), load_markerset()
    motion = walk(figure, frames=30, rate=100.0)
    xyz = markers_world(markerset, figure, motion.transforms)
    bad = xyz.copy()
    j = list(markerset.names).index("LASI")
    bad[10:20, j] += [0.0, 0.0, 0.03]  # a wrong sample (3 cm off) for 10 frames
    take = Take(xyz=bad, labels=list(markerset.names), rate=100.0)
    solution, _ = solve_bones(take, figure, markerset, load_mapping("primas_body"))
    s = score_bones(solution, motion.transforms, figure.names)
    pelvis = figure.names.index("pelvis")
    assert solution.valid[:10, pelvis].all() and solution.valid[20:, pelvis].all()
    assert s["bone_error_max_deg"] < 0.1  # pelvis solved from its other three markers


class _Failing:
    def __init__(self, exc):
        self.exc = exc

    def render_session(self, *args, **kwargs):
        raise self.exc


@pytest.mark.parametrize("exc, status", [(CalibrationError("camera cam2 saw nothing"), 1),
                                         (KeyboardInterrupt(), 130)])
def test_a_failing_or_interrupted_run_names_the_stage_and_writes_no_results(
        tmp_path, monkeypatch, capsys, exc, status):
    import core.cli.render as render

    monkeypatch.setattr(render, "blender", lambda: _Failing(exc))
    out = tmp_path / "demo"
    out.mkdir()
    (out / "summary.json").write_text("{}")  # a previous run's result stays as it was
    assert main(["demo", "--quick", "--quiet", "--out", str(out)]) == status
    err = capsys.readouterr().err
    assert "'render'" in err and f"nothing was written to {out}" in err
    if status == 1:
        assert "camera cam2 saw nothing" in err
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    assert (out / "summary.json").read_text() == "{}"


def test_demo_refuses_a_file_as_the_output_folder(tmp_path, capsys):
    target = tmp_path / "file"
    target.write_text("x")
    assert main(["demo", "--quick", "--out", str(target)]) == 1
    assert "is a file" in capsys.readouterr().err


@pytest.fixture(scope="module")
def quick_demo(tmp_path_factory):
    """One ``primas demo --quick`` run (renders 416 images: minutes)."""
    pytest.importorskip("bpy")
    out = tmp_path_factory.mktemp("quick") / "demo"
    status = main(["demo", "--quick", "--quiet", "--fig3-samples", "10", "--out", str(out)])
    return status, out


@pytest.mark.slow
def test_quick_demo_writes_every_output(quick_demo):
    status, out = quick_demo
    assert status == 0
    for name in ("capture.blend", "take.c3d", "calibration.toml", "report.html",
                 "summary.json", "renders/markers.csv", "renders/render.json"):
        assert (out / name).is_file(), name
    assert not (out.parent / ".demo.partial").exists()
    doc = json.loads((out / "summary.json").read_text())
    assert set(report.SUMMARY_KEYS) <= set(doc)
    assert (out / "report.html").read_text().count("data:image/png;base64") >= 8


QUICK_SCORES = ("calibration_one_in", "marker_rms_mm", "labelled_fraction", "bone_error_deg")


@pytest.mark.slow
@pytest.mark.parametrize("key", QUICK_SCORES)
def test_quick_demo_reaches_the_quick_target(quick_demo, key):
    """The issue's quick targets, measured by the run against the scene's own truth:
    better than 1 : 3 000, under 2 mm, at least 99 % correctly labelled, under 2 deg RMS
    (the time target is the benchmark's; a test does not time)."""
    status, out = quick_demo
    assert status == 0
    doc = json.loads((out / "summary.json").read_text())
    target = report.check_targets(doc, "quick")[key]
    assert target["met"], f"{key} = {doc[key]} (target {target['target']})"
