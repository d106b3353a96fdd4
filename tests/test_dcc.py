"""DCC round trip: a built stage imported into Blender headless (pip ``bpy``), and the Khronos
glTF validator on every .glb of a build.

Blender runs in its own venv (``.venv/blender``: bpy 5.0.1 needs numpy < 2), made by
``scripts/setup.sh``; ``scripts/blender_import.py`` imports a stage there and prints what
Blender made of it. Everything expected is read from the stage itself with ``pxr``, so the
checks follow the stage as it grows (bodies, clothing). On CI a missing Blender is a failure,
elsewhere a skip.
"""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from crowdgen.jobs import BuildOptions, build
from crowdgen.jobs.preview import make_preview_job
from crowdgen.recipe import parse_text

ROOT = Path(__file__).resolve().parents[1]
BLENDER_PYTHON = Path(os.environ.get("CROWDGEN_BLENDER_PYTHON", ROOT / ".venv" / "blender" / "bin" / "python"))
SCRIPT = ROOT / "scripts" / "blender_import.py"
MARKER = "CROWDGEN-BLENDER-JSON "
PHRASE = "office: 1 silly man, 1 smart woman, 1 confident boss"
CHARACTERS = ["silly_man_0", "smart_woman_0", "confident_boss_0"]


def _need(available: bool, what: str) -> None:
    if not available:
        if os.environ.get("CI"):
            pytest.fail(f"{what} is missing on CI (scripts/setup.sh installs it)")
        pytest.skip(f"{what} is not installed (run scripts/setup.sh)")


def blender_import(stage: Path, *flags: str) -> dict:
    """What Blender makes of ``stage`` (see scripts/blender_import.py)."""
    _need(BLENDER_PYTHON.exists(), f"Blender's Python ({BLENDER_PYTHON})")
    done = subprocess.run([str(BLENDER_PYTHON), str(SCRIPT), str(stage), *flags], capture_output=True, text=True,
                          timeout=300)
    lines = [line for line in done.stdout.splitlines() if line.startswith(MARKER)]
    assert done.returncode == 0 and lines, done.stdout[-2000:] + done.stderr[-2000:]
    result = json.loads(lines[-1][len(MARKER):])
    assert "error" not in result, result
    return result


@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    """The same three-character office build as usda (with .glb files), usdc and usdz in mesh
    mode, and as blend-shape usda."""
    tmp = tmp_path_factory.mktemp("dcc")
    recipe = parse_text(PHRASE)
    out = {}
    for name, fmt, mode in (("usda", "usda", "mesh"), ("usdc", "usdc", "mesh"), ("usdz", "usdz", "mesh"),
                            ("blendshapes", "usda", "blendshapes")):
        summary = build(recipe, tmp / name, BuildOptions(job_fn=make_preview_job(), cache_dir=tmp / "cache", fmt=fmt,
                                                          usd_mode=mode, report=False, glb=name == "usda"))
        assert summary.exit_code == 0
        out[name] = summary.stage
    return out


def stage_facts(path: Path) -> dict:
    """Meshes (points, world centroid in Blender's Z-up frame, owning character), materials and
    texture files of a stage, read with pxr."""
    from pxr import Usd, UsdGeom, UsdShade

    stage = Usd.Stage.Open(str(path))
    meshes, materials, textures = {}, set(), set()
    characters = {p.GetName() for p in stage.GetPrimAtPath("/World/Characters").GetChildren()}
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            points = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get(), dtype=np.float64)
            m = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
            world = points @ m[:3, :3] + m[3, :3]
            c = world.mean(axis=0)
            owner = next((p.name for p in prim.GetPath().GetPrefixes()
                          if p.GetParentPath() == "/World/Characters"), None)
            meshes[str(prim.GetPath())] = {"name": prim.GetName(), "points": len(points), "owner": owner,
                                           "centre": np.array([c[0], -c[2], c[1]])}  # Y up → Blender's Z up
        elif prim.IsA(UsdShade.Material):
            materials.add(prim.GetName())
        elif prim.GetTypeName() == "Shader" and prim.GetAttribute("info:id").Get() == "UsdUVTexture":
            textures.add(Path(prim.GetAttribute("inputs:file").Get().path).name)
    return {"meshes": meshes, "materials": materials, "textures": textures, "characters": characters}


