"""``core.calibration.api``: one keyword-only function per calibration method, the one the
command line and the Calibration panel both call; and the ``marker,x,y,z`` point tables."""

import inspect
import shlex

import numpy as np
import pytest

from core.calibration import api
from core.calibration.api import CalibrationResult, calibrate, calibrate_files, settings_of
from core.calibration.grid import plate_coordinates
from core.calibration.stick import calibrate_stick
from core.cli import build_parser, main
from core.cli.calibrate import METHOD_CHOICES, settings
from core.errors import FileFormatError, InputError
from core.formats.calibration_toml import load_calibration, save_calibration
from core.formats.control_points import read_control_points
from core.formats.observations_csv import Observations2D, read_observations, write_observations
from core.synth.rigs import (
    control_object,
    control_recording,
    observe,
    plate_poses,
    plate_recording,
    ring_rig,
)
from core.synth.volume import ball_wave, lframe_recording, volume_rig, wand_wave

KNOWN = np.array([[0.0, 0, 0], [0.5, 0, 0], [0.1, 0.35, 0], [0.2, 0.1, 0.4], [0.45, 0.3, 0.2]])


def _points_csv(path, names, xyz):
    path.write_text("marker,x,y,z\n" + "".join(
        f"{n},{x!r},{y!r},{z!r}\n" for n, (x, y, z) in zip(names, xyz, strict=True)))


@pytest.fixture(scope="module")
def d(tmp_path_factory):
    """Simulated recordings of every method: a 4-camera ring (control object, plate) and a
    4-camera volume rig (ball, rod, wand, linking markers, L-frame)."""
    d = tmp_path_factory.mktemp("api")
    ring = ring_rig(4, seed=8)
    ctrl = control_object((3.6, 3.6, 2.4), (8, 8, 6))
    cnames = [f"c{i}" for i in range(len(ctrl))]
    write_observations(d / "dlt.csv", control_recording(ring, ctrl, sigma_px=0.05, seed=1)
                       .to_observations(marker_names=cnames))
    _points_csv(d / "control.csv", cnames, ctrl)
    plate = plate_coordinates(6, 8, 0.2)
    pobs, _, _ = plate_recording(ring, plate, plate_poses(ring, 8, near=2, seed=2),
                                 sigma_px=0.05, seed=3)
    write_observations(d / "plate.csv", pobs.to_observations(identified=False))
    pnames = [f"p{i}" for i in range(len(plate))]
    write_observations(d / "plate_id.csv", pobs.to_observations(marker_names=pnames))
    _points_csv(d / "object.csv", pnames, plate)
    save_calibration(d / "ring.toml", ring)

    rig = volume_rig(4, seed=3)
    save_calibration(d / "intr.toml", rig)
    write_observations(d / "ball.csv", observe(rig, ball_wave(300, seed=6), sigma_px=0.02,
                                               seed=7).to_observations(identified=False))
    write_observations(d / "rod.csv", observe(rig, wand_wave(100, positions=(0.0, 0.5), seed=8),
                                              sigma_px=0.02, seed=9)
                       .to_observations(identified=False))
    write_observations(d / "wand.csv", observe(rig, wand_wave(300, seed=4), sigma_px=0.02,
                                               seed=5).to_observations(identified=False))
    for k, cams in enumerate([[0, 1], [2, 3]]):
        sub = rig.replace(cameras=[rig[i] for i in cams])
        w = observe(sub, wand_wave(300, seed=10 + k), sigma_px=0.02, seed=20 + k)
        save_calibration(d / f"part{k}.toml",
                         calibrate_stick(list(sub), w.frame, w.camera, w.xy)[0])
    known = observe(rig, np.repeat((KNOWN + (-0.2, -0.15, 0.9))[None], 20, axis=0),
                    sigma_px=0.02, seed=11)
    write_observations(d / "known.csv", known.to_observations(identified=False))
    _points_csv(d / "known_xyz.csv", [f"m{i}" for i in range(len(KNOWN))], KNOWN)
    floor = np.eye(4)
    floor[:3, 3] = (0.3, -0.2, 0.0)
    lobs, _ = lframe_recording(rig, floor, n_frames=10, sigma_px=0.02, seed=12)
    write_observations(d / "lframe.csv", lobs.to_observations(identified=False))
    return d


