"""Every command, every file it reads or writes: an error a person can act on.

:data:`CASES` lists, for every subcommand that ``primas`` discovers, each argument naming a
file or folder with a command line that is valid but for that argument, and the ways the
argument goes wrong: a missing file, a folder, an unreadable file, an invalid file (inputs);
a folder where the file goes, a path through a file, a missing folder (outputs). Each run must end with exit
status 1 and one line ``primas CMD: error: ...`` naming the path, without a traceback; one
subprocess per command checks the real exit status and stderr. Usage errors are argparse's
and exit 2.

A new subcommand, a new file-like argument (its metavar names a file: ``CAL.toml``,
``FILE``, ``DIR``, ...) or a new calibration method fails :func:`test_every_command_is_covered`
until its lines are added to :data:`CASES`.
"""

from __future__ import annotations

import argparse
import errno
import io
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT
from core.cli import build_parser, main

ASSETS = ROOT / "assets"

#: what an invalid file holds: text, but no format's
GARBAGE = "this is not a PRIMAS file\n"

IN = ("missing", "folder", "unreadable", "invalid")  # a file to read
IN_DIR = ("missing", "file", "empty")  # a folder to read
OUT = ("folder", "under_file", "no_folder")  # a file to write
OUT_DIR = ("file", "under_file")  # a folder to write

_NODE = "--camera 0 --to 127.0.0.1:9 --join-timeout 0.05 --frames 2 --quiet"
_HOST = "--listen 127.0.0.1:0 --duration 0.05 --quiet"
_OUT_CAL = "--out {out}/cal.toml"
_FIG3 = "--samples 1 --radii 2 --methods centroid --bits 8 --no-plot"

