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
from typing import Mapping

import numpy as np

from crowdgen.body.skeleton import quaternions
from crowdgen.errors import CrowdgenError
from crowdgen.export.parts import texture_wraps, write_atomic



def _matrices(m: np.ndarray):
    from pxr import Vt

    return Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(np.swapaxes(m, 1, 2), dtype=np.float64))


def _material(stage, path: str, colour, texture: str | None, wrap: str = "clamp"):
    """A UsdPreviewSurface with a base colour, or a texture read through ``st`` (the stage writer's)."""
    from crowdgen.export.usd import _define_material

    return _define_material(stage, path, texture, colour, wrap)


def check_blend_shape_weights(weights) -> np.ndarray:
    """``weights`` as float32 after checking each is a number in [0, 1]: the range of
    Blender's shape-key sliders (it clamps imported values to it) and of game engines'
    blend-shape / morph-target weights. Signed or larger coefficients are split into
    shapes of their own (``crowdgen.export.usd.encode_blend_shape_weights``)."""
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
    from pxr import UsdSkel, Vt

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
                   skel_name: str | None = None, time_samples: bool = False):
    """Author ``body`` at ``prim_path`` (see the module docstring); returns the SkelRoot.

    ``material_paths`` maps part names to existing Material prims to bind (shared
    looks of a crowd); parts without one get a material under ``<prim>/Looks``,
    textured when ``texture_paths`` gives the part an image asset path (relative
    to the layer). ``name`` names the children after a character (:func:`prim_names`);
    ``blend_shapes`` (names, weights) go on the SkelAnimation; ``extent_body`` (default
    ``body``) gives the SkelRoot's extentsHint; ``skel_name`` overrides the Skeleton's
    name (a skeleton that a referenced asset defines); ``time_samples`` authors the pose at
    time 0 as well (:func:`write_skeleton`: what Blender reads). Caller sets the stage's up axis (Y)
    and metersPerUnit (1).
    """
    from pxr import Gf, Sdf, UsdGeom, UsdShade, UsdSkel, Vt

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
    for part, joints, weights in zip(body.parts, body.joints, body.weights):
        name = part.name
        mesh = UsdGeom.Mesh.Define(stage, f"{prim_path}/{names['mesh'].format(part=name)}")
        points = part.positions.astype(np.float32)
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(part.triangles), 3, dtype=np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(part.triangles.astype(np.int32).ravel()))
        mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(part.normals.astype(np.float32)))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, points.min(axis=0))),
                                             Gf.Vec3f(*map(float, points.max(axis=0)))]))
        texture = texture_paths.get(name) if part.texture is not None else None
        if texture is not None:
            st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                         UsdGeom.Tokens.vertex)
            st.Set(Vt.Vec2fArray.FromNumpy(part.uv.astype(np.float32)))
        binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
        binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
        k = joints.shape[1]
        binding.CreateJointIndicesPrimvar(False, k).Set(Vt.IntArray.FromNumpy(joints.astype(np.int32).ravel()))
        binding.CreateJointWeightsPrimvar(False, k).Set(Vt.FloatArray.FromNumpy(weights.astype(np.float32).ravel()))
        binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
        if expression:
            _expression_shapes(stage, mesh, binding, body.expression_targets(name), [n for n, _ in expression])
        if name in material_paths:
            material = UsdShade.Material(stage.GetPrimAtPath(material_paths[name]))
            if not material:
                raise CrowdgenError(f"no Material prim at {material_paths[name]}")
        else:
            material = _material(stage, f"{prim_path}/{names['material'].format(part=name)}", part.base_colour,
                                 texture, "repeat" if texture_wraps(part) else "clamp")
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    lo, hi = posed_bounds(extent_body or body)
    UsdGeom.ModelAPI(root.GetPrim()).SetExtentsHint(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)),
                                                                    Gf.Vec3f(*map(float, hi))]))
    return root


