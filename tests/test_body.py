"""Fast tests of crowdgen.body: the head carried exactly, the seam, weights, glTF skin, UsdSkel, presets."""
from __future__ import annotations

import numpy as np
import pytest
from gltf_reading import read_glb

from crowdgen.body import ROLES, BodyParams, body_preset, build_body, load_body_model, role_from_text
from crowdgen.export.gltf_skin import body_gltf, write_body_glb
from crowdgen.export.usd_check import validate_usd
from crowdgen.export.usd_skel import write_character_usd
from crowdgen.export.validate import validator_available
from crowdgen.face import Face, Macro


@pytest.fixture(scope="module")
def body_model():
    return load_body_model()


@pytest.fixture(scope="module")
def character(model, body_model):
    """A tall woman with face attributes, seated (exercises the head fit and a pose)."""
    preset = body_preset("woman", 4, pose="sit")
    face = Face(preset.macro(Macro(african=0.2, asian=0.3, caucasian=0.5)), skin_tone=0.4,
                attributes={"mouth-angles-up": 0.6, "chin-width-incr": 0.5, "nose-scale-horiz-incr": 0.4})
    params = BodyParams(height=0.65, proportions=preset.body_params.proportions, clothing=preset.body_params.clothing,
                        pose="sit")
    head = model.geometry(face)
    body = build_body(face.macro, params, head, 4, albedo=model.texture(face), face_model=model, model=body_model)
    return {"face": face, "head": head, "body": body}


def test_head_is_the_synthesized_head(character, body_model):
    body, head = character["body"], character["head"]
    assert np.array_equal(body.vertices_dm[body.head_index], head)  # bit for bit, eyes and teeth included
    skin = body.parts[body.part_index("skin")]
    rows = body.head_rows("skin")
    on_head = rows >= 0
    assert on_head.sum() > 4000
    expected = (head[rows[on_head]] + body.offset_dm) * 0.1
    assert np.array_equal(skin.positions[on_head], expected)
    for name in ("eyes", "teeth"):
        part = body.parts[body.part_index(name)]
        assert np.array_equal(part.positions, (head[body.head_rows(name)] + body.offset_dm) * 0.1)


def test_neck_seam_has_no_gap(character, body_model):
    body, head = character["body"], character["head"]
    a = body_model.arrays
    skin = body.parts[body.part_index("skin")]
    src = body.sources[body.part_index("skin")]
    seam_render = np.isin(src, a["seam"])
    assert seam_render.sum() >= len(a["seam"])  # every seam vertex is in the body skin
    head_seam = (head[a["seam_rows"]] + body.offset_dm) * 0.1
    lookup = dict(zip(a["seam"].tolist(), head_seam))
    gap = np.linalg.norm(skin.positions[seam_render] - np.array([lookup[s] for s in src[seam_render]]), axis=1)
    assert gap.max() == 0.0
    # the body side of the seam is not torn: edges crossing it keep a plausible length
    head_mask = np.zeros(body_model.n_vertices, dtype=bool)
    head_mask[body.head_index] = True
    t = a["body_tri"]
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    e = e[head_mask[e[:, 0]] != head_mask[e[:, 1]]]
    v, v0 = body.vertices_dm, body_model.v0
    ratio = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1) / np.linalg.norm(v0[e[:, 0]] - v0[e[:, 1]], axis=1)
    assert 0.5 < ratio.min() and ratio.max() < 2.0


def test_parts_weights_and_skeleton(character):
    body = character["body"]
    names = [p.name for p in body.parts]
    assert names[:3] == ["skin", "eyes", "teeth"] and len(names) >= 5  # clothed
    for part, j, w in zip(body.parts, body.joints, body.weights):
        assert j.shape == w.shape == (part.n_vertices, 4)
        np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-6)
        assert (w >= 0).all() and j.max() < len(body.joint_names)
        np.testing.assert_allclose(np.linalg.norm(part.normals, axis=1), 1.0, atol=1e-6)
    assert len(body.joint_names) == 56 and body.parents[0] == -1  # the rig's 53 + jaw, eye_l, eye_r
    assert all(p < j for j, p in enumerate(body.parents))
    posed = body.posed_parts()
    low = min(p.positions[:, 1].min() for p in posed)
    assert abs(low) < 1e-6  # seated, soles still on the floor (to a micrometre)
    assert 1.5 < body.metrics["height_m"] < 1.9




