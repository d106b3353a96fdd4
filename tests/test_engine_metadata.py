"""What reaches a game engine: character metadata in glTF extras (the same dictionary as the USD
customData), scene.glb with one node per character holding its skeleton and parts, identical
images stored once, and stage-relative ``./textures/…`` paths in USD."""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from gltf_reading import read_glb

from crowdgen.export.character import StageCharacter, character_metadata
from crowdgen.export.gltf import character_glb_bytes, scene_glb_bytes
from crowdgen.export.validate import validator_available
from crowdgen.fileio import png_bytes

#: The one warning nesting skinned parts under their character's node brings (glTF ignores a
#: skinned mesh node's parents; the character's transform reaches the mesh through its root joint).
NESTED_SKIN_WARNING = "NODE_SKINNED_MESH_NON_ROOT"


def _metadata(i: int) -> dict:
    """customData as the crowd build gives it (``BuiltCharacter.custom_data``), numpy values included."""
    return {"impressions": {"hostile": 1.0}, "seed": 2**62 + i, "scores": {"hostile": np.float64(0.7), "smart": 0.1},
            "identityDistance": 0.2, "lambda": 0.5, "theta": f"characters/c{i}.json", "group": "hostile-man",
            "role": "man", "iterations": np.int64(9), "reached": i == 0, "strength": "clear",
            "levels": {"hostile": {"change": 0.3 + i, "needed": 1.5, "reached": i == 0}},
            "expression": {}, "body": {"role": "man", "seed": 7 + i, "heightM": 1.7}}


@pytest.fixture(scope="module")
def crowd(model):
    """Three bare bodies (no appearance: all three have the same plain eye texture) in the office."""
    from crowdgen.body import body_preset, build_body, load_body_model
    from crowdgen.face import Face, Macro
    from crowdgen.recipe import load_scene

    template, body_model = load_scene("office"), load_body_model()
    chars = []
    for i, (role, macro) in enumerate([("man", Macro(caucasian=1.0)), ("woman", Macro(african=1.0)),
                                       ("boss", Macro(asian=1.0))]):
        preset = body_preset(role, i)
        face = Face(preset.macro(macro))
        body = build_body(face.macro, preset.body_params, model.geometry(face), i, albedo=model.texture(face),
                          face_model=model, model=body_model)
        spawn = template.spawns[i]
        chars.append(StageCharacter(f"c{i}", list(body.parts), spawn.position, 30.0 * i, _metadata(i),
                                    model.encode_face(face), body=body))
    return template, chars


@pytest.fixture(scope="module")
def scene(crowd):
    template, chars = crowd
    data = scene_glb_bytes(chars, template)
    return data, *read_glb(data)


def _quat_matrix(q) -> np.ndarray:
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _world(doc) -> tuple[dict[int, np.ndarray], dict[int, int]]:
    """World matrix of every node and the parent of every child node."""
    parent = {}
    for i, node in enumerate(doc["nodes"]):
        for c in node.get("children", []):
            assert c not in parent, f"node {c} has two parents"
            parent[c] = i
    world = {}

    def matrix(i):
        if i not in world:
            node, m = doc["nodes"][i], np.eye(4)
            m[:3, :3] = _quat_matrix(node.get("rotation", (0, 0, 0, 1)))
            m[:3, 3] = node.get("translation", (0, 0, 0))
            world[i] = (matrix(parent[i]) if i in parent else np.eye(4)) @ m
        return world[i]

    for i in range(len(doc["nodes"])):
        matrix(i)
    return world, parent


