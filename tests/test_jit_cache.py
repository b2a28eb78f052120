"""Compiled kernels cached under one package name never load under another (core.jit)."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from core import jit

pytestmark = pytest.mark.skipif(not jit.AVAILABLE, reason="numba is not installed")

ROOT = Path(__file__).resolve().parents[1]

# detect_markers on a frame with a touching pair (every kernel: the scan, the crops, the
# windows and both grey estimators), with the package imported as ``core`` or, as the
# add-on linked into Blender is, under another name beside a plain ``core``
SCRIPT = r"""
import importlib.util, json, sys, types
folder = sys.argv[1]
sys.path.insert(0, folder)
if sys.argv[2] == "alias":
    sys.modules["alias"] = types.ModuleType("alias")
    sys.modules["alias"].__path__ = []
    spec = importlib.util.spec_from_file_location(
        "alias.core", folder + "/core/__init__.py", submodule_search_locations=[folder + "/core"])
    core = importlib.util.module_from_spec(spec)
    sys.modules["alias.core"] = core
    spec.loader.exec_module(core)
else:
    import core
from core.synth.disks import render_disks
image = render_disks((120, 160), [(40.0, 40.0), (49.3, 41.0), (100.0, 80.0)], 4.0, bits=8,
                     noise=0.01, rng=1)
print(json.dumps({m: core.detect_markers(image, method=m).xy.round(6).tolist()
                  for m in ("weighted", "interpolated", "centroid")}))
"""


def test_a_second_package_name_has_a_cache_of_its_own(tmp_path):
    shutil.copytree(ROOT / "core", tmp_path / "core",
                    ignore=shutil.ignore_patterns("__pycache__"))
    out = {}
    for name in ("alias", "core", "alias"):  # the second alias run loads its own cache
        run = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path), name],
                             capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr[-3000:]
        out.setdefault(name, []).append(run.stdout)
    assert out["alias"][0] == out["alias"][1] == out["core"][0]
    cache = tmp_path / "core" / "__pycache__"
    assert list((cache / "numba-alias_core").rglob("scan._scan_rows-*.nbi"))
    kernels = tmp_path / "core" / "detect" / "kernels" / "__pycache__"
    assert list(kernels.glob("scan._scan_rows-*.nbi"))  # core's own, beside the source