#: method → (observation file, the command's options ({d}: the data folder), the API's
#: settings as Python objects, "=name" standing for the object loaded from the file d/name)
CASES = {
    "dlt": ("dlt.csv", "--control {d}/control.csv --size 1280,1024 --free focal,k1,extrinsics",
            dict(control="=control.csv", size=(1280, 1024), free=("focal", "k1", "extrinsics"))),
    "plate": ("plate.csv", "--grid 6x8 --spacing 0.2 --size 1280,1024",
              dict(grid=(6, 8), spacing=0.2, size=(1280, 1024))),
    "ball": ("ball.csv", "--intrinsics {d}/intr.toml --rod {d}/rod.csv --rod-length 0.5",
             dict(intrinsics="=intr.toml", rod="=rod.csv", rod_length=0.5)),
    "stick": ("wand.csv", "--intrinsics {d}/intr.toml --distances 0.2,0.3",
              dict(intrinsics="=intr.toml", distances=(0.2, 0.3))),
    "link": ("known.csv", "--parts {d}/part0.toml,{d}/part1.toml --object {d}/known_xyz.csv",
             dict(parts=["=part0.toml", "=part1.toml"], object_points="=known_xyz.csv")),
    "floor": ("lframe.csv", "--calibration {d}/intr.toml", dict(calibration="=intr.toml")),
}


def _load(d, name):
    if name.endswith(".toml"):
        return load_calibration(d / name)
    if name.startswith(("control", "object", "known_xyz")):
        return read_control_points(d / name)
    return read_observations(d / name)


def _objects(d, value):
    """The settings of CASES with "=file" replaced by the loaded object."""
    if isinstance(value, list):
        return [_objects(d, v) for v in value]
    if isinstance(value, str) and value.startswith("="):
        return _load(d, value[1:])
    return value


def _stored(tmp_path, camera_set):
    """The cameras as a calibration file holds them (rotations as Rodrigues vectors)."""
    save_calibration(tmp_path / "stored.toml", camera_set)
    return load_calibration(tmp_path / "stored.toml")


def _same_cameras(a, b):
    assert a.names == b.names
    for ca, cb in zip(a, b, strict=True):
        for key in ("K", "dist", "R", "t"):
            np.testing.assert_array_equal(getattr(ca, key), getattr(cb, key), err_msg=key)
        assert ca.size == cb.size


@pytest.mark.parametrize("method", list(CASES))
def test_each_method_gives_the_cameras_of_the_command(method, d, tmp_path, capsys):
    obs_file, options, values = CASES[method]
    assert main(["calibrate", method, str(d / obs_file), "--out", str(tmp_path / "cli.toml"),
                 *shlex.split(options.format(d=d))]) == 0
    printed = capsys.readouterr().out
    result = calibrate(method, read_observations(d / obs_file),
                       **{key: _objects(d, v) for key, v in values.items()})
    assert capsys.readouterr().out == ""  # the core prints nothing
    assert isinstance(result, CalibrationResult) and result.method == method
    _same_cameras(_stored(tmp_path, result.camera_set), load_calibration(tmp_path / "cli.toml"))
    assert result.seconds > 0
    # the notes are data, printed by the command line by line before the quality figures
    assert all(isinstance(n, str) for n in result.notes)
    assert printed.startswith("".join(n + "\n" for n in result.notes))
    assert printed[len("".join(n + "\n" for n in result.notes)):].startswith(
        "calibration method:")
    assert result.summary in printed


