"""A rigged body as UsdSkel: SkelRoot, Skeleton, skinned meshes, and its pose.

Authored under one prim path (the crowd stage calls :func:`write_body_usd` per
character or per shared body asset)::

    <prim>            UsdSkel.Root
    <prim>/Skel       UsdSkel.Skeleton  joints (paths), bindTransforms (world), restTransforms (local)
    <prim>/Pose       UsdSkel.Animation the pose (only when it is not the rest pose)
    <prim>/<part>     UsdGeom.Mesh + SkelBindingAPI (4 jointIndices / jointWeights per vertex)
    <prim>/Looks/...  UsdPreviewSurface materials (unless the caller passes its own)

:func:`write_blend_shapes` adds face blend shapes to the head vertices of the
body's skin, eyes and teeth (blend-shape mode on a shared body asset).

USD matrices are row-vector (the transpose of numpy's column-vector ones).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from pxr import Gf, Sdf, UsdGeom, UsdShade, UsdSkel, Vt

from crowdgen.body.model import posed_bounds
from crowdgen.body.skeleton import quaternions
from crowdgen.errors import CrowdgenError
from crowdgen.export.usd_stage import define_part_material, metric_stage, texture_files
from crowdgen.face.rig import ARKIT_SHAPES
from crowdgen.fileio import write_atomic


def _matrices(m: np.ndarray):
    return Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(np.swapaxes(m, 1, 2), dtype=np.float64))


def check_blend_shape_weights(weights) -> np.ndarray:
    """``weights`` as float32 after checking each is a number in [0, 1]: the range of
    Blender's shape-key sliders (it clamps imported values to it) and of game engines'
    blend-shape / morph-target weights. Signed or larger coefficients are split into
    shapes of their own (``crowdgen.export.usd_assets.encode_blend_shape_weights``)."""
    values = np.asarray(weights, dtype=np.float32)
    bad = ~((values >= 0.0) & (values <= 1.0))
    if bad.any():
        raise CrowdgenError(f"{int(bad.sum())} blend-shape weights outside [0, 1] (first: "
                            f"{float(values[bad][0])}); DCCs and engines clamp them")
    return values


def write_skeleton(stage, path: str, body, *, skel_name: str = "Skel", anim_name: str = "Pose",
                   blend_shapes: tuple[list[str], np.ndarray] | None = None, time_samples: bool = False):
    """The Skeleton (rest = bind pose) at ``<path>/<skel_name>`` and, for a non-rest pose
    or when ``blend_shapes`` = (names, weights in [0, 1]) is given, its SkelAnimation
    ``<path>/<anim_name>``. Weights are authored as default and at time 0, and so are the
    joint transforms with ``time_samples``: Blender's importer reads joint transforms only
    from time samples (without them it leaves the armature in its rest pose). Stages
    for DCCs (the crowd stage, :func:`write_character_usd`) set it; baking such a stage
    (``UsdSkel.BakeSkinning``) writes the skinned points at time 0, not as defaults."""
    sk = body.skeleton
    joints = sk.path_names()
    skel = UsdSkel.Skeleton.Define(stage, f"{path}/{skel_name}")
    skel.CreateJointsAttr(joints)
    skel.CreateJointNamesAttr(list(sk.joints))
    skel.CreateBindTransformsAttr(_matrices(sk.bind))
    skel.CreateRestTransformsAttr(_matrices(sk.rest_local))
    if body.params.pose != "rest" or blend_shapes is not None:
        anim = UsdSkel.Animation.Define(stage, f"{path}/{anim_name}")
        if body.params.pose != "rest":
            anim.CreateJointsAttr(joints)
            q = quaternions(sk.local[:, :3, :3])  # x, y, z, w: the memory order of GfQuatf
            for attr, value in ((anim.CreateTranslationsAttr(), Vt.Vec3fArray.FromNumpy(
                                    sk.local[:, :3, 3].astype(np.float32))),
                                (anim.CreateRotationsAttr(), Vt.QuatfArray.FromNumpy(q.astype(np.float32))),
                                (anim.CreateScalesAttr(), Vt.Vec3hArray.FromNumpy(
                                    np.ones((len(joints), 3), dtype=np.float16)))):
                attr.Set(value)
                if time_samples:
                    attr.Set(value, 0.0)
        if blend_shapes is not None:
            names, weights = blend_shapes
            values = check_blend_shape_weights(weights)
            if len(values) != len(names):
                raise CrowdgenError(f"{len(values)} blend-shape weights for {len(names)} shapes")
            anim.CreateBlendShapesAttr(list(names))
            values = Vt.FloatArray.FromNumpy(values)
            attr = anim.CreateBlendShapeWeightsAttr()
            attr.Set(values)
            attr.Set(values, 0.0)
        UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    return skel


#: The bound animation's loop runs from this time code on; time 0 holds the built pose, so bakers,
#: validators and a stage opened at its start see the character exactly as built.
LOOP_START = 1.0


def author_loop(anim, clip, blend_shapes: tuple[list[str], np.ndarray] | None, skel_joints: list[str]) -> None:
    """The loop ``clip`` (``crowdgen.body.animation``) as time samples of a SkelAnimation from
    :data:`LOOP_START` on (frame k at ``LOOP_START + k``; the stage's timeCodesPerSecond is the clip's
    fps): joint rotations and translations, and the blend-shape weights with the clip's tracks
    (blinks) over the resting ones."""
    if not anim.GetJointsAttr().HasAuthoredValue():  # a rest-pose body: its joints are animated from here
        anim.CreateJointsAttr(skel_joints)
    translations, rotations = anim.CreateTranslationsAttr(), anim.CreateRotationsAttr()
    for k in range(clip.n_frames):
        translations.Set(Vt.Vec3fArray.FromNumpy(clip.translations[k]), LOOP_START + k)
        rotations.Set(Vt.QuatfArray.FromNumpy(clip.rotations[k]), LOOP_START + k)
    anim.CreateScalesAttr().Set(Vt.Vec3hArray.FromNumpy(np.ones((len(clip.joints), 3), np.float16)), LOOP_START)
    if blend_shapes is not None and clip.morph_weights:
        names, weights = blend_shapes
        frames = np.tile(check_blend_shape_weights(weights), (clip.n_frames, 1))
        for shape, track in clip.morph_weights.items():
            if shape in names:
                frames[:, list(names).index(shape)] = track
        for k in range(clip.n_frames):
            anim.GetBlendShapeWeightsAttr().Set(Vt.FloatArray.FromNumpy(frames[k]), LOOP_START + k)


def author_clip(stage, path: str, skel_joints: list[str], clip) -> None:
    """A clip as its own SkelAnimation at ``path`` (not bound: a DCC or engine binds it to play it),
    frame k at time k."""
    anim = UsdSkel.Animation.Define(stage, path)
    anim.CreateJointsAttr(skel_joints)
    for k in range(clip.n_frames):
        anim.CreateTranslationsAttr().Set(Vt.Vec3fArray.FromNumpy(clip.translations[k]), float(k))
        anim.CreateRotationsAttr().Set(Vt.QuatfArray.FromNumpy(clip.rotations[k]), float(k))
    anim.CreateScalesAttr().Set(Vt.Vec3hArray.FromNumpy(np.ones((len(skel_joints), 3), np.float16)))


#: The variant set holding a character's levels of detail.
LOD_VARIANT_SET = "LOD"


def prim_names(name: str | None) -> dict[str, str]:
    """Child prim names of a body at a SkelRoot: ``Skel``, ``Pose``, ``<part>``,
    ``Looks/<part>`` for a standalone body; ``<name>_skel``, ``<name>_pose``,
    ``<name>_<part>``, ``Looks/<name>_<part>_mat`` for a character of a crowd (names
    that survive importers which merge an Xform into its mesh, such as Blender's)."""
    if name is None:
        return {"skel": "Skel", "anim": "Pose", "mesh": "{part}", "material": "Looks/{part}"}
    return {"skel": f"{name}_skel", "anim": f"{name}_pose", "mesh": f"{name}_{{part}}",
            "material": f"Looks/{name}_{{part}}_mat"}


def write_body_usd(stage, prim_path: str, body, material_paths: Mapping[str, str] | None = None,
                   texture_paths: Mapping[str, str] | None = None, *, name: str | None = None,
                   blend_shapes: tuple[list[str], np.ndarray] | None = None, extent_body=None,
                   skel_name: str | None = None, time_samples: bool = False, lods: Sequence = (),
                   clips: Sequence = ()):
    """Author ``body`` at ``prim_path`` (see the module docstring); returns the SkelRoot.

    ``material_paths`` maps part names to existing Material prims to bind (shared
    looks of a crowd); parts without one get a material under ``<prim>/Looks``,
    textured when ``texture_paths`` gives the part an image asset path (relative
    to the layer). ``name`` names the children after a character (:func:`prim_names`);
    ``blend_shapes`` (names, weights) go on the SkelAnimation; ``extent_body`` (default
    ``body``) gives the SkelRoot's extentsHint; ``skel_name`` overrides the Skeleton's
    name (a skeleton that a referenced asset defines); ``time_samples`` authors the pose at
    time 0 as well (:func:`write_skeleton`: what Blender reads); ``lods`` (bodies of the same
    skeleton, ``crowdgen.body.lod``) put the meshes in a ``LOD`` variant set, ``LOD0`` (``body``,
    selected) to ``LODn``, their meshes named ``<part>_lod<k>``; ``clips`` (of the body's skeleton):
    the first, a loop (its idle), plays on the bound animation from :data:`LOOP_START` (time 0 holds
    the pose), the others are SkelAnimations ``<anim>_<clip>`` beside it. Caller sets the stage's up
    axis (Y), metersPerUnit (1) and, with clips, timeCodesPerSecond and the end time.
    """
    material_paths = dict(material_paths or {})
    texture_paths = dict(texture_paths or {})
    names = prim_names(name)
    names["skel"] = skel_name or names["skel"]
    root = UsdSkel.Root.Define(stage, prim_path)
    # the resting expression: one BlendShape per channel on the head parts, weights on the animation
    expression = [(expression_shape_name(n), w) for n, w in body.expression]
    if expression:
        shape_names, shape_weights = blend_shapes or ([], np.zeros(0))
        blend_shapes = (list(shape_names) + [n for n, _ in expression],
                        np.concatenate([np.asarray(shape_weights, dtype=np.float64), [w for _, w in expression]]))
    skel = write_skeleton(stage, prim_path, body, skel_name=names["skel"], anim_name=names["anim"],
                          blend_shapes=blend_shapes, time_samples=time_samples)
    if clips:
        anim_path = f"{prim_path}/{names['anim']}"
        anim = UsdSkel.Animation.Define(stage, anim_path)  # the bound one (made here for a rest pose)
        UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
        author_loop(anim, clips[0], blend_shapes, body.skeleton.path_names())
        for clip in clips[1:]:
            author_clip(stage, f"{anim_path}_{clip.name}", body.skeleton.path_names(), clip)
    # materials once per part name, shared by the part at every level of detail
    for part in body.parts:
        if part.name in material_paths:
            if not UsdShade.Material(stage.GetPrimAtPath(material_paths[part.name])):
                raise CrowdgenError(f"no Material prim at {material_paths[part.name]}")
            continue
        path = f"{prim_path}/{names['material'].format(part=part.name)}"
        define_part_material(stage, path, part, texture_paths)
        material_paths[part.name] = path
    levels = (body, *lods)
    if not lods:
        _author_parts(stage, prim_path, body, names["mesh"], skel, expression, material_paths)
    else:  # a LOD variant set: LOD0 (selected) … LODn, each the body's meshes at that level
        variants = root.GetPrim().GetVariantSets().AddVariantSet(LOD_VARIANT_SET)
        for level, lod in enumerate(levels):
            variants.AddVariant(f"LOD{level}")
            variants.SetVariantSelection(f"LOD{level}")
            with variants.GetVariantEditContext():
                pattern = names["mesh"] + ("" if level == 0 else f"_lod{level}")
                _author_parts(stage, prim_path, lod, pattern, skel, expression, material_paths)
        variants.SetVariantSelection("LOD0")
    lo, hi = posed_bounds(extent_body or body)
    UsdGeom.ModelAPI(root.GetPrim()).SetExtentsHint(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)),
                                                                    Gf.Vec3f(*map(float, hi))]))
    return root


