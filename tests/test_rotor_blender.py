"""The Rotor panel in real headless Blender: ``primas.rotor_analysis`` on a 2-D observations
CSV and on a C3D (both made through core's projected-centres path) writes what ``primas
rotor`` writes, shows the key figures, keys the angles on the rotor empty; bad settings give
an error in Blender's UI and change nothing."""

import csv
import json
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from core.cli import main
from core.formats.calibration_toml import save_calibration
from core.formats.markers3d import write_markers
from core.formats.observations_csv import write_observations
from core.rotor.cameras import calibrated_volume
from core.rotor.model import RotorModel, simulate
from core.synth.rotor import observe_markers, rod_recording, rotor_cameras
from core.take import Take

pytestmark = pytest.mark.blender
RATE = 50.0
FRAMES = 150  # three rotations of the default 1 Hz rotor


@pytest.fixture
def panel(addon):
    return sys.modules[f"{addon}.primas_addon.rotor_panel"]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("rotor_panel")
    m = RotorModel()
    cams = rotor_cameras(m)
    cams = cams.replace(calibrated_volume=calibrated_volume(rod_recording(m, 300)))
    truth = simulate(m, FRAMES, rate=RATE)
    obs = observe_markers(cams, truth, sigma_px=0.04, seed=4)
    write_observations(d / "rotor_2d.csv", obs.to_observations(identified=False))
    save_calibration(d / "cal.toml", cams)
    write_markers(d / "rotor.c3d", Take(xyz=truth.markers, labels=truth.names, rate=RATE))
    return SimpleNamespace(dir=d, truth=truth)


def _settings(scene, **values):
    props = scene.primas_rotor
    props.input = props.calibration = props.rotor = props.output = ""
    props.key_angles, props.plots, props.figures = True, False, ""
    props.orders, props.up, props.rate = "1,2,3,4", (0.0, 0.0, 1.0), 0.0
    for key, value in values.items():
        setattr(props, key, str(value) if hasattr(value, "parts") else value)
    return props


def _flap(path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return np.array([float(r["flap_deg"]) if r["flap_deg"] else np.nan
                     for r in rows]).reshape(-1, 2)


def test_2d_observations_from_the_panel(bpy_module, panel, files, empty_scene, tmp_path):
    bpy = bpy_module
    d = files.dir
    out = tmp_path / "panel"
    _settings(empty_scene, input=d / "rotor_2d.csv", calibration=d / "cal.toml", output=out)
    assert bpy.ops.primas.rotor_analysis() == {"FINISHED"}
    flap = _flap(out / "angles.csv")
    err = np.sqrt(np.nanmean((flap - files.truth.flap_deg) ** 2, axis=0))
    assert np.all(err < 0.05) and np.isfinite(flap).mean() > 0.99
    # the same files as the command's
    assert main(["rotor", str(d / "rotor_2d.csv"), "--calibration", str(d / "cal.toml"),
                 "--out", str(tmp_path / "cli"), "--no-plots"]) == 0
    assert (out / "angles.csv").read_text() == (tmp_path / "cli" / "angles.csv").read_text()
    assert (out / "peaks.csv").read_text() == (tmp_path / "cli" / "peaks.csv").read_text()
    # the key figures in the panel
    figures = json.loads(empty_scene.primas_rotor.figures)
    assert abs(figures["rotation_hz"] - 1.0) < 1e-3 and figures["frames"] == FRAMES
    for b, blade in enumerate(figures["blades"]):
        assert abs(blade["mean_flap_deg"] - np.nanmean(flap[:, b])) < 1e-6  # csv: 6 decimals
        assert [p["order"] for p in blade["peaks"]] == [1, 2, 3, 4]
    one_p = figures["blades"][1]["peaks"][0]
    assert abs(one_p["amplitude_deg"] - 0.45) < 0.03
    lines = [t for t, _ in panel.figure_lines(figures)]
    assert lines[0].startswith(f"{FRAMES} frames at 50 Hz; rotor 1.00")
    assert lines[2].startswith(f"blade 2: flap {figures['blades'][1]['mean_flap_deg']:.3f}°")
    # the angles keyed on the rotor empty, one key per frame
    obj = bpy.data.objects[panel.EMPTY]
    bag = panel.bake.channelbag_of(obj)
    curve = bag.fcurves.find('["flap_deg_2"]')
    frames, values = panel.bake.read_fcurve(curve)
    keep = np.isfinite(flap[:, 1])
    np.testing.assert_array_equal(frames, np.arange(FRAMES)[keep])
    np.testing.assert_allclose(values, flap[keep, 1], atol=1e-5)  # float32 keys
    assert np.linalg.norm(np.array(obj.location) - (0.0, 0.0, 20.0)) < 0.05
    assert bag.fcurves.find('["azimuth_deg"]') is not None


def test_the_panel_draws_settings_and_figures(bpy_module, panel, files, empty_scene,
                                              tmp_path):
    from test_calibration_panel import _draw  # the UILayout stand-in that checks names

    bpy = bpy_module
    drawn = _draw(bpy.types.PRIMAS_PT_rotor, bpy.context)
    assert ("operator", "primas.rotor_analysis") in drawn
    assert not [x for x in drawn if x[0] == "label"]  # no figures yet
    _settings(empty_scene, input=files.dir / "rotor.c3d", output=tmp_path / "o")
    assert bpy.ops.primas.rotor_analysis() == {"FINISHED"}
    labels = [t for kind, t in _draw(bpy.types.PRIMAS_PT_rotor, bpy.context) if kind == "label"]
    figures = json.loads(empty_scene.primas_rotor.figures)
    assert labels == [t for t, _ in panel.figure_lines(figures)]
    assert labels[-1] == f"report: {tmp_path / 'o' / 'report.md'}"


def test_c3d_from_the_panel(bpy_module, panel, files, empty_scene, tmp_path):
    bpy = bpy_module
    out = tmp_path / "c3d"
    _settings(empty_scene, input=files.dir / "rotor.c3d", output=out, key_angles=False)
    assert bpy.ops.primas.rotor_analysis() == {"FINISHED"}
    np.testing.assert_allclose(_flap(out / "angles.csv"), files.truth.flap_deg, atol=2e-3)
    assert panel.EMPTY not in bpy.data.objects
    figures = json.loads(empty_scene.primas_rotor.figures)
    assert any("no calibrated volume" in n for n in figures["notes"])


def test_bad_settings_give_an_error_and_change_nothing(bpy_module, panel, files, empty_scene,
                                                       tmp_path):
    bpy = bpy_module
    d = files.dir
    out = tmp_path / "bad"
    cases = [
        (dict(input=d / "rotor_2d.csv", output=out), "needs --calibration"),
        (dict(input=tmp_path / "absent.c3d", output=out), "does not exist"),
        (dict(input=d / "rotor.c3d", output=""), "no output folder"),
        (dict(input=d / "rotor.c3d", output=out, orders="1,two"), "comma-separated integers"),
        (dict(input=d / "rotor.c3d", output=out, up=(0.0, 0.0, 0.0)), "--up must be"),
        (dict(input=d / "cal.toml", output=out), "INPUT must be"),
    ]
    for values, message in cases:
        _settings(empty_scene, **values)
        with pytest.raises(RuntimeError, match=message):
            bpy.ops.primas.rotor_analysis()
        assert empty_scene.primas_rotor.figures == ""
        assert panel.EMPTY not in bpy.data.objects
    assert not out.exists()
