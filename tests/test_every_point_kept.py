"""Every reconstructed point is written, with its coordinates as reconstructed (issue 16).

Three scenes go through ``primas reconstruct``'s path (:func:`reconstruct_recording`: 2-D
centres of a synthetic 4-camera ring → points per frame → tracks → the take → a file): the
walking figure with its marker set, the figure with props at 10 and 25 m/s, and 21 body
keypoints with the jitter of a markerless model at 60 Hz (no marker set). Written samples ÷
reconstructed points must be exactly 1, each sample equal to its point bit for bit. (The
real case of the issue is Pose2Sim's demo on a Qualisys calibration, which is QTM XML this
project cannot read yet; the synthetic ring stands in for it.)
"""

import re

import numpy as np
import pytest

from core.cli import main
from core.errors import InputError
from core.formats.calibration_toml import save_calibration
from core.formats.markers3d import read_markers
from core.formats.observations_csv import write_observations
from core.rig.markerset import load_markerset
from core.session.takes import reconstruct_recording
from core.synth.rigs import observe
from core.synth.tracking_scenes import (
    Scene,
    jump_percentiles,
    keypoint_walk,
    marker_walk,
    observe_scene,
    prop_walk,
)
from core.track.takes import take_from_points

SCENES = {
    # name: (scene, rate, marker set, observation options)
    "walk": (lambda: marker_walk(300, rate=100.0, seed=3), "builtin", dict(occlusion=0.2)),
    "props": (lambda: prop_walk(300, rate=100.0, seed=3), "builtin", dict(occlusion=0.05)),
    "jitter": (lambda: keypoint_walk(600, seed=1), None, dict(radius=7.0)),
}


def _rows(xyz, residual, cameras):
    """``(N, 5)`` rows (x, y, z, residual, cameras), sorted: a frame's samples as a set."""
    rows = np.column_stack([xyz, residual, cameras]).astype(np.float64)
    return rows[np.lexsort(rows.T[::-1])]


def _assert_every_point_written(take, points):
    """Written samples ÷ reconstructed points = 1, and every sample is its point."""
    valid = take.valid()
    n_points = sum(len(p.xyz) for p in points)
    assert n_points > 0
    assert valid.sum() / n_points == 1.0
    for f, p in enumerate(points):
        on = valid[f]
        written = _rows(take.xyz[f, on], take.residual[f, on], take.cameras[f, on])
        assert np.array_equal(written, _rows(p.xyz, p.residual, p.cameras.sum(axis=1))), \
            f"frame {f}: the written samples are not the reconstructed points"


@pytest.fixture(scope="module", params=sorted(SCENES))
def recorded(request, tmp_path_factory):
    make, markerset, options = SCENES[request.param]
    scene = make()
    rig, obs = observe_scene(scene, **options)
    tmp = tmp_path_factory.mktemp(request.param)
    write_observations(tmp / "obs.csv", obs)
    save_calibration(tmp / "cal.toml", rig)
    done = reconstruct_recording(tmp / "obs.csv", tmp / "cal.toml", tmp / "take.csv",
                                 rate=scene.rate, markerset=markerset)
    return request.param, scene, done, tmp


def test_every_reconstructed_point_is_written_as_reconstructed(recorded):
    name, scene, done, tmp = recorded
    take, points = done.take, done.reconstruction.points
    _assert_every_point_written(take, points)
    back = read_markers(tmp / "take.csv", rate=scene.rate)  # the file, bit for bit
    assert back.labels == take.labels
    np.testing.assert_array_equal(back.xyz, take.xyz)
    # the unlabelled trajectories: *1, *2, ... after the marker set's columns
    n = 0 if SCENES[name][1] is None else len(load_markerset())
    loose = take.labels[n:]
    assert loose == [f"*{i + 1}" for i in range(len(loose))]
    assert all(re.fullmatch(r"\*[1-9][0-9]*", lab) for lab in loose)
    first = [np.flatnonzero(take.valid()[:, n + i])[0] for i in range(len(loose))]
    assert first == sorted(first)  # numbered in the order of their first frame


