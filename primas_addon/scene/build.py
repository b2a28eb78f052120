"""Build a synthetic capture scene (``core.synth.scene``) in Blender.

Everything is placed from the numbers of ``core.synth.scene``: cameras through
``core.camera.blender.camera_to_blender`` and :func:`.cameras.apply_camera_params`, marker
spheres (emissive, ``brightness`` of full scale) and black occluders (emission 0: they
neither glow nor reflect) keyed at every frame of their object's run and hidden outside it,
on a black world. No armature is needed: the figure's body capsules are keyed with the
segment transforms of ``core.rig.figure`` and its markers with ``core.rig.markerset.markers_world``.

With lens distortion the Blender cameras are the *padded ideal* cameras of
``core.synth.lens.padded_camera`` (image grown by the padding and scaled by the oversampling
stored in the scene's ``primas_padding`` and ``primas_oversample`` properties); ``render.py``
remaps their renders to the distorted cameras.
"""

import bmesh
import bpy
import numpy as np
from mathutils import Matrix
from scipy.spatial.transform import Rotation

from ... import core
from ...core.camera.blender import blender_to_camera, camera_to_blender
from ...core.synth import scene as core_scene
from ...core.synth.lens import distortion_padding, padded_camera
from .. import bake
from .cameras import apply_camera_params

SPHERE_SEGMENTS = (96, 48)
"""UV-sphere segments of a marker (its outline is within 0.05 % of the true radius)."""


def _material(name: str, strength: float):
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    if mat.node_tree is None:  # Blender 4.x
        mat.use_nodes = True
    nodes = mat.node_tree.nodes
    nodes.clear()
    emit = nodes.new("ShaderNodeEmission")
    emit.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    emit.inputs["Strength"].default_value = strength
    out = nodes.new("ShaderNodeOutputMaterial")
    mat.node_tree.links.new(emit.outputs["Emission"], out.inputs["Surface"])
    mat.diffuse_color = (strength,) * 3 + (1.0,)
    # nothing is lit (no BSDF anywhere, no bounces): keep the emitters' triangles out of
    # Cycles' light tree, which would be rebuilt on every frame for nothing
    mat.cycles.emission_sampling = "NONE"
    return mat


def _black_world(name: str):
    world = bpy.data.worlds.get(name) or bpy.data.worlds.new(name)
    world.color = (0.0, 0.0, 0.0)
    if world.node_tree is None:
        world.use_nodes = True
    for node in world.node_tree.nodes:
        if node.type == "BACKGROUND":
            node.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
            node.inputs["Strength"].default_value = 0.0
    return world


def _mesh(name: str, build) -> bpy.types.Mesh:
    bm = bmesh.new()
    build(bm)
    mesh = bpy.data.meshes.new(name)
    bm.to_mesh(mesh)
    bm.free()
    return mesh


def _sphere(bm, radius, center=(0.0, 0.0, 0.0), segments=SPHERE_SEGMENTS):
    geom = bmesh.ops.create_uvsphere(bm, u_segments=segments[0], v_segments=segments[1],
                                     radius=radius)
    bmesh.ops.translate(bm, vec=center, verts=geom["verts"])


def _capsule(length, r_head, r_tail):
    """A tapered capsule along local +Y from 0 to ``length`` (two spheres and a frustum)."""

    def build(bm):
        _sphere(bm, r_head, segments=(24, 12))
        _sphere(bm, r_tail, (0.0, length, 0.0), segments=(24, 12))
        geom = bmesh.ops.create_cone(bm, cap_ends=True, segments=24, radius1=r_head,
                                     radius2=r_tail, depth=length)
        # the cone runs along local Z from radius1 at -depth/2: turn +Z onto +Y (y = z,
        # z = -y), so that radius1 (the head's) is at y = 0 after the shift
        rot = Matrix(((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, -1.0, 0.0)))
        bmesh.ops.rotate(bm, matrix=rot, verts=geom["verts"])
        bmesh.ops.translate(bm, vec=(0.0, length / 2, 0.0), verts=geom["verts"])

    return build


def _box(size):
    def build(bm):
        geom = bmesh.ops.create_cube(bm, size=1.0)
        bmesh.ops.scale(bm, vec=size, verts=geom["verts"])

    return build


def _key_run(bag, obj, frames, first, last, scene_first, scene_last):
    """Visibility keys: shown on ``first..last`` only (CONSTANT)."""
    keys = [(first, 0.0)]
    if first > scene_first:
        keys.insert(0, (scene_first, 1.0))
    if last < scene_last:
        keys.append((last + 1, 1.0))
    f, v = np.array(keys).T
    for path in ("hide_render", "hide_viewport"):
        bake.add_fcurve(bag, path, 0, f, v, interpolation="CONSTANT")
    obj.hide_render = obj.hide_viewport = bool(keys[0][1])


def _keyed_object(name, data, collection, action, frames, locations, run,
                  quaternions=None, scale=None):
    obj = bpy.data.objects.new(name, data)
    obj["primas_name"] = name  # the truth's name, whatever Blender renamed the object to
    collection.objects.link(obj)
    if scale is not None:
        obj.scale = (scale,) * 3
    bag = bake.assign_action(obj, action)
    bake.add_vector(bag, "location", frames, locations)
    obj.location = locations[0]
    if quaternions is not None:
        obj.rotation_mode = "QUATERNION"
        bake.add_vector(bag, "rotation_quaternion", frames, quaternions)
        obj.rotation_quaternion = quaternions[0]
    _key_run(bag, obj, frames, *run)
    return obj