def test_gltf_skin_round_trip(character):
    """The .glb's nodes and inverse bind matrices skin the rest mesh into the body's pose."""
    from crowdgen.body.skeleton import axis_angle, rigid, skin_points
    from crowdgen.export.gltf_skin import glb_bytes

    body = character["body"]
    doc, accessor = read_glb(glb_bytes(*body_gltf(body, "char_007")))
    skin = doc["skins"][0]
    ibm = np.swapaxes(accessor(skin["inverseBindMatrices"]).reshape(-1, 4, 4), 1, 2).astype(np.float64)
    world = {}
    parent = {c: i for i, n in enumerate(doc["nodes"]) for c in n.get("children", [])}
    for j in skin["joints"]:
        n = doc["nodes"][j]
        x, y, z, w = n["rotation"]
        angle = 2 * np.arccos(np.clip(w, -1, 1))
        axis = np.array([x, y, z]) / max(np.sin(angle / 2), 1e-12)
        local = rigid(axis_angle(axis, angle), np.array(n["translation"]))
        world[j] = world[parent[j]] @ local if j in parent else local
    mats = np.stack([world[j] for j in skin["joints"]]) @ ibm
    mesh_nodes = [n for n in doc["nodes"] if "mesh" in n]
    assert [n["name"] for n in mesh_nodes] == [f"char_007_{p.name}" for p in body.parts]
    posed = body.posed_parts()
    for node, expect in zip(mesh_nodes, posed):
        attrs = doc["meshes"][node["mesh"]]["primitives"][0]["attributes"]
        w = accessor(attrs["WEIGHTS_0"]).astype(np.float64)
        assert np.abs(w.sum(axis=1) - 1).max() < 1e-6
        p = skin_points(accessor(attrs["POSITION"]).astype(np.float64), accessor(attrs["JOINTS_0"]), w, mats)
        assert np.abs(p - expect.positions).max() < 1e-4


@pytest.mark.skipif(not validator_available(), reason="node or the Khronos glTF validator is not installed")
def test_gltf_validates(character, tmp_path):
    from crowdgen.export import validate_glb

    report = validate_glb(write_body_glb(character["body"], tmp_path / "body.glb", name_prefix="char_001"))
    assert report["numErrors"] == 0, report["messages"][:5]
    assert report["numWarnings"] == 0, report["messages"][:5]


def test_usd_skeleton_binds_and_validates(character, tmp_path):
    from pxr import Usd, UsdGeom, UsdSkel

    body = character["body"]
    path = write_character_usd(tmp_path / "body.usda", body)
    assert validate_usd(path) == []
    stage = Usd.Stage.Open(str(path))
    root = UsdSkel.Root(stage.GetDefaultPrim())
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.PrimDefaultPredicate)
    bindings = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
    assert len(bindings) == 1 and len(bindings[0].GetSkinningTargets()) == len(body.parts)
    skel_query = cache.GetSkelQuery(bindings[0].GetSkeleton())
    assert list(skel_query.GetJointOrder()) == body.skeleton.path_names()
    xf = skel_query.ComputeSkinningTransforms(Usd.TimeCode.Default())  # through the SkelAnimation
    for part, expect in zip(body.parts, body.posed_parts()):
        prim = stage.GetPrimAtPath(f"/Character/{part.name}")
        assert prim.HasAPI(UsdSkel.BindingAPI)
        query = cache.GetSkinningQuery(prim)
        assert query.HasJointInfluences() and query.GetNumInfluencesPerComponent() == 4
        points = UsdGeom.Mesh(prim).GetPointsAttr().Get()
        assert query.ComputeSkinnedPoints(xf, points, Usd.TimeCode.Default())
        assert np.abs(np.array(points) - expect.positions).max() < 1e-5


def test_presets_are_deterministic_and_in_range():
    for role, spec in ROLES.items():
        a, b, c = body_preset(role, 11), body_preset(role, 11), body_preset(role, 12)
        assert a == b and a != c
        assert spec.height[0] <= a.body_params.height <= spec.height[1]
        assert spec.muscle[0] <= a.muscle <= spec.muscle[1]
        if spec.gender:
            assert spec.gender[0] <= a.gender <= spec.gender[1]
        years = a.macro().age_years
        assert spec.age_years[0] - 0.5 <= years <= spec.age_years[1] + 0.5
    assert body_preset("boss", 3, gender=0.1).gender == 0.1
    assert role_from_text("a confident-looking boss") == "boss"
    assert role_from_text("an unconfident-looking lady") == "woman"
    assert role_from_text("a hostile-looking old man") == "old man"
    assert role_from_text("a boring-looking man") == "man"
    assert role_from_text("someone", default=None) is None


def test_build_is_deterministic(model, body_model):
    preset = body_preset("guard", 5)
    macro = preset.macro(Macro())
    head = model.geometry(Face(macro))
    one = build_body(macro, preset.body_params, head, 5, face_model=model, model=body_model)
    two = build_body(macro, preset.body_params, head, 5, face_model=model, model=body_model)
    assert all(np.array_equal(p.positions, q.positions) for p, q in zip(one.parts, two.parts))
    assert np.array_equal(one.skeleton.bind, two.skeleton.bind)
    # a different role draws a different body around the same head
    other = body_preset("boy", 5)
    three = build_body(macro, other.body_params, head, 5, face_model=model, model=body_model)
    assert np.array_equal(three.vertices_dm[three.head_index], head)
    assert three.metrics["height_m"] != one.metrics["height_m"]