def test_the_notes_say_what_the_command_printed(d):
    ball = api.ball(d / "ball.csv", intrinsics=d / "intr.toml", rod=d / "rod.csv",
                    rod_length=0.5)
    assert ball.notes == [f"world: {ball.camera_set.metadata['reference']}; scale: "
                          f"{ball.camera_set.metadata['scale']}"]
    assert ball.notes[0].startswith("world: camera cam0")
    stick = api.stick(d / "wand.csv", intrinsics=d / "intr.toml")
    assert stick.notes[-1] == f"world: {stick.camera_set.metadata['reference']}"
    assert [n[len("note: "):] for n in stick.notes[:-1]] == stick.details.notes
    link = api.link(d / "known.csv", parts=[d / "part0.toml", d / "part1.toml"],
                    object_points=d / "known_xyz.csv")
    assert [n.split(":")[0] for n in link.notes] == ["part 1", "part 2"]
    assert "known markers measured" in link.notes[1] and link.rejected == []
    floor = api.floor(d / "lframe.csv", calibration=d / "intr.toml")
    assert floor.notes == [f"L-frame found in 10 frames; its size measures "
                           f"{100 * (floor.details.scale - 1):+.4f} % of the nominal, shape fit "
                           f"{floor.details.fit_rms_mm:.3f} mm RMS"]


def test_a_path_and_a_loaded_object_give_the_same_result(d):
    as_files = api.ball(str(d / "ball.csv"), intrinsics=str(d / "intr.toml"),
                        rod=str(d / "rod.csv"), rod_length=0.5)
    as_objects = api.ball(read_observations(d / "ball.csv"),
                          intrinsics=load_calibration(d / "intr.toml"),
                          rod=read_observations(d / "rod.csv"), rod_length=0.5)
    _same_cameras(as_files.camera_set, as_objects.camera_set)
    assert as_files.notes == as_objects.notes
    # text as the command spells it, and Python values
    text = api.dlt(d / "dlt.csv", control=d / "control.csv", size="1280,1024",
                   free="focal, k1,extrinsics")
    values = api.dlt(d / "dlt.csv", control=read_control_points(d / "control.csv"),
                     size=(1280, 1024), free=["focal", "k1", "extrinsics"])
    _same_cameras(text.camera_set, values.camera_set)
    assert text.camera_set.metadata == values.camera_set.metadata
    grid = [api.plate(d / "plate.csv", grid=g, spacing=0.2, size=(1280, 1024))
            for g in ("6x8", (6, 8))]
    _same_cameras(grid[0].camera_set, grid[1].camera_set)
    sticks = [api.stick(d / "wand.csv", intrinsics=d / "intr.toml", distances=g)
              for g in ("0.2,0.3", (0.2, 0.3), None)]
    _same_cameras(sticks[0].camera_set, sticks[1].camera_set)
    _same_cameras(sticks[0].camera_set, sticks[2].camera_set)  # the default wand
    links = [api.link(d / "known.csv", parts=p, object_points=d / "known_xyz.csv")
             for p in (f"{d / 'part0.toml'},{d / 'part1.toml'}",
                       [load_calibration(d / "part0.toml"), d / "part1.toml"])]
    _same_cameras(links[0].camera_set, links[1].camera_set)
    floors = [api.floor(d / "lframe.csv", calibration=c)
              for c in (d / "intr.toml", load_calibration(d / "intr.toml"))]
    _same_cameras(floors[0].camera_set, floors[1].camera_set)


def test_observations_of_several_files_are_merged_by_camera_name(d, tmp_path):
    obs = read_observations(d / "dlt.csv")
    first = obs.select(obs.camera < 2)
    write_observations(tmp_path / "a.csv", first)
    write_observations(tmp_path / "b.csv", obs.select(obs.camera >= 2))
    merged = api.dlt([tmp_path / "a.csv", read_observations(tmp_path / "b.csv")],
                     control=d / "control.csv")
    whole = api.dlt(obs, control=d / "control.csv")
    assert merged.camera_set.names == whole.camera_set.names
    for a, b in zip(merged.camera_set, whole.camera_set, strict=True):
        np.testing.assert_allclose(a.K, b.K, rtol=1e-9)
        np.testing.assert_allclose(a.center, b.center, atol=1e-9)
    unidentified = tmp_path / "u.csv"
    write_observations(unidentified, Observations2D(
        frame=first.frame, camera=first.camera, xy=first.xy, camera_names=first.camera_names))
    with pytest.raises(InputError, match="some observation files have a marker column"):
        api.dlt([tmp_path / "b.csv", unidentified], control=d / "control.csv")
    with pytest.raises(InputError, match="no observations: give the recordings"):
        api.dlt([], control=d / "control.csv")


