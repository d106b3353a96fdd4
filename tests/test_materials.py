"""Exported materials: hair strand cards under an alpha mask, a skin normal map with tangents, roughness."""
from __future__ import annotations

import numpy as np
import pytest
from gltf_reading import read_glb

from crowdgen.body import BodyParams, build_body, load_body_model
from crowdgen.body.clothing import make_clothing
from crowdgen.export.gltf_skin import body_gltf, glb_bytes
from crowdgen.face import Face, Macro
from crowdgen.face.model import appearance_for
from crowdgen.mesh.maps import detail_normal_map, vertex_tangents


@pytest.fixture(scope="module")
def body(model):
    face = Face(Macro(gender=0.0), 0.5, {}, hair="long")
    return build_body(face.macro, BodyParams(clothing=make_clothing("female_casualsuit01", np.random.default_rng(0)),
                                             pose="idle"), model.geometry(face), 0, albedo=model.texture(face),
                      face_model=model, model=load_body_model(), appearance=appearance_for(face))


def test_glb_materials(body):
    doc, accessor = read_glb(glb_bytes(*body_gltf(body, "c")))
    materials = {m["name"]: m for m in doc["materials"]}
    hair, skin = materials["c_hair"], materials["c_skin"]
    assert hair["alphaMode"] == "MASK" and hair["alphaCutoff"] == 0.5
    assert "alphaMode" not in skin and "normalTexture" in skin
    roughness = {n: m["pbrMetallicRoughness"]["roughnessFactor"] for n, m in materials.items()}
    assert roughness["c_eyes"] < roughness["c_skin"] < roughness["c_outfit"]
    mesh = next(m for m in doc["meshes"] if m["name"] == "c_skin")
    tangents = accessor(mesh["primitives"][0]["attributes"]["TANGENT"]).astype(np.float64)
    normals = accessor(mesh["primitives"][0]["attributes"]["NORMAL"]).astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(tangents[:, :3], axis=1), 1.0, atol=1e-5)
    assert np.abs(np.einsum("ij,ij->i", tangents[:, :3], normals)).max() < 1e-4 and set(np.unique(tangents[:, 3])) <= {
        -1.0, 1.0}
    hair_part = body.parts[body.part_index("hair")]
    coverage = hair_part.alpha / 255.0
    assert 0.05 < (coverage < 0.5).mean() < 0.25  # strand cards: the sheet is mostly hair, with gaps


def test_tangents_follow_u_and_normal_maps_tilt_with_detail():
    grid = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64)
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    normals = np.tile([0.0, 0.0, 1.0], (4, 1))
    t = vertex_tangents(grid, normals, grid[:, :2], tris)
    np.testing.assert_allclose(t[:, :3], np.tile([1.0, 0.0, 0.0], (4, 1)), atol=1e-9)  # along +u
    assert (t[:, 3] == 1.0).all()  # cross(N, T) = +y = +v
    flipped = vertex_tangents(grid, normals, grid[:, :2] * [1.0, -1.0], tris)
    assert (flipped[:, 3] == -1.0).all()  # v running down the surface: the other hand
    flat = np.full((32, 32, 3), 140, np.uint8)
    assert (detail_normal_map(flat) == [128, 128, 255]).all()  # no detail: the unperturbed normal
    dot = flat.copy()
    dot[14:18, 14:18] = 60  # a dark pore: a dent, whose walls face its centre
    n = detail_normal_map(dot).astype(np.float64) / 255 * 2 - 1
    assert n[16, 13, 0] > 0.02 and n[16, 18, 0] < -0.02  # its left wall faces +x, its right wall −x
    assert n[13, 16, 1] < -0.02 and n[18, 16, 1] > 0.02  # its top wall (image up = +v, +Y) faces −Y


def test_usd_materials(body, tmp_path):
    from pxr import Usd, UsdShade

    from crowdgen.export.usd_check import validate_usd
    from crowdgen.export.usd_skel import write_character_usd

    path = write_character_usd(tmp_path / "c.usda", body)
    assert validate_usd(path) == []
    stage = Usd.Stage.Open(str(path))
    hair = UsdShade.Shader(stage.GetPrimAtPath("/Character/Looks/hair/Surface"))
    skin = UsdShade.Shader(stage.GetPrimAtPath("/Character/Looks/skin/Surface"))
    assert hair.GetInput("opacity").HasConnectedSource() and hair.GetInput("opacityThreshold").Get() == 0.5
    assert skin.GetInput("normal").HasConnectedSource() and not skin.GetInput("opacity")
    normal_file = UsdShade.Shader(stage.GetPrimAtPath("/Character/Looks/skin/NormalTexture")).GetInput("file").Get()
    assert normal_file.path == "./c_skin_normal.png" and (tmp_path / "c_skin_normal.png").is_file()
    assert skin.GetInput("roughness").Get() == pytest.approx(0.55)