def test_face_blend_shapes_on_the_body(model, character, tmp_path):
    """A blend shape on the shared body's head bakes to the head model's offsets."""
    from pxr import Usd, UsdGeom, UsdSkel, Vt

    from crowdgen.export.usd_skel import write_blend_shapes, write_body_usd

    body = character["body"]
    delta, _ = model.attribute_delta("mouth-angles-up")
    rows = np.flatnonzero(np.abs(delta).sum(axis=1) > 0)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetDefaultPrim(write_body_usd(stage, "/Body", body).GetPrim())
    names = write_blend_shapes(stage, "/Body", body, [("smile", rows, delta[rows] * 0.1)])
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/Body/Pose"))
    anim.CreateBlendShapesAttr(names)
    anim.CreateBlendShapeWeightsAttr(Vt.FloatArray([0.5]))
    path = tmp_path / "shapes.usda"
    stage.GetRootLayer().Export(str(path))
    assert validate_usd(path) == []
    baked = Usd.Stage.Open(str(path))
    assert UsdSkel.BakeSkinning(baked.Traverse())
    skin = body.part_index("skin")
    got = np.array(UsdGeom.Mesh(baked.GetPrimAtPath("/Body/skin")).GetPointsAttr().Get(Usd.TimeCode.Default()))
    shifted = replace_positions(body, skin, 0.5 * delta * 0.1)
    assert np.abs(got - shifted).max() < 1e-5


def replace_positions(body, index, head_offsets):
    """Posed positions of part ``index`` after adding head-row offsets (metres) at rest."""
    from crowdgen.body.skeleton import skin_points

    rows = body.head_rows(body.parts[index].name)
    points = body.parts[index].positions.copy()
    points[rows >= 0] += head_offsets[rows[rows >= 0]]
    return skin_points(points, body.joints[index], body.weights[index].astype(np.float64),
                       body.skeleton.skinning_matrices())


def test_poses_from_the_rig_frames(model, body_model):
    """MakeHuman's t-pose file, applied in the fitted bone frames, levels the arms."""
    preset = body_preset("man", 2)
    macro = preset.macro(Macro())
    head = model.geometry(Face(macro))
    world = {}
    for pose in ("rest", "t-pose", "idle"):
        params = BodyParams(height=preset.body_params.height, clothing=preset.body_params.clothing, pose=pose)
        body = build_body(macro, params, head, 2, face_model=model, model=body_model)
        sk = body.skeleton
        world[pose] = {n: sk.world()[sk.index(n), :3, 3] for n in ("upperarm_l", "hand_l", "hand_r")}
    arm = world["t-pose"]["hand_l"] - world["t-pose"]["upperarm_l"]
    assert abs(arm[1]) < 0.1 * np.linalg.norm(arm)  # horizontal within ~6°
    assert world["t-pose"]["hand_l"][0] > 0.6 and world["t-pose"]["hand_r"][0] < -0.6
    assert world["idle"]["hand_l"][1] < world["rest"]["hand_l"][1]  # relaxed arms hang lower


def test_resting_expression_travels_as_blend_shapes_and_morph_targets(model, character, tmp_path):
    # the expression stays apart from the identity: UsdSkel BlendShapes weighted on the animation,
    # glTF morph targets weighted on the mesh; both validators accept the files
    from pxr import Usd, UsdSkel

    from crowdgen.export import validate_glb
    from crowdgen.face.expressions import channel_deltas

    weights = {"smile": 0.7, "brows-down": 0.4}
    body = character["body"].with_expression(weights, channel_deltas(model, weights, character["face"].macro))
    assert character["body"].without_head().expression == () and body.without_head().expression == ()
    skin = body.expression_targets("skin")
    assert skin.shape == (2, len(body.parts[0].positions), 3) and np.abs(skin).max() > 1e-4
    garment = next(p.name for p in body.parts if p.name not in ("skin", "eyes", "teeth", "hair"))
    assert np.abs(body.expression_targets(garment)).max() == 0.0  # clothes stay where they are

    path = write_character_usd(tmp_path / "body.usda", body)
    assert validate_usd(path) == []
    stage = Usd.Stage.Open(str(path))
    binding = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Character/skin"))
    assert list(binding.GetBlendShapesAttr().Get()) == ["expr_smile", "expr_brows_down"]
    anim = next(UsdSkel.Animation(p) for p in stage.Traverse() if p.IsA(UsdSkel.Animation))
    assert dict(zip(anim.GetBlendShapesAttr().Get(), anim.GetBlendShapeWeightsAttr().Get())) == pytest.approx(
        {"expr_smile": 0.7, "expr_brows_down": 0.4})

    glb = write_body_glb(body, tmp_path / "body.glb", name_prefix="char")
    doc, accessor = read_glb(glb.read_bytes())
    mesh = next(m for m in doc["meshes"] if m["name"] == "char_skin")
    assert mesh["extras"]["targetNames"] == ["smile", "brows-down"] and mesh["weights"] == [0.7, 0.4]
    np.testing.assert_allclose(accessor(mesh["primitives"][0]["targets"][0]["POSITION"]), skin[0], atol=1e-6)
    if validator_available():
        report = validate_glb(glb)
        assert report["numErrors"] == 0, report["messages"][:5]
