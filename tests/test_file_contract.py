"""One contract for every file the system reads (core.formats.files).

A missing file raises MissingFileError (an InputError and a FileNotFoundError), a folder, a
file that may not be read or whose text cannot be decoded an InputError, invalid content a
FileFormatError; every message names the file. Checked for every reader.
"""

from __future__ import annotations

import os
import pathlib
from dataclasses import dataclass
from typing import Callable

import pytest

from core.errors import (
    FileFormatError,
    InputError,
    MissingFileError,
    UndecodableFileError,
)
from core.formats.files import read_bytes, read_text, read_toml


def _folder_source(path):
    from core.live.node import FolderSource

    # the source lists the folder's images when it opens, reads one per frame
    source = FolderSource.__new__(FolderSource)
    source.files, source.n_frames, source.fps = [path], 1, None
    return source.get(0)


def _detect_folder(path):
    from core.session.detection import detect_folder

    return detect_folder(path.parent.parent, [path.parent.name], [0])


def _static_mask(path):
    from core.detect.masks import StaticMask

    return StaticMask.load(path)


def _call(module: str, name: str) -> Callable:
    def call(path):
        import importlib

        return getattr(importlib.import_module(module), name)(path)

    call.__name__ = name
    return call


@dataclass
class Reader:
    name: str
    read: Callable
    file: str  # relative to tmp_path: the reader is given tmp_path / file
    invalid: bytes  # content it must reject with a FileFormatError
    text: bool = True  # reads text (so undecodable bytes are an InputError)


READERS = [
    Reader("load_calibration", _call("core.formats.calibration_toml", "load_calibration"),
           "cal.toml", b"[cam_0\nname = 1\n"),
    Reader("read_observations", _call("core.formats.observations_csv", "read_observations"),
           "obs.csv", b"frame,camera\n1,a\n"),
    Reader("read_points_csv", _call("core.formats.points_csv", "read_points_csv"),
           "points.csv", b"frame,marker\n1,a\n"),
    Reader("read_trc", _call("core.formats.trc", "read_trc"), "take.trc",
           b"this is not a TRC file\n", text=False),  # undecodable UTF-8 is read as Latin-1
    Reader("read_c3d", _call("core.formats.c3d", "read_c3d"), "take.c3d", b"\x02\x00" * 400,
           text=False),
    Reader("read_markers c3d", _call("core.formats.markers3d", "read_markers"), "m.c3d",
           b"\x02\x50" + b"\x00" * 10, text=False),
    Reader("read_markers trc", _call("core.formats.markers3d", "read_markers"), "m.trc",
           b"frame,x,y,z\n1,2,3,4\n", text=False),
    Reader("read_markers csv", _call("core.formats.markers3d", "read_markers"), "m.csv",
           b"x,y,z\n"),
    Reader("read_journal", _call("core.live.recorder", "read_journal"), "take.primasrec",
           b"PRIMASREC 1\n{not json\n", text=False),
    Reader("read_replay", _call("core.live.node", "read_replay"), "replay.csv",
           b"frame,x,y\n0,1\n"),
    Reader("FolderSource", _folder_source, "frames/000000.png", b"not an image", text=False),
    Reader("StaticMask npz", _static_mask, "mask.npz", b"not a zip file", text=False),
    Reader("StaticMask png", _static_mask, "mask.png", b"not a png", text=False),
    Reader("read_image", _call("core.detect.image", "read_image"), "cam.png",
           b"\x89PNG\r\n\x1a\ntruncated", text=False),
    Reader("detect_folder", _detect_folder, "render/cam1/000000.png", b"not an image",
           text=False),
    Reader("load_scene", _call("core.synth.scene", "load_scene"), "scene.toml",
           b'[scene]\nrate = "fast"\n'),
    Reader("read_markers_csv", _call("core.synth.scene", "read_markers_csv"), "markers.csv",
           b"frame,marker,x,y,z\n0,a,1,2\n"),
    Reader("read_image_truth", _call("core.synth.image_truth", "read_image_truth"),
           "image_truth.csv", b"frame,x\n"),
    Reader("read_rotor_scene", _call("core.rotor.scene", "read_rotor_scene"), "rotor.toml",
           b'[[objects]]\ntype = "rotor"\ndiameter = "big"\n'),
    Reader("load_markerset", _call("core.rig.markerset", "load_markerset"), "set.toml",
           b"[markers\n"),
    Reader("load_figure", _call("core.rig.figure", "load_figure"), "figure.toml",
           b"[segments.x\n"),
    Reader("load_mapping", _call("core.rig.mapping", "load_mapping"), "mapping.toml",
           b"[bones.a\n"),
]
IDS = [r.name for r in READERS]


