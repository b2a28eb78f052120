"""`primas reconstruct`: simulated 2-D centres of the walking figure in, labelled 3-D out."""

import numpy as np
import pytest

from core.cli import main
from core.formats.calibration_toml import load_calibration, save_calibration
from core.formats.markers3d import read_markers
from core.formats.observations_csv import Observations2D, read_observations, write_observations
from core.rig.figure import load_figure
from core.rig.markerset import load_markerset, markers_world
from core.session.takes import reconstruct_recording, reconstruct_take
from core.synth.gait import walk
from core.synth.rigs import observe, ring_rig
from core.take import up_axis_rotation


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("reconstruct")
    figure, markerset = load_figure(), load_markerset()
    motion = walk(figure, frames=80, rate=100.0, seed=3)
    truth = markers_world(markerset, figure, motion.transforms)
    rig = ring_rig(6, radius=5.0, seed=1)
    sim = observe(rig, truth, sigma_px=0.05, occlusion=0.03, seed=2)
    write_observations(tmp / "obs.csv", sim.to_observations(identified=False))
    save_calibration(tmp / "cal.toml", rig)
    return tmp, truth, list(markerset.names)


@pytest.mark.parametrize("ext", ["c3d", "trc", "csv"])
def test_labelled_take_matches_the_truth(recording, ext, capsys):
    tmp, truth, names = recording
    out = tmp / f"take.{ext}"
    code = main(["reconstruct", str(tmp / "obs.csv"), "--calibration", str(tmp / "cal.toml"),
                 "--markerset", "builtin", "--out", str(out)])
    assert code == 0
    assert "frames/s" in capsys.readouterr().err
    take = read_markers(out, rate=100.0) if ext == "csv" else read_markers(out)
    assert take.n_frames == truth.shape[0]  # the recording's frames, rows in order
    labelled = [lab for lab in take.labels if lab in names]
    assert len(labelled) >= 0.95 * len(names)
    errors, present, total = [], 0, 0
    for lab in labelled:
        k = take.labels.index(lab)
        xyz = take.xyz[:, k] @ up_axis_rotation(take.metadata).T  # TRC files are Y-up
        ok = np.all(np.isfinite(xyz), axis=1)
        present += ok.sum()
        total += len(ok)
        errors.append(xyz[ok] - truth[ok, names.index(lab)])
    err = np.linalg.norm(np.vstack(errors), axis=1)
    assert present / total > 0.97
    assert np.sqrt(np.mean(err**2)) < 1.0e-3  # metres
    assert np.max(err) < 5e-3  # no mislabelled sample


def test_unlabelled_tracks_without_a_marker_set(recording):
    tmp, truth, _ = recording
    out = tmp / "tracks.csv"
    assert main(["reconstruct", str(tmp / "obs.csv"), "--calibration", str(tmp / "cal.toml"),
                 "--matcher", "rays", "--out", str(out)]) == 0
    take = read_markers(out, rate=100.0)
    assert all(lab.startswith("*") for lab in take.labels)
    assert take.n_markers >= truth.shape[1]


def test_mismatched_cameras_and_bad_extension(recording, tmp_path, capsys):
    tmp, _, _ = recording
    from core.camera.model import CameraSet

    cams = load_calibration(tmp / "cal.toml")
    renamed = CameraSet([c.replace(name=f"other{i}") for i, c in enumerate(cams)])
    save_calibration(tmp_path / "other.toml", renamed)
    assert main(["reconstruct", str(tmp / "obs.csv"), "--calibration",
                 str(tmp_path / "other.toml"), "--out", str(tmp_path / "x.c3d")]) == 1
    assert "does not calibrate" in capsys.readouterr().err
    assert main(["reconstruct", str(tmp / "obs.csv"), "--calibration", str(tmp / "cal.toml"),
                 "--out", str(tmp_path / "x.bvh")]) == 1
    assert ".c3d" in capsys.readouterr().err


def test_observations_without_a_row_are_refused(recording, tmp_path, capsys):
    tmp, _, _ = recording
    (tmp_path / "empty.csv").write_text("frame,camera,x,y\n")
    assert main(["reconstruct", str(tmp_path / "empty.csv"), "--calibration",
                 str(tmp / "cal.toml"), "--out", str(tmp_path / "x.c3d")]) == 1
    assert "holds no observations" in capsys.readouterr().err
    assert not (tmp_path / "x.c3d").exists()


def test_recording_keeps_its_frame_numbers_and_empty_frames(recording, tmp_path):
    """Observations from frame 50 on, frames 60-62 without any point: the take starts at
    frame 50 and keeps empty rows where nothing was seen."""
    tmp, truth, names = recording
    obs = read_observations(tmp / "obs.csv")
    keep = ~np.isin(obs.frame, [10, 11, 12])
    write_observations(tmp_path / "obs.csv", Observations2D(
        frame=obs.frame[keep] + 50, camera=obs.camera[keep], xy=obs.xy[keep],
        camera_names=obs.camera_names))
    done = reconstruct_recording(tmp_path / "obs.csv", tmp / "cal.toml", tmp_path / "take.c3d",
                                 markerset="builtin")
    take = done.take
    assert take.first_frame == 50 and take.n_frames == done.n_frames == truth.shape[0]
    assert not take.valid()[10:13].any() and take.valid()[13:].mean() > 0.9
    assert done.n_points == sum(len(p.xyz) for p in done.reconstruction.points)
    assert [len(p.xyz) for p in done.reconstruction.points[10:13]] == [0, 0, 0]
    assert done.reconstruction.image_residuals == {}  # not computed for the command
    assert 0 < done.matching_s <= done.total_s
    assert done.summary().startswith(f"{truth.shape[0]} frames, {done.n_points} 3-D points")
    written = read_markers(tmp_path / "take.c3d")
    assert written.first_frame == 50 and written.labels == take.labels


def test_image_residuals_are_computed_on_request(recording):
    tmp, _, _ = recording
    cameras = load_calibration(tmp / "cal.toml")
    obs = read_observations(tmp / "obs.csv").reorder_cameras(cameras.names)
    full = reconstruct_take(cameras, obs, range(5), rate=100.0)
    bare = reconstruct_take(cameras, obs, range(5), rate=100.0, image_residuals=False)
    assert set(full.image_residuals) == set(cameras.names)
    assert all(0 < len(r) and r.max() < 1.0 for r in full.image_residuals.values())  # px
    assert bare.image_residuals == {}
    np.testing.assert_array_equal(full.take.xyz, bare.take.xyz)