#: (command, argument (option or positional metavar), kinds of error, the bad path's name,
#: the command line: ``{bad}`` the bad path, ``{d}`` the good files, ``{out}`` a fresh
#: folder, ``{assets}`` the shipped files)
CASES = [
    ("detect", "IMAGE", IN, "cam.png", "detect {bad}"),
    ("detect", "--mask", IN, "mask.npz", "detect {d}/cam.png --mask {bad}"),
    # calibrate: every method, every file it reads, and the file it writes
    ("calibrate", "OBS.csv", IN, "obs.csv",
     "calibrate dlt {bad} --control {d}/ctrl.csv --size 1280,1024 " + _OUT_CAL),
    ("calibrate", "--control", IN, "ctrl.csv",
     "calibrate dlt {d}/dlt.csv --control {bad} --size 1280,1024 " + _OUT_CAL),
    ("calibrate", "--out", OUT, "cal.toml",
     "calibrate dlt {d}/dlt.csv --control {d}/ctrl.csv --size 1280,1024 --out {bad}"),
    ("calibrate", "OBS.csv", IN, "obs.csv",
     "calibrate plate {bad} --grid 6x8 --spacing 0.2 --size 1280,1024 " + _OUT_CAL),
    ("calibrate", "--object", IN, "object.csv",
     "calibrate plate {d}/dlt.csv --object {bad} --size 1280,1024 " + _OUT_CAL),
    ("calibrate", "--intrinsics", IN, "intr.toml",
     "calibrate plate {d}/dlt.csv --grid 6x8 --spacing 0.2 --intrinsics {bad} " + _OUT_CAL),
    ("calibrate", "OBS.csv", IN, "obs.csv",
     "calibrate ball {bad} --intrinsics {d}/cal.toml " + _OUT_CAL),
    ("calibrate", "--intrinsics", IN, "intr.toml",
     "calibrate ball {d}/dlt.csv --intrinsics {bad} " + _OUT_CAL),
    ("calibrate", "--initial", IN, "initial.toml",
     "calibrate ball {d}/dlt.csv --intrinsics {d}/cal.toml --initial {bad} " + _OUT_CAL),
    ("calibrate", "--rod", IN, "rod.csv",
     "calibrate ball {d}/dlt.csv --intrinsics {d}/cal.toml --rod {bad} --rod-length 0.5 "
     + _OUT_CAL),
    ("calibrate", "OBS.csv", IN, "obs.csv",
     "calibrate stick {bad} --intrinsics {d}/cal.toml " + _OUT_CAL),
    ("calibrate", "--intrinsics", IN, "intr.toml",
     "calibrate stick {d}/dlt.csv --intrinsics {bad} " + _OUT_CAL),
    ("calibrate", "--initial", IN, "initial.toml",
     "calibrate stick {d}/dlt.csv --intrinsics {d}/cal.toml --initial {bad} " + _OUT_CAL),
    ("calibrate", "OBS.csv", IN, "obs.csv",
     "calibrate link {bad} --parts {d}/cal.toml,{d}/cal.toml --object {d}/ctrl.csv "
     + _OUT_CAL),
    ("calibrate", "--parts", IN, "part.toml",
     "calibrate link {d}/dlt.csv --parts {d}/cal.toml,{bad} --object {d}/ctrl.csv " + _OUT_CAL),
    ("calibrate", "--object", IN, "object.csv",
     "calibrate link {d}/dlt.csv --parts {d}/cal.toml,{d}/cal.toml --object {bad} " + _OUT_CAL),
    ("calibrate", "OBS.csv", IN, "obs.csv",
     "calibrate floor {bad} --calibration {d}/cal.toml " + _OUT_CAL),
    ("calibrate", "--calibration", IN, "cal.toml",
     "calibrate floor {d}/dlt.csv --calibration {bad} " + _OUT_CAL),
    ("calibrate", "--lframe", IN, "lframe.csv",
     "calibrate floor {d}/dlt.csv --calibration {d}/cal.toml --lframe {bad} " + _OUT_CAL),
    # reconstruct
    ("reconstruct", "OBS.csv", IN, "obs.csv",
     "reconstruct {bad} --calibration {d}/cal.toml --out {out}/take.c3d"),
    ("reconstruct", "--calibration", IN, "cal.toml",
     "reconstruct {d}/moving.csv --calibration {bad} --out {out}/take.c3d"),
    ("reconstruct", "--markerset", IN, "ms.toml",
     "reconstruct {d}/moving.csv --calibration {d}/cal.toml --markerset {bad} "
     "--out {out}/take.c3d"),
    ("reconstruct", "--out", OUT, "take.c3d",
     "reconstruct {d}/moving.csv --calibration {d}/cal.toml --out {bad}"),
    # render (the scene is read before Blender starts; the output needs bpy)
    ("render", "SCENE.toml", IN, "scene.toml", "render {bad} --out {out}/r --quiet"),
    ("render", "--out", OUT_DIR, "renders",
     "render {assets}/scenes/test4.toml --out {bad} --cameras cam0 --frames 0:1 --samples 1 "
     "--quiet"),
    # demo (its arguments are checked before any work)
    ("demo", "--renders", IN_DIR, "renders",
     "demo --quick --quiet --out {out}/demo --renders {bad}"),
    ("demo", "--out", OUT_DIR, "demo", "demo --quick --quiet --out {bad} --renders {out}/none"),
    ("fig3", "--out", OUT_DIR, "fig3", "fig3 --out {bad} " + _FIG3),
    # host
    ("host", "--calibration", IN, "cal.toml", "host --calibration {bad} " + _HOST),
    ("host", "--markerset", IN, "ms.toml",
     "host --calibration {d}/cal.toml --markerset {bad} " + _HOST),
    ("host", "--figure", IN, "figure.toml",
     "host --calibration {d}/cal.toml --markerset {assets}/markersets/primas_body.toml "
     "--figure {bad} " + _HOST),
    ("host", "--record", ("under_file",), "take",
     "host --calibration {d}/cal.toml --record {bad} " + _HOST),
    # node: each kind of source
    ("node", "--source", IN, "cam0.csv", "node --source replay:{bad} " + _NODE),
    ("node", "--source", IN, "cam0.avi", "node --source {bad} " + _NODE),
    ("node", "--source", ("empty", "bad_images"), "frames", "node --source {bad} " + _NODE),
    ("node", "--source", ("device",), "", "node --source {bad} " + _NODE),
    # rotor: each kind of input
    ("rotor", "INPUT", IN, "rotor.c3d", "rotor {bad} --out {out}/r"),
    ("rotor", "INPUT", IN, "rotor.csv", "rotor {bad} --calibration {d}/cal.toml --out {out}/r"),
    ("rotor", "INPUT", ("empty",), "renders", "rotor {bad} --out {out}/r"),
    ("rotor", "--calibration", IN, "cal.toml",
     "rotor {d}/moving.csv --calibration {bad} --out {out}/r"),
    ("rotor", "--rotor", IN, "rotor.toml",
     "rotor {d}/moving.csv --calibration {d}/cal.toml --rotor {bad} --out {out}/r"),
    ("rotor", "--out", OUT_DIR, "rotor", "rotor {d}/rotor.c3d --out {bad} --no-plots"),
]