def posed_bounds(body) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) corners of the body in its pose (the skinned parts; the rest mesh for ``rest``)."""
    parts = body.posed_parts() if body.params.pose != "rest" else body.parts
    points = np.concatenate([p.positions for p in parts])
    return points.min(axis=0), points.max(axis=0)


def expression_shape_name(channel: str) -> str:
    """The BlendShape prim / token name of a resting-expression channel (``expr_brows_down``)."""
    return "expr_" + channel.replace("-", "_")


def _expression_shapes(stage, mesh, binding, targets: np.ndarray, names: list[str]) -> None:
    """BlendShapes under ``mesh`` for the channels that move any of its points (sparse offsets)."""
    from pxr import UsdSkel, Vt

    used, paths = [], []
    for shape_name, offsets in zip(names, targets):
        hit = np.flatnonzero(np.abs(offsets).max(axis=1) > 0)
        if not len(hit):
            continue
        shape = UsdSkel.BlendShape.Define(stage, f"{mesh.GetPath()}/{shape_name}")
        shape.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(offsets[hit].astype(np.float32)))
        shape.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(hit.astype(np.int32)))
        used.append(shape_name)
        paths.append(shape.GetPath())
    if used:
        binding.CreateBlendShapesAttr(used)
        binding.CreateBlendShapeTargetsRel().SetTargets(paths)


def write_blend_shapes(stage, prim_path: str, body, shapes) -> list[str]:
    """Face blend shapes on the body's head: the shared-head-on-shared-body path.

    ``shapes`` is a sequence of ``(name, head_rows (m,), offsets (m, 3) metres)``
    — offsets of head-model vertices, as the head asset of blend-shape mode uses.
    Each becomes a ``UsdSkel.BlendShape`` under every part of ``<prim>`` that
    carries head vertices (skin, eyes, teeth), bound with ``skel:blendShapes``.
    Weights go on a SkelAnimation (``blendShapes`` = the returned names, in order;
    for a posed body, on ``<prim>/Pose``), each in [0, 1] (:func:`check_blend_shape_weights`;
    a shape that must move both ways is two shapes, ``+offsets`` and ``−offsets``, as the
    crowd stage's ``_pos`` / ``_neg``). Returns the shape names.
    """
    from pxr import UsdSkel, Vt

    names = [name for name, _, _ in shapes]
    n = len(body.head_index)
    for part in body.parts:
        rows = body.head_rows(part.name)
        if not (rows >= 0).any():
            continue
        mesh = stage.GetPrimAtPath(f"{prim_path}/{part.name}")
        binding = UsdSkel.BindingAPI(mesh)
        used, targets = [], []
        for name, head_rows, offsets in shapes:
            slot = np.full(n, -1)
            slot[np.asarray(head_rows)] = np.arange(len(head_rows))
            hit = np.flatnonzero((rows >= 0) & (slot[np.maximum(rows, 0)] >= 0))
            if not len(hit):
                continue
            shape = UsdSkel.BlendShape.Define(stage, f"{mesh.GetPath()}/{name}")
            shape.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(
                np.asarray(offsets, dtype=np.float32)[slot[rows[hit]]]))
            shape.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(hit.astype(np.int32)))
            used.append(name)
            targets.append(shape.GetPath())
        binding.CreateBlendShapesAttr(used)
        binding.CreateBlendShapeTargetsRel().SetTargets(targets)
    return names


def write_character_usd(path: str | os.PathLike, body, *, name: str = "Character") -> Path:
    """A standalone stage (``.usda``/``.usdc``) holding one body, textures as PNG beside it."""
    from crowdgen.export.usd import metric_stage

    path = Path(path)
    if path.suffix not in (".usda", ".usdc", ".usd"):
        raise CrowdgenError(f"USD file must end in .usda, .usdc or .usd, got {path.name!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    textures = {}
    for part in body.parts:
        if part.texture is not None:
            from crowdgen.body.gltf import _png

            file = path.with_name(f"{path.stem}_{part.name}.png")
            write_atomic(file, _png(part.texture))
            textures[part.name] = f"./{file.name}"
    stage = metric_stage()
    root = write_body_usd(stage, f"/{name}", body, texture_paths=textures, time_samples=True)
    stage.SetDefaultPrim(root.GetPrim())
    stage.SetStartTimeCode(0)  # the pose (if any) is sampled at time 0
    stage.SetEndTimeCode(0)
    stage.GetRootLayer().Export(str(path))
    return path


def validation_errors(path: str | os.PathLike) -> list[str]:
    """Errors and warnings of the ``pxr.UsdValidation`` validators ``usdchecker`` runs
    (usdz-only ones skipped), as ``"validator: message"`` strings."""
    from pxr import Usd, UsdValidation

    registry = UsdValidation.ValidationRegistry()
    names = [m.name for m in registry.GetAllValidatorMetadata()
             if not m.isSuite and "UsdzValidators" not in list(m.GetKeywords())]
    context = UsdValidation.ValidationContext(list(registry.GetOrLoadValidatorsByName(sorted(names))))
    stage = Usd.Stage.Open(str(path))
    bad = (UsdValidation.ValidationErrorType.Error, UsdValidation.ValidationErrorType.Warn)
    return sorted(f"{e.GetValidator().GetMetadata().name if e.GetValidator() else '?'}: {e.GetMessage()}"
                  for e in context.Validate(stage) if e.GetType() in bad)