def test_character_glb_root_node_carries_the_usd_custom_data(crowd, tmp_path):
    from pxr import Usd

    from crowdgen.export.usd import write_scene_usd

    template, chars = crowd
    stage = Usd.Stage.Open(str(next(p for p in write_scene_usd(chars, tmp_path, template=template)
                                    if p.suffix == ".usda")))
    for ch in chars:
        doc, _ = read_glb(character_glb_bytes(ch))
        (root,) = doc["scenes"][0]["nodes"]
        node = doc["nodes"][root]
        assert node["name"] == ch.name and "translation" not in node  # at the origin
        extras = node["extras"]["crowdgen"]
        usd = stage.GetPrimAtPath(f"/World/Characters/{ch.name}").GetCustomDataByKey("crowdgen")
        assert extras == character_metadata(ch.custom_data) == json.loads(json.dumps(dict(usd)))
        assert extras["seed"] == ch.custom_data["seed"] > 2**53  # exact: a JSON integer, not a double
        assert extras["impressions"] == {"hostile": 1.0} and extras["strength"] == "clear"
        assert extras["reached"] is ch.custom_data["reached"]
        assert extras["levels"]["hostile"]["needed"] == 1.5 and extras["scores"]["hostile"] == 0.7
        # everything of the character hangs under that node
        _, parent = _world(doc)
        assert all(i == root or i in parent for i in range(len(doc["nodes"])))


def test_scene_glb_nests_each_character_and_skins_through_its_node(crowd, scene):
    template, chars = crowd
    _, doc, accessor = scene
    roots = [doc["nodes"][i]["name"] for i in doc["scenes"][0]["nodes"]]
    assert roots == [b.name for b in template.boxes] + [c.name for c in chars]
    world, parent = _world(doc)
    for ch, skin in zip(chars, doc["skins"]):
        index = doc["scenes"][0]["nodes"][len(template.boxes) + chars.index(ch)]
        node = doc["nodes"][index]
        assert node["extras"]["crowdgen"] == character_metadata(ch.custom_data)
        np.testing.assert_allclose(world[index], ch.matrix, atol=1e-12)  # the stage's placement
        children = [doc["nodes"][c]["name"] for c in node["children"]]
        assert children == ["Root"] + [f"{ch.name}_{p.name}" for p in ch.body.parts]

        def under(i):
            while i in parent and i != index:
                i = parent[i]
            return i == index

        assert all(under(j) for j in skin["joints"]) and skin["skeleton"] == node["children"][0]
        # skinned through the joints (the glTF rule: the mesh node's own transforms are ignored),
        # each part lands where its posed body stands in the scene
        ibm = np.swapaxes(accessor(skin["inverseBindMatrices"]).reshape(-1, 4, 4), 1, 2).astype(np.float64)
        mats = np.stack([world[j] for j in skin["joints"]]) @ ibm
        for c, posed in zip(node["children"][1:], ch.body.posed_parts()):
            attrs = doc["meshes"][doc["nodes"][c]["mesh"]]["primitives"][0]["attributes"]
            p = accessor(attrs["POSITION"]).astype(np.float64)
            j, w = accessor(attrs["JOINTS_0"]), accessor(attrs["WEIGHTS_0"]).astype(np.float64)
            skinned = np.einsum("vk,vkab,vb->va", w, mats[j], np.column_stack([p, np.ones(len(p))]))[:, :3]
            expect = posed.positions @ ch.matrix[:3, :3].T + ch.matrix[:3, 3]
            assert np.abs(skinned - expect).max() < 1e-4, doc["nodes"][c]["name"]


def test_identical_images_are_stored_once(crowd, scene):
    _, chars = crowd
    _, doc, _ = scene
    eyes = {m["name"]: m for m in doc["materials"] if m["name"].endswith("_eyes")}
    assert len(eyes) == 3
    sources = {doc["textures"][m["pbrMetallicRoughness"]["baseColorTexture"]["index"]]["source"]
               for m in eyes.values()}
    assert len(sources) == 1  # the three characters' plain eyes are one PNG
    textured = [image for ch in chars for part in ch.parts if part.texture is not None
                for image in (part.texture_rgba(), part.normal_map) if image is not None]  # normal maps too
    distinct = {hashlib.sha256(png_bytes(t)).hexdigest() for t in textured}
    assert len(doc["images"]) == len(distinct) <= len(textured) - 2  # one image per distinct PNG
    assert len({im["bufferView"] for im in doc["images"]}) == len(doc["images"])
    slots = [m["pbrMetallicRoughness"].get("baseColorTexture") for m in doc["materials"]]
    slots += [m.get("normalTexture") for m in doc["materials"]]
    used = {doc["textures"][slot["index"]]["source"] for slot in slots if slot is not None}
    assert used == set(range(len(doc["images"])))  # none left unreferenced


