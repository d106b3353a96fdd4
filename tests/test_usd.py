"""USD export: single face, crowd stage (mesh and blend-shape modes), validation, determinism."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest

from crowdgen.export.usd import (CUSTOM_DATA_KEYS, StageCharacter, baked_points, validate_usd, write_face_usd,
                                 write_scene_usd)

FORMATS = ("usda", "usdc", "usdz")


@pytest.fixture(scope="module")
def crowd(model):
    """Three characters from θ (as synthesis gives them), placed in the office template."""
    from crowdgen.export import face_parts
    from crowdgen.face.sampling import random_face
    from crowdgen.recipe import load_scene

    template = load_scene("office")
    chars = []
    for i, spawn in enumerate(template.spawns[:3]):
        theta = model.encode_face(random_face(model, 100 + i))
        v, t = model.decode(theta)
        custom = {"impressions": {"hostile": 1.0}, "seed": 2**62 + i, "scores": {"hostile": 0.7},
                  "identityDistance": 0.2, "lambda": 0.5, "theta": f"characters/c{i}.json"}
        chars.append(StageCharacter(f"c{i}", face_parts(model, v, t), spawn.position, spawn.facing, custom, theta))
    return template, chars


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("fmt", FORMATS)
def test_single_face_stage_is_valid(model, tmp_path, fmt):
    from pxr import Usd

    from crowdgen.export import face_parts
    from crowdgen.face import Face

    parts = face_parts(model, model.geometry(Face()), model.texture(Face()))
    written = write_face_usd(parts, tmp_path / f"face.{fmt}", "face",
                             {"crowdgen:seed": 3, "impressions": {"smart": 1.0}})
    stage_path = tmp_path / f"face.{fmt}"
    assert stage_path in written and validate_usd(stage_path) == []
    stage = Usd.Stage.Open(str(stage_path))
    prim = stage.GetPrimAtPath("/World/face")
    assert prim.GetCustomDataByKey("crowdgen:seed") == 3
    assert prim.GetCustomDataByKey("crowdgen:impressions") == {"smart": 1.0}
    assert {c.GetName() for c in prim.GetChildren()} >= {"face_skin", "face_eyes", "face_teeth"}
    if fmt != "usdz":
        assert (tmp_path / "face_skin.png").is_file() and not (tmp_path / "textures").exists()


def test_validator_reports_real_problems(tmp_path):
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(tmp_path / "bad.usda"))
    UsdGeom.Mesh.Define(stage, "/Mesh")
    stage.Save()
    errors = validate_usd(tmp_path / "bad.usda")
    assert any("StageMetadataChecker" in e for e in errors)


@pytest.mark.parametrize("fmt", FORMATS)
def test_scene_stage_layout_and_validation(crowd, tmp_path, fmt):
    from pxr import Kind, Usd, UsdGeom, UsdShade

    template, chars = crowd
    write_scene_usd(chars, tmp_path, template=template, fmt=fmt)
    path = tmp_path / f"scene.{fmt}"
    assert validate_usd(path) == []
    stage = Usd.Stage.Open(str(path))
    assert stage.GetDefaultPrim().GetPath() == "/World"
    assert UsdGeom.GetStageUpAxis(stage) == "Y" and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert len(stage.GetPrimAtPath("/World/Environment").GetChildren()) == len(template.boxes) + 1  # + Looks
    assert stage.GetPrimAtPath("/World/Camera").IsA(UsdGeom.Camera)
    for ch in chars:
        prim = stage.GetPrimAtPath(f"/World/Characters/{ch.name}")
        assert Usd.ModelAPI(prim).GetKind() == Kind.Tokens.component
        data = prim.GetCustomDataByKey("crowdgen")
        assert set(data) <= set(CUSTOM_DATA_KEYS) and data["seed"] == ch.custom_data["seed"]
        assert prim.GetCustomDataByKey("crowdgen:impressions") == {"hostile": 1.0}
        skin = UsdGeom.Mesh(stage.GetPrimAtPath(f"/World/Characters/{ch.name}/{ch.name}_skin"))
        assert len(skin.GetPointsAttr().Get()) == chars[0].parts[0].n_vertices
        assert UsdGeom.PrimvarsAPI(skin).GetPrimvar("st").HasValue()
        material, _ = UsdShade.MaterialBindingAPI(skin.GetPrim()).ComputeBoundMaterial()
        texture = stage.GetPrimAtPath(f"{material.GetPath()}/Texture").GetAttribute("inputs:file").Get()
        assert texture.path == f"./textures/{ch.name}_skin.png"
        if fmt != "usdz":
            assert (tmp_path / "textures" / f"{ch.name}_skin.png").is_file()


def test_blendshape_mode_bakes_to_the_mesh_points(crowd, model, tmp_path):
    from pxr import Usd

    template, chars = crowd
    write_scene_usd(chars, tmp_path / "mesh", template=template, fmt="usda")
    write_scene_usd(chars, tmp_path / "bs", template=template, fmt="usda", mode="blendshapes", model=model)
    assert validate_usd(tmp_path / "bs" / "scene.usda") == []
    assert (tmp_path / "bs" / "head.usdc").is_file()
    mesh = Usd.Stage.Open(str(tmp_path / "mesh" / "scene.usda"))
    baked = baked_points(tmp_path / "bs" / "scene.usda")
    assert len(baked) == 3 * len(chars)
    head = Usd.Stage.Open(str(tmp_path / "bs" / "head.usdc"))
    for path, points in baked.items():
        ch, part = path.split("/")[3], path.split("/")[-1]
        ref = np.array(mesh.GetPrimAtPath(f"/World/Characters/{ch}/{ch}_{part}").GetAttribute("points").Get())
        rest = np.array(head.GetPrimAtPath(f"/Head/{part}").GetAttribute("points").Get())
        assert np.abs(points - ref).max() < 1e-5  # float32 rounding only
        if part == "skin":
            assert np.abs(rest - ref).max() > 1e-3  # the weights did move the mean head
    write_scene_usd(chars, tmp_path / "bsz", template=template, fmt="usdz", mode="blendshapes", model=model)
    assert validate_usd(tmp_path / "bsz" / "scene.usdz") == []


@pytest.mark.parametrize("fmt", FORMATS)
def test_stage_is_byte_identical_for_equal_input(crowd, tmp_path, fmt):
    template, chars = crowd
    a = write_scene_usd(chars, tmp_path / "a", template=template, fmt=fmt)
    b = write_scene_usd(chars, tmp_path / "b", template=template, fmt=fmt)
    assert [digest(p) for p in a] == [digest(p) for p in b]
