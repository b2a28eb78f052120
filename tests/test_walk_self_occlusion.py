"""Issue 5's end-to-end figure: the walking figure seen by 6 cameras with geometric
self-occlusion (its own body hides a third of the marker images), 0.05 px centre noise and
5 % of images dropped at random — matched, reconstructed, tracked and labelled."""

import numpy as np
import pytest

from core.reconstruct.frame import reconstruct_frame
from core.rig.figure import load_figure
from core.rig.markerset import load_markerset, markers_world
from core.synth.gait import walk
from core.synth.occlusion import visible
from core.synth.rigs import observe, ring_rig
from core.track.takes import take_from_points


@pytest.fixture(scope="module")
def walk_scene():
    figure, markerset = load_figure(), load_markerset()
    motion = walk(figure, frames=300, rate=100.0, seed=4)
    truth = markers_world(markerset, figure, motion.transforms)
    rig = ring_rig(6, radius=5.0, seed=4)
    seen = visible(figure, motion.transforms, truth, np.array([c.center for c in rig]))
    sim = observe(rig, truth, sigma_px=0.05, occlusion=0.05, seed=5)
    sim = sim.subset(seen[sim.frame, sim.camera, sim.marker])
    return figure, markerset, rig, truth, seen, sim


def test_self_occlusion_is_substantial(walk_scene):
    *_, seen, sim = walk_scene
    assert 0.55 < seen.mean() < 0.85  # the body hides 15-45 % of the marker images


@pytest.mark.parametrize("matcher", ["plane", "rays"])
def test_labels_correct_on_995_permille_of_marker_frames(walk_scene, matcher):
    figure, markerset, rig, truth, seen, sim = walk_scene
    obs = sim.to_observations(identified=False)
    xyz, res, cams = [], [], []
    for _frame, points in obs.by_camera_frame(rig.names):
        p = reconstruct_frame(rig, points, matcher=matcher)
        xyz.append(p.xyz), res.append(p.residual), cams.append(p.cameras)
    take = take_from_points(xyz, res, cams, rate=100.0, markerset=markerset, figure=figure)
    names = list(markerset.names)
    # a marker-frame counts when the marker reached at least 3 cameras (2-ray points are
    # accepted only where unambiguous, so those may stay open in a frame)
    images = np.zeros(truth.shape[:2], int)
    np.add.at(images, (sim.frame, sim.marker), 1)
    scored = images >= 3
    correct = wrong = 0
    for k, name in enumerate(names):
        col = take.labels.index(name) if name in take.labels else None
        got = take.xyz[:, col] if col is not None else np.full(truth[:, k].shape, np.nan)
        err = np.linalg.norm(got - truth[:, k], axis=1)
        correct += np.count_nonzero(scored[:, k] & (err < 5e-3))
        wrong += np.count_nonzero(np.isfinite(err) & (err >= 5e-3))
    total = np.count_nonzero(scored)
    print(f"{matcher}: {correct}/{total} = {correct / total:.5f} correctly labelled, {wrong} wrong")
    assert correct / total >= 0.995, (correct, total)
    assert wrong == 0  # never a label on another marker's point