#: a metavar that names a file or folder: an extension (CAL.toml, A.toml,B.toml) or a word
FILE_METAVAR = re.compile(r"\.[A-Za-z0-9]+\b|^(FILE|DIR|TAKE|IMAGE|MASK|SRC|INPUT|PATH)$")

#: the commands that need the bpy module for some of their cases (those writing renders)
NEEDS_BPY = {("render", "--out")}


def _subparsers():
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


def _label(action) -> str:
    return action.option_strings[0] if action.option_strings else (action.metavar or action.dest)


def _runs():
    for command, argument, kinds, name, line in CASES:
        for kind in kinds:
            marks = [pytest.mark.blender] if (command, argument) in NEEDS_BPY else []
            word = line.split()[1]  # the calibration method, say
            what = f"{word}-" if word.isidentifier() else ""
            yield pytest.param(command, argument, kind, name, line, marks=marks,
                               id=f"{command}-{what}{argument}-{name}-{kind}")


# --- the good files ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    """Valid files of every kind the commands read."""
    import cv2

    from core.formats.calibration_toml import save_calibration
    from core.formats.markers3d import write_markers
    from core.formats.observations_csv import write_observations
    from core.rotor.model import RotorModel, simulate
    from core.synth.disks import render_disks
    from core.synth.rigs import control_object, control_recording, observe, ring_rig
    from core.take import Take

    d = tmp_path_factory.mktemp("good")
    rig = ring_rig(4, seed=3)
    save_calibration(d / "cal.toml", rig)
    ctrl = control_object((2.0, 2.0, 1.2), (4, 4, 3))
    names = [f"c{i}" for i in range(len(ctrl))]
    (d / "ctrl.csv").write_text("marker,x,y,z\n" + "".join(
        f"{n},{x!r},{y!r},{z!r}\n" for n, (x, y, z) in zip(names, ctrl, strict=True)))
    write_observations(d / "dlt.csv", control_recording(rig, ctrl, sigma_px=0.05, seed=4)
                       .to_observations(marker_names=names))
    rng = np.random.default_rng(5)
    start = rng.uniform(-0.6, 0.6, (10, 3)) + (0.0, 0.0, 1.0)
    moving = start[None] + np.linspace(0.0, 0.05, 12)[:, None, None] * (1.0, 0.5, 0.0)
    write_observations(d / "moving.csv", observe(rig, moving).to_observations(identified=False))
    image = render_disks((64, 64), [(20.3, 30.1), (40.2, 12.7)], 3.0)
    cv2.imwrite(str(d / "cam.png"), image)
    tr = simulate(RotorModel(), 60, rate=50.0)
    write_markers(d / "rotor.c3d", Take(xyz=tr.markers, labels=tr.names, rate=50.0))
    return d


