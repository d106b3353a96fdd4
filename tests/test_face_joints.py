"""The jaw and eye joints (crowdgen.body.face_joints): placement, weights, the jaw opening the mouth,
the eyes turning rigidly, and the joints in glTF, UsdSkel, LODs and clips."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from gltf_reading import read_glb

from crowdgen.body import BodyParams, build_body, load_body_model
from crowdgen.body import face_joints
from crowdgen.body import skeleton as skel_mod
from crowdgen.body.animation import bvh_clip, idle_clip
from crowdgen.body.lod import lod_body
from crowdgen.export.gltf_skin import GltfBuilder, body_gltf, glb_bytes
from crowdgen.export.usd_check import validate_usd
from crowdgen.export.usd_skel import write_character_usd
from crowdgen.export.validate import validator_available
from crowdgen.face import Face, Macro

N_RIG = 53  # the game_engine rig's own joints, before jaw, eye_l, eye_r


@pytest.fixture(scope="module")
def body_model():
    return load_body_model()


@pytest.fixture(scope="module")
def body(model, body_model):
    """A man in the idle pose (arms down: the skeleton is posed, the head upright)."""
    face = Face(Macro(gender=0.8, african=0.3, caucasian=0.7), attributes={"chin-width-incr": 0.5})
    return build_body(face.macro, BodyParams(pose="idle"), model.geometry(face), 2, face_model=model,
                      model=body_model)


def _turned(body, name: str, axis: int, degrees: float):
    """The body's posed parts with joint ``name`` turned about its local ``axis`` (0 = X)."""
    sk = body.skeleton
    local = sk.local.copy()
    e = np.zeros(3)
    e[axis] = 1.0
    k = sk.index(name)
    local[k, :3, :3] = local[k, :3, :3] @ skel_mod.axis_angle(e, np.radians(degrees))
    return replace(body, skeleton=replace(sk, local=local)).posed_parts()


def _part(body, parts, name):
    return parts[body.part_index(name)]


def test_joints_appended_under_the_head(body):
    sk = body.skeleton
    assert sk.joints[N_RIG:] == face_joints.FACE_JOINTS == ("jaw", "eye_l", "eye_r")
    assert len(sk.joints) == N_RIG + 3 and (sk.parents[N_RIG:] == sk.index("head")).all()
    assert all(p < j for j, p in enumerate(sk.parents))
    assert sk.path_names()[sk.index("jaw")].endswith("/neck_01/head/jaw")
    np.testing.assert_allclose(sk.bind[N_RIG:, :3, :3], np.tile(np.eye(3), (3, 1, 1)), atol=1e-12)
    # at rest and in the pose they keep their offset from the head: skinning matrices are the head's
    mats = sk.skinning_matrices()
    np.testing.assert_allclose(mats[N_RIG:], np.tile(mats[sk.index("head")], (3, 1, 1)), atol=1e-12)


def test_placement_on_the_head(body, model):
    sk = body.skeleton
    jaw, eye_l, eye_r = (sk.bind[sk.index(n), :3, 3] for n in face_joints.FACE_JOINTS)
    eyes = body.parts[body.part_index("eyes")]
    rows = body.head_rows("eyes")
    for centre, side in ((eye_l, "left"), (eye_r, "right")):
        ball = eyes.positions[np.isin(rows, model.arrays[f"eye_{side}_vertices"])]
        head_rows = body.head_index[model.arrays[f"eye_{side}_vertices"]]
        mean = (body.vertices_dm[head_rows].mean(axis=0) + body.offset_dm) * 0.1
        np.testing.assert_allclose(centre, mean, atol=1e-12)  # the eyeball's centre (its vertices' mean)
        radius = np.linalg.norm(ball - centre, axis=1)
        assert radius.max() - radius.min() < 0.0015 and 0.012 < radius.mean() < 0.018
    assert eye_l[0] > 0.02 and eye_r[0] < -0.02  # left is the character's left, +x
    mouth = (body.vertices_dm[body.head_index[model.arrays["mouth_corner_vertices"]]] + body.offset_dm) * 0.1
    assert abs(jaw[0]) < 1e-9  # on the midline, between the ears
    assert 0.03 < eye_l[1] - jaw[1] < 0.06 and 0.045 < eye_l[2] - jaw[2] < 0.075  # below and behind the eyes
    assert 0.015 < jaw[1] - mouth[:, 1].mean() < 0.05  # above the mouth corners
    # inside the head: between the sides of the face at its height
    skin = body.parts[body.part_index("skin")]
    on_head = body.head_rows("skin") >= 0
    near = skin.positions[on_head & (np.abs(skin.positions[:, 1] - jaw[1]) < 0.01)
                          & (np.abs(skin.positions[:, 2] - jaw[2]) < 0.01)]
    assert near[:, 0].min() < -0.05 and near[:, 0].max() > 0.05