def test_scene_glb_is_deterministic_and_valid(crowd, scene):
    template, chars = crowd
    data = scene[0]
    assert scene_glb_bytes(chars, template) == data
    if not validator_available():
        pytest.skip("node or the Khronos glTF validator is not installed")
    import tempfile
    from pathlib import Path

    from crowdgen.export import validate_glb

    with tempfile.TemporaryDirectory() as tmp:
        for name, blob in (("scene.glb", data), ("c0.glb", character_glb_bytes(chars[0]))):
            (Path(tmp) / name).write_bytes(blob)
            report = validate_glb(Path(tmp) / name)
            assert report["numErrors"] == 0, report["messages"][:5]
            assert {m["code"] for m in report["messages"]} <= {NESTED_SKIN_WARNING}, report["messages"][:5]


@pytest.mark.parametrize("mode", ["mesh", "blendshapes"])
def test_usd_texture_paths_are_all_stage_relative(crowd, model, tmp_path, mode):
    from pxr import Usd

    from crowdgen.export.usd import write_scene_usd
    from crowdgen.export.usd_check import validate_usd

    template, chars = crowd
    path = next(p for p in write_scene_usd(chars, tmp_path, template=template, mode=mode, model=model)
                if p.suffix == ".usda")
    stage = Usd.Stage.Open(str(path))
    # relative to the layer that writes them (USD's rule): ../textures/ from characters/<name>.usdc and
    # assets/looks.usdc (the shared eyes, inside instanced materials), all resolving into DIR/textures
    files = [prim.GetAttribute("inputs:file").Get() for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies())
             if prim.GetTypeName() == "Shader" and prim.GetAttribute("info:id").Get() == "UsdUVTexture"]
    assert any(f.path.startswith("../textures/shared_eyes_") for f in files) and len(files) >= len(chars) + 1
    assert all(f.path.startswith("../textures/") and Path(f.resolvedPath).parent == tmp_path / "textures"
               and Path(f.resolvedPath).is_file() for f in files), files
    assert validate_usd(path) == []


def test_a_build_writes_the_record_s_metadata_into_every_format(tmp_path):
    """Through ``crowdgen build``: the character's node in its .glb and in scene.glb, its USD prim and
    its ``characters/<name>.json`` agree on impressions, seed, scores and the level reached."""
    from pxr import Usd

    from crowdgen.jobs import BuildOptions, build
    from crowdgen.jobs.preview import make_preview_job
    from crowdgen.recipe import parse_text

    summary = build(parse_text("office: 1 silly man"), tmp_path / "out",
                    BuildOptions(job_fn=make_preview_job(), cache_dir=tmp_path / "cache", report=False,
                                 max_iterations=5))
    assert summary.exit_code == 0
    out, name = tmp_path / "out", "silly_man_0"
    record = json.loads((out / "characters" / f"{name}.json").read_text())
    stage = Usd.Stage.Open(str(summary.stage))
    usd = dict(stage.GetPrimAtPath(f"/World/Characters/{name}").GetCustomDataByKey("crowdgen"))
    scene, _ = read_glb((out / "scene.glb").read_bytes())
    own, _ = read_glb((out / "glb" / f"{name}.glb").read_bytes())
    in_scene = next(n for n in scene["nodes"] if n["name"] == name)
    assert in_scene["extras"] == own["nodes"][own["scenes"][0]["nodes"][0]]["extras"]
    extras = in_scene["extras"]["crowdgen"]
    assert extras == json.loads(json.dumps(usd))
    for key in ("impressions", "seed", "reached"):
        assert extras[key] == record[key], key
    assert extras["scores"] == pytest.approx(record["scores_after"], abs=1e-6)
    # the preview job reports no level (a synthesis gives {type: {needed, change, reached}} and a strength label)
    assert extras["levels"] == record.get("levels", {}) and isinstance(extras["strength"], str)


