"""Blender camera ↔ OpenCV camera: exact formulas, round trips, and Blender's own projection."""

import importlib.util
import itertools
import os
import zlib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import ROOT
from core.camera.blender import (
    blender_to_camera,
    camera_to_blender,
    extrinsics_to_matrix_world,
    matrix_world_to_extrinsics,
)
from core.camera.model import Camera
from core.errors import InputError

RESOLUTIONS = [(640, 480), (1280, 1024), (480, 640), (1000, 1000)]
FITS = ["AUTO", "HORIZONTAL", "VERTICAL"]
SHIFTS = [(0.0, 0.0), (0.07, -0.04)]
ASPECTS = [(1.0, 1.0), (1.2, 1.0), (1.0, 1.3)]
PERCENTAGES = [100, 50]


def pose(rng, scale=1.0) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = Rotation.random(random_state=rng).as_matrix() * scale
    M[:3, 3] = rng.uniform(-5, 5, size=3)
    return M


def params(rng, res, fit, shift, aspect, pct, scale=1.0) -> dict:
    return dict(
        lens=rng.uniform(12.0, 35.0),
        sensor_width=rng.uniform(24.0, 36.0),
        sensor_height=rng.uniform(16.0, 24.0),
        sensor_fit=fit,
        shift_x=shift[0],
        shift_y=shift[1],
        resolution_x=res[0],
        resolution_y=res[1],
        resolution_percentage=pct,
        pixel_aspect_x=aspect[0],
        pixel_aspect_y=aspect[1],
        matrix_world=pose(rng, scale),
    )


def points_in_front(cam: Camera, rng, n=20) -> np.ndarray:
    """World points whose images lie in (or just around) the image."""
    w, h = cam.size
    uv = rng.uniform([-0.1 * w, -0.1 * h], [1.1 * w, 1.1 * h], size=(n, 2))
    xy = cam.normalize(uv)
    d = rng.uniform(1.0, 10.0, size=n)
    return (np.column_stack([xy * d[:, None], d]) - cam.t) @ cam.R


def all_configs():
    return itertools.product(RESOLUTIONS, FITS, SHIFTS, ASPECTS, PERCENTAGES)


def test_known_example():
    """640 x 480, 16 mm lens, 11.26 mm sensor, shift (0.05, -0.03): fx = 16 * 640 / 11.26."""
    cam = blender_to_camera(
        lens=16.0, sensor_width=11.26, sensor_height=24.0, sensor_fit="AUTO",
        shift_x=0.05, shift_y=-0.03, resolution_x=640, resolution_y=480,
        matrix_world=np.eye(4),
    )  # fmt: skip
    fx = 16.0 * 640 / 11.26
    np.testing.assert_allclose(cam.K, [[fx, 0, 287.5], [0, fx, 220.3], [0, 0, 1]], atol=1e-12)
    assert cam.size == (640, 480)
    # Blender's camera at the identity looks down world -Z with +Y up
    np.testing.assert_allclose(cam.R, np.diag([1.0, -1.0, -1.0]))
    np.testing.assert_allclose(cam.project([[0.0, 0.0, -3.0]]), [[287.5, 220.3]], atol=1e-12)


def test_auto_fit_uses_sensor_width_across_the_longer_side():
    common = dict(
        lens=20.0, sensor_width=10.0, sensor_height=99.0, shift_x=0.0, shift_y=0.0,
        matrix_world=np.eye(4),
    )  # fmt: skip
    portrait = blender_to_camera(sensor_fit="AUTO", resolution_x=480, resolution_y=640, **common)
    assert portrait.K[1, 1] == pytest.approx(20.0 * 640 / 10.0)
    vertical = blender_to_camera(
        sensor_fit="VERTICAL", resolution_x=480, resolution_y=640, **common
    )
    assert vertical.K[1, 1] == pytest.approx(20.0 * 640 / 99.0)


@pytest.mark.parametrize("res, fit, shift, aspect, pct", list(all_configs()))
def test_camera_to_blender_round_trip(rng_seed, res, fit, shift, aspect, pct):
    rng = np.random.default_rng(
        [rng_seed, zlib.crc32(repr((res, fit, shift, aspect, pct)).encode())]
    )
    cam = blender_to_camera(**params(rng, res, fit, shift, aspect, pct), name="c")
    for chosen_fit in FITS:
        p = camera_to_blender(cam, sensor_width=rng.uniform(8, 36), sensor_fit=chosen_fit)
        back = blender_to_camera(**p)
        assert back.name == "c" and back.size == cam.size
        np.testing.assert_allclose(back.K, cam.K, rtol=0, atol=1e-9)
        np.testing.assert_allclose(back.R, cam.R, rtol=0, atol=1e-9)
        np.testing.assert_allclose(back.t, cam.t, rtol=0, atol=1e-9)


