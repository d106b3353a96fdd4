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


def blender_import(stage: Path, *flags: str, points: Path | None = None) -> dict:
    """What Blender makes of ``stage`` (see scripts/blender_import.py); with ``points``, its
    evaluated world vertex positions per mesh object are in ``result["points"]``."""
    _need(BLENDER_PYTHON.exists(), f"Blender's Python ({BLENDER_PYTHON})")
    extra = ["--points", str(points)] if points is not None else []
    done = subprocess.run([str(BLENDER_PYTHON), str(SCRIPT), str(stage), *flags, *extra], capture_output=True,
                          text=True, timeout=300)
    lines = [line for line in done.stdout.splitlines() if line.startswith(MARKER)]
    assert done.returncode == 0 and lines, done.stdout[-2000:] + done.stderr[-2000:]
    result = json.loads(lines[-1][len(MARKER):])
    assert "error" not in result, result
    if points is not None:
        with np.load(points, allow_pickle=False) as data:
            result["points"] = {k: data[k] for k in data.files}
    return result


def assert_posed_like_usdskel(stage_path: Path, got: dict, tolerance: float = 2e-3) -> int:
    """Every skinned mesh Blender made, evaluated (shape keys and armature at time 0), lies on
    the stage's ``UsdSkel.BakeSkinning`` points vertex by vertex (world space, Y up → Z up).
    Returns how many meshes were compared."""
    from pxr import Usd, UsdGeom

    from crowdgen.export.usd_check import baked_points

    baked = baked_points(stage_path)
    stage = Usd.Stage.Open(str(stage_path))
    compared = 0
    for mesh in got["meshes"]:
        owner = next((a for a in mesh["ancestors"] if a in CHARACTERS), None)
        if owner is None:
            continue
        path = f"/World/Characters/{owner}/{mesh['name'].split('.')[0]}"  # head_skin.001 → head_skin
        m = np.array(UsdGeom.Xformable(stage.GetPrimAtPath(path)).ComputeLocalToWorldTransform(Usd.TimeCode(0.0)))
        world = baked[path] @ m[:3, :3] + m[3, :3]
        expect = np.stack([world[:, 0], -world[:, 2], world[:, 1]], axis=1)  # Y up → Blender's Z up
        error = np.abs(got["points"][mesh["name"]] - expect).max()
        assert error < tolerance, (owner, mesh["name"], error)
        compared += 1
    return compared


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
    for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()):  # the shared looks are instanced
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
def test_blender_imports_the_mesh_stage_with_every_character_named(builds, fmt, tmp_path):
    from PIL import Image

    stage = builds[fmt]
    facts = stage_facts(stage)
    got = blender_import(stage, points=tmp_path / "points.npz")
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
            normal = [f"{name}_{part}_normal.png"] if part == "skin" else []  # the skin's detail normal map
            assert sorted(material["images"]) == sorted([f"{name}_{part}.png", *normal])
    assert f"{CHARACTERS[1]}_hair" in by_name  # the smart woman's styles (long, bob) have geometry
    # posed as UsdSkel poses them (the pose is time-sampled: Blender ignores default-only joint
    # transforms and left the arms in the rest pose, up to 0.45 m off)
    assert assert_posed_like_usdskel(stage, got) == sum(u["owner"] is not None for u in facts["meshes"].values())


