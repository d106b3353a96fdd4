# Load an imported crowdgen .glb in Godot 3 (headless under xvfb-run) and print what Godot made
# of it as one JSON line: meshes with their blend-shape counts, the AnimationPlayer's animations,
# the skeleton's bone count. Driven by tests/test_dcc.py (scripts/godot/README.md).
extends SceneTree

func _walk(node, out):
	if node is MeshInstance:
		var m = node.mesh
		var shapes = m.get_blend_shape_count() if m else 0
		out["meshes"].append({"name": node.name, "blend_shapes": shapes, "surfaces": m.get_surface_count() if m else 0})
	if node is AnimationPlayer:
		out["animations"] = node.get_animation_list()
	if node is Skeleton:
		out["bones"] = node.get_bone_count()
	for c in node.get_children():
		_walk(c, out)

func _init():
	var scene = load("res://character.glb")
	var out = {"loaded": scene != null, "meshes": [], "animations": [], "bones": 0}
	if scene:
		var root = scene.instance()
		_walk(root, out)
	print("GODOT-JSON " + to_json(out))
	quit()
