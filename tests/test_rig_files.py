"""The rig's files (marker sets, figures, mappings) keep the contract of every file the system
reads: a missing or unreadable file raises InputError naming it, one that is not TOML a
FileFormatError naming it; a mapping is written atomically."""

import os

import pytest

from core.errors import FileFormatError, InputError
from core.rig import BoneMapping, Mapping, load_mapping, save_mapping
from core.rig.figure import load_figure
from core.rig.mapping import MAPPINGS_DIR
from core.rig.markerset import load_markerset

READERS = {
    "marker set": (load_markerset, "marker-set file"),
    "figure": (load_figure, "figure file"),
    "mapping": (load_mapping, "mapping file"),
}


@pytest.mark.parametrize("reader", READERS)
def test_a_missing_file_is_an_input_error_naming_it(tmp_path, reader):
    load, what = READERS[reader]
    path = tmp_path / "absent.toml"
    with pytest.raises(InputError, match=f"{what} .*absent.toml") as info:
        load(path)
    assert str(path) in str(info.value)
    assert not isinstance(info.value, FileFormatError)


@pytest.mark.parametrize("reader", READERS)
def test_a_directory_is_an_input_error_naming_it(tmp_path, reader):
    load, _ = READERS[reader]
    folder = tmp_path / "folder.toml"
    folder.mkdir()
    with pytest.raises(InputError) as info:
        load(folder)
    assert str(folder) in str(info.value)


@pytest.mark.parametrize("reader", READERS)
def test_a_file_that_is_not_toml_is_a_format_error_naming_it(tmp_path, reader):
    load, _ = READERS[reader]
    path = tmp_path / "broken.toml"
    path.write_text("[segments.pelvis\nparent = 1\n")
    with pytest.raises(FileFormatError, match="is not valid TOML") as info:
        load(path)
    assert str(path) in str(info.value)
    assert "line 1" in str(info.value)  # the parser's place in the file


def test_duplicate_tables_get_a_hint(tmp_path):
    path = tmp_path / "twice.toml"
    path.write_text("[markers.A]\nsegment = 'pelvis'\n[markers.A]\nsegment = 'pelvis'\n")
    with pytest.raises(FileFormatError, match=r"not valid TOML \(a marker or segment defined "
                                              r"twice\?\): .*line 3"):
        load_markerset(path)
    with pytest.raises(FileFormatError, match=r"not valid TOML \(a bone defined twice\?\)"):
        load_mapping(path)
    with pytest.raises(FileFormatError, match=r"is not valid TOML: .*line 3"):
        load_figure(path)


def test_a_bare_name_that_is_no_ready_mapping_names_the_ready_ones(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError, match="mapping file nope does not exist, and 'nope' is no "
                                         "ready mapping; give a mapping file or one of: "
                                         "helen_hayes, plugin_gait, primas_body"):
        load_mapping("nope")
    assert load_mapping("plugin_gait").name == "plugin_gait"
    assert (MAPPINGS_DIR / "plugin_gait.toml").is_file()


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_save_mapping_leaves_the_old_file_when_writing_fails(tmp_path, monkeypatch):
    path = tmp_path / "mine.toml"
    old = Mapping("old", (BoneMapping("a", "hinge", ("A",), axis="X"),))
    save_mapping(path, old)
    before = path.read_bytes()

    def full_disk(_fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full_disk)  # the write is synced before it replaces
    new = Mapping("new", (BoneMapping("b", "fixed"),))
    with pytest.raises(OSError, match="No space left"):
        save_mapping(path, new)
    assert path.read_bytes() == before and load_mapping(path) == old
    assert _leftovers(tmp_path) == []
    monkeypatch.undo()
    save_mapping(path, new)
    assert load_mapping(path) == new and _leftovers(tmp_path) == []


def test_save_mapping_into_a_missing_folder_fails_and_writes_nothing(tmp_path):
    with pytest.raises(InputError, match="nowhere does not exist"):
        save_mapping(tmp_path / "nowhere" / "mine.toml", Mapping("m", ()))
    assert list(tmp_path.iterdir()) == []