def _resolved(doc: dict, accessor, binary_of_view) -> dict:
    """``doc`` with every accessor index replaced by its decoded data (and image views by their
    bytes' hash): two documents that hold the same content in another buffer layout compare equal."""
    def acc(i):
        a = doc["accessors"][i]
        return (a["componentType"], a["type"], a["count"], a.get("min"), a.get("max"),
                hashlib.sha256(np.ascontiguousarray(accessor(i)).tobytes()).hexdigest())

    meshes = [[{"attributes": {k: acc(v) for k, v in p["attributes"].items()}, "indices": acc(p["indices"]),
                "material": p["material"], "targets": [{k: acc(v) for k, v in t.items()} for t in p.get("targets", ())]}
               for p in m["primitives"]] + [m["name"], m.get("weights"), m.get("extras")] for m in doc["meshes"]]
    skins = [dict(s, inverseBindMatrices=acc(s["inverseBindMatrices"])) for s in doc.get("skins", ())]
    animations = [{"name": a["name"], "channels": a["channels"],
                   "samplers": [dict(s, input=acc(s["input"]), output=acc(s["output"])) for s in a["samplers"]]}
                  for a in doc.get("animations", ())]
    images = [hashlib.sha256(binary_of_view(im["bufferView"])).hexdigest() for im in doc.get("images", ())]
    return {"scenes": doc["scenes"], "nodes": doc["nodes"], "meshes": meshes, "materials": doc["materials"],
            "textures": doc.get("textures"), "samplers": doc.get("samplers"), "images": images, "skins": skins,
            "animations": animations}


def _views(data: bytes):
    doc, _ = read_glb(data)
    n_json = int.from_bytes(data[12:16], "little")
    binary = data[28 + n_json:]
    return lambda i: binary[doc["bufferViews"][i]["byteOffset"]:][:doc["bufferViews"][i]["byteLength"]]


def test_scene_glb_merged_from_the_characters_glb_files_equals_the_one_built_from_the_characters(crowd, tmp_path):
    """A build's workers make each character's .glb; the scene.glb merged from those files holds the
    same nodes, meshes, skins, materials, images (each once) and animations (one ``idle`` for the crowd)
    as the scene.glb made from the characters themselves, and passes the Khronos validator."""
    import dataclasses

    from crowdgen.body.animation import idle_clip
    from crowdgen.export.gltf import SceneGlbWriter

    template, chars = crowd
    chars = [dataclasses.replace(ch, clips=(idle_clip(ch.body, i),)) for i, ch in enumerate(chars)]
    with SceneGlbWriter(tmp_path / "direct.glb") as writer:
        for ch in chars:
            writer.add(ch)
        writer.finish(template)
    with SceneGlbWriter(tmp_path / "merged.glb") as writer:
        for ch in chars:
            writer.add_glb(character_glb_bytes(ch), ch.matrix)
        writer.finish(template)
    direct, merged = (tmp_path / "direct.glb").read_bytes(), (tmp_path / "merged.glb").read_bytes()
    (doc_a, acc_a), (doc_b, acc_b) = read_glb(direct), read_glb(merged)
    assert [a["name"] for a in doc_b["animations"]] == ["idle"]
    assert len(doc_b["images"]) == len({im for im in _resolved(doc_b, acc_b, _views(merged))["images"]})
    assert _resolved(doc_a, acc_a, _views(direct)) == _resolved(doc_b, acc_b, _views(merged))
    if validator_available():
        from crowdgen.export.validate import validate_glb

        report = validate_glb(tmp_path / "merged.glb")
        assert report["numErrors"] == 0, report["messages"][:5]
