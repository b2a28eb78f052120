"""The Calibration panel in real headless Blender: ``primas.calibrate`` on simulated
observations writes a calibration whose quality figures the panel shows; bad settings give
an error in Blender's UI and change nothing."""

import re
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from core.calibration.grid import plate_coordinates
from core.camera.model import express_in
from core.cli import main
from core.formats.calibration_toml import load_calibration
from core.formats.observations_csv import write_observations
from core.synth.rigs import (
    control_object,
    control_recording,
    plate_poses,
    plate_recording,
    ring_rig,
)
from core.synth.volume import lframe_recording

pytestmark = pytest.mark.blender
SIGMA = 0.05


@pytest.fixture
def panel(addon):
    return sys.modules[f"{addon}.primas_addon.calibration_panel"]


@pytest.fixture
def job(addon):
    """The panel's work without bpy: run_calibration, CalibrationJob."""
    return sys.modules[f"{addon}.primas_addon.calibration_job"]


@pytest.fixture
def figures(addon):
    """The scene's current calibration and its quality figures."""
    return sys.modules[f"{addon}.primas_addon.calibration_figures"]


def _points_csv(path, names, xyz):
    path.write_text("marker,x,y,z\n" + "".join(
        f"{n},{x!r},{y!r},{z!r}\n" for n, (x, y, z) in zip(names, xyz, strict=True)))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Simulated recordings of a 4-camera ring: control object, plate, L-frame."""
    d = tmp_path_factory.mktemp("panel_cal")
    rig = ring_rig(4, seed=8)
    ctrl = control_object((3.6, 3.6, 2.4), (8, 8, 6))
    cnames = [f"c{i}" for i in range(len(ctrl))]
    write_observations(d / "dlt.csv", control_recording(rig, ctrl, sigma_px=SIGMA, seed=1)
                       .to_observations(marker_names=cnames))
    _points_csv(d / "control.csv", cnames, ctrl)
    plate = plate_coordinates(6, 8, 0.2)
    pnames = [f"p{i}" for i in range(len(plate))]
    pobs, _, ref = plate_recording(rig, plate, plate_poses(rig, 8, near=2, seed=2),
                                   sigma_px=SIGMA, seed=3)
    write_observations(d / "plate.csv", pobs.to_observations(marker_names=pnames))
    _points_csv(d / "object.csv", pnames, plate)
    floor = np.eye(4)
    floor[:3, 3] = (0.3, -0.2, 0.0)
    lobs, _ = lframe_recording(rig, floor, n_frames=10, sigma_px=0.02, seed=4)
    write_observations(d / "lframe.csv", lobs.to_observations(identified=False))
    return SimpleNamespace(dir=d, rig=rig, plate_truth=express_in(rig, ref),
                           floor_truth=express_in(rig, floor))


def _settings(scene, method, observations, out, **values):
    props = scene.primas_calibration
    props.method = method
    props.observation_files.clear()
    for path in observations:
        props.observation_files.add().filepath = str(path)
    props.output = str(out)
    for key, value in values.items():
        setattr(props, key, value)
    return props


def _close(cal, truth, rel=2e-3, centre_m=5e-3):
    for cam in cal:
        true = truth[cam.name]
        assert abs(cam.K[0, 0] / true.K[0, 0] - 1) < rel
        assert np.all(np.abs(cam.K[:2, 2] / true.K[:2, 2] - 1) < rel)
        assert np.linalg.norm(cam.center - true.center) < centre_m


def _shown(figures, scene):
    return [text for text, _ in figures.quality_lines(figures.current_figures(scene))]


def test_run_calibration_is_the_command_without_blender(job, files, tmp_path):
    d = files.dir
    stages = []
    run = job.run_calibration("dlt", [d / "dlt.csv"], tmp_path / "sub" / "dlt.toml",
                              {"control": d / "control.csv", "size": (1280, 1024)},
                              stage=stages.append)
    assert stages == [0, 1, 2]
    cal = load_calibration(tmp_path / "sub" / "dlt.toml")  # its folder was created
    assert cal.names == files.rig.names
    _close(cal, files.rig)
    assert "rms x px" in run.summary and run.camera_set.metadata == cal.metadata
    assert run.path == str(tmp_path / "sub" / "dlt.toml") and run.seconds > 0
    # exactly what `primas calibrate` writes for the same files and options
    assert main(["calibrate", "dlt", str(d / "dlt.csv"), "--control", str(d / "control.csv"),
                 "--size", "1280,1024", "--out", str(tmp_path / "cli.toml")]) == 0
    for a, b in zip(cal, load_calibration(tmp_path / "cli.toml"), strict=True):
        np.testing.assert_array_equal(a.K, b.K)
        np.testing.assert_array_equal(a.t, b.t)


def test_options_are_the_keywords_of_the_core_api(bpy_module, panel, files, empty_scene,
                                                  tmp_path):
    from core.calibration.api import settings_of

    d = files.dir
    props = _settings(empty_scene, "stick", [d / "dlt.csv"], tmp_path / "o.toml",
                      width=1280, height=1024, distances=" 0.2,0.3 ", rod=str(d / "rod.csv"),
                      rod_length=0.5, free="", calibration_file=str(tmp_path / "cur.toml"))
    for method in panel.SUPPORTED:  # every setting of the method, no other
        props.method = method
        assert sorted(props.options()) == sorted(settings_of(method)), method
    props.method = "stick"
    opts = props.options()
    assert (opts["size"], opts["distances"], opts["focal"], opts["free"], opts["intrinsics"],
            opts["min_frames"]) == ((1280, 1024), "0.2,0.3", None, None, None, 30)
    props.method = "ball"
    assert (props.options()["rod"], props.options()["rod_length"]) == (str(d / "rod.csv"), 0.5)
    props.method, props.plate_points, props.spacing = "plate", "GRID", 0.25  # float32 exact
    opts = props.options()
    assert (opts["grid"], opts["spacing"], opts["object_points"]) == ((6, 8), 0.25, None)
    props.plate_points, props.object_file = "OBJECT", str(d / "object.csv")
    opts = props.options()
    assert (opts["grid"], opts["spacing"], opts["object_points"]) == \
        (None, None, str(d / "object.csv"))
    props.method = "floor"  # no calibration of its own: the current one
    assert props.options() == {"calibration": str(tmp_path / "cur.toml"), "lframe": None}
    props.width = 0
    props.method = "dlt"
    assert props.options()["size"] is None


def test_calibrate_dlt_shows_the_quality_figures(bpy_module, panel, figures, files, empty_scene,
                                                 tmp_path):
    bpy = bpy_module
    d = files.dir
    out = tmp_path / "dlt.toml"
    _settings(empty_scene, "dlt", [d / "dlt.csv"], out, control=str(d / "control.csv"),
              width=1280, height=1024)
    assert bpy.ops.primas.calibrate() == {"FINISHED"}
    cal = load_calibration(out)
    _close(cal, files.rig)
    props = empty_scene.primas_calibration
    assert props.calibration_file == str(out)
    shown = _shown(figures, empty_scene)
    md = cal.metadata
    assert shown[0] == f"method {md['method']}"
    for name in cal.names:
        rx, ry = md["reprojection_rms_px"][name]
        assert rx < 1.2 * SIGMA and ry < 1.2 * SIGMA
        line = (f"{name}: rms {rx:.3f}, {ry:.3f} px, {md['observations'][name]} obs, "
                f"coverage {md['coverage'][name]:.0%}")
        assert line in shown
    assert f"differential accuracy 1 : {md['one_in']:,.0f}" in shown
    assert any(s.startswith(f"length error rms {md['length_rms_mm']:.3f} mm") for s in shown)
    assert f"rejected observations: {md['rejected']}" in shown
    # the cameras were built from it
    cams = bpy.data.collections["PRIMAS Cameras"].objects
    assert sorted(o["primas_camera"] for o in cams) == sorted(cal.names)


def test_calibrate_plate_then_floor_with_invoke(bpy_module, panel, figures, files, empty_scene,
                                                tmp_path):
    bpy = bpy_module
    d = files.dir
    plate = tmp_path / "plate.toml"
    _settings(empty_scene, "plate", [d / "plate.csv"], plate, plate_points="OBJECT",
              object_file=str(d / "object.csv"), width=1280, height=1024)
    # INVOKE in background mode runs synchronously (headless bpy has no event loop)
    assert bpy.ops.primas.calibrate("INVOKE_DEFAULT") == {"FINISHED"}
    cal = load_calibration(plate)
    _close(cal, files.plate_truth)
    assert cal.metadata["method"] == "plate"
    assert any(s.startswith("cam0: rms ") for s in _shown(figures, empty_scene))

    floor = tmp_path / "floor.toml"  # re-expresses the current calibration (the plate's)
    _settings(empty_scene, "floor", [d / "lframe.csv"], floor)
    assert bpy.ops.primas.calibrate() == {"FINISHED"}
    cs = load_calibration(floor)
    for cam in cs:
        assert np.linalg.norm(cam.center - files.floor_truth[cam.name].center) < 5e-3  # as the plate
    assert empty_scene.primas_calibration.calibration_file == str(floor)
    shown = _shown(figures, empty_scene)
    assert any(s.startswith("world: L-frame") for s in shown), shown


def _state(bpy, scene):
    props = scene.primas_calibration
    return (sorted(o.name for o in bpy.data.objects), props.calibration_file, props.quality)


def test_bad_settings_give_an_error_and_change_nothing(bpy_module, panel, files, empty_scene,
                                                       tmp_path):
    bpy = bpy_module
    d = files.dir
    good = tmp_path / "good.toml"
    _settings(empty_scene, "dlt", [d / "dlt.csv"], good, control=str(d / "control.csv"))
    assert bpy.ops.primas.calibrate() == {"FINISHED"}
    before = _state(bpy, empty_scene)
    out = tmp_path / "bad.toml"
    ctrl = control_object((3.6, 3.6, 2.4), (6, 6, 4))
    flat = ctrl[np.isclose(ctrl[:, 2], ctrl[:, 2].min())]
    fnames = [f"f{i}" for i in range(len(flat))]
    _points_csv(tmp_path / "flat.csv", fnames, flat)
    write_observations(tmp_path / "flat_obs.csv", control_recording(files.rig, flat, seed=5)
                       .to_observations(marker_names=fnames))
    cases = [
        (dict(method="dlt", observations=[]), "no observation files"),
        (dict(method="dlt", observations=[d / "dlt.csv"], control=""),
         "needs --control .* --control is 'Control Points'"),
        (dict(method="dlt", observations=[tmp_path / "absent.csv"],
              control=str(d / "control.csv")), "absent.csv"),
        (dict(method="dlt", observations=[tmp_path / "flat_obs.csv"],
              control=str(tmp_path / "flat.csv")), "coplanar"),
        (dict(method="plate", observations=[d / "plate.csv"], plate_points="GRID",
              spacing=0.2, width=0, height=0), "image size"),
        (dict(method="dlt", observations=[d / "plate.csv"], control=str(d / "control.csv"),
              width=1280, height=1024), "not in the control file"),
    ]
    for values, message in cases:
        _settings(empty_scene, values.pop("method"), values.pop("observations"), out, **values)
        with pytest.raises(RuntimeError, match=message):
            bpy.ops.primas.calibrate()
        assert not out.exists()
        assert _state(bpy, empty_scene) == before, message


def test_read_calibration_shows_a_file_and_refuses_a_bad_one(bpy_module, job, figures, files,
                                                             empty_scene, tmp_path):
    bpy = bpy_module
    d = files.dir
    run = job.run_calibration("dlt", [d / "dlt.csv"], tmp_path / "c.toml",
                              {"control": d / "control.csv"})
    props = empty_scene.primas_calibration
    props.calibration_file = str(tmp_path / "c.toml")
    assert bpy.ops.primas.read_calibration() == {"FINISHED"}
    assert figures.current_figures(empty_scene) == dict(figures.quality_figures(run.camera_set),
                                                        file=str(tmp_path / "c.toml"))
    shown = _shown(figures, empty_scene)
    (tmp_path / "bad.toml").write_text("not toml [")
    props.calibration_file = str(tmp_path / "bad.toml")
    with pytest.raises(RuntimeError, match="not valid TOML"):
        bpy.ops.primas.read_calibration()
    assert _shown(figures, empty_scene) == shown


def test_progress_is_a_no_op_without_a_window(addon):
    progress = sys.modules[f"{addon}.primas_addon.progress"].progress
    calls = []
    wm = SimpleNamespace(progress_begin=lambda a, b: calls.append(("begin", a, b)),
                         progress_update=lambda v: calls.append(("update", v)),
                         progress_end=lambda: calls.append(("end",)))
    with progress(SimpleNamespace(window_manager=wm, window=None), 3) as step:
        step()
    assert calls == []
    with pytest.raises(KeyError):
        with progress(SimpleNamespace(window_manager=wm, window=object()), 3) as step:
            step()
            step(5)
            raise KeyError("the body failed")
    assert calls == [("begin", 0.0, 3.0), ("update", 1.0), ("update", 3.0), ("end",)]


def _baselines(cal):
    C = np.array([c.center for c in cal])
    return np.linalg.norm(C[:, None] - C[None], axis=2)


def test_calibrate_stick_and_ball_from_an_intrinsics_file(bpy_module, panel, figures, empty_scene,
                                                          tmp_path):
    from core.formats.calibration_toml import save_calibration
    from core.synth.rigs import observe
    from core.synth.volume import ball_wave, volume_rig, wand_wave

    bpy = bpy_module
    rig = volume_rig(4, seed=3)
    save_calibration(tmp_path / "intrinsics.toml", rig)  # only K, distortion, size are used
    wand = observe(rig, wand_wave(300, seed=4), sigma_px=0.02, seed=5)
    write_observations(tmp_path / "wand.csv", wand.to_observations(identified=False))
    ball = observe(rig, ball_wave(300, seed=6), sigma_px=0.02, seed=7)
    write_observations(tmp_path / "ball.csv", ball.to_observations(identified=False))
    rod = observe(rig, wand_wave(100, positions=(0.0, 0.5), seed=8), sigma_px=0.02, seed=9)
    write_observations(tmp_path / "rod.csv", rod.to_observations(identified=False))
    truth = _baselines(rig)
    for method, obs, values in [
        ("stick", "wand.csv", dict(distances="0.2,0.3")),
        ("ball", "ball.csv", dict(rod=str(tmp_path / "rod.csv"), rod_length=0.5)),
    ]:
        out = tmp_path / f"{method}.toml"
        _settings(empty_scene, method, [tmp_path / obs], out,
                  intrinsics=str(tmp_path / "intrinsics.toml"), **values)
        assert bpy.ops.primas.calibrate() == {"FINISHED"}, method
        cal = load_calibration(out)
        assert cal.metadata["method"] == method
        np.testing.assert_allclose(_baselines(cal), truth, atol=2e-3)
        shown = _shown(figures, empty_scene)
        assert f"differential accuracy 1 : {cal.metadata['one_in']:,.0f}" in shown, method


class _Layout:
    """Stands in for ``UILayout``: records what a panel draws and checks every name."""

    def __init__(self, drawn):
        self.drawn = drawn

    def _sub(self, *args, **kwargs):
        return _Layout(self.drawn)

    row = column = box = _sub

    def label(self, *, text="", icon="NONE"):
        self.drawn.append(("label", text))

    def prop(self, data, name, **kwargs):
        if name.startswith('["'):
            assert name[2:-2] in data, name
        else:
            assert name in data.bl_rna.properties, name
        self.drawn.append(("prop", name))

    def operator(self, idname, **kwargs):
        import bpy

        group, name = idname.split(".")
        assert hasattr(getattr(bpy.ops, group), name), idname
        self.drawn.append(("operator", idname))
        return SimpleNamespace()


def _draw(panel_class, context):
    drawn = []
    panel_class.draw(SimpleNamespace(layout=_Layout(drawn)), context)
    return drawn


def test_panels_draw_every_method_and_the_figures(bpy_module, panel, figures, files, empty_scene,
                                                  tmp_path):
    bpy = bpy_module
    d = files.dir
    props = _settings(empty_scene, "dlt", [d / "dlt.csv"], tmp_path / "c.toml",
                      control=str(d / "control.csv"))
    assert bpy.ops.primas.calibrate() == {"FINISHED"}
    for method in panel.SUPPORTED:
        for points in ("GRID", "OBJECT"):
            props.method, props.plate_points = method, points
            drawn = _draw(bpy.types.PRIMAS_PT_calibration, bpy.context)
            assert ("operator", "primas.calibrate") in drawn
    labels = [text for kind, text in drawn if kind == "label"]
    assert labels[-len(_shown(figures, empty_scene)):] == _shown(figures, empty_scene)
    assert not any("another file" in text for text in labels)
    props.calibration_file = str(tmp_path / "other.toml")
    labels = [text for kind, text in _draw(bpy.types.PRIMAS_PT_calibration, bpy.context)]
    assert any("another file" in text for text in labels)
    drawn = _draw(bpy.types.PRIMAS_PT_cameras, bpy.context)
    assert ("prop", '["primas_k1"]') in drawn and ("operator", "primas.export_calibration") in drawn


def test_the_worker_thread_of_the_modal_path(job, panel, files, tmp_path):
    """What ``primas.calibrate`` runs in a thread in Blender's UI (the event loop that
    polls it does not exist headless)."""
    d = files.dir
    opts = {"control": d / "control.csv", "size": "1280,1024"}
    work = job.CalibrationJob("dlt", [d / "dlt.csv"], tmp_path / "t.toml", opts)
    assert not work.done
    with pytest.raises(RuntimeError, match="still running"):
        work.result()
    assert work.start().wait(120)
    assert work.stage == 2 and work.status().startswith("PRIMAS dlt: writing")
    run = work.result()
    assert run.camera_set.metadata == load_calibration(tmp_path / "t.toml").metadata
    worst = max(max(v) for v in run.camera_set.metadata["reprojection_rms_px"].values())
    assert re.fullmatch(rf"modified dlt: 4 camera\(s\), reprojection rms ≤ {worst:.3f} px, "
                        rf"1 : [0-9,]+, written to {re.escape(str(tmp_path / 't.toml'))} in "
                        r"[0-9.]+ s", job.result_line(run))
    bad = job.CalibrationJob("dlt", [d / "dlt.csv"], tmp_path / "u.toml", {}).start()
    assert bad.wait(120)
    with pytest.raises(panel.core.InputError, match="needs --control"):
        bad.result()
    assert not (tmp_path / "u.toml").exists()


def test_the_worker_thread_leaves_stdout_alone(job, addon, files, tmp_path, monkeypatch):
    """Blender's main thread keeps printing while a calibration runs: the work does not
    capture stdout (the method sees the process's own sys.stdout)."""
    api = sys.modules[f"{addon}.core.calibration.api"]
    seen = []

    def method(observations, **settings):
        seen.append(sys.stdout)
        raise api.InputError("stop here")

    monkeypatch.setitem(api.METHODS, "dlt", method)
    stdout = sys.stdout
    work = job.CalibrationJob("dlt", [files.dir / "dlt.csv"], tmp_path / "s.toml", {}).start()
    assert work.wait(120)
    with pytest.raises(api.InputError, match="stop here"):
        work.result()
    assert seen == [stdout] and sys.stdout is stdout