def test_blender_imports_the_blendshape_stage_with_its_weights_unclamped(builds, tmp_path):
    """No slider widening: every weight is in [0, 1] (``_pos``/``_neg`` shape pairs), so every shape
    key's value is the stage's weight and the evaluated heads are the baked ones."""
    from pxr import Usd, UsdSkel

    stage_path = builds["blendshapes"]
    facts = stage_facts(stage_path)
    got = blender_import(stage_path, points=tmp_path / "points.npz")
    assert len(got["meshes"]) == len(facts["meshes"])
    assert {m["name"] for m in got["materials"]} == facts["materials"]
    stage = Usd.Stage.Open(str(stage_path))
    n_keys = 0
    for name in CHARACTERS:
        # the shared head's meshes are named after the asset (skin, skin.001 …): the character is the parent
        mine = [m for m in got["meshes"] if name in m["ancestors"]]
        assert len(mine) == sum(u["owner"] == name for u in facts["meshes"].values())
        keyed = [m for m in mine if m["shape_keys"]]
        assert len(keyed) == 3 and any(f"{name}_skin_mat" in m["materials"] for m in keyed)  # head skin, eyes, teeth
        anims = [UsdSkel.Animation(p) for p in Usd.PrimRange(stage.GetPrimAtPath(f"/World/Characters/{name}"))
                 if p.IsA(UsdSkel.Animation) and UsdSkel.Animation(p).GetBlendShapesAttr().Get()]
        assert len(anims) == 1
        weights = dict(zip(anims[0].GetBlendShapesAttr().Get(), anims[0].GetBlendShapeWeightsAttr().Get(0.0)))
        assert all(0 <= w <= 1 for w in weights.values())
        assert any(w > 0 for k, w in weights.items() if k.endswith("_neg"))  # θ's negative coefficients
        for mesh in keyed:
            assert set(mesh["shape_keys"]) <= set(weights)
            for key, value in mesh["shape_keys"].items():
                assert mesh["slider_ranges"][key] == [0.0, 1.0]  # Blender's default range, not widened
                assert value == pytest.approx(weights[key], abs=1e-4), (name, mesh["name"], key)
                assert mesh["shape_key_curves"][key] == pytest.approx(weights[key], abs=1e-4)
                n_keys += 1
        assert {k for m in keyed for k in m["shape_keys"]} == set(weights)  # every shape reaches a mesh
    assert n_keys >= 3 * 2 * 320
    # the evaluated heads (and bodies) of every character are the stage's baked points
    compared = assert_posed_like_usdskel(stage_path, got)
    assert compared == sum(u["owner"] is not None for u in facts["meshes"].values())


def test_blender_still_clamps_weights_outside_its_slider_range(builds, tmp_path):
    """Why the weights are split into [0, 1] pairs: a weight outside [0, 1] (written into a copy of
    the stage) is clamped by Blender's default slider range; ``--widen-sliders`` (for stages of
    other tools) keeps it. A Blender that stops clamping shows up here."""
    import shutil

    from pxr import Usd, UsdSkel, Vt

    source = builds["blendshapes"].parent
    copy = tmp_path / "signed"
    shutil.copytree(source, copy, ignore=shutil.ignore_patterns("glb", "*.glb"))
    stage = Usd.Stage.Open(str(copy / builds["blendshapes"].name))
    anim = UsdSkel.Animation(stage.GetPrimAtPath(f"/World/Characters/{CHARACTERS[0]}/{CHARACTERS[0]}_pose"))
    names = list(anim.GetBlendShapesAttr().Get())
    weights = np.array(anim.GetBlendShapeWeightsAttr().Get(0.0))
    weights[:2] = 1.5, -0.5  # r0_c00_pos, r0_c00_neg
    for time in (Usd.TimeCode.Default(), Usd.TimeCode(0.0)):
        anim.GetBlendShapeWeightsAttr().Set(Vt.FloatArray.FromNumpy(weights.astype(np.float32)), time)
    stage.GetRootLayer().Save()
    for flags, expect in (((), (1.0, 0.0)), (("--widen-sliders",), (1.5, -0.5))):
        got = blender_import(copy / builds["blendshapes"].name, *flags)
        skin = next(m for m in got["meshes"] if CHARACTERS[0] in m["ancestors"] and names[0] in m["shape_keys"])
        assert (skin["shape_keys"][names[0]], skin["shape_keys"][names[1]]) == pytest.approx(expect, abs=1e-5)
        assert (skin["shape_key_curves"][names[0]], skin["shape_key_curves"][names[1]]) == pytest.approx((1.5, -0.5))


def test_every_glb_of_a_build_passes_the_khronos_validator(builds):
    from crowdgen.export import validate_glb
    from crowdgen.export.validate import validator_available

    _need(validator_available(), "the Khronos glTF validator (tools/gltf-validator)")
    out = builds["usda"].parent
    files = sorted(out.glob("glb/*.glb")) + [out / "scene.glb"]
    assert len(files) == 3 * len(CHARACTERS) + 1  # each character at LOD0, LOD1 and LOD2
    for glb in files:
        report = validate_glb(glb)
        assert report["numErrors"] == 0, (glb.name, report["messages"][:5])


