"""Bodies in built crowd stages (issue 7): the preview job builds the faces in milliseconds.

One mesh-mode build (usda, with glTF) and one blend-shape build (usda) of the office phrase are
shared by the tests; usdc/usdz stages are written from the same characters without a rebuild.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from gltf_reading import read_glb

from crowdgen.export.validate import validator_available
from crowdgen.jobs import BuildOptions, build
from crowdgen.jobs.preview import make_preview_job
from crowdgen.recipe import parse_text

PHRASE = "office: 1 silly man, 1 smart woman, 1 confident boss"
NAMES = ("silly_man_0", "smart_woman_0", "confident_boss_0")


@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bodies")
    recipe = parse_text(PHRASE)
    opts = dict(job_fn=make_preview_job(), cache_dir=tmp / "cache", report=False, max_iterations=5)
    mesh = build(recipe, tmp / "mesh", BuildOptions(**opts))
    shapes = build(recipe, tmp / "bs", BuildOptions(**opts, usd_mode="blendshapes", glb=False))
    assert mesh.exit_code == shapes.exit_code == 0
    return tmp / "mesh", tmp / "bs"


@pytest.fixture(scope="module")
def bodies(builds, model):
    """Each character's record and its body rebuilt from the record and the stage's
    ``crowdgen:body:seed`` (the body build is deterministic)."""
    from pxr import Usd

    from crowdgen.body.crowd import seeded_body
    from crowdgen.face import Face
    from crowdgen.face.model import appearance_for

    stage = Usd.Stage.Open(str(builds[0] / "scene.usda"))
    out = {}
    for name in NAMES:
        record = json.loads((builds[0] / "characters" / f"{name}.json").read_text())
        theta = np.array(record["theta"])
        head = model.decode_geometry(theta)  # what the preview job (like synthesis) returns
        seed = stage.GetPrimAtPath(f"/World/Characters/{name}").GetCustomDataByKey("crowdgen:body:seed")
        face = Face.from_dict(record["face"])
        body = seeded_body(record["role"], seed, face.macro, head, model.decode_texture(theta), face_model=model,
                           appearance=appearance_for(face), pose=record["pose"],
                           outfit=record["outfit"])  # dressed as its renders: hair, painted skin
        out[name] = (record, head, body)
    return out




def _points(stage, path):
    from pxr import UsdGeom

    return np.array(UsdGeom.Mesh(stage.GetPrimAtPath(path)).GetPointsAttr().Get(), dtype=np.float64)


def test_stage_layout_names_and_custom_data(builds, bodies):
    from pxr import Kind, Usd, UsdSkel

    stage = Usd.Stage.Open(str(builds[0] / "scene.usda"))
    for name, (record, _, body) in bodies.items():
        prim = stage.GetPrimAtPath(f"/World/Characters/{name}")
        assert prim.IsA(UsdSkel.Root) and Usd.ModelAPI(prim).GetKind() == Kind.Tokens.component
        for key in ("impressions", "seed", "scores", "identityDistance"):  # docs/usd.md: stable keys
            assert prim.GetCustomDataByKey(f"crowdgen:{key}") is not None, key
        assert prim.GetCustomDataByKey("crowdgen:seed") == record["seed"]
        assert prim.GetCustomDataByKey("crowdgen:body:heightM") == pytest.approx(body.metrics["height_m"], abs=1e-4)
        meshes = sorted(c.GetName() for c in prim.GetChildren() if c.GetTypeName() == "Mesh")
        assert meshes == sorted(f"{name}_{p.name}" for p in body.parts)  # named for Blender's merge
        assert {"skin", "eyes", "teeth"} <= {p.name for p in body.parts} and len(body.parts) >= 5  # clothed
        # on its place (a seated one slid back from its desk), facing its way
        x, y, z = record["position"]
        translate = prim.GetAttribute("xformOp:translate").Get()
        assert tuple(translate) == pytest.approx((x, y, z))
        assert prim.GetAttribute("xformOp:rotateY").Get() == pytest.approx(record["yaw"])


def test_body_head_is_the_synthesized_head(builds, bodies):
    from pxr import Usd

    stage = Usd.Stage.Open(str(builds[0] / "scene.usda"))
    for name, (_, head, body) in bodies.items():
        assert np.array_equal(body.vertices_dm[body.head_index], head)
        for part in ("skin", "eyes", "teeth"):
            points = _points(stage, f"/World/Characters/{name}/{name}_{part}")
            rows = body.head_rows(part)
            on = rows >= 0
            expected = ((head[rows[on]] + body.offset_dm) * 0.1).astype(np.float32)
            assert np.array_equal(points[on].astype(np.float32), expected), part  # bit for bit in float32


def test_skin_weights_sum_to_one_in_usd_and_gltf(builds, bodies):
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(builds[0] / "scene.usda"))
    name, (_, _, body) = next(iter(bodies.items()))
    for part in body.parts:
        binding = UsdSkel.BindingAPI(stage.GetPrimAtPath(f"/World/Characters/{name}/{name}_{part.name}"))
        w = np.array(binding.GetJointWeightsPrimvar().Get(), dtype=np.float64).reshape(-1, 4)
        assert len(w) == part.n_vertices and np.abs(w.sum(axis=1) - 1).max() < 1e-6 and (w >= 0).all()
    doc, accessor = read_glb((builds[0] / "glb" / f"{name}.glb").read_bytes())
    for mesh in doc["meshes"]:
        w = accessor(mesh["primitives"][0]["attributes"]["WEIGHTS_0"]).astype(np.float64)
        assert np.abs(w.sum(axis=1) - 1).max() < 1e-6
    scene, _ = read_glb((builds[0] / "scene.glb").read_bytes())
    assert len(scene["skins"]) == len(NAMES)
    placed = {n["name"] for n in scene["nodes"]} & set(NAMES)
    assert placed == set(NAMES)  # one placement node per character above its root joint


def test_usd_skeleton_binds_and_skins_to_the_pose(builds, bodies):
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(builds[0] / "scene.usda"))
    cache = UsdSkel.Cache()
    for name, (_, _, body) in bodies.items():
        root = UsdSkel.Root(stage.GetPrimAtPath(f"/World/Characters/{name}"))
        cache.Populate(root, Usd.PrimDefaultPredicate)
        bindings = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
        assert len(bindings) == 1 and len(bindings[0].GetSkinningTargets()) == len(body.parts)
        skel = cache.GetSkelQuery(bindings[0].GetSkeleton())
        assert list(skel.GetJointOrder()) == body.skeleton.path_names()
        xf = skel.ComputeSkinningTransforms(Usd.TimeCode.Default())
        for part, posed in zip(body.parts, body.posed_parts()):
            prim = stage.GetPrimAtPath(f"/World/Characters/{name}/{name}_{part.name}")
            query = cache.GetSkinningQuery(prim)
            assert query.HasJointInfluences() and query.GetNumInfluencesPerComponent() == 4
            points = prim.GetAttribute("points").Get()
            assert query.ComputeSkinnedPoints(xf, points, Usd.TimeCode.Default())
            assert np.abs(np.array(points) - posed.positions).max() < 1e-5
        low = min(p.positions[:, 1].min() for p in body.posed_parts())
        assert abs(low) < 1e-6  # soles on the floor in the idle pose


def test_built_stages_validate(builds, bodies, model, tmp_path):
    from crowdgen.export.character import StageCharacter
    from crowdgen.export.usd import write_scene_usd
    from crowdgen.export.usd_check import validate_usd
    from crowdgen.recipe import load_scene

    assert validate_usd(builds[0] / "scene.usda") == []
    assert validate_usd(builds[1] / "scene.usda") == []
    template = load_scene("office")
    chars = [StageCharacter(n, list(b.parts), tuple(r["position"]), r["yaw"], {"seed": r["seed"]},
                            np.array(r["theta"]), body=b) for n, (r, _, b) in bodies.items()]
    for fmt, mode in (("usdc", "mesh"), ("usdz", "mesh"), ("usdz", "blendshapes")):
        write_scene_usd(chars, tmp_path / f"{mode}_{fmt}", template=template, fmt=fmt, mode=mode, model=model)
        assert validate_usd(tmp_path / f"{mode}_{fmt}" / f"scene.{fmt}") == [], (fmt, mode)


def test_blendshape_bodies_instance_and_bake_to_the_mesh_head(builds, bodies):
    from pxr import Usd

    from crowdgen.export.usd_check import baked_points

    from pxr import Sdf

    mesh_dir, bs_dir = builds
    assert (bs_dir / "body.usdc").is_file() and not (bs_dir / "head.usdc").exists()
    stage = Usd.Stage.Open(str(bs_dir / "scene.usda"))
    asset = Usd.Stage.Open(str(bs_dir / "body.usdc"))
    shapes = asset.GetPrimAtPath("/Body/head_skin").GetChildren()
    assert len(shapes) > 100  # the face blend shapes, once
    assert {s.GetName()[-4:] for s in shapes} == {"_pos", "_neg"}  # a pair per coefficient: weights in [0, 1]
    for name in NAMES:
        # each head mesh (named after its character) of the character's layer references one asset mesh
        layer = Sdf.Layer.FindOrOpen(str(bs_dir / "characters" / f"{name}.usdc"))
        for part in ("skin", "eyes", "teeth"):
            spec = layer.GetPrimAtPath(f"/{name}/{name}_head_{part}")
            refs = spec.referenceList.GetAddedOrExplicitItems()
            assert [(r.assetPath, str(r.primPath)) for r in refs] == [("../body.usdc", f"/Body/head_{part}")]
            assert not spec.nameChildren  # the shapes are not copied per character
    mesh = baked_points(mesh_dir / "scene.usda")
    shaped = baked_points(bs_dir / "scene.usda")
    for name, (_, _, body) in bodies.items():
        for part in ("eyes", "teeth", "skin"):
            got = shaped[f"/World/Characters/{name}/{name}_head_{part}"]
            ref = mesh[f"/World/Characters/{name}/{name}_{part}"]
            rows = body.head_rows(part)
            by_row = dict(zip(rows[rows >= 0].tolist(), ref[rows >= 0]))
            expect = np.array([by_row[r] for r in _head_sources(part)])
            assert np.abs(got - expect).max() < 1e-5, part  # float32 rounding only
        # the body below the neck is the mesh-mode body
        body_skin = shaped[f"/World/Characters/{name}/{name}_skin"]
        assert len(body_skin) < len(mesh[f"/World/Characters/{name}/{name}_skin"])
    # every weight in [0, 1] (Blender's slider range), and θ's coefficients come back from them
    from crowdgen.export.usd_check import geometry_coefficients

    for name, (record, _, _) in bodies.items():
        anim = stage.GetPrimAtPath(f"/World/Characters/{name}/{name}_pose")
        weights = np.array(anim.GetAttribute("blendShapeWeights").Get(0.0))
        half = len(record["theta"]) // 2  # θ = (geometry, texture) coefficients
        assert len(weights) == 2 * half and 0 <= weights.min() and weights.max() <= 1  # _pos, _neg each
        assert np.abs(geometry_coefficients(bs_dir / "scene.usda", name) - record["theta"][:half]).max() < 1e-5


def test_characters_wear_their_hair_on_their_heads(builds, bodies, model):
    """Every character is dressed as its renders: a hair style with geometry is a ``<name>_hair``
    mesh bound to its skeleton, on its synthesized head, with its own textured material, in the
    stage (both modes) and the .glb; the skin texture is the face export's (brows, lash lines,
    scalp baked in); a painted style (buzz, bald) has no mesh but its scalp is painted."""
    from PIL import Image
    from pxr import Usd, UsdShade, UsdSkel

    from crowdgen.body.crowd import seeded_body
    from crowdgen.export.usd_check import baked_points
    from crowdgen.face import Face
    from crowdgen.face.hair import STYLE_SPECS
    from crowdgen.face.model import appearance_for
    from crowdgen.mesh.face import face_parts, hair_part
    from crowdgen.render.realism import texel_geometry

    stage = Usd.Stage.Open(str(builds[0] / "scene.usda"))
    mesh_baked, shape_baked = baked_points(builds[0] / "scene.usda"), baked_points(builds[1] / "scene.usda")
    flat = model.texel_map.flat_index
    with_hair = 0
    for name, (record, head, body) in bodies.items():
        face = Face.from_dict(record["face"])
        app = appearance_for(face)
        root = stage.GetPrimAtPath(f"/World/Characters/{name}")
        assert root.GetCustomDataByKey("crowdgen:body:hair") == app.hair
        # the skin atlas carries the face export's painted head texels
        albedo = model.decode_texture(np.array(record["theta"]))
        painted = face_parts(model, head, albedo, appearance=app)[0].texture.reshape(-1, 3)[flat].astype(int)
        with Image.open(builds[0] / "textures" / f"{name}_skin.png") as im:
            skin = np.asarray(im.convert("RGB")).reshape(-1, 3)[flat].astype(int)
        assert np.abs(skin - painted).max() <= 1  # float rounding of the albedo only
        bare = model.texture_image(albedo).reshape(-1, 3)[flat].astype(int)
        assert (np.abs(skin - bare).sum(axis=1) > 60).mean() > 0.02  # brows, lashes, scalp hair
        prim = stage.GetPrimAtPath(f"/World/Characters/{name}/{name}_hair")
        if not STYLE_SPECS[app.hair].geometry:
            assert not prim and "hair" not in {p.name for p in body.parts}
            continue
        with_hair += 1
        binding = UsdSkel.BindingAPI(prim)
        assert [str(t) for t in binding.GetSkeletonRel().GetTargets()] == [f"/World/Characters/{name}/{name}_skel"]
        joints = np.array(binding.GetJointIndicesPrimvar().Get()).reshape(-1, 4)
        weights = np.array(binding.GetJointWeightsPrimvar().Get(), dtype=np.float64).reshape(-1, 4)
        assert np.abs(weights.sum(axis=1) - 1).max() < 1e-6
        on_head = (joints[:, 0] == body.skeleton.index("head")) & (weights[:, 0] > 0.999)
        assert on_head.mean() > 0.5, on_head.mean()  # the scalp's weight is all on the head joint
        # placed on the synthesized head by its anchors, stood on the body (long hair draped on the shoulders)
        points = _points(stage, prim.GetPath())
        placed = (hair_part(model, head, app).positions + body.offset_dm * 0.1).astype(np.float32)
        assert len(points) == len(placed)
        assert np.all(np.abs(points - placed) < 1e-6, axis=1).mean() > 0.9
        skin_points = _points(stage, f"/World/Characters/{name}/{name}_skin")[body.head_rows("skin") >= 0]
        lo, hi = skin_points.min(axis=0), skin_points.max(axis=0)
        assert 0.0 < points[:, 1].max() - hi[1] < 0.04  # a few cm above the crown: on it, not floating
        assert (points[:, [0, 2]] > lo[[0, 2]] - 0.06).all() and (points[:, [0, 2]] < hi[[0, 2]] + 0.06).all()
        assert points[:, 1].min() > lo[1] - 0.25  # long hair reaches the shoulders, no further
        material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
        texture = UsdShade.Shader(material.GetPrim().GetChild("Texture"))
        assert material.GetPath().name == f"{name}_hair_mat"
        assert texture.GetInput("file").Get().path == f"../textures/{name}_hair.png"  # from characters/<name>.usdc
        assert Path(texture.GetInput("file").Get().resolvedPath) == builds[0] / "textures" / f"{name}_hair.png"
        assert texture.GetInput("wrapS").Get() == "repeat"  # strands repeat around the head
        assert (builds[0] / "textures" / f"{name}_hair.png").is_file()
        # blend-shape mode: the character's own hair, skinned to its skeleton, posed where mesh mode's is
        path = f"/World/Characters/{name}/{name}_hair"
        assert np.abs(shape_baked[path] - mesh_baked[path]).max() < 1e-5
        # glTF: a skinned, textured hair primitive
        doc, _ = read_glb((builds[0] / "glb" / f"{name}.glb").read_bytes())
        mesh = next(m for m in doc["meshes"] if m["name"] == f"{name}_hair")
        assert {"JOINTS_0", "WEIGHTS_0", "TEXCOORD_0"} <= set(mesh["primitives"][0]["attributes"])
        node = next(n for n in doc["nodes"] if n.get("mesh") == doc["meshes"].index(mesh))
        assert "skin" in node
        material = doc["materials"][mesh["primitives"][0]["material"]]
        texture = doc["textures"][material["pbrMetallicRoughness"]["baseColorTexture"]["index"]]
        assert doc["samplers"][texture["sampler"]]["wrapS"] == 10497  # REPEAT
    assert with_hair >= 1  # the smart woman's styles (long, bob) all have geometry
    # a painted style: no hair mesh, the scalp of the skin texture in the hair colour
    record, head, body = bodies[NAMES[0]]
    face = Face.from_dict(record["face"])
    albedo = model.decode_texture(np.array(record["theta"]))
    seed = stage.GetPrimAtPath(f"/World/Characters/{NAMES[0]}").GetCustomDataByKey("crowdgen:body:seed")
    buzz = seeded_body(record["role"], seed, face.macro, head, albedo, face_model=model,
                       appearance=appearance_for(face).with_hair("buzz"))
    assert "hair" not in {p.name for p in buzz.parts} and buzz.metrics["hair"] == "buzz"
    skin = buzz.parts[buzz.part_index("skin")].texture.reshape(-1, 3)[flat].astype(float)
    height = texel_geometry(model).pos[:, 1]  # where each head texel lies on the head
    crown = height > np.percentile(height, 95)
    bare = model.texture_image(albedo).reshape(-1, 3)[flat].astype(float)
    assert np.abs(skin[crown] - bare[crown]).sum(axis=1).mean() > 30  # the crown painted with hair, not bare skin


_SOURCES: dict = {}


def _head_sources(part):
    """Head-model row of each vertex of the shared asset's head meshes."""
    if not _SOURCES:
        from crowdgen.export.usd_assets import HeadAsset
        from crowdgen.face import load_face_model

        _SOURCES.update(HeadAsset(load_face_model()).sources)
    return _SOURCES[part]