@pytest.mark.parametrize("fmt", ["usda", "usdc", "usdz"])
def test_blender_imports_the_mesh_stage_with_every_character_named(builds, fmt):
    from PIL import Image

    stage = builds[fmt]
    facts = stage_facts(stage)
    got = blender_import(stage)
    assert got["blender"].startswith("5.")
    assert facts["characters"] == set(CHARACTERS)
    # counts: every mesh, material and texture of the stage, nothing more
    assert len(got["meshes"]) == len(facts["meshes"])
    assert {m["name"] for m in got["materials"]} == facts["materials"]
    assert {i["name"] for i in got["images"]} == facts["textures"]
    for image in got["images"]:
        assert image["has_data"] and image["packed"] == (fmt == "usdz"), image  # usdz: read from the package
        if fmt != "usdz":
            with Image.open(stage.parent / "textures" / image["name"]) as im:
                assert tuple(image["size"]) == im.size
    # each mesh keeps its prim name (so its character), its vertex count and its place
    by_name = {m["name"]: m for m in got["meshes"]}
    assert len(by_name) == len(got["meshes"])  # no name clashes ("skin.001")
    for usd in facts["meshes"].values():
        mesh = by_name[usd["name"]]
        assert mesh["vertices"] == usd["points"], usd["name"]
        assert np.abs(np.array(mesh["centre"]) - usd["centre"]).max() < 2e-3, (usd["name"], mesh["centre"])
        if usd["owner"]:
            assert usd["name"].startswith(usd["owner"] + "_") and usd["owner"] in mesh["ancestors"], mesh
    for name in CHARACTERS:
        mine = [m for m in got["meshes"] if name in m["ancestors"]]
        assert {m["name"] for m in mine} == {u["name"] for u in facts["meshes"].values() if u["owner"] == name}
        for part in ("skin", "hair"):  # the textured parts: their own material and image
            if part == "hair" and f"{name}_hair" not in {u["name"] for u in facts["meshes"].values()}:
                continue  # a painted style (buzz, bald): its hair is in the skin texture
            mesh = by_name[f"{name}_{part}"]
            assert mesh["materials"] == [f"{name}_{part}_mat"] and mesh["uv_layers"] == 1, mesh
            material = next(m for m in got["materials"] if m["name"] == f"{name}_{part}_mat")
            assert material["images"] == [f"{name}_{part}.png"]
    assert f"{CHARACTERS[1]}_hair" in by_name  # the smart woman's styles (long, bob) have geometry


def test_blender_imports_the_blendshape_stage_with_its_weights(builds):
    from pxr import Usd, UsdSkel

    stage_path = builds["blendshapes"]
    facts = stage_facts(stage_path)
    got = blender_import(stage_path, "--widen-sliders")
    assert len(got["meshes"]) == len(facts["meshes"])
    assert {m["name"] for m in got["materials"]} == facts["materials"]
    stage = Usd.Stage.Open(str(stage_path))
    for name in CHARACTERS:
        # the shared head's meshes are named after the asset (skin, skin.001 …): the character is the parent
        mine = [m for m in got["meshes"] if name in m["ancestors"]]
        assert len(mine) == sum(u["owner"] == name for u in facts["meshes"].values())
        keyed = [m for m in mine if m["shape_keys"]]
        assert keyed and any(f"{name}_skin_mat" in m["materials"] for m in keyed)
        anims = [UsdSkel.Animation(p) for p in Usd.PrimRange(stage.GetPrimAtPath(f"/World/Characters/{name}"))
                 if p.IsA(UsdSkel.Animation) and UsdSkel.Animation(p).GetBlendShapesAttr().Get()]
        assert len(anims) == 1
        weights = dict(zip(anims[0].GetBlendShapesAttr().Get(), anims[0].GetBlendShapeWeightsAttr().Get()))
        for mesh in keyed:
            assert set(mesh["shape_keys"]) <= set(weights)
            for key, value in mesh["shape_keys"].items():
                assert value == pytest.approx(weights[key], abs=1e-5), (name, mesh["name"], key)
                assert mesh["shape_key_curves"][key] == pytest.approx(weights[key], abs=1e-5)


def test_blender_clamps_blend_shape_weights_to_its_slider_range_without_the_workaround(builds):
    """Recorded, not wished away: Blender's default shape-key range [0, 1] clamps the imported
    weights (the curves keep them); docs/reliability.md gives the one-line workaround."""
    got = blender_import(builds["blendshapes"])
    keyed = [m for m in got["meshes"] if m["shape_keys"]]
    outside = [(k, m["shape_key_curves"][k]) for m in keyed for k in m["shape_keys"]
               if not 0 <= m["shape_key_curves"][k] <= 1]
    assert all(min(max(curve, 0.0), 1.0) == pytest.approx(m["shape_keys"][k], abs=1e-5)
               for m in keyed for k, curve in m["shape_key_curves"].items())
    assert outside  # θ holds negative coefficients: some weights are outside [0, 1]


def test_every_glb_of_a_build_passes_the_khronos_validator(builds):
    from crowdgen.export import validate_glb
    from crowdgen.export.validate import validator_available

    _need(validator_available(), "the Khronos glTF validator (tools/gltf-validator)")
    out = builds["usda"].parent
    files = sorted(out.glob("glb/*.glb")) + [out / "scene.glb"]
    assert len(files) == len(CHARACTERS) + 1
    for glb in files:
        report = validate_glb(glb)
        assert report["numErrors"] == 0, (glb.name, report["messages"][:5])
