"""Animation clips reach glTF (animations) and USD (the bound SkelAnimation's loop, clip prims)."""
from __future__ import annotations

import numpy as np
import pytest
from gltf_reading import read_glb

from crowdgen.body import BodyParams, build_body, load_body_model
from crowdgen.body.animation import bvh_clip, idle_clip
from crowdgen.body.clothing import make_clothing
from crowdgen.body.crowd import with_face_rig
from crowdgen.export.gltf_skin import GltfBuilder, glb_bytes
from crowdgen.face import Face, Macro


@pytest.fixture(scope="module")
def rigged(model):
    face = Face(Macro(gender=1.0), 0.5, {})
    head = model.geometry(face)
    body = build_body(face.macro, BodyParams(clothing=make_clothing("male_worksuit01", np.random.default_rng(0)),
                                             pose="idle"), head, 0, face_model=model, model=load_body_model())
    body = with_face_rig(body, model, face.macro, head)
    return body, (idle_clip(body, 3), bvh_clip(body, "standing02"))


def test_gltf_animations(rigged):
    body, clips = rigged
    builder = GltfBuilder()
    builder.add_body(body, "a", clips=clips)
    builder.add_body(body, "b", clips=clips[:1])
    doc, accessor = read_glb(glb_bytes(*builder.document("s")))
    anims = {a["name"]: a for a in doc["animations"]}
    assert list(anims) == ["idle", "standing02"]  # one idle for the whole crowd
    idle = anims["idle"]
    names = [n["name"] for n in doc["nodes"]]
    rotated = [c["target"]["node"] for c in idle["channels"] if c["target"]["path"] == "rotation"]
    assert len(rotated) == 2 * len(body.joint_names) and {names[i] for i in rotated} == set(body.joint_names)
    weights = [c for c in idle["channels"] if c["target"]["path"] == "weights"]
    assert weights and all(doc["nodes"][c["target"]["node"]].get("mesh") is not None for c in weights)
    sampler = idle["samplers"][weights[0]["sampler"]]
    t = accessor(sampler["input"]).ravel()
    assert t[0] == 0 and t[-1] == pytest.approx(clips[0].duration) and doc["accessors"][sampler["input"]]["max"]
    mesh = doc["meshes"][doc["nodes"][weights[0]["target"]["node"]]["mesh"]]
    values = accessor(sampler["output"]).reshape(len(t), -1)
    assert values.shape[1] == len(mesh["extras"]["targetNames"])
    blink = values[:, mesh["extras"]["targetNames"].index("eyeBlinkLeft")]
    assert blink.max() == pytest.approx(1.0) and blink.min() == 0.0  # the eyes close and open
    q = accessor(idle["samplers"][idle["channels"][0]["sampler"]]["output"])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-5)


def test_usd_loop_after_the_pose(rigged):
    from pxr import Usd, UsdGeom, UsdSkel

    from crowdgen.export.usd_skel import LOOP_START, write_body_usd

    body, clips = rigged
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    write_body_usd(stage, "/C", body, name="c", time_samples=True, clips=clips)
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/C/c_pose"))
    rotations = anim.GetRotationsAttr()
    times = rotations.GetTimeSamples()
    assert times[0] == 0.0 and times[1] == LOOP_START and len(times) == 1 + clips[0].n_frames
    pose = np.array(body.gltf_skin()["rotations"], dtype=np.float32)
    got = np.array([[q.GetImaginary()[0], q.GetImaginary()[1], q.GetImaginary()[2], q.GetReal()]
                    for q in rotations.Get(0.0)])
    np.testing.assert_allclose(got, pose, atol=1e-6)  # time 0 is the built pose
    names = list(anim.GetBlendShapesAttr().Get())
    blink = [w[names.index("eyeBlinkLeft")] for w in (anim.GetBlendShapeWeightsAttr().Get(t) for t in times)]
    assert max(blink) == pytest.approx(1.0) and blink[0] == 0.0
    assert UsdSkel.Animation(stage.GetPrimAtPath("/C/c_pose_standing02"))  # the other clips, to bind