def _add_cameras(bscene, desc, truth, collection):
    padding = distortion_padding(truth)
    oversample = desc.cameras["oversample"] if any(padding) else 1
    objects = []
    for cam in truth:
        params = camera_to_blender(
            padded_camera(cam, padding, oversample), sensor_width=desc.cameras["sensor_width"],
            sensor_fit="HORIZONTAL")
        data = bpy.data.cameras.new(cam.name)
        data.clip_start, data.clip_end = 0.01, 1000.0
        obj = bpy.data.objects.new(cam.name, data)
        collection.objects.link(obj)
        apply_camera_params(obj, bscene, params)
        objects.append(obj)
    bscene["primas_padding"] = list(padding)
    bscene["primas_oversample"] = oversample
    bscene.camera = objects[0]
    return objects, padding, oversample


def build_scene(desc, bscene=None, *, collection_name: str = "PRIMAS capture"):
    """Build ``desc`` (a ``core.synth.scene.Scene``) into ``bscene`` (default: a new scene).

    Returns
    -------
    dict
        ``scene`` (the Blender scene), ``cameras`` (camera objects in ``desc`` order),
        ``truth`` (``CameraSet`` with distortion), ``padding`` (px, py), ``oversample`` and
        ``motions``
        (``[(SceneObject, ObjectMotion), ...]`` from ``core.synth.scene.scene_markers``).
    """
    if bscene is None:
        bscene = bpy.data.scenes.new(desc.name)
    truth = core_scene.scene_cameras(desc)
    motions = core_scene.scene_markers(desc, truth)
    root = bpy.data.collections.new(collection_name)
    bscene.collection.children.link(root)
    bscene.world = _black_world("PRIMAS black")
    bscene.render.fps, bscene.render.fps_base = _fps(desc.rate)
    bscene.frame_start, bscene.frame_end = desc.frame_start, desc.frame_end
    bscene["primas_scene"] = _toml_text(desc)

    cam_collection = bpy.data.collections.new(f"{desc.name} cameras")
    root.children.link(cam_collection)
    cam_objects, padding, oversample = _add_cameras(bscene, desc, truth, cam_collection)

    marker_mat = _material("PRIMAS marker", desc.brightness)
    black_mat = _material("PRIMAS black", 0.0)
    sphere = _mesh("PRIMAS marker sphere", lambda bm: _sphere(bm, 1.0))
    sphere.materials.append(marker_mat)
    for poly in sphere.polygons:
        poly.use_smooth = True
    for obj, motion in motions:
        col = bpy.data.collections.new(obj.name)
        root.children.link(col)
        col["primas_frames"] = [obj.start, obj.start + obj.frames - 1]
        action = bake.new_action(f"{desc.name} {obj.name}")
        frames = np.asarray(obj.frame_range, dtype=np.float64)
        run = (obj.start, obj.start + obj.frames - 1, desc.frame_start, desc.frame_end)
        for m, name in enumerate(motion.names):
            _keyed_object(name, sphere, col, action, frames, motion.markers[:, m], run,
                          scale=motion.radius)
        for part, ((shape, dims), T) in motion.parts.items():
            build = _capsule(*dims) if shape == "capsule" else _box(dims)
            mesh = _mesh(f"{obj.name}.{part}", build)
            mesh.materials.append(black_mat)
            quat = np.roll(Rotation.from_matrix(T[:, :3, :3]).as_quat(), 1, axis=1)
            _keyed_object(f"{obj.name}.{part}", mesh, col, action, frames, T[:, :3, 3], run,
                          quaternions=quat)
    return dict(scene=bscene, cameras=cam_objects, truth=truth, padding=padding,
                oversample=oversample, motions=motions)


def blender_calibration(bscene, camera_objects, truth):
    """The ground-truth ``CameraSet`` read back from the Blender cameras (padding removed,
    the distortion of ``truth`` re-attached): what the renders were made with."""
    from .cameras import camera_params

    px, py = bscene.get("primas_padding", (0, 0))
    s = int(bscene.get("primas_oversample", 1))
    cams = []
    for obj, want in zip(camera_objects, truth, strict=True):
        cam = blender_to_camera(**camera_params(obj, bscene))
        K = cam.K.copy()
        K[:2, :2] /= s
        K[0, 2], K[1, 2] = (K[0, 2] + 0.5) / s - 0.5 - px, (K[1, 2] + 0.5) / s - 0.5 - py
        w, h = cam.size
        cams.append(cam.replace(name=want.name, size=(w // s - 2 * px, h // s - 2 * py), K=K,
                                dist=want.dist))
    return core.CameraSet(tuple(cams), dict(truth.metadata, source="Blender cameras"))


def _fps(rate: float):
    fps = max(1, int(np.ceil(rate - 1e-6)))
    return fps, fps / rate


def _toml_text(desc) -> str:
    import tomli_w

    return tomli_w.dumps(core_scene.scene_to_dict(desc))
