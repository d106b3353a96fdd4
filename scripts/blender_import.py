"""Import a crowdgen stage into Blender headless and print what Blender made of it (JSON).

Runs under the Blender Python module (pip ``bpy``, which needs numpy < 2 and so lives in
its own venv: ``.venv/blender``, made by ``scripts/setup.sh``)::

    .venv/blender/bin/python scripts/blender_import.py out/office/scene.usda [--points FILE.npz] [--widen-sliders]

The JSON (one line starting with ``MARKER``) lists the mesh objects (name, mesh data name, vertex count, materials,
parents, shape-key values and the values of their imported animation curves, world position of the vertex
centroid), the materials with the images their node trees read, and the images (file path, size, whether the
pixels loaded). ``--points FILE.npz`` also saves every mesh object's evaluated vertices (shape keys and
armature applied at the scene's first frame, i.e. the stage's time 0) in world space, Blender's Z-up frame,
one float64 (n, 3) array per object name. It imports nothing from crowdgen: the test that drives it
(tests/test_dcc.py) compares it with the stage.

Blender's shape-key sliders default to [0, 1] and it clamps imported values to them; crowdgen
authors every blend-shape weight in that range (``_pos`` / ``_neg`` shape pairs, docs/usd.md).
``--widen-sliders`` (or :func:`widen_shape_key_sliders` in your own import script) lifts the
range for stages written before that (signed weights), or by other tools.
"""
from __future__ import annotations

import json
import sys
import time

#: The JSON line starts with this (Blender prints its own lines to stdout too).
MARKER = "CROWDGEN-BLENDER-JSON "


def _ancestors(obj) -> list[str]:
    """Names of the object's parents, nearest first."""
    out = []
    while obj.parent is not None:
        obj = obj.parent
        out.append(obj.name)
    return out


def _shape_keys(obj) -> dict[str, float]:
    """Shape-key name → value as evaluated at the current frame (the basis key left out)."""
    keys = obj.data.shape_keys
    if keys is None:
        return {}
    return {k.name: round(float(k.value), 6) for k in keys.key_blocks[1:]}


def _slider_ranges(obj) -> dict[str, list[float]]:
    """Shape-key name → [slider_min, slider_max] (Blender clamps a key's value to it)."""
    keys = obj.data.shape_keys
    if keys is None:
        return {}
    return {k.name: [float(k.slider_min), float(k.slider_max)] for k in keys.key_blocks[1:]}


def _fcurves(action):
    """The F-curves of an action (Blender 4.4+ layered actions, or the legacy list)."""
    legacy = getattr(action, "fcurves", None)
    if legacy is not None:
        return list(legacy)
    return [fc for layer in action.layers for strip in layer.strips for bag in strip.channelbags
            for fc in bag.fcurves]


def _shape_key_curves(obj, frame: float) -> dict[str, float]:
    """Shape-key name → value of its imported animation curve at ``frame`` (unclamped)."""
    keys = obj.data.shape_keys
    if keys is None or keys.animation_data is None or keys.animation_data.action is None:
        return {}
    out = {}
    for fc in _fcurves(keys.animation_data.action):
        if fc.data_path.startswith('key_blocks["') and fc.data_path.endswith('"].value'):
            out[fc.data_path[len('key_blocks["'):-len('"].value')]] = round(float(fc.evaluate(frame)), 6)
    return out


def widen_shape_key_sliders(limit: float = 10.0) -> None:
    """Let shape-key values leave Blender's default [0, 1] slider range (which clamps the
    negative and > 1 blend-shape weights of a USD stage on import)."""
    import bpy

    for key in bpy.data.shape_keys:
        for block in key.key_blocks[1:]:
            block.slider_min, block.slider_max = -limit, limit


def evaluated_points(obj, depsgraph):
    """World-space vertex positions of ``obj`` after its shape keys and modifiers (armature)."""
    import numpy as np

    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        co = np.empty(len(mesh.vertices) * 3)
        mesh.vertices.foreach_get("co", co)
        m = np.array(evaluated.matrix_world, dtype=np.float64)
        return co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
    finally:
        evaluated.to_mesh_clear()


def main(path: str, widen_sliders: bool = False, points_file: str | None = None) -> int:
    import bpy

    t0 = time.perf_counter()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = bpy.ops.wm.usd_import(filepath=path)
    seconds = time.perf_counter() - t0
    if widen_sliders:
        widen_shape_key_sliders()
    if "FINISHED" not in result:
        print(MARKER + json.dumps({"error": f"usd_import returned {sorted(result)}"}))
        return 1
    scene = bpy.context.scene
    scene.frame_set(scene.frame_start)  # evaluate the imported animation at the stage's first time (0)
    meshes, points = [], {}
    depsgraph = bpy.context.evaluated_depsgraph_get()
    for obj in sorted(bpy.data.objects, key=lambda o: o.name):
        if obj.type != "MESH":
            continue
        corners = [obj.matrix_world @ v.co for v in obj.data.vertices]
        centre = [sum(c[i] for c in corners) / max(len(corners), 1) for i in range(3)]
        meshes.append({"name": obj.name, "data": obj.data.name, "vertices": len(obj.data.vertices),
                       "polygons": len(obj.data.polygons), "uv_layers": len(obj.data.uv_layers),
                       "materials": [m.name for m in obj.data.materials if m is not None],
                       "ancestors": _ancestors(obj),
                       "shape_keys": _shape_keys(obj),
                       "shape_key_curves": _shape_key_curves(obj, scene.frame_current),
                       "slider_ranges": _slider_ranges(obj),
                       "centre": [round(float(x), 4) for x in centre]})
        if points_file:
            points[obj.name] = evaluated_points(obj, depsgraph)
    if points_file:
        import numpy as np

        np.savez(points_file, **points)
    materials = []
    for mat in sorted(bpy.data.materials, key=lambda m: m.name):
        images = []
        if mat.node_tree is not None:
            images = sorted(n.image.name for n in mat.node_tree.nodes if n.type == "TEX_IMAGE" and n.image)
        materials.append({"name": mat.name, "images": images})
    images = []
    for img in sorted(bpy.data.images, key=lambda i: i.name):
        images.append({"name": img.name, "filepath": img.filepath, "size": list(img.size),
                       "has_data": bool(img.size[0] and img.size[1]), "packed": img.packed_file is not None})
    others = sorted(f"{o.type}:{o.name}" for o in bpy.data.objects if o.type != "MESH")
    print(MARKER + json.dumps({"blender": bpy.app.version_string, "import_seconds": round(seconds, 3), "meshes": meshes,
                      "materials": materials, "images": images, "other_objects": others}))
    return 0


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("stage")
    parser.add_argument("--widen-sliders", action="store_true",
                        help="let shape-key values leave [0, 1] (stages with signed weights)")
    parser.add_argument("--points", metavar="FILE.npz", help="save evaluated world vertex positions per mesh object")
    args = parser.parse_args()
    sys.exit(main(args.stage, widen_sliders=args.widen_sliders, points_file=args.points))
