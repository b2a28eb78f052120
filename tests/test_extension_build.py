"""The extension zip, built with Blender's own build code, installs and enables in a fresh
Blender profile, with its bundled wheels (run in a subprocess: its own user profile)."""

import json
import subprocess
import sys
import zipfile

import pytest

from conftest import ROOT

pytestmark = pytest.mark.blender

INSTALL = r"""
import json, os, sys
import bpy, addon_utils
zip_path, profile = sys.argv[1], sys.argv[2]
result = bpy.ops.extensions.package_install_files(
    filepath=zip_path, repo="user_default", enable_on_install=True)
import importlib
mod = importlib.import_module("bl_ext.user_default.primas")
core = importlib.import_module("bl_ext.user_default.primas.core")
import numpy as np
img = np.zeros((40, 40), np.uint8); img[10:14, 20:24] = 200
found = core.detect_markers(img, method="weighted").xy.tolist()
compiled = importlib.import_module("bl_ext.user_default.primas.core.detect.kernels.windows").AVAILABLE
scan = importlib.import_module("bl_ext.user_default.primas.core.detect.kernels.scan").AVAILABLE
site = [p for p in sys.path if p.endswith("site-packages") and ".local" in p and profile in p]
print(json.dumps({
    "result": sorted(result),
    "enabled": "bl_ext.user_default.primas" in bpy.context.preferences.addons,
    "operator": hasattr(bpy.ops.primas, "detect_markers"),
    "found": found,
    "compiled": compiled and scan,
    "bundled": sorted(n for s in site for n in os.listdir(s)),
}))
"""


@pytest.fixture(scope="module")
def linux_zip(tmp_path_factory):
    if not sys.platform.startswith("linux"):
        pytest.skip("the install test builds the linux-x64 package")
    out = tmp_path_factory.mktemp("dist")
    run = subprocess.run(
        [sys.executable, str(ROOT / ".ci" / "build_extension.py"), "--platform", "linux-x64",
         "--out", str(out)], capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 0, run.stderr
    zips = [line for line in run.stdout.split() if line.endswith(".zip")]
    assert len(zips) == 1, run.stdout
    return zips[0]


def test_zip_holds_the_package_and_wheels_but_not_tests(linux_zip):
    names = zipfile.ZipFile(linux_zip).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names
    assert "core/detect/processor.py" in names and "primas_addon/operators.py" in names
    assert not any(n.startswith(("tests/", "benchmarks/", ".ci/")) for n in names)
    wheels = [n for n in names if n.startswith("wheels/")]
    assert any("scipy" in n and "manylinux" in n for n in wheels)
    assert any("opencv_python_headless" in n for n in wheels)
    assert not any("win_amd64" in n or "macosx" in n for n in wheels)


def test_zip_installs_and_enables_in_a_fresh_profile(linux_zip, tmp_path):
    profile = tmp_path / "profile"
    env = {**__import__("os").environ, "BLENDER_USER_RESOURCES": str(profile)}
    run = subprocess.run([sys.executable, "-c", INSTALL, linux_zip, str(profile)], env=env,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    report = json.loads(run.stdout.strip().splitlines()[-1])
    assert report["result"] == ["FINISHED"]
    assert report["enabled"] and report["operator"]
    assert report["found"] == [[21.5, 11.5]]
    assert "scipy" in report["bundled"] and "cv2" in report["bundled"]
    assert "numba" in report["bundled"] and report["compiled"]  # the kernels run in Blender