def _target(tmp_path, reader) -> pathlib.Path:
    path = tmp_path / reader.file
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def _raises(reader, path, cls):
    with pytest.raises(cls) as info:
        reader.read(path)
    assert path.name in str(info.value), f"{reader.name}: the message does not name the file"
    return info.value


@pytest.mark.parametrize("reader", READERS, ids=IDS)
def test_a_missing_file_is_an_input_error_naming_it(tmp_path, reader):
    path = _target(tmp_path, reader)
    err = _raises(reader, path, InputError)
    assert isinstance(err, MissingFileError) and isinstance(err, FileNotFoundError)


@pytest.mark.parametrize("reader", READERS, ids=IDS)
def test_a_folder_is_an_input_error_naming_it(tmp_path, reader):
    path = _target(tmp_path, reader)
    path.mkdir()
    err = _raises(reader, path, InputError)
    assert not isinstance(err, FileNotFoundError)


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="root reads files whatever their permissions")
@pytest.mark.parametrize("reader", READERS, ids=IDS)
def test_an_unreadable_file_is_an_input_error_naming_it(tmp_path, reader):
    path = _target(tmp_path, reader)
    path.write_bytes(reader.invalid)
    path.chmod(0)
    try:
        err = _raises(reader, path, InputError)
    finally:
        path.chmod(0o600)
    assert "permission denied" in str(err)


@pytest.mark.parametrize("reader", READERS, ids=IDS)
def test_a_file_that_may_not_be_read_is_an_input_error_naming_it(tmp_path, reader,
                                                                  monkeypatch):
    """The same as the chmod 000 case, also when the tests run as root: the system refuses
    to read the file (PermissionError)."""
    path = _target(tmp_path, reader)
    path.write_bytes(reader.invalid)
    original = pathlib.Path.read_bytes

    def refuse(self):
        if self == path:
            raise PermissionError(13, "Permission denied", str(self))
        return original(self)

    monkeypatch.setattr(pathlib.Path, "read_bytes", refuse)
    err = _raises(reader, path, InputError)
    assert "permission denied" in str(err)


@pytest.mark.parametrize("reader", READERS, ids=IDS)
def test_invalid_content_is_a_file_format_error_naming_it(tmp_path, reader):
    path = _target(tmp_path, reader)
    path.write_bytes(reader.invalid)
    _raises(reader, path, FileFormatError)


@pytest.mark.parametrize("reader", [r for r in READERS if r.text],
                         ids=[r.name for r in READERS if r.text])
def test_undecodable_text_is_an_input_error_naming_it(tmp_path, reader):
    path = _target(tmp_path, reader)
    path.write_bytes(b"\xff\xfe\x00\x81 binary")
    err = _raises(reader, path, InputError)
    assert isinstance(err, UndecodableFileError) and isinstance(err, FileFormatError)
    assert "not UTF-8 text" in str(err)


# --- the functions themselves ---------------------------------------------------------------


def test_read_text_decodes_strictly_with_fallback_encodings_and_text_mode_newlines(tmp_path):
    path = tmp_path / "a.txt"
    path.write_bytes(b"\xef\xbb\xbfone\r\ntwo\rthree\n")
    assert read_text(path, "text file", encoding="utf-8-sig") == "one\ntwo\nthree\n"
    assert read_text(path, "text file").startswith("\ufeffone")  # plain UTF-8 keeps the BOM
    path.write_bytes("café".encode("latin-1"))
    with pytest.raises(UndecodableFileError, match=r"text file .*a.txt is not UTF-8 text "
                                                   r"\(unexpected end of data at byte 3\)"):
        read_text(path, "text file")
    assert read_text(path, "text file", encoding=("utf-8", "latin-1")) == "café"
    with pytest.raises(UndecodableFileError, match="is not UTF-8 or ASCII text"):
        read_text(path, "text file", encoding=("utf-8", "ascii"))


