"""Import a crowdgen scene (.glb or .usda) into Blender headless, play it, drive a blend shape and
render a frame; print what happened as one JSON line (``MARKER`` …).

Runs under the Blender Python module (``.venv/blender``, made by ``scripts/setup.sh``)::

    .venv/blender/bin/python scripts/blender_engine_check.py out/office/scene.glb [--render FILE.png]

Reports, per imported armature: its actions (name, frame range) and how far the skinned skin mesh's
vertices move between the animation's first frames and a frame a second later (the idle loop
playing); per mesh with shape keys: how many, whether the ARKit names are there, how far
``jawOpen`` at 1 moves the vertices, and which keys are animated (blinks); with ``--render``, a
Workbench render of the scene from a camera framing every mesh. Imports nothing from crowdgen:
tests/test_dcc.py drives it.
"""
from __future__ import annotations

import json
import sys

MARKER = "CROWDGEN-BLENDER-ENGINE "


def _points(obj, depsgraph):
    import numpy as np

    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    out = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", out)
    evaluated.to_mesh_clear()
    return out.reshape(-1, 3)


def _animated_keys(obj) -> list[str]:
    keys = obj.data.shape_keys
    if keys is None or keys.animation_data is None or keys.animation_data.action is None:
        return []
    action = keys.animation_data.action
    curves = getattr(action, "fcurves", None)
    if curves is None:  # Blender 4.4+ layered actions
        curves = [c for layer in action.layers for strip in layer.strips for bag in strip.channelbags
                  for c in bag.fcurves]
    return sorted({c.data_path.split('"')[1] for c in curves if 'key_blocks["' in c.data_path})


def main(path: str, render: str | None = None) -> int:
    import bpy
    import numpy as np

    bpy.ops.wm.read_factory_settings(use_empty=True)
    if path.endswith((".glb", ".gltf")):
        result = bpy.ops.import_scene.gltf(filepath=path)
    else:
        result = bpy.ops.wm.usd_import(filepath=path)
    if "FINISHED" not in result:
        print(MARKER + json.dumps({"error": f"import returned {sorted(result)}"}))
        return 1
    scene = bpy.context.scene
    out = {"armatures": [], "meshes": [], "frame_range": [scene.frame_start, scene.frame_end]}
    for arm in [o for o in scene.objects if o.type == "ARMATURE"]:
        action = arm.animation_data.action if arm.animation_data else None
        entry = {"name": arm.name, "action": action.name if action else None,
                 "actions": sorted(a.name for a in bpy.data.actions),
                 "action_frames": list(action.frame_range) if action else None}
        skins = [o for o in scene.objects if o.type == "MESH" and o.parent == arm or (
            o.type == "MESH" and any(m.type == "ARMATURE" and m.object == arm for m in o.modifiers))]
        skin = next((o for o in skins if "_skin" in o.name), skins[0] if skins else None)
        if skin is not None and action is not None:
            start = int(action.frame_range[0])
            moves = []
            for a, b in ((start, start + 15), (start + 15, start + 45)):
                scene.frame_set(a)
                pa = _points(skin, bpy.context.evaluated_depsgraph_get())
                scene.frame_set(b)
                pb = _points(skin, bpy.context.evaluated_depsgraph_get())
                moves.append(float(np.linalg.norm(pb - pa, axis=1).max()))
            entry.update(skin=skin.name, max_move=moves)
        out["armatures"].append(entry)
    scene.frame_set(scene.frame_start)
    for obj in [o for o in scene.objects if o.type == "MESH" and o.data.shape_keys is not None]:
        keys = obj.data.shape_keys.key_blocks
        names = [k.name for k in keys[1:]]
        entry = {"name": obj.name, "n_keys": len(names), "has_arkit": all(n in names for n in (
            "eyeBlinkLeft", "jawOpen", "mouthSmileLeft", "browDownLeft", "tongueOut")),
                 "animated": _animated_keys(obj)}
        if "jawOpen" in names and "_skin" in obj.name:
            if obj.data.shape_keys.animation_data is not None:
                obj.data.shape_keys.animation_data.action = None  # drive it by hand
            before = _points(obj, bpy.context.evaluated_depsgraph_get())
            keys["jawOpen"].value = 1.0
            after = _points(obj, bpy.context.evaluated_depsgraph_get())
            keys["jawOpen"].value = 0.0
            entry["jaw_open_move"] = float(np.linalg.norm(after - before, axis=1).max())
        out["meshes"].append(entry)
    if render:
        _render(render)
        out["render"] = render
    print(MARKER + json.dumps(out))
    return 0


def _render(path: str) -> None:
    """A Workbench render (solid, textured) from a camera that frames every mesh."""
    import bpy
    import numpy as np
    from mathutils import Vector

    scene = bpy.context.scene
    points = np.array([list(o.matrix_world @ Vector(c)) for o in scene.objects if o.type == "MESH"
                       for c in o.bound_box])
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = (lo + hi) / 2
    size = float(np.linalg.norm(hi - lo))
    cam_data = bpy.data.cameras.new("check_camera")
    cam = bpy.data.objects.new("check_camera", cam_data)
    scene.collection.objects.link(cam)
    cam.location = Vector((centre[0] + 0.35 * size, centre[1] - 1.1 * size, centre[2] + 0.35 * size))
    cam.rotation_euler = (Vector(centre) - cam.location).to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.color_type = "TEXTURE"
    scene.display.shading.light = "STUDIO"
    scene.render.resolution_x, scene.render.resolution_y = 960, 540
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)


if __name__ == "__main__":
    args = sys.argv[1:]
    target = args[args.index("--render") + 1] if "--render" in args else None
    sys.exit(main(args[0], target))
