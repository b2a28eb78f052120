"""The extension loads in real headless Blender and its operators call the core."""

import sys

import numpy as np
import pytest

from core.synth.disks import render_disks

pytestmark = pytest.mark.blender


def test_addon_enables_from_the_checkout(addon, bpy_module):
    bpy = bpy_module
    assert hasattr(bpy.ops.primas, "detect_markers")
    assert hasattr(bpy.types, "PRIMAS_PT_markers")
    # inside Blender the core is a subpackage of the extension, not the top-level `core`
    assert f"{addon}.core" in sys.modules


def test_detect_markers_operator_reports_centres(addon, bpy_module, empty_scene):
    bpy = bpy_module
    truth = np.array([[20.3, 15.7], [50.6, 40.2], [80.1, 22.9]])
    grey = render_disks((60, 100), truth, 3.5, bits=None)
    img = bpy.data.images.new("frame", width=100, height=60, float_buffer=True)
    rgba = np.repeat(grey[::-1, :, None], 4, axis=2).astype(np.float32)  # bottom row first
    rgba[:, :, 3] = 1.0
    img.pixels.foreach_set(rgba.ravel())
    result = bpy.ops.primas.detect_markers(image_name="frame", method="weighted")
    assert result == {"FINISHED"}
    rows = bpy.data.texts["PRIMAS markers"].as_string().strip().splitlines()
    assert rows[0].startswith("x,y,area,radius,border")
    xy = np.array([[float(v) for v in r.split(",")[:2]] for r in rows[1:]])
    order = np.lexsort((xy[:, 0],))
    assert np.abs(xy[order] - truth[np.argsort(truth[:, 0])]).max() < 0.02


def test_detect_markers_operator_reports_a_missing_image(addon, bpy_module, empty_scene):
    with pytest.raises(RuntimeError, match="no image named"):
        bpy_module.ops.primas.detect_markers(image_name="nope")


def test_preferences_belong_to_the_extension_root(addon, bpy_module):
    prefs = bpy_module.context.preferences.addons[addon].preferences
    assert prefs.live_listen.startswith("127.0.0.1:")
    prefs.default_method = "weighted"
    assert prefs.default_method == "weighted"
