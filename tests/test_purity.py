"""core/ must never pull in Blender: checked in a fresh interpreter."""

import subprocess
import sys

from conftest import ROOT


def test_importing_core_does_not_load_bpy():
    code = (
        "import sys, importlib, pkgutil, core\n"
        "for m in pkgutil.walk_packages(core.__path__, 'core.'):\n"
        "    if not m.name.endswith('__main__'): importlib.import_module(m.name)\n"
        "bad = [n for n in ('bpy', 'mathutils', 'bmesh', 'bpy_extras') if n in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "", f"core loaded Blender modules: {out.stdout}"


def test_core_sources_have_no_bpy_imports():
    offenders = []
    for path in (ROOT / "core").rglob("*.py"):
        for line in path.read_text().splitlines():
            s = line.strip()
            if s.startswith(("import ", "from ")) and any(
                s.split()[1].split(".")[0] == mod for mod in ("bpy", "mathutils", "bmesh")
            ):
                offenders.append(f"{path.relative_to(ROOT)}: {s}")
    assert not offenders, offenders


def test_core_uses_relative_imports_only():
    offenders = []
    for path in (ROOT / "core").rglob("*.py"):
        for line in path.read_text().splitlines():
            s = line.strip()
            if s.startswith(("from core", "import core")):
                offenders.append(f"{path.relative_to(ROOT)}: {s}")
    assert not offenders, offenders
