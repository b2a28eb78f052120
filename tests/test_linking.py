"""Linking calibrations of camera subsets through a small known set of markers."""

import numpy as np
import pytest

from core.calibration.floor import transform_cameras
from core.calibration.linking import link_calibrations
from core.calibration.stick import calibrate_stick
from core.camera.model import express_in
from core.errors import CalibrationError, InputError
from core.synth.rigs import observe
from core.synth.volume import accuracy, volume_rig, wand_wave

SIGMA = 0.02
# five spherical markers, 0.3–0.6 m apart, all distances different
KNOWN = np.array([[0.0, 0, 0], [0.5, 0, 0], [0.1, 0.35, 0], [0.2, 0.1, 0.4], [0.45, 0.3, 0.2]])


@pytest.fixture(scope="module")
def rig():
    return volume_rig(seed=1)


def _part(rig, cams, seed):
    """A wand calibration of the cameras ``cams`` only (its own world: their first camera)."""
    sub = rig.replace(cameras=[rig[i] for i in cams])
    w = observe(sub, wand_wave(600, seed=seed), sigma_px=SIGMA, seed=seed + 1)
    cs, _ = calibrate_stick(list(sub), w.frame, w.camera, w.xy)
    return cs


def _known_recording(rig, n_frames=20, seed=9):
    T = np.eye(4)
    T[:3, 3] = (-0.2, -0.15, 0.9)
    X = KNOWN + T[:3, 3]
    return observe(rig, np.repeat(X[None], n_frames, axis=0), sigma_px=SIGMA, seed=seed), T


@pytest.fixture(scope="module")
def parts(rig):
    # a bilateral split: each half is calibrated on its own (its own world and scale)
    return [_part(rig, [0, 1, 2, 3], 3), _part(rig, [4, 5, 6, 7], 5)]


@pytest.mark.parametrize("identified", [True, False])
def test_two_halves_are_joined(rig, parts, identified):
    obs, T = _known_recording(rig)
    cs, res = link_calibrations(parts, obs.frame, obs.camera, obs.xy, rig.names, KNOWN,
                                marker=obs.marker if identified else None, world="first")
    assert cs.names == rig.names
    acc = accuracy(cs, rig)
    print("linked halves:", acc)
    assert acc["one_in"] > 20_000
    assert all(abs(s - 1) < 5e-4 for s in res.scales)
    md = cs.metadata
    assert md["method"] == "linking" and md["parts"] == ["cam0, cam1, cam2, cam3",
                                                         "cam4, cam5, cam6, cam7"]
    assert md["length_rms_mm"] < 0.2 and md["warnings"] == []
    # the object's frame as world: cameras equal the truth expressed in the object's frame
    cs2, _ = link_calibrations(parts, obs.frame, obs.camera, obs.xy, rig.names, KNOWN,
                               marker=obs.marker)
    for c, t in zip(cs2, express_in(rig, T), strict=True):
        assert np.linalg.norm(c.center - t.center) < 3e-3


def test_a_part_with_arbitrary_scale_gets_the_known_scale(rig, parts):
    obs, _ = _known_recording(rig)
    shrunk = transform_cameras(parts[1], np.eye(3), np.zeros(3), scale=0.37)
    cs, res = link_calibrations([parts[0], shrunk], obs.frame, obs.camera, obs.xy, rig.names,
                                KNOWN, marker=obs.marker, world="first")
    assert abs(res.scales[1] * 0.37 - 1) < 1e-3
    assert any("part 2" in w and "corrected" in w for w in cs.metadata["warnings"])
    assert accuracy(cs, rig)["one_in"] > 20_000


def test_bad_input(rig, parts):
    obs, _ = _known_recording(rig, n_frames=3)
    with pytest.raises(InputError, match="at least two calibrations"):
        link_calibrations(parts[:1], obs.frame, obs.camera, obs.xy, rig.names, KNOWN)
    with pytest.raises(InputError, match="more than one calibration"):
        link_calibrations([parts[0], parts[0]], obs.frame, obs.camera, obs.xy, rig.names, KNOWN)
    renamed = [f"c{i}" for i in range(8)]
    with pytest.raises(InputError, match="did not record the linking markers"):
        link_calibrations(parts, obs.frame, obs.camera, obs.xy, renamed, KNOWN)
    with pytest.raises(CalibrationError, match="known marker set .*part 1: cam0"):
        link_calibrations(parts, obs.frame, obs.camera, obs.xy, rig.names, KNOWN * 1.5)


def test_cli_link(rig, parts, tmp_path, capsys):
    from core.cli import main
    from core.formats.calibration_toml import load_calibration, save_calibration
    from core.formats.observations_csv import write_observations

    for k, p in enumerate(parts):
        save_calibration(tmp_path / f"part{k}.toml", p)
    obs, _ = _known_recording(rig)
    names = [f"m{i}" for i in range(len(KNOWN))]
    write_observations(tmp_path / "known.csv", obs.to_observations(identified=False))
    (tmp_path / "known_xyz.csv").write_text("marker,x,y,z\n" + "".join(
        f"{n},{x},{y},{z}\n" for n, (x, y, z) in zip(names, KNOWN, strict=True)))
    out = tmp_path / "linked.toml"
    assert main(["calibrate", "link", str(tmp_path / "known.csv"), "--parts",
                 f"{tmp_path / 'part0.toml'},{tmp_path / 'part1.toml'}", "--object",
                 str(tmp_path / "known_xyz.csv"), "--out", str(out)]) == 0
    assert "part 2: known markers measured" in capsys.readouterr().out
    cal = load_calibration(out)
    assert cal.names == rig.names and accuracy(cal, rig)["one_in"] > 20_000
    assert main(["calibrate", "link", str(tmp_path / "known.csv"), "--out", str(out)]) == 1
    assert "link needs --parts" in capsys.readouterr().err