def test_weights(body):
    sk = body.skeleton
    jaw, eye_l, eye_r = (sk.index(n) for n in face_joints.FACE_JOINTS)
    for part, j, w in zip(body.parts, body.joints, body.weights):
        assert j.shape == w.shape == (part.n_vertices, 4)
        np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-6)
        assert (w >= 0).all() and j.max() < len(sk.joints)
        if part.name not in ("skin", "eyes", "teeth"):
            assert not np.isin(j[w > 0], [jaw, eye_l, eye_r]).any(), part.name  # garments, hair: untouched
    eyes = body.part_index("eyes")
    on = body.weights[eyes][:, 0] == 1.0
    assert on.all() and set(np.unique(body.joints[eyes][:, 0])) == {eye_l, eye_r}
    left = body.joints[eyes][:, 0] == eye_l
    assert (body.parts[eyes].positions[left, 0] > 0).all() and (body.parts[eyes].positions[~left, 0] < 0).all()
    skin = body.part_index("skin")
    on_jaw = np.where(body.joints[skin] == jaw, body.weights[skin], 0).sum(axis=1)
    assert on_jaw.max() == pytest.approx(1.0) and 200 < (on_jaw > 0.5).sum() and (on_jaw > 0).sum() < 2000
    assert not (body.joints[skin][body.weights[skin] > 0] >= N_RIG + 1).any()  # no eye weight on the skin


def test_pose_looks_as_without_face_joints(body, body_model):
    """The body's posed look is what the rig's own weights give (the new joints add nothing at rest)."""
    a = body_model.arrays
    mats = body.skeleton.skinning_matrices()
    for part, src, j, w in zip(body.parts, body.sources, body.joints, body.weights):
        if part.name not in ("skin", "eyes", "teeth"):
            continue
        old = skel_mod.skin_points(part.positions, a["joints"][src], a["weights"][src], mats)
        new = skel_mod.skin_points(part.positions, j, w.astype(np.float64), mats)
        assert np.abs(new - old).max() < 1e-6, part.name


def test_jaw_opens_the_mouth(body, model):
    rest = body.posed_parts()
    opened = _turned(body, "jaw", 0, 20.0)
    teeth_rows = body.head_rows("teeth")
    t0, t1 = _part(body, rest, "teeth").positions, _part(body, opened, "teeth").positions
    mouth_y = ((body.vertices_dm[body.head_index[model.arrays["mouth_corner_vertices"]]] + body.offset_dm)
               * 0.1)[:, 1].mean()
    jaw_w = body.weights[body.part_index("teeth")][:, 0] * (body.joints[body.part_index("teeth")][:, 0]
                                                           == body.skeleton.index("jaw"))
    lower = jaw_w == 1.0
    assert lower.sum() == (~lower).sum() == 68 and not (jaw_w[~lower] > 0).any()
    assert t0[lower, 1].mean() < mouth_y < t0[~lower, 1].mean()  # the lower row is the one that moves
    np.testing.assert_array_equal(t1[~lower], t0[~lower])  # upper teeth stay
    d = t1[lower] - t0[lower]
    assert d[:, 1].mean() < -0.005 and d[:, 2].mean() < 0  # lower teeth: down and back
    assert len(teeth_rows) == len(t0)
    s0, s1 = _part(body, rest, "skin").positions, _part(body, opened, "skin").positions
    moved = np.linalg.norm(s1 - s0, axis=1)
    on_head = body.head_rows("skin") >= 0
    above = on_head & (s0[:, 1] > mouth_y + face_joints.ABOVE_MOUTH_DM * 0.1)
    assert moved[above].max() == 0.0  # upper lip, nose, cheeks, the rest of the head stay
    assert moved[~on_head].max() == 0.0  # the body below the neck seam too
    chin = on_head & (s0[:, 1] < mouth_y - 0.015) & (np.abs(s0[:, 0]) < 0.01) & (s0[:, 2] > s0[on_head, 2].max() - 0.03)
    assert chin.any() and (s1[chin, 1] - s0[chin, 1]).mean() < -0.01  # the chin drops (a centimetre or more)
    # the other parts do not move at all
    for p0, p1 in zip(rest, opened):
        if p0.name not in ("skin", "teeth"):
            np.testing.assert_array_equal(p0.positions, p1.positions)


