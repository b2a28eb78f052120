"""Gap filling against the walking figure's true trajectories."""

import numpy as np
import pytest

from core.errors import InputError
from core.rig.figure import load_figure
from core.rig.markerset import load_markerset, markers_world
from core.synth.gait import walk
from core.synth.takes import hide_runs
from core.take import Take
from core.track.gaps import fill_gaps, gap_runs, rigid_fill, segment_template, spline_fill


@pytest.fixture(scope="module")
def walking():
    markerset, figure = load_markerset(), load_figure()
    motion = walk(figure, frames=1000, rate=100.0, seed=2)
    truth = markers_world(markerset, figure, motion.transforms)
    noisy = truth + np.random.default_rng(0).normal(0.0, 3e-4, truth.shape)
    return markerset, truth, noisy


def _take(xyz, markerset):
    return Take(xyz=xyz, labels=markerset.names, rate=100.0,
                residual=np.full(xyz.shape[:2], 0.1), cameras=np.full(xyz.shape[:2], 4))


def test_gap_runs():
    assert gap_runs([True, False, False, True, False]) == [(1, 3), (4, 5)]
    assert gap_runs([False, True]) == [(0, 1)]
    assert gap_runs(np.ones(4, bool)) == []
    with pytest.raises(InputError, match="shape"):
        gap_runs(np.ones((2, 2), bool))


def test_spline_fills_short_gaps_within_2mm_rms(walking):
    markerset, truth, noisy = walking
    hidden = hide_runs(truth.shape[:2], 0.05, (2, 10), rng=np.random.default_rng(1))
    xyz = noisy.copy()
    xyz[hidden] = np.nan
    out = fill_gaps(_take(xyz, markerset), None)  # splines only
    filled = hidden & out.valid()
    expected = sum(stop - start for k in range(hidden.shape[1])
                   for start, stop in gap_runs(~hidden[:, k])
                   if start > 0 and stop < len(hidden) and stop - start <= 10)
    assert filled.sum() == expected > 0.9 * hidden.sum()  # interior gaps up to 10 frames
    err = np.linalg.norm(out.xyz - truth, axis=2)[filled]
    assert np.sqrt(np.mean(err ** 2)) < 0.002
    assert np.all(out.residual[filled] == 0) and np.all(out.cameras[filled] == 0)
    assert np.all(out.residual[~hidden] == 0.1)  # measured samples untouched
    assert np.array_equal(out.xyz[~hidden], noisy[~hidden])
    record = out.metadata["processing"]["gap_fill"]
    assert record["spline_samples"] == filled.sum() and record["rigid_samples"] == 0
    assert sum(v["spline"] for v in record["markers"].values()) == filled.sum()


def test_spline_leaves_long_and_end_gaps():
    x = np.tile(np.arange(30.0)[:, None], (1, 3))
    x[[0, 1]] = np.nan
    x[5:20] = np.nan
    x[25:27] = np.nan
    out, done = spline_fill(x, max_gap=10)
    assert np.flatnonzero(done).tolist() == [25, 26]
    assert np.allclose(out[25:27, 0], [25.0, 26.0])  # a cubic is exact on a line
    with pytest.raises(InputError, match="context"):
        spline_fill(x, context=0)


def test_rigid_fill_of_long_gaps_within_3mm_rms(walking):
    markerset, truth, noisy = walking
    hidden = hide_runs(truth.shape[:2], 0.05, (15, 40), rng=np.random.default_rng(3))
    xyz = noisy.copy()
    xyz[hidden] = np.nan
    out = fill_gaps(_take(xyz, markerset), markerset, max_spline_gap=10)
    four = np.zeros(len(markerset), bool)
    for seg in ("pelvis", "spine3", "head"):
        four[markerset.markers_of(seg)] = True
    filled = hidden & out.valid()
    assert filled[:, four].sum() >= 0.5 * hidden[:, four].sum()
    assert not filled[:, ~four].any()  # three-marker segments cannot spare a marker
    err = np.linalg.norm(out.xyz - truth, axis=2)[filled]
    assert np.sqrt(np.mean(err ** 2)) < 0.003
    record = out.metadata["processing"]["gap_fill"]
    assert record["rigid_samples"] == filled.sum() and record["rigid"] is True
    assert record["unfilled_samples"] == (hidden & ~filled).sum()


def test_rigid_fill_from_the_nominal_shape(walking):
    """No frame shows the whole segment: the marker set's nominal positions are used."""
    markerset, truth, noisy = walking
    idx = markerset.markers_of("pelvis")
    seg = noisy[:, idx].copy()
    seg[:500, 0] = np.nan
    seg[500:, 1] = np.nan
    template = segment_template(seg, markerset.positions[idx])
    assert np.array_equal(template, markerset.positions[idx])
    assert segment_template(seg) is None
    pos, frames = rigid_fill(seg, template, marker=0)
    assert frames.tolist() == list(range(500))
    assert np.sqrt(np.mean(np.sum((pos - truth[:500, idx[0]]) ** 2, axis=1))) < 0.003
    with pytest.raises(InputError, match="template"):
        rigid_fill(seg, template[:3], marker=0)


def test_three_marker_segments_filled_with_joints_within_3mm_rms(walking):
    markerset, truth, noisy = walking
    figure = load_figure()
    hidden = hide_runs(truth.shape[:2], 0.05, (15, 40), rng=np.random.default_rng(4))
    xyz = noisy.copy()
    xyz[hidden] = np.nan
    take = _take(xyz, markerset)
    plain = fill_gaps(take, markerset)
    out = fill_gaps(take, markerset, figure=figure)
    three = np.array([len(markerset.markers_of(s)) == 3 for s in markerset.segment_of])
    gained = hidden & out.valid() & ~plain.valid()
    assert not (hidden & plain.valid())[:, three].any()
    assert gained[:, three].sum() >= 0.5 * hidden[:, three].sum()
    err = np.linalg.norm(out.xyz - truth, axis=2)[hidden & out.valid()]
    assert np.sqrt(np.mean(err ** 2)) < 0.003
    assert out.metadata["processing"]["gap_fill"]["figure"] == figure.name