def test_any_opencv_camera_round_trips(rng_seed):
    rng = np.random.default_rng(rng_seed)
    for _ in range(50):
        w, h = rng.integers(200, 3000, size=2)
        fx = rng.uniform(300, 3000)
        K = [[fx, 0, rng.uniform(0, w)], [0, fx * rng.uniform(0.7, 1.4), rng.uniform(0, h)],
             [0, 0, 1]]  # fmt: skip
        M = pose(rng)
        R, t = matrix_world_to_extrinsics(M)
        cam = Camera("x", (w, h), K, R=R, t=t)
        np.testing.assert_allclose(extrinsics_to_matrix_world(R, t), M, atol=1e-12)
        for fit in FITS:
            back = blender_to_camera(**camera_to_blender(cam, sensor_width=24, sensor_fit=fit))
            np.testing.assert_allclose(back.K, cam.K, rtol=0, atol=1e-9)
            np.testing.assert_allclose(back.R, cam.R, rtol=0, atol=1e-9)
            np.testing.assert_allclose(back.t, cam.t, rtol=0, atol=1e-9)


def test_object_scale_is_ignored(rng_seed):
    rng = np.random.default_rng(rng_seed)
    p = params(rng, (640, 480), "AUTO", (0, 0), (1, 1), 100)
    scaled = dict(p, matrix_world=p["matrix_world"] @ np.diag([2.0, 3.0, 0.5, 1.0]))
    a, b = blender_to_camera(**p), blender_to_camera(**scaled)
    np.testing.assert_allclose(a.R, b.R, atol=1e-12)
    np.testing.assert_allclose(a.t, b.t, atol=1e-12)


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(lens=0.0), "lens must be a positive number"),
        (dict(sensor_fit="FIT"), "sensor_fit must be one of AUTO, HORIZONTAL, VERTICAL"),
        (
            dict(matrix_world=np.eye(3)),
            r"matrix_world must have shape \(4, 4\); got shape \(3, 3\)",
        ),
        (dict(matrix_world=np.diag([1.0, 1.0, -1.0, 1.0])), "mirroring"),
        (dict(resolution_percentage=0), "rendered image would be 0 x 0 pixels"),
        (dict(pixel_aspect_y=-1.0), "pixel_aspect_y must be a positive number"),
    ],
)
def test_blender_to_camera_rejects_bad_parameters(change, message):
    p = dict(
        lens=50.0, sensor_width=36.0, sensor_height=24.0, sensor_fit="AUTO", shift_x=0.0,
        shift_y=0.0, resolution_x=640, resolution_y=480, matrix_world=np.eye(4),
    )  # fmt: skip
    p.update(change)
    with pytest.raises(InputError, match=message):
        blender_to_camera(**p)


def test_camera_to_blender_refuses_what_blender_cannot_render():
    K = [[1000.0, 0, 320], [0, 1000, 240], [0, 0, 1]]
    with pytest.raises(InputError, match="ignore_distortion=True"):
        camera_to_blender(Camera("d", (640, 480), K, dist=[-0.2, 0.1]))
    assert camera_to_blender(Camera("d", (640, 480), K, dist=[-0.2]), ignore_distortion=True)
    with pytest.raises(InputError, match="skew"):
        camera_to_blender(Camera("s", (640, 480), [[1000.0, 2, 320], [0, 1000, 240], [0, 0, 1]]))
    with pytest.raises(InputError, match="choose a larger sensor_width"):
        camera_to_blender(Camera("w", (640, 480), [[10.0, 0, 320], [0, 10, 240], [0, 0, 1]]))
    with pytest.raises(InputError, match="lens shift"):
        camera_to_blender(Camera("p", (640, 480), [[1000.0, 0, 9e4], [0, 1000, 240], [0, 0, 1]]))


# --- against Blender itself -----------------------------------------------------------------


@pytest.fixture(scope="module")
def bpy_module(tmp_path_factory):
    os.environ.setdefault("BLENDER_USER_RESOURCES", str(tmp_path_factory.mktemp("blender_user")))
    import bpy

    return bpy


@pytest.fixture
def bpy_scene(bpy_module):
    bpy = bpy_module
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    return bpy.context.scene