ENGINE_SCRIPT = ROOT / "scripts" / "blender_engine_check.py"
ENGINE_MARKER = "CROWDGEN-BLENDER-ENGINE "


@pytest.mark.parametrize("stage", ["scene.glb", "scene.usda"])
def test_blender_plays_the_idle_and_drives_the_facial_rig(builds, stage, tmp_path):
    """Imported into Blender, every character's armature carries its idle loop (the skin moves over
    a second of it), its skin the ARKit shape keys (jawOpen opens the jaw; the blinks are animated),
    and the scene renders (scripts/blender_engine_check.py)."""
    _need(BLENDER_PYTHON.exists(), f"Blender's Python ({BLENDER_PYTHON})")
    path = builds["usda"].parent / stage
    picture = tmp_path / "frame.png"
    done = subprocess.run([str(BLENDER_PYTHON), str(ENGINE_SCRIPT), str(path), "--render", str(picture)],
                          capture_output=True, text=True, timeout=300)
    lines = [line for line in done.stdout.splitlines() if line.startswith(ENGINE_MARKER)]
    assert done.returncode == 0 and lines, done.stdout[-2000:] + done.stderr[-2000:]
    got = json.loads(lines[-1][len(ENGINE_MARKER):])
    armatures = got["armatures"]
    assert len(armatures) == len(CHARACTERS)
    for arm in armatures:
        assert arm["action"] is not None and arm["action_frames"][1] - arm["action_frames"][0] >= 60, arm["name"]
        assert 0.002 < max(arm["max_move"]) < 0.1, arm  # breathing, sway and head: millimetres to centimetres
    skins = [m for m in got["meshes"] if "_skin" in m["name"]]
    assert len(skins) == len(CHARACTERS)
    for m in skins:
        assert m["has_arkit"] and m["n_keys"] >= 44, m["name"]  # (eye-look shapes move only the eyes)
        assert 0.01 < m["jaw_open_move"] < 0.08, m
        assert {"eyeBlinkLeft", "eyeBlinkRight"} <= set(m["animated"])
    from PIL import Image

    with Image.open(picture) as im:
        assert im.size == (960, 540) and len(np.unique(np.asarray(im.convert("L")))) > 50  # a picture, not a blank


def test_godot_imports_a_character(builds, tmp_path):
    """Godot 3 (Debian's godot3, headless under xvfb-run) imports a character's .glb: its skeleton,
    its idle and pose animations, the ARKit blend shapes on its head parts, clothes without."""
    import shutil

    _need(shutil.which("godot3") is not None and shutil.which("xvfb-run") is not None, "godot3 and xvfb-run")
    project = tmp_path / "godot"
    project.mkdir()
    (project / "project.godot").write_text('config_version=4\n\n[application]\nconfig/name="crowdgen-check"\n')
    shutil.copy(builds["usda"].parent / "glb" / f"{CHARACTERS[0]}.glb", project / "character.glb")
    shutil.copy(ROOT / "scripts" / "godot" / "check.gd", project / "check.gd")
    env = {**os.environ, "HOME": str(tmp_path)}
    subprocess.run(["xvfb-run", "-a", "godot3", "--path", str(project), "-e", "--quit"], capture_output=True,
                   text=True, timeout=300, env=env)  # the editor imports, then may abort on exit
    done = subprocess.run(["xvfb-run", "-a", "godot3", "--path", str(project), "-s", "check.gd"],
                          capture_output=True, text=True, timeout=300, env=env)
    lines = [line for line in done.stdout.splitlines() if line.startswith("GODOT-JSON ")]
    assert lines, done.stdout[-2000:] + done.stderr[-2000:]
    got = json.loads(lines[-1][len("GODOT-JSON "):])
    assert got["loaded"] and got["bones"] >= 53
    assert "idle" in got["animations"] and len(got["animations"]) >= 2
    shapes = {m["name"]: m["blend_shapes"] for m in got["meshes"]}
    assert shapes[f"{CHARACTERS[0]}_skin"] >= 52 and shapes[f"{CHARACTERS[0]}_outfit"] == 0