def _author_parts(stage, prim_path: str, body, pattern: str, skel, expression, material_paths: dict) -> None:
    """The body's parts as skinned meshes ``<prim>/<pattern.format(part)>``, with the face's blend
    shapes on the parts that carry head vertices, bound to their part's material."""
    for part, joints, weights in zip(body.parts, body.joints, body.weights):
        # a textured part carries its UVs whichever material it binds (its own, or a shared look)
        mesh = _skinned_mesh(stage, f"{prim_path}/{pattern.format(part=part.name)}", part, joints, weights,
                             skel, with_uv=part.texture is not None and part.uv is not None)
        if expression:
            binding = UsdSkel.BindingAPI(mesh.GetPrim())
            rows, offsets = body.expression_rows(part.name)
            sparse_blend_shapes(stage, mesh, binding, [n for n, _ in expression], offsets, rows)
        material = UsdShade.Material(stage.GetPrimAtPath(material_paths[part.name]))
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)


def _skinned_mesh(stage, path: str, part, joints: np.ndarray, weights: np.ndarray, skel, *, with_uv: bool):
    """A part as a UsdGeom.Mesh bound to ``skel`` with its joint indices and weights (``with_uv``: its
    UVs as ``primvars:st``)."""
    mesh = UsdGeom.Mesh.Define(stage, path)
    points = part.positions.astype(np.float32)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(part.triangles), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(part.triangles.astype(np.int32).ravel()))
    mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(part.normals.astype(np.float32)))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, points.min(axis=0))),
                                         Gf.Vec3f(*map(float, points.max(axis=0)))]))
    if with_uv:
        st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
        st.Set(Vt.Vec2fArray.FromNumpy(part.uv.astype(np.float32)))
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    k = joints.shape[1]
    binding.CreateJointIndicesPrimvar(False, k).Set(Vt.IntArray.FromNumpy(joints.astype(np.int32).ravel()))
    binding.CreateJointWeightsPrimvar(False, k).Set(Vt.FloatArray.FromNumpy(weights.astype(np.float32).ravel()))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    return mesh


