"""USD export: single face, crowd stage (mesh and blend-shape modes), validation, determinism."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest

from crowdgen.export.character import StageCharacter
from crowdgen.export.usd import CUSTOM_DATA_KEYS, write_face_usd, write_scene_usd
from crowdgen.export.usd_check import baked_points, validate_usd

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
    """Baked blend-shape heads equal mesh mode's, also for a character whose coefficients go past
    the default 6 SD scale (its shapes' scale is raised, nothing is clamped)."""
    from dataclasses import replace

    from pxr import Usd

    from crowdgen.export.usd_assets import BLEND_SHAPE_SCALE

    template, chars = crowd
    theta = chars[0].theta.copy()
    theta[[5, 47]] = 7.3, -9.6  # r0_c05, r1_c07: beyond 6 SD
    chars = [replace(chars[0], theta=theta, parts=_parts(model, theta))] + chars[1:]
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
    shapes = head.GetPrimAtPath("/Head/skin").GetChildren()
    scales = {s.GetName(): s.GetCustomDataByKey("crowdgen:scale") for s in shapes}
    assert scales["r0_c05_pos"] == 8.0 and scales["r0_c05_neg"] == -8.0 and scales["r1_c07_pos"] == 10.0
    assert scales["r0_c04_pos"] == BLEND_SHAPE_SCALE
    write_scene_usd(chars, tmp_path / "bsz", template=template, fmt="usdz", mode="blendshapes", model=model)
    assert validate_usd(tmp_path / "bsz" / "scene.usdz") == []
    assert_weights_in_unit_range(tmp_path / "bsz" / "scene.usdz", chars, model)


def _parts(model, theta):
    from crowdgen.export import face_parts

    v, t = model.decode(theta)
    return face_parts(model, v, t)


def assert_weights_in_unit_range(path, chars, model):
    """Every blend-shape weight of the stage (default and time 0) is in [0, 1], each coefficient
    is a ``_pos``/``_neg`` pair of which one weight is 0, and the weights give θ back."""
    from pxr import Usd, UsdSkel

    from crowdgen.export.usd_check import geometry_coefficients

    stage = Usd.Stage.Open(str(path))
    anims = [UsdSkel.Animation(p) for p in stage.Traverse()
             if p.IsA(UsdSkel.Animation) and UsdSkel.Animation(p).GetBlendShapesAttr().HasValue()]
    assert len(anims) == len(chars)
    n_regions = model.theta_size // (2 * model.n_components)
    for anim in anims:
        names = list(anim.GetBlendShapesAttr().Get())
        assert len(names) == 2 * n_regions * model.n_components
        assert names[0::2] == [n[:-4] + "_pos" for n in names[1::2]] and names[1].endswith("_neg")
        for time in (Usd.TimeCode.Default(), Usd.TimeCode(0.0)):
            w = np.array(anim.GetBlendShapeWeightsAttr().Get(time))
            assert len(w) == len(names) and ((w >= 0) & (w <= 1)).all()
            assert (np.minimum(w[0::2], w[1::2]) == 0).all()
    for ch in chars:
        assert np.abs(geometry_coefficients(path, ch.name) - ch.theta[:len(ch.theta) // 2]).max() < 1e-5


def test_blend_shape_weights_are_in_unit_range_and_refused_outside(model):
    from crowdgen.errors import CrowdgenError
    from crowdgen.export.usd_assets import blend_shape_scales, decode_blend_shape_weights, encode_blend_shape_weights
    from crowdgen.export.usd_skel import check_blend_shape_weights

    rng = np.random.default_rng(0)
    thetas = [rng.normal(0, 2, model.theta_size) for _ in range(20)]
    scales = blend_shape_scales(model, thetas)
    assert scales.min() == 6.0 and scales.max() == np.ceil(max(np.abs(t[:320]).max() for t in thetas))
    for theta in thetas:
        v, _ = model.split_theta(theta)
        w = encode_blend_shape_weights(v, scales)
        assert w.dtype == np.float32 and w.min() >= 0 and w.max() <= 1
        assert np.abs(decode_blend_shape_weights(w, scales) - v).max() < 1e-5
    with pytest.raises(CrowdgenError, match="beyond its blend-shape scale"):
        encode_blend_shape_weights(v * 10, scales)
    bad = thetas[0].copy()
    bad[3] = np.nan
    with pytest.raises(CrowdgenError, match="NaN"):
        blend_shape_scales(model, [bad])
    assert check_blend_shape_weights([0.0, 0.5, 1.0]).tolist() == [0.0, 0.5, 1.0]
    for values in ([1.5], [-0.01], [np.nan]):
        with pytest.raises(CrowdgenError, match="outside"):
            check_blend_shape_weights(values)


@pytest.mark.parametrize("fmt", FORMATS)
def test_stage_is_byte_identical_for_equal_input(crowd, tmp_path, fmt):
    template, chars = crowd
    a = write_scene_usd(chars, tmp_path / "a", template=template, fmt=fmt)
    b = write_scene_usd(chars, tmp_path / "b", template=template, fmt=fmt)
    assert [digest(p) for p in a] == [digest(p) for p in b]