def test_messages_say_what_to_do(tmp_path, monkeypatch):
    missing = tmp_path / "none.bin"
    with pytest.raises(MissingFileError, match="data file .*none.bin does not exist; check the "
                                               "path"):
        read_bytes(missing, "data file")
    with pytest.raises(MissingFileError, match="does not exist; make one first$"):
        read_bytes(missing, "data file", hint="make one first")
    with pytest.raises(InputError, match="is a folder, not a file; give the path of the file"):
        read_bytes(tmp_path, "data file")
    path = tmp_path / "a.bin"
    path.write_bytes(b"x")

    def fail(errno, message):
        def read(self):
            raise (PermissionError if errno == 13 else OSError)(errno, message, str(self))
        return read

    monkeypatch.setattr(pathlib.Path, "read_bytes", fail(5, "Input/output error"))
    with pytest.raises(InputError, match="cannot read data file .*a.bin: Input/output error; "
                                         "check the path and the disk"):
        read_bytes(path, "data file")
    monkeypatch.setattr(pathlib.Path, "read_bytes", fail(13, "Permission denied"))
    with pytest.raises(InputError, match="a.bin: permission denied; make it readable"):
        read_bytes(path, "data file")
    # Windows refuses to open a folder with a permission error: still "a folder"
    with pytest.raises(InputError, match="is a folder, not a file"):
        read_bytes(tmp_path, "data file")


def test_read_toml_names_the_line_and_keeps_the_parser_error(tmp_path):
    import tomllib

    path = tmp_path / "bad.toml"
    path.write_text("a = 1\nb = ]\n")
    with pytest.raises(FileFormatError, match=r"bad.toml is not valid TOML: .*line 2.*; fix "
                                              r"it$") as info:
        read_toml(path, "settings file", hint="fix it")
    assert isinstance(info.value.__cause__, tomllib.TOMLDecodeError)
    path.write_text("a = 1\r\nb = 'x'\r\n")
    assert read_toml(path, "settings file") == {"a": 1, "b": "x"}


PLACES = [
    ("read_image_truth", "image_truth.csv",
     "frame,camera,marker,x,y,radius_px,minor_px,hidden,crowded\n"
     "0,c1,m,1,2,3,3,0,0\n\n0,c1,m,1,2,three,3,0,0\n", "line 4: malformed row"),
    ("read_image_truth", "image_truth.csv",
     "frame,camera,marker,x,y,radius_px,minor_px,hidden,crowded\n0,c1,m,1,2\n",
     "line 2: malformed row"),
    ("read_markers_csv", "markers.csv", "frame,marker,x,y,z\n0,a,1,2,3\n1,b,1,2\n",
     "line 3: expected frame,marker,x,y,z"),
    ("read_replay", "replay.csv", "frame,x,y\n0,1,2\n\n1.5,1,2\n", "line 4: rows must be"),
    ("read_replay", "replay.csv", "frame,x,y\n", "has no rows"),
    ("read_journal", "take.primasrec", "PRIMAS\n", "line 1: not a PRIMAS recording journal"),
    ("read_journal", "take.primasrec", "PRIMASREC 1\n[1, 2]\n", "line 2: corrupt header"),
    ("read_rotor_scene", "rotor.toml", '[[objects]]\ntype = "rotor"\nspin = 3\n',
     "rotor.toml: rotor object: unknown key"),
    ("read_rotor_scene", "rotor.toml", 'scene = 3\n', r"\[scene\] must be a table"),
]


@pytest.mark.parametrize("name, file, text, place", PLACES,
                         ids=[f"{p[0]}-{i}" for i, p in enumerate(PLACES)])
def test_invalid_content_names_the_place(tmp_path, name, file, text, place):
    reader = next(r for r in READERS if r.name == name)
    path = tmp_path / file
    path.write_text(text)
    with pytest.raises(FileFormatError, match=place):
        reader.read(path)