def test_settings_are_keyword_only(d):
    for name, function in api.METHODS.items():
        params = list(inspect.signature(function).parameters.values())
        assert params[0].name == "observations", name
        assert all(p.kind is p.KEYWORD_ONLY for p in params[1:]), name
        assert settings_of(name) == tuple(p.name for p in params[1:])
    with pytest.raises(TypeError):
        api.dlt(d / "dlt.csv", d / "control.csv")
    with pytest.raises(TypeError):
        calibrate("dlt", d / "dlt.csv", d / "control.csv")
    with pytest.raises(TypeError, match="rod"):
        calibrate("floor", d / "lframe.csv", calibration=d / "intr.toml", rod=d / "rod.csv")
    with pytest.raises(TypeError):  # before any file is read or written
        calibrate_files("dlt", [d / "absent.csv"], d / "never.toml", grid="6x8")
    assert not (d / "never.toml").exists()


def test_unknown_methods_and_missing_settings_say_what_to_give(d):
    with pytest.raises(InputError, match="unknown calibration method 'wand'; use dlt, plate, "
                                         "ball, stick, link, floor"):
        calibrate("wand", d / "wand.csv")
    with pytest.raises(InputError, match="unknown calibration method"):
        settings_of("wand")
    cases = [
        ("dlt", {}, "dlt needs --control CTRL.csv"),
        ("plate", {}, "plate needs the image size: give --size W,H or --intrinsics"),
        ("plate", dict(size=(1280, 1024)), "plate needs --grid ROWSxCOLS --spacing S"),
        ("plate", dict(size=(1280, 1024), grid=(6, 8)), "--grid needs --spacing S"),
        ("plate", dict(size=(1280, 1024), grid="six", spacing=0.2), "--grid must be ROWSxCOLS"),
        ("dlt", dict(control=d / "control.csv", size=(0, 10)), "--size must be positive"),
        ("dlt", dict(control=d / "control.csv", size="big"), "--size must be W,H"),
        ("ball", {}, "ball needs --intrinsics CAL.toml"),
        ("ball", dict(intrinsics=d / "intr.toml", rod=d / "rod.csv"),
         "--rod ROD.csv --rod-length L"),
        ("stick", {}, "stick needs the internal parameters"),
        ("stick", dict(focal=950.0), "stick with --focal needs the image size"),
        ("stick", dict(intrinsics=d / "intr.toml", distances=(0.2, "x")), "--distances must be"),
        ("stick", dict(intrinsics=d / "intr.toml", distances="0.2,-1"),
         "--distances must be positive"),
        ("link", dict(parts=[d / "part0.toml"]), "link needs --parts A.toml,B.toml"),
        ("floor", {}, "floor needs --calibration CAL.toml"),
    ]
    obs = {"dlt": "dlt.csv", "plate": "plate.csv", "ball": "ball.csv", "stick": "wand.csv",
           "link": "known.csv", "floor": "lframe.csv"}
    for method, values, message in cases:
        with pytest.raises(InputError, match=message):
            calibrate(method, d / obs[method], **values)
    with pytest.raises(InputError, match=r"are not in the intrinsics calibration \(its cameras"):
        api.plate(d / "plate.csv", grid=(6, 8), spacing=0.2,
                  intrinsics=load_calibration(d / "intr.toml").replace(
                      cameras=[c.replace(name=f"x{i}") for i, c in
                               enumerate(load_calibration(d / "intr.toml"))]))
    with pytest.raises(InputError, match="the intrinsics calibration must be a calibration file"):
        api.ball(d / "ball.csv", intrinsics=42)
    with pytest.raises(InputError, match="the control points need one name per row"):
        api.dlt(d / "dlt.csv", control=(["a", "b"], np.zeros((3, 3))))