def test_the_labelled_samples_are_right_and_fast_points_are_written(recorded):
    name, scene, done, _ = recorded
    take = done.take
    if name == "jitter":  # the gate follows the jitter: long trajectories (before: 27 %)
        length = take.valid().sum(axis=0)
        assert length[length >= 30].sum() >= 0.8 * length.sum()
        return
    names = list(load_markerset().names)
    labelled = take.select_markers(names).xyz
    ok = np.isfinite(labelled[..., 0])
    err = np.linalg.norm(labelled[ok] - scene.truth[:, :len(names)][ok], axis=1)
    assert err.max() < 5e-3  # no marker carries another's point
    assert ok.mean() > 0.9
    if name == "props":
        t = np.arange(len(scene.truth))
        for k, speed in ((len(names), 10.0), (len(names) + 1, 25.0)):
            truth = scene.truth[:, k]
            assert np.median(np.linalg.norm(np.diff(truth, axis=0), axis=1)) * scene.rate \
                == pytest.approx(speed, rel=0.01)
            # every frame's prop point is in the take, in an unlabelled trajectory
            d = np.linalg.norm(take.xyz[:, len(names):] - truth[:, None], axis=2)
            near = np.where(np.isfinite(d), d, np.inf).min(axis=1, initial=np.inf)
            assert np.all(near[t] < 5e-3), f"the prop at {speed} m/s lost frames"
        # the prop at 10 m/s is one trajectory (the gate adapts to its 200 m/s²)
        d = np.linalg.norm(take.xyz - scene.truth[:, len(names)][:, None], axis=2)
        holders = {int(np.nanargmin(row)) for row in np.where(np.isnan(d), np.inf, d)}
        assert len(holders) == 1


def test_the_jitter_scene_has_the_figures_of_real_markerless_data():
    scene = keypoint_walk(600, seed=1)
    median, p95, largest = jump_percentiles(scene)
    assert 0.013 < median < 0.017 and 0.055 < p95 < 0.075 and 0.12 < largest < 0.22


def _unlinkable(frames=20, seed=0):
    """Two to four points per frame, anywhere in the volume: no two frames link."""
    rng = np.random.default_rng(seed)
    truth = np.full((frames, 4, 3), np.nan)
    for f in range(frames):
        k = rng.integers(2, 5)
        truth[f, :k] = rng.uniform([-1.5, -1.5, 0.2], [1.5, 1.5, 1.8], (k, 3))
    return Scene(truth, tuple("ABCD"), 100.0)


@pytest.mark.parametrize("ext", ["csv", "c3d", "trc"])
def test_points_that_never_form_a_trajectory_are_written(tmp_path, ext):
    """Before: "the take has no markers; a points CSV needs at least one" (CSV) or "a C3D
    file needs at least one frame and one marker"."""
    scene = _unlinkable()
    rig, obs = observe_scene(scene, radius=6.0)
    write_observations(tmp_path / "obs.csv", obs)
    save_calibration(tmp_path / "cal.toml", rig)
    out = tmp_path / f"take.{ext}"
    assert main(["reconstruct", str(tmp_path / "obs.csv"), "--calibration",
                 str(tmp_path / "cal.toml"), "--out", str(out)]) == 0
    take = read_markers(out, rate=100.0) if ext == "csv" else read_markers(out)
    n_truth = int(np.isfinite(scene.truth[..., 0]).sum())
    assert take.valid().sum() == n_truth
    assert all(lab.startswith("*") for lab in take.labels)


def test_take_from_points_keeps_the_tentative_and_the_lone_points():
    """A path shorter than ``confirm`` and a ghost seen once are trajectories of their own;
    a confirmed track holds its first (tentative) frames."""
    path = np.array([0.0, 0.0, 1.0]) + np.arange(6)[:, None] * [0.01, 0.0, 0.0]
    short = np.array([1.0, 1.0, 1.0]) + np.arange(2)[:, None] * [0.0, 0.01, 0.0]
    frames = [np.array([path[f]]) for f in range(6)]
    frames[1] = np.vstack([frames[1], short[0]])
    frames[2] = np.vstack([frames[2], short[1], [[-1.0, 0.5, 0.3]]])
    take = take_from_points(frames, rate=100.0, tracking={"confirm": 3})
    assert take.labels == ["*1", "*2", "*3"]
    np.testing.assert_array_equal(take.xyz[:, 0], path)
    np.testing.assert_array_equal(take.xyz[1:3, 1], short)
    assert take.valid()[:, 2].sum() == 1
    assert take.metadata["processing"]["tracking"]["tentative_tracks"] == 2


def test_marker_labels_that_could_collide_are_refused():
    markerset = load_markerset()
    from dataclasses import replace

    starred = replace(markerset, names=("*1",) + tuple(markerset.names[1:]))
    with pytest.raises(InputError, match=r"starting with '\*'"):
        take_from_points([np.zeros((1, 3))], rate=100.0, markerset=starred)