@pytest.mark.skipif(not validator_available(), reason="node or the Khronos glTF validator is not installed")
def test_gltf_skins_validate(builds):
    from crowdgen.export import validate_glb

    for path in (builds[0] / "scene.glb", builds[0] / "glb" / f"{NAMES[2]}.glb"):
        report = validate_glb(path)  # skinned parts nest under their character's node: the validator's one note
        assert report["numErrors"] == 0, report["messages"][:5]
        assert {m["code"] for m in report["messages"]} <= {"NODE_SKINNED_MESH_NON_ROOT"}, report["messages"][:5]


def test_bodies_follow_role_and_floor():
    from crowdgen.body.crowd import body_role, standing_point
    from crowdgen.recipe import load_scene

    assert body_role("man", 0.95) == "man" and body_role("woman", 0.05) == "woman"
    assert body_role("kid", 0.05) == "girl" and body_role("boss", 0.1) == "boss"
    assert body_role("passers-by", 0.5) == "passer-by" and body_role("colleague", 0.9) == "passer-by"
    street = load_scene("street")
    assert standing_point(street, (3.0, 0.0, -1.0)) == (3.0, 0.1, -1.0)  # region point: onto the pavement
    assert standing_point(street, (-3.5, 0.1, -3.0)) == (-3.5, 0.1, -3.0)  # spawn point: already on it
    office = load_scene("office")
    assert standing_point(office, (-3.0, 0.0, -2.4)) == (-3.0, 0.0, -2.4)  # floor top is y = 0


def test_scene_render_command(builds, tmp_path):
    from PIL import Image

    from crowdgen.cli.main import main

    out = tmp_path / "office.png"
    assert main(["scene", "render", str(builds[1]), "--out", str(out), "--size", "320x180"]) == 0
    image = np.asarray(Image.open(out))
    assert image.shape == (180 + 180, 320, 3)  # the view and the strip of close-ups
    strip = image[180:, :318].reshape(180, 3, 106, 3)  # one tile per character (320 // 3 wide)
    for k in range(3):
        tile = strip[:, k].reshape(-1, 3).astype(int)
        assert (np.abs(tile - tile[0]).sum(axis=1) > 60).mean() > 0.1, k  # someone is in it
    assert main(["scene", "render", str(tmp_path / "nothing"), "--out", str(out)]) == 2