def _make_bad(kind: str, folder: Path, name: str):
    """The path (or device) of one kind of error, and the path its message must name."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    if kind in ("folder", "empty"):
        path.mkdir()
    elif kind in ("unreadable", "invalid", "file"):
        path.write_text(GARBAGE)
        if kind == "unreadable":
            path.chmod(0)  # and, for root, open() refuses it below
    elif kind == "under_file":
        (folder / "a_file").write_text(GARBAGE)
        path = folder / "a_file" / name
        return path, folder / "a_file"
    elif kind == "bad_images":
        path.mkdir()
        (path / "000000.png").write_text(GARBAGE)
    elif kind == "device":
        return "987", "987"
    elif kind == "no_folder":
        path = folder / "absent" / name
    elif kind != "missing":
        raise AssertionError(kind)
    return path, path


def _refuse_to_open(monkeypatch, refused: Path):
    """Make ``open`` fail for ``refused`` as for a file without read permission (also when
    the tests run as root, who may read anything)."""
    real = io.open

    def opener(file, *args, **kwargs):
        if isinstance(file, (str, os.PathLike)) and Path(file) == refused:
            raise PermissionError(errno.EACCES, "Permission denied", str(file))
        return real(file, *args, **kwargs)

    monkeypatch.setattr(io, "open", opener)
    monkeypatch.setattr("builtins.open", opener)


def _argv(line: str, **paths) -> list[str]:
    return [token.format(**{k: str(v) for k, v in paths.items()}) for token in line.split()]


def _check(command: str, status, err: str, named) -> str:
    """The error line, once checked: status 1, the last line of stderr, the only error line,
    naming ``named``, no traceback."""
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith(f"primas {command}: error: ")]
    assert status == 1, f"exit status {status}; stderr:\n{err}"
    assert len(errors) == 1 and lines[-1] == errors[0], f"not one error line last:\n{err}"
    assert str(named) in errors[0], f"the message does not name {named}: {errors[0]}"
    return errors[0]


# --- the tests ---------------------------------------------------------------------------------


@pytest.mark.parametrize("command, argument, kind, name, line", list(_runs()))
def test_a_bad_file_gives_one_line_and_status_1(command, argument, kind, name, line, good,
                                                tmp_path, monkeypatch, capsys, request):
    if (command, argument) in NEEDS_BPY:
        request.getfixturevalue("bpy_module")
    bad, named = _make_bad(kind, tmp_path / "bad", name)
    if kind == "unreadable":
        _refuse_to_open(monkeypatch, bad)
    argv = _argv(line, bad=bad, d=good, out=tmp_path / "out", assets=ASSETS)
    status = main(argv)
    _check(command, status, capsys.readouterr().err, named)


def _first_case(command):
    return next((a, k[0], n, line) for c, a, k, n, line in CASES
                if c == command and (c, a) not in NEEDS_BPY and k[0] != "device")


@pytest.mark.parametrize("command", sorted(_subparsers()))
def test_the_command_exits_1_with_one_line(command, good, tmp_path):
    """The real process: exit status 1, one line on stderr, nothing on stdout."""
    argument, kind, name, line = _first_case(command)
    bad, named = _make_bad(kind, tmp_path / "bad", name)
    argv = _argv(line, bad=bad, d=good, out=tmp_path / "out", assets=ASSETS)
    run = subprocess.run([sys.executable, "-m", "core.cli", *argv], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    _check(command, run.returncode, run.stderr, named)
    if command != "fig3":  # fig3 reports its progress before it writes
        assert len(run.stderr.splitlines()) == 1, run.stderr
    assert run.stdout == ""


def test_every_command_is_covered():
    """Every subcommand, every file-like argument and every choice of a positional (the
    calibration methods) has its lines in CASES."""
    covered = {(c, a) for c, a, *_ in CASES}
    for name, parser in _subparsers().items():
        assert any(c == name for c, _ in covered), (
            f"primas {name} has no lines in tests/test_cli_errors.py CASES: add one per file "
            "it reads or writes")
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            if action.metavar and FILE_METAVAR.search(action.metavar):
                assert (name, _label(action)) in covered, (
                    f"primas {name} {_label(action)} ({action.metavar}) is not in CASES")
            if not action.option_strings and action.choices:
                used = {line.split()[1] for c, _, _, _, line in CASES if c == name}
                missing = set(action.choices) - used
                assert not missing, f"primas {name} {sorted(missing)}: no lines in CASES"


@pytest.mark.parametrize("argv, message", [
    (["nope"], "invalid choice"),  # an unknown command
    (["detect"], "required: IMAGE"),  # a missing positional
    (["reconstruct", "o.csv", "--out", "t.c3d"], "required: --calibration"),
    (["detect", "x.png", "--method", "nope"], "invalid choice"),
    (["detect", "x.png", "--nope"], "unrecognized arguments"),
    (["fig3", "--out", "x", "--samples", "many"], "invalid int value"),
])
def test_usage_errors_exit_2(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err


def test_usage_error_in_the_real_process_exits_2():
    run = subprocess.run([sys.executable, "-m", "core.cli", "detect"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "required: IMAGE" in run.stderr
    assert "Traceback" not in run.stderr


def test_an_error_of_the_work_exits_1(tmp_path, capsys):
    from core.formats.calibration_toml import save_calibration
    from core.synth.rigs import ring_rig

    cal = tmp_path / "cal.toml"
    save_calibration(cal, ring_rig(3))
    (tmp_path / "obs.csv").write_text("frame,camera,x,y\n0,other,1,2\n")
    assert main(["reconstruct", str(tmp_path / "obs.csv"), "--calibration", str(cal),
                 "--out", str(tmp_path / "t.c3d")]) == 1
    assert capsys.readouterr().err.startswith("primas reconstruct: error: ")
    assert main(["detect", "x.png", "--min-area", "0"]) == 1  # a value the command refuses
    assert "--min-area must be at least 1" in capsys.readouterr().err


@pytest.mark.parametrize("exc, status, message", [
    (OSError(errno.ENOSPC, "No space left on device", "/data/take.c3d"), 1,
     "primas fig3: error: /data/take.c3d: No space left on device; free some disk space"),
    (PermissionError(errno.EACCES, "Permission denied", "out/fig3.csv"), 1,
     "primas fig3: error: out/fig3.csv: Permission denied; check the permissions"),
    (OSError(errno.EADDRINUSE, "Address already in use"), 1,
     "primas fig3: error: Address already in use; another program uses that address"),
    (ValueError("line one\nline two"), None, None),  # not ours: a bug keeps its traceback
    (KeyboardInterrupt(), 130, "primas fig3: interrupted"),
    (BrokenPipeError(errno.EPIPE, "Broken pipe"), 0, ""),
])
def test_what_escapes_the_work(exc, status, message, monkeypatch, capsys):
    import core.cli.fig3 as fig3

    def run(args):
        raise exc

    monkeypatch.setattr(fig3, "run", run)
    if status is None:
        with pytest.raises(type(exc)):
            main(["fig3", "--out", "x"])
        return
    assert main(["fig3", "--out", "x"]) == status
    err = capsys.readouterr().err
    assert err.startswith(message) and err.count("\n") == (1 if message else 0), err


def test_a_message_of_several_lines_is_printed_as_one(monkeypatch, capsys):
    import core.cli.fig3 as fig3
    from core.errors import FileFormatError

    def run(args):
        raise FileFormatError("x.toml: two problems\n  line 3: this\n  line 9: that\n")

    monkeypatch.setattr(fig3, "run", run)
    assert main(["fig3", "--out", "x"]) == 1
    assert capsys.readouterr().err == ("primas fig3: error: x.toml: two problems; line 3: this; "
                                       "line 9: that\n")


# --- primas --version --------------------------------------------------------------------------


def test_version_names_the_tested_blender_versions(capsys):
    import core
    from core.cli.command import TESTED_BLENDER

    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"primas {core.__version__} ")
    assert all(v in out for v in TESTED_BLENDER)


def test_the_tested_blender_versions_are_the_ones_installed():
    """TESTED_BLENDER says what pyproject.toml (the ``blender`` extra) and the Makefile
    (the 4.5 LTS venv) install, and the README's pins."""
    from core.cli.command import TESTED_BLENDER

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["optional-dependencies"]["blender"] == [f"bpy=={TESTED_BLENDER[0]}"]
    makefile = (ROOT / "Makefile").read_text()
    assert re.findall(r"bpy==([\d.]+)", makefile) == list(TESTED_BLENDER[1:])
    readme = (ROOT / "README.md").read_text()
    assert f"{TESTED_BLENDER[0]} and {TESTED_BLENDER[1]}" in readme
    assert project["version"] == __import__("core").__version__