@pytest.fixture(scope="module")
def addon_cameras():
    """``primas_addon/scene/cameras.py`` loaded on its own (the add-on package needs Blender's
    extension machinery)."""
    path = ROOT / "primas_addon" / "scene" / "cameras.py"
    spec = importlib.util.spec_from_file_location("primas_scene_cameras", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def blender_pixels(scene, obj, X) -> np.ndarray:
    """OpenCV pixels of world points by ``bpy_extras.object_utils.world_to_camera_view``:
    its (0, 0) is the bottom-left corner of the frame and (1, 1) the top-right one."""
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    r = scene.render
    w = r.resolution_x * r.resolution_percentage // 100
    h = r.resolution_y * r.resolution_percentage // 100
    ndc = np.array([tuple(world_to_camera_view(scene, obj, Vector(p))) for p in X])
    assert np.all(ndc[:, 2] > 0), "test points must be in front of the camera"
    return np.column_stack([ndc[:, 0] * w - 0.5, (1.0 - ndc[:, 1]) * h - 0.5])


def new_camera(bpy, scene, p):
    data = bpy.data.cameras.new("cam")
    obj = bpy.data.objects.new("cam", data)
    scene.collection.objects.link(obj)
    for key in ("lens", "sensor_width", "sensor_height", "sensor_fit", "shift_x", "shift_y"):
        setattr(data, key, p[key])
    for key in ("resolution_x", "resolution_y", "resolution_percentage", "pixel_aspect_x",
                "pixel_aspect_y"):  # fmt: skip
        setattr(scene.render, key, p[key])
    from mathutils import Matrix

    obj.matrix_world = Matrix(p["matrix_world"].tolist())
    return obj


FLOAT32_UNIT_ROUNDOFF = 2.0**-24


@pytest.mark.blender
def test_projection_agrees_with_blender(bpy_module, bpy_scene, addon_cameras, rng_seed):
    """Our projection of the camera Blender stores vs ``world_to_camera_view``.

    Blender computes in float32: its normalised output has a resolution of about
    ``u W`` px (``u = 2**-24``), and the world → camera transform loses ``u f |X| / z`` px.
    Each point must agree within ``max(1e-4 px, 4 u (W + f |X| / z))`` (the largest ratio
    to that float32 term seen while writing this test was 2.5), and the mean signed
    difference over all points, which float32 rounding does not bias, within 2e-5 px: a
    formula error (a missing -0.5, a wrong pixel aspect or fit) is far larger than both.
    """
    bpy, scene = bpy_module, bpy_scene
    rng = np.random.default_rng(rng_seed)
    signed = []
    for i, config in enumerate(all_configs()):
        p = params(rng, *config, scale=1.0 if i % 2 else 1.7)
        obj = new_camera(bpy, scene, p)
        stored = addon_cameras.camera_params(obj, scene)  # the float32 values Blender keeps
        cam = blender_to_camera(**stored)
        assert cam.size == blender_to_camera(**p).size
        np.testing.assert_allclose(cam.K, blender_to_camera(**p).K, rtol=1e-6)
        X = points_in_front(cam, rng).astype(np.float32).astype(np.float64)
        diff = cam.project(X) - blender_pixels(scene, obj, X)
        z = (X @ cam.R.T + cam.t)[:, 2]
        float32_px = FLOAT32_UNIT_ROUNDOFF * (
            max(cam.size) + cam.K[0, 0] * np.linalg.norm(X, axis=1) / z
        )
        tol = np.maximum(1e-4, 4 * float32_px)
        worst = np.argmax(np.max(np.abs(diff), axis=1) / tol)
        assert np.all(np.abs(diff) <= tol[:, None]), (
            f"config {config}: {np.abs(diff[worst]).max():.3g} px > {tol[worst]:.3g} px"
        )
        signed.append(diff)
        bpy.data.objects.remove(obj)
    signed = np.vstack(signed)
    assert np.all(np.abs(signed.mean(axis=0)) < 2e-5), signed.mean(axis=0)


@pytest.mark.blender
def test_addon_helpers_round_trip_through_blender(bpy_module, bpy_scene, addon_cameras, rng_seed):
    bpy, scene = bpy_module, bpy_scene
    rng = np.random.default_rng(rng_seed + 1)
    data = bpy.data.cameras.new("cam")
    obj = bpy.data.objects.new("front", data)
    scene.collection.objects.link(obj)
    for w, h, ratio in [(1280, 1024, 1.0), (480, 640, 1.15), (1920, 1080, 0.9)]:
        fx = rng.uniform(800, 2000)
        K = [[fx, 0, w / 2 + 13.2], [0, fx * ratio, h / 2 - 7.9], [0, 0, 1]]
        R, t = matrix_world_to_extrinsics(pose(rng))
        cam = Camera("front", (w, h), K, R=R, t=t)
        for fit in FITS:
            addon_cameras.apply_camera_params(obj, scene, camera_to_blender(cam, sensor_fit=fit))
            back = blender_to_camera(**addon_cameras.camera_params(obj, scene))
            assert back.name == "front" and back.size == cam.size
            np.testing.assert_allclose(back.K, cam.K, rtol=1e-6)  # Blender stores float32
            np.testing.assert_allclose(back.R, cam.R, atol=1e-6)
            np.testing.assert_allclose(back.t, cam.t, atol=1e-5)
            X = points_in_front(cam, rng)
            assert np.max(np.abs(cam.project(X) - blender_pixels(scene, obj, X))) <= 1e-3
    scene.collection.objects.unlink(obj)
    with pytest.raises(ValueError, match="not a perspective camera"):
        data.type = "ORTHO"
        addon_cameras.camera_params(obj, scene)