def test_a_recording_without_any_point_is_refused_with_the_reason(tmp_path, capsys):
    scene = marker_walk(5, rate=100.0)
    rig, _ = observe_scene(scene)
    seen = observe(rig, scene.truth, seed=1)
    one = seen.subset(seen.camera == 0)  # one camera: nothing to intersect
    write_observations(tmp_path / "obs.csv", one.to_observations(identified=False))
    save_calibration(tmp_path / "cal.toml", rig)
    assert main(["reconstruct", str(tmp_path / "obs.csv"), "--calibration",
                 str(tmp_path / "cal.toml"), "--out", str(tmp_path / "x.c3d")]) != 0
    assert "no 3-D point could be reconstructed" in capsys.readouterr().err
    assert not (tmp_path / "x.c3d").exists()


def qualisys_rig(path):
    """The 4 portrait cameras (1088 × 1920) of the Qualisys QTM calibration that Pose2Sim's
    demo ships (``../shared/data/calibration``), read here for the test only: QTM gives
    each camera's rotation ``r`` (world to a camera whose y points up and z backwards) and
    its position in mm, and its intrinsics in sensor units of 1/64 px. World → OpenCV
    camera: ``R = diag(1, -1, -1) r``, ``t = −R C``."""
    import xml.etree.ElementTree as ET

    from core.camera.model import Camera, CameraSet

    cameras = []
    for tag in ET.parse(path).getroot().findall("cameras/camera"):
        tr, it = tag.find("transform").attrib, tag.find("intrinsic").attrib
        fov = tag.find("fov_video").attrib
        r = np.array([[float(tr[f"r{i}{j}"]) for j in (1, 2, 3)] for i in (1, 2, 3)])
        centre = np.array([float(tr[k]) for k in "xyz"]) / 1000.0
        K = np.array([[float(it["focalLengthU"]) / 64, 0.0, float(it["centerPointU"]) / 64],
                      [0.0, float(it["focalLengthV"]) / 64, float(it["centerPointV"]) / 64],
                      [0.0, 0.0, 1.0]])
        dist = [float(it[k]) for k in ("radialDistortion1", "radialDistortion2",
                                       "tangentalDistortion1", "tangentalDistortion2",
                                       "radialDistortion3")]
        R = np.diag([1.0, -1.0, -1.0]) @ r
        cameras.append(Camera(tag.attrib["serial"], (int(fov["right"]) + 1,
                                                     int(fov["bottom"]) + 1),
                              K, np.array(dist), R, -R @ centre))
    return CameraSet(cameras, {"units": "m", "source": str(path)})


def test_jittered_body_points_through_the_real_qualisys_cameras(shared_data, tmp_path):
    """The issue's case rebuilt: 21 body keypoints with a markerless model's jitter at
    60 Hz, seen through the real 4-camera Qualisys calibration. Before: 77 % written."""
    rig = qualisys_rig(shared_data / "calibration" / "qualisys-4cam.qca.txt")
    scene = keypoint_walk(600, seed=1)
    # the walk where the optical axes meet (least squares), on the floor z = 0
    A, b = np.zeros((3, 3)), np.zeros(3)
    for cam in rig:
        axis = cam.R[2]  # the optical axis in the world
        P = np.eye(3) - np.outer(axis, axis)
        A, b = A + P, b + P @ (-cam.R.T @ cam.t)
    middle = np.linalg.solve(A, b)
    truth = scene.truth + (middle - np.nanmean(scene.truth, axis=(0, 1))) * [1, 1, 0]
    scene = Scene(truth, scene.labels, scene.rate)
    seen = observe(rig, scene.truth, sigma_px=0.3, seed=2)
    views = np.zeros(scene.truth.shape[:2], np.int64)
    np.add.at(views, (seen.frame, seen.marker), 1)
    assert (views >= 2).mean() > 0.7  # the demo's cameras see most of the walk
    write_observations(tmp_path / "obs.csv", seen.to_observations(identified=False))
    save_calibration(tmp_path / "cal.toml", rig)
    done = reconstruct_recording(tmp_path / "obs.csv", tmp_path / "cal.toml",
                                 tmp_path / "take.c3d", rate=scene.rate)
    points = done.reconstruction.points
    found = np.zeros(views.shape, bool)
    for f, p in enumerate(points):  # reconstructed points near a true one (2 cm)
        if len(p.xyz):
            d = np.linalg.norm(p.xyz[:, None] - truth[f][None], axis=2)
            near = d.min(axis=1) < 0.02
            found[f, d.argmin(axis=1)[near]] = True
    assert found[views == 4].mean() > 0.99  # (3 views: 95 %, 2 views: 82 %)
    _assert_every_point_written(done.take, points)
    back = read_markers(tmp_path / "take.c3d")
    assert back.valid().sum() == done.take.valid().sum()