def test_eye_turns_only_its_eyeball_rigidly(body):
    rest = body.posed_parts()
    turned = _turned(body, "eye_l", 0, 15.0)
    i = body.part_index("eyes")
    left = body.joints[i][:, 0] == body.skeleton.index("eye_l")
    e0, e1 = rest[i].positions, turned[i].positions
    np.testing.assert_array_equal(e1[~left], e0[~left])
    centre = body.skeleton.world()[body.skeleton.index("eye_l"), :3, 3]
    a, b = e0[left] - centre, e1[left] - centre
    np.testing.assert_allclose(np.linalg.norm(b, axis=1), np.linalg.norm(a, axis=1), atol=1e-9)
    u, _, vt = np.linalg.svd(b.T @ a)  # the rotation taking a to b (Kabsch)
    rot = u @ vt
    np.testing.assert_allclose(a @ rot.T, b, atol=1e-9)  # rigid
    expect = body.skeleton.world()[body.skeleton.index("eye_l"), :3, :3] @ skel_mod.axis_angle(
        np.array([1.0, 0, 0]), np.radians(15.0)) @ body.skeleton.world()[body.skeleton.index("eye_l"), :3, :3].T
    np.testing.assert_allclose(rot, expect, atol=1e-9)
    gaze = rot @ np.array([0.0, 0.0, 1.0])
    assert gaze[1] < -0.2  # +X looks down
    side = _turned(body, "eye_l", 1, 15.0)[i].positions
    assert (side[left] - e0[left])[:, 0].mean() > 0  # +Y looks toward the character's left
    for k, (p0, p1) in enumerate(zip(rest, turned)):
        if k != i:
            np.testing.assert_array_equal(p0.positions, p1.positions)


def test_gltf_carries_the_face_joints(body, tmp_path):
    doc, accessor = read_glb(glb_bytes(*body_gltf(body, "char_003")))
    skin = doc["skins"][0]
    names = [doc["nodes"][j]["name"] for j in skin["joints"]]
    assert names == list(body.joint_names) and names[N_RIG:] == ["jaw", "eye_l", "eye_r"]
    head = skin["joints"][body.skeleton.index("head")]
    assert set(skin["joints"][N_RIG:]) <= set(doc["nodes"][head]["children"])
    ibm = np.swapaxes(accessor(skin["inverseBindMatrices"]).reshape(-1, 4, 4), 1, 2)
    assert len(ibm) == len(names)
    np.testing.assert_allclose(ibm[N_RIG:], skel_mod.rigid_inverse(body.skeleton.bind[N_RIG:]), atol=1e-6)
    nodes = {n["name"]: n for n in doc["nodes"] if "mesh" in n}
    attrs = doc["meshes"][nodes["char_003_eyes"]["mesh"]]["primitives"][0]["attributes"]
    assert doc["accessors"][attrs["JOINTS_0"]]["componentType"] == 5121  # 56 joints: unsigned bytes
    assert set(np.unique(accessor(attrs["JOINTS_0"])[:, 0])) == {N_RIG + 1, N_RIG + 2}
    if validator_available():
        from crowdgen.export import validate_glb

        builder = GltfBuilder()
        builder.add_body(body, "char_003", clips=[idle_clip(body, 3, seconds=2.0)])
        path = tmp_path / "body.glb"
        path.write_bytes(glb_bytes(*builder.document("char_003")))
        report = validate_glb(path)
        assert report["numErrors"] == 0, report["messages"][:5]


def test_usd_carries_the_face_joints(body, tmp_path):
    from pxr import Usd, UsdSkel

    path = write_character_usd(tmp_path / "body.usda", body)
    assert validate_usd(path) == []
    stage = Usd.Stage.Open(str(path))
    skel = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    joints = list(skel.GetJointsAttr().Get())
    assert len(joints) == N_RIG + 3
    assert joints[N_RIG].endswith("/head/jaw") and joints[N_RIG + 1].endswith("/head/eye_l")
    assert joints[N_RIG + 2].endswith("/head/eye_r")


def test_lods_and_clips_carry_the_face_joints(body):
    sk = body.skeleton
    for level in (1, 2):
        lod = lod_body(body, level)
        eyes = lod.part_index("eyes")
        assert set(np.unique(lod.joints[eyes][:, 0])) == {sk.index("eye_l"), sk.index("eye_r")}
        skin = lod.part_index("skin")
        assert (lod.joints[skin][lod.weights[skin] > 0] == sk.index("jaw")).any()
    idle = idle_clip(body, 7, seconds=2.0)
    pose = bvh_clip(body, "standing02")
    for clip in (idle, pose):
        assert clip.joints == sk.joints
        local = clip.local_matrices()[:, N_RIG:]
        np.testing.assert_allclose(local, np.broadcast_to(sk.rest_local[N_RIG:], local.shape), atol=1e-6)


def test_blend_shape_head_asset_carries_the_face_weights(model, body_model):
    """``--usd-mode blendshapes``: the shared head meshes are weighted to the jaw and eyes too."""
    from crowdgen.export.usd_assets import BodyAsset

    asset = BodyAsset(model, body_model)
    names = asset.reference.joint_names
    used = {p: {names[k] for k in np.unique(j[w > 0])} for p, (j, w) in asset.influences.items()}
    assert used["eyes"] == {"eye_l", "eye_r"} and "jaw" in used["teeth"] and "jaw" in used["skin"]
    for j, w in asset.influences.values():
        np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-6)