def test_calibrate_files_writes_what_it_gives_back(d, tmp_path):
    stages = []
    out = tmp_path / "dlt.toml"
    result = calibrate_files("dlt", [d / "dlt.csv"], out, stage=stages.append,
                             control=d / "control.csv")
    assert stages == [0, 1, 2]
    stored = load_calibration(out)
    assert result.path == str(out) and result.camera_set.metadata == stored.metadata
    assert "created" in result.camera_set.metadata
    _same_cameras(result.camera_set, stored)
    assert result.summary.startswith("calibration method: modified dlt")
    before = out.read_text()
    with pytest.raises(InputError, match="not in the control file"):
        calibrate_files("dlt", [d / "plate_id.csv"], out, control=d / "control.csv")
    assert out.read_text() == before  # a failure leaves the file as it was
    with pytest.raises(InputError, match="no observation files: add the CSV files recorded "
                                         "for dlt"):
        calibrate_files("dlt", [], out, control=d / "control.csv")
    with pytest.raises(InputError, match="no output file"):
        calibrate_files("dlt", [d / "dlt.csv"], " ", control=d / "control.csv")
    deep = tmp_path / "a" / "b" / "c.toml"
    calibrate_files("dlt", d / "dlt.csv", deep, make_folder=True, control=d / "control.csv")
    assert deep.is_file()


def test_the_command_passes_every_setting_of_the_api(d):
    assert METHOD_CHOICES == tuple(sorted(api.METHOD_NAMES))
    parser = build_parser()
    for method in api.METHOD_NAMES:
        args = parser.parse_args(["calibrate", method, "o.csv", "--out", "c.toml",
                                  "--object", "obj.csv", "--link-world", "object"])
        got = settings(args)
        assert tuple(got) == settings_of(method)
        if method in ("plate", "link"):
            assert got["object_points"] == "obj.csv"
        if method == "link":
            assert got["world"] == "object"


# --- point tables (core.formats.control_points) ------------------------------------------------


def test_point_tables_read_and_refuse_bad_files(tmp_path):
    good = tmp_path / "good.csv"
    good.write_text("\ufeffz,marker,x,y,note\n0.5,a,1,2,x\n\n1.5,b,3,4,y\n", encoding="utf-8")
    names, xyz = read_control_points(good)
    assert names == ["a", "b"]
    np.testing.assert_array_equal(xyz, [[1, 2, 0.5], [3, 4, 1.5]])
    with pytest.raises(InputError, match=f"point file {tmp_path / 'absent.csv'} does not exist"):
        read_control_points(tmp_path / "absent.csv")
    with pytest.raises(InputError, match=f"point file {tmp_path} is a folder"):
        read_control_points(tmp_path)
    cases = [
        ("", "is empty; expected a header marker,x,y,z"),
        ("marker,x,y\na,1,2\n", "line 1: missing column.s. z; expected marker,x,y,z"),
        ("marker,x,y,z\na,1,2,3\nb,1,two,3\n", "line 3: expected a marker name and three numbers"),
        ("marker,x,y,z\na,1,2\n", "line 2: expected a marker name and three numbers"),
        ("marker,x,y,z\na,1,nan,3\n", "line 2: expected a marker name and three numbers"),
        ("marker,x,y,z\n ,1,2,3\n", "line 2: empty marker name"),
        ("marker,x,y,z\na,1,2,3\nb,0,0,0\na,4,5,6\n", "line 4: marker.s. a listed more than once"),
        ("marker,x,y,z\n\n", "lists no points"),
    ]
    for k, (text, message) in enumerate(cases):
        bad = tmp_path / f"bad{k}.csv"
        bad.write_text(text)
        with pytest.raises(FileFormatError, match=f"{bad}.*{message}"):
            read_control_points(bad)
    (tmp_path / "latin.csv").write_bytes(b"marker,x,y,z\n\xe9,1,2,3\n")
    with pytest.raises(FileFormatError, match="is not UTF-8 text"):
        read_control_points(tmp_path / "latin.csv")


def test_the_command_reports_a_bad_point_table(d, tmp_path, capsys):
    (tmp_path / "bad.csv").write_text("marker,x,y,z\nc0,1,2\n")
    assert main(["calibrate", "dlt", str(d / "dlt.csv"), "--control", str(tmp_path / "bad.csv"),
                 "--out", str(tmp_path / "o.toml")]) == 1
    assert f"{tmp_path / 'bad.csv'} line 2: expected a marker name" in capsys.readouterr().err
