"""Levels of detail: within their triangle budgets, skinned like LOD0, seams kept shut."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from crowdgen.body import BodyParams, build_body, load_body_model
from crowdgen.body.clothing import make_clothing
from crowdgen.body.lod import LOD_BUDGETS, decimate, lod_body, lod_levels
from crowdgen.face import Face, Macro
from crowdgen.face.model import appearance_for


@pytest.fixture(scope="module", params=[(1.0, "male_elegantsuit01", "crop"), (0.0, "female_casualsuit02", "long")])
def body(request, model):
    gender, outfit, hair = request.param
    face = Face(Macro(gender=gender), 0.5, {"mouth-angles-up": 0.3}, hair=hair)
    body = build_body(face.macro, BodyParams(clothing=make_clothing(outfit, np.random.default_rng(0)), pose="idle"),
                      model.geometry(face), 0, albedo=model.texture(face), face_model=model, model=load_body_model(),
                      appearance=appearance_for(face))
    return body, dict(zip(sorted(LOD_BUDGETS), lod_levels(body)))  # as a build makes them


def _open_edges(part) -> int:
    """Edges of a part used by one triangle, after welding vertices at the same place (UV seams)."""
    key = np.round(part.positions * 1e6).astype(np.int64)
    _, weld = np.unique(key, axis=0, return_inverse=True)
    tri = weld.ravel()[part.triangles]
    edges = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    _, count = np.unique(edges, axis=0, return_counts=True)
    return int((count == 1).sum())


def test_levels_meet_their_budgets_and_keep_the_rig(body):
    body, levels = body
    lod0 = sum(len(p.triangles) for p in body.parts)
    assert lod0 > 40_000 and lod_body(body, 0) is body
    for level, budget in LOD_BUDGETS.items():
        b = levels[level]
        total = sum(len(p.triangles) for p in b.parts)
        assert budget * 0.7 < total <= budget, (level, total)
        assert b.skeleton is body.skeleton and b.metrics["triangles"] == total
        for part, src, j, w in zip(b.parts, b.sources, b.joints, b.weights):
            n = len(part.positions)
            assert src.shape == (n,) and j.shape == w.shape == (n, 4) and part.uv.shape == (n, 2)
            np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-6)
            assert part.triangles.max() < n and part.texture is body.parts[body.part_index(part.name)].texture
        # the face's blend shapes apply to the level: its head vertices map onto head-model rows
        assert (b.head_rows("skin") >= 0).sum() > 100
        # the level stays where LOD0 is: every vertex near LOD0's surface of the same part
        for part in b.parts:
            ref = body.parts[body.part_index(part.name)].positions
            d, _ = cKDTree(ref).query(part.positions)
            assert np.quantile(d, 0.95) < 0.02, (level, part.name)


def test_lod1_keeps_seams_shut(body):
    """LOD1 keeps every border, so decimation opens no hole: as many open edges as LOD0 at most."""
    body, levels = body
    b = levels[1]
    for part in b.parts:
        ref = body.parts[body.part_index(part.name)]
        assert _open_edges(part) <= _open_edges(ref), part.name


def test_decimate_is_deterministic_and_small_meshes_pass_through():
    rng = np.random.default_rng(0)
    sphere = trimesh.creation.icosphere(4)
    pos = np.asarray(sphere.vertices) + 0.001 * rng.standard_normal(sphere.vertices.shape)
    a = decimate(pos, np.asarray(sphere.faces), 500)
    b = decimate(pos, np.asarray(sphere.faces), 500)
    assert all(np.array_equal(x, y) for x, y in zip(a, b)) and len(a[1]) <= 500
    assert np.linalg.norm(pos[a[2]] - a[0], axis=1).max() < 0.3  # each stands for a LOD0 vertex within an edge
    same = decimate(pos, np.asarray(sphere.faces), 10_000)
    assert np.array_equal(same[1], sphere.faces) and np.array_equal(same[2], np.arange(len(pos)))


def test_usd_lod_variant_set(body):
    from pxr import Usd, UsdGeom

    from crowdgen.export.usd_skel import LOD_VARIANT_SET, write_body_usd

    body, levels = body
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    write_body_usd(stage, "/C", body, name="c", lods=tuple(levels[k] for k in sorted(levels)))
    prim = stage.GetPrimAtPath("/C")
    variants = prim.GetVariantSets().GetVariantSet(LOD_VARIANT_SET)
    assert variants.GetVariantNames() == ["LOD0", "LOD1", "LOD2"] and variants.GetVariantSelection() == "LOD0"
    for level, budget in ((0, None), *LOD_BUDGETS.items()):
        variants.SetVariantSelection(f"LOD{level}")
        meshes = [UsdGeom.Mesh(c) for c in prim.GetChildren() if c.GetTypeName() == "Mesh"]
        suffix = "" if level == 0 else f"_lod{level}"
        assert meshes and all(m.GetPrim().GetName().endswith(suffix) for m in meshes)
        triangles = sum(len(m.GetFaceVertexCountsAttr().Get()) for m in meshes)
        assert triangles <= (budget or 10**9) and (level > 0 or triangles > 40_000)