def expression_shape_name(channel: str) -> str:
    """The BlendShape prim / token name of a face channel: an ARKit shape keeps its name
    (``eyeBlinkLeft``), a resting-expression channel becomes ``expr_brows_down``."""
    return channel if channel in ARKIT_SHAPES else "expr_" + channel.replace("-", "_")


def sparse_blend_shapes(stage, mesh, binding, names: list[str], offsets: np.ndarray,
                        rows: np.ndarray | None = None) -> list[str]:
    """BlendShapes under ``mesh``, one per name whose offsets (k, 3) for the mesh's k points move
    any point (only those points are stored), bound with ``skel:blendShapes``; returns the names used.
    With ``rows`` (m,), ``offsets`` (S, m, 3) are the offsets at those points only (the others stay)."""
    offsets = np.asarray(offsets, dtype=np.float64)
    rows = np.arange(offsets.shape[1]) if rows is None else np.asarray(rows, dtype=np.int64)
    moving = np.abs(offsets).max(axis=2) > 0  # (S, m)
    used, paths = [], []
    for shape_name, shape_offsets, shape_moving in zip(names, offsets, moving):
        hit = np.flatnonzero(shape_moving)
        if not len(hit):
            continue
        shape = UsdSkel.BlendShape.Define(stage, f"{mesh.GetPath()}/{shape_name}")
        shape.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(shape_offsets[hit].astype(np.float32)))
        shape.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(rows[hit].astype(np.int32)))
        used.append(shape_name)
        paths.append(shape.GetPath())
    if used:
        binding.CreateBlendShapesAttr(used)
        binding.CreateBlendShapeTargetsRel().SetTargets(paths)
    return used


