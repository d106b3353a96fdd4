"""USD built for crowds: component layers as payloads, shared instanceable looks, usdz, and a build
that streams its characters (one in memory at a time, results kept as light handles)."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest
from gltf_reading import read_glb

from crowdgen.jobs import BuildOptions, build
from crowdgen.jobs.preview import make_preview_job
from crowdgen.recipe import parse_text

PHRASE = "office: 1 silly man, 1 smart woman"
NAMES = ["silly_man_0", "smart_woman_0"]


@pytest.fixture(scope="module")
def crowd(tmp_path_factory):
    """The same two-character preview build as usda (with .glb files) and as usdz."""
    tmp = tmp_path_factory.mktemp("crowd")
    out = {}
    for fmt in ("usda", "usdz"):
        summary = build(parse_text(PHRASE), tmp / fmt, BuildOptions(job_fn=make_preview_job(), cache_dir=tmp / "cache",
                                                                     fmt=fmt, report=False, glb=fmt == "usda",
                                                                     max_iterations=5))
        assert summary.exit_code == 0
        out[fmt] = summary.stage
    return tmp, out


def _meshes(stage):
    from pxr import Usd, UsdGeom

    return {str(p.GetPath()): p for p in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies())
            if p.IsA(UsdGeom.Mesh)}


def test_characters_are_payloads_that_open_unloaded(crowd):
    from pxr import Sdf, Usd, UsdGeom

    _, stages = crowd
    path = stages["usda"]
    layer = Sdf.Layer.FindOrOpen(str(path))
    unloaded = Usd.Stage.Open(str(path), Usd.Stage.LoadNone)
    assert not [m for m in _meshes(unloaded) if m.startswith("/World/Characters/")]  # nothing until loaded
    for name in NAMES:
        spec = layer.GetPrimAtPath(f"/World/Characters/{name}")
        assert [p.assetPath for p in spec.payloadList.GetAddedOrExplicitItems()] == [f"./characters/{name}.usdc"]
        assert not spec.nameChildren  # the scene holds placements only
        prim = unloaded.GetPrimAtPath(f"/World/Characters/{name}")
        assert prim.HasPayload() and not prim.IsLoaded()
        # what a crowd tool filters and frames by, without loading: metadata, bounds, placement
        assert prim.GetCustomDataByKey("crowdgen:seed") is not None
        lo, hi = (np.array(v) for v in UsdGeom.ModelAPI(prim).GetExtentsHintAttr().Get())
        assert 1.2 < hi[1] - lo[1] < 2.2  # a standing person
    loaded = Usd.Stage.Open(str(path))
    meshes = _meshes(loaded)
    for name in NAMES:
        prim = loaded.GetPrimAtPath(f"/World/Characters/{name}")
        assert prim.IsLoaded() and prim.GetVariantSets().GetVariantSet("LOD").GetVariantSelection() == "LOD0"
        own = Usd.Stage.Open(str(path.parent / "characters" / f"{name}.usdc"))
        assert own.GetDefaultPrim().GetName() == name
        assert dict(own.GetDefaultPrim().GetCustomData()) == dict(prim.GetCustomData())  # the same record
        mine = [m for m in meshes if m.startswith(f"/World/Characters/{name}/")]
        assert f"/World/Characters/{name}/{name}_skin" in mine and len(mine) >= 5


def test_composed_meshes_are_the_characters_bodies(crowd):
    """Loaded through the payload, each skinned part is the body the character's .glb holds (written
    by the other exporter from the same body): points equal vertex for vertex."""
    from pxr import Usd, UsdGeom

    tmp, stages = crowd
    stage = Usd.Stage.Open(str(stages["usda"]))
    for name in NAMES:
        doc, accessor = read_glb((tmp / "usda" / "glb" / f"{name}.glb").read_bytes())
        compared = 0
        for mesh in doc["meshes"]:
            prim = stage.GetPrimAtPath(f"/World/Characters/{name}/{mesh['name']}")
            points = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get(), dtype=np.float32)
            glb = accessor(mesh["primitives"][0]["attributes"]["POSITION"])
            assert points.shape == glb.shape and np.abs(points - glb).max() < 1e-6, mesh["name"]
            compared += 1
        assert compared >= 5


def test_shared_looks_are_written_once_and_instanced(crowd):
    from pxr import Sdf, Usd, UsdGeom, UsdShade

    _, stages = crowd
    out = stages["usda"].parent
    looks = Usd.Stage.Open(str(out / "assets" / "looks.usdc"))
    defined = [p.GetName() for p in looks.GetPrimAtPath("/Looks").GetChildren()]
    # one look per content, named after it: characters assembled apart (worker processes) agree on it
    assert {n.rsplit("_", 2)[0] for n in defined} == {"shared_eyes", "shared_teeth"}, defined
    stage = Usd.Stage.Open(str(stages["usda"]))
    for name in NAMES:
        layer = Sdf.Layer.FindOrOpen(str(out / "characters" / f"{name}.usdc"))
        for part in ("eyes", "teeth"):
            spec = layer.GetPrimAtPath(f"/{name}/Looks/{name}_{part}_mat")
            assert spec.instanceable and not spec.nameChildren  # a reference, no copy of the shaders
            target = spec.referenceList.GetAddedOrExplicitItems()[0]
            assert target.assetPath == "../assets/looks.usdc" and target.primPath.name in defined
            mesh = stage.GetPrimAtPath(f"/World/Characters/{name}/{name}_{part}")
            material, _ = UsdShade.MaterialBindingAPI(mesh).ComputeBoundMaterial()
            assert material.GetPrim().IsInstance() and material.GetPath().name == f"{name}_{part}_mat"
        # a mesh bound to a shared textured look still carries its own UVs (without them the eyes
        # rendered as a blank white)
        eyes = stage.GetPrimAtPath(f"/World/Characters/{name}/{name}_eyes")
        assert UsdGeom.PrimvarsAPI(eyes).HasPrimvar("st")
    # identical looks share one prototype; the per-character skin look is not instanced
    assert 2 <= len(stage.GetPrototypes()) <= len(defined)
    skin = stage.GetPrimAtPath(f"/World/Characters/{NAMES[0]}/Looks/{NAMES[0]}_skin_mat")
    assert skin and not skin.IsInstance()
    eyes_look = next(n for n in defined if n.startswith("shared_eyes_"))
    texture = looks.GetPrimAtPath(f"/Looks/{eyes_look}/Texture")
    assert texture.GetAttribute("inputs:file").Get().path == f"../textures/{eyes_look[:-4]}.png"


@pytest.mark.parametrize("fmt", ["usda", "usdz"])
def test_crowd_stages_validate_and_usdz_resolves_inside_the_package(crowd, fmt):
    import zipfile

    from pxr import Usd

    from crowdgen.export.usd_check import validate_usd

    _, stages = crowd
    path = stages[fmt]
    assert validate_usd(path) == []
    if fmt == "usdz":
        assert sorted(p.name for p in path.parent.iterdir() if p.suffix.startswith(".usd")) == ["scene.usdz"]
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
        assert {f"characters/{n}.usdc" for n in NAMES} | {"assets/looks.usdc"} <= names
        loaded, reference = Usd.Stage.Open(str(path)), Usd.Stage.Open(str(stages["usda"]))
        assert sorted(_meshes(loaded)) == sorted(_meshes(reference))  # every payload resolved in the package


def test_build_keeps_light_handles_and_streams_without_a_cache(crowd, tmp_path, monkeypatch):
    """Without a cache the results spill into the staging folder and come back byte-identical; the kept
    results hold θ and the descriptor only; above SCENE_GLB_MAX_CHARACTERS no scene.glb is written."""
    import importlib

    build_module = importlib.import_module("crowdgen.jobs.build")  # (crowdgen.jobs.build is also the function)
    StoredResult = build_module.StoredResult

    kept = []
    original = build_module._Store.keep

    def spy(self, name, result, key):
        handle = original(self, name, result, key)
        kept.append(handle)
        return handle

    monkeypatch.setattr(build_module._Store, "keep", spy)
    monkeypatch.setattr(build_module, "SCENE_GLB_MAX_CHARACTERS", 1)
    tmp, stages = crowd
    summary = build(parse_text(PHRASE), tmp_path / "out", BuildOptions(job_fn=make_preview_job(), use_cache=False,
                                                                       report=False, max_iterations=5))
    assert summary.exit_code == 0 and len(kept) == len(NAMES)
    for handle in kept:
        assert isinstance(handle, StoredResult)
        arrays = [v for v in vars(handle).values() if isinstance(v, np.ndarray)]
        assert sum(a.nbytes for a in arrays) < 10_000  # θ (and a descriptor): no mesh, texture or render
        assert handle.store.folder.name == build_module.SPILL_DIR
    out = tmp_path / "out"
    assert not list(out.rglob(build_module.SPILL_DIR)) and not list(out.glob(".build-staging-*"))
    for rel in ["scene.usda", *(f"characters/{n}.usdc" for n in NAMES), *(f"characters/{n}.json" for n in NAMES)]:
        assert (out / rel).read_bytes() == (stages["usda"].parent / rel).read_bytes(), rel
    manifest = json.loads((out / "build.json").read_text())
    assert not (out / "scene.glb").exists() and manifest["scene_glb"].startswith("not written: 2 characters > 1")
    assert (out / "glb" / f"{NAMES[0]}.glb").is_file()


def test_streamed_scene_glb_holds_every_character_and_box(crowd):
    tmp, _ = crowd
    doc, _ = read_glb((tmp / "usda" / "scene.glb").read_bytes())
    names = {n["name"] for n in doc["nodes"]}
    assert set(NAMES) <= names
    manifest = json.loads((tmp / "usda" / "build.json").read_text())
    assert manifest["scene_glb"] == "every character"
    own, _ = read_glb((tmp / "usda" / "glb" / f"{NAMES[0]}.glb").read_bytes())
    assert {m["name"] for m in own["meshes"]} <= {m["name"] for m in doc["meshes"]}


def test_characters_assembled_on_two_workers_give_the_same_files(crowd, tmp_path):
    """The characters are assembled (bodies, layers, .glb files) in worker processes when the build has
    several jobs, out of order; every file but the timings in build.json and report.md is the same as
    the in-process build's, byte for byte, scene.glb (merged from the workers' .glb files) included."""
    import hashlib

    tmp, stages = crowd
    summary = build(parse_text(PHRASE), tmp_path / "two", BuildOptions(
        job_fn=make_preview_job(), cache_dir=tmp / "cache", fmt="usda", report=False, max_iterations=5, n_jobs=2))
    assert summary.exit_code == 0
    one, two = stages["usda"].parent, tmp_path / "two"

    def digests(folder):
        return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in folder.rglob("*") if p.is_file() and p.name != "build.json"}

    assert digests(one) == digests(two)
    assembly = json.loads((two / "build.json").read_text())["assembly"]
    assert assembly["peak_rss_mb"] and str(os.getpid()) not in assembly["peak_rss_mb"]  # made in the workers
    assert assembly["median_seconds"] > 0