def write_blend_shapes(stage, prim_path: str, body, shapes) -> list[str]:
    """Face blend shapes on the body's head (a body written by :func:`write_body_usd` without a name).

    ``shapes`` is a sequence of ``(name, head_rows (m,), offsets (m, 3) metres)``: offsets of
    head-model vertices. Each becomes a ``UsdSkel.BlendShape`` under every part of ``<prim>`` that
    carries head vertices (skin, eyes, teeth). Weights go on a SkelAnimation (``blendShapes`` = the
    returned names, in order), each in [0, 1] (:func:`check_blend_shape_weights`; a shape that must
    move both ways is two shapes, as the crowd stage's ``_pos`` / ``_neg``). Returns the shape names."""
    n = len(body.head_index)
    dense = np.zeros((len(shapes), n, 3))
    for k, (_, head_rows, offsets) in enumerate(shapes):
        dense[k, np.asarray(head_rows)] = np.asarray(offsets, dtype=np.float64)
    names = [name for name, _, _ in shapes]
    for part in body.parts:
        rows = body.head_rows(part.name)
        if not (rows >= 0).any():
            continue
        mesh = stage.GetPrimAtPath(f"{prim_path}/{part.name}")
        per_point = np.where((rows >= 0)[None, :, None], dense[:, np.maximum(rows, 0)], 0.0)
        sparse_blend_shapes(stage, mesh, UsdSkel.BindingAPI(mesh), names, per_point)
    return names


def write_character_usd(path: str | os.PathLike, body, *, name: str = "Character") -> Path:
    """A standalone stage (``.usda``/``.usdc``) holding one body, textures as PNG beside it."""
    path = Path(path)
    if path.suffix not in (".usda", ".usdc", ".usd"):
        raise CrowdgenError(f"USD file must end in .usda, .usdc or .usd, got {path.name!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    textures, files = texture_files(body.parts, path.stem, folder="")  # ./<stem>_<part>.png beside the stage
    for rel, data in files.items():
        write_atomic(path.parent / Path(rel).name, data)
    stage = metric_stage()
    root = write_body_usd(stage, f"/{name}", body, texture_paths=textures, time_samples=True)
    stage.SetDefaultPrim(root.GetPrim())
    stage.SetStartTimeCode(0)  # the pose (if any) is sampled at time 0
    stage.SetEndTimeCode(0)
    stage.GetRootLayer().Export(str(path))
    return path


