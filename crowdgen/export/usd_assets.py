"""Blend-shape mode: the shared head (and body) asset whose blend shapes are the region PCA bases.

A character of a blend-shape stage references the asset and carries only its weights (every
weight in [0, 1]: :func:`encode_blend_shape_weights`), its skin texture and, with bodies, its
own skeleton, pose and body below the neck.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from pxr import Gf, Kind, Usd, UsdGeom, UsdShade, UsdSkel, Vt

from crowdgen.body.face_joints import face_weights
from crowdgen.body.model import BodyParams, build_body, load_body_model
from crowdgen.errors import CrowdgenError
from crowdgen.export.character import StageCharacter
from crowdgen.export.usd_skel import check_blend_shape_weights, write_body_usd, write_skeleton
from crowdgen.export.usd_stage import (bind_material, define_material, define_mesh, gf_matrix, set_custom_data,
                                       skel_root_stage)
from crowdgen.face.macro import Macro
from crowdgen.face.regions import REGIONS
from crowdgen.mesh.face import PARTS
from crowdgen.mesh.part import METRES_PER_UNIT

#: Blend-shape mode authors every weight in [0, 1] (Blender's shape-key slider range, the
#: convention of game engines): θ's geometry coefficient ``v[r, c]`` (population SDs, either
#: sign) drives two shapes, ``r{r}_c{c:02d}_pos`` with offsets ``+s · sdev · basis`` and
#: ``_neg`` with ``−s · sdev · basis``, weights ``max(v, 0) / s`` and ``max(−v, 0) / s``.
#: ``s`` is this many SDs unless a character of the stage goes further on that component
#: (then its |v| rounded up to a whole SD): nothing is ever clamped.
BLEND_SHAPE_SCALE = 6.0
#: Suffixes of the two shapes of a coefficient and their signs.
BLEND_SHAPE_SIGNS = (("pos", 1.0), ("neg", -1.0))


def blend_shape_scales(model, thetas: Sequence[np.ndarray] = (), base: float = BLEND_SHAPE_SCALE) -> np.ndarray:
    """(regions, components) scale ``s`` of every coefficient's pair of shapes, in SDs:
    ``base``, raised to ``ceil(max |v|)`` where a θ of ``thetas`` goes beyond it, so every
    weight ``|v| / s`` is in [0, 1]. A θ with a NaN or infinite coefficient is refused."""
    scales = np.full((len(REGIONS), model.n_components), float(base))
    for theta in thetas:
        v, _ = model.split_theta(theta)
        if not np.isfinite(v).all():
            raise CrowdgenError("θ holds a NaN or infinite geometry coefficient: no blend-shape weight for it")
        scales = np.maximum(scales, np.ceil(np.abs(v)))
    return scales


def encode_blend_shape_weights(v: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Weights in [0, 1] of coefficients ``v`` (regions, components), in the order of
    :attr:`HeadAsset.shape_names`: for each coefficient its ``_pos`` then its ``_neg`` weight."""
    v, scales = np.asarray(v, dtype=np.float64), np.asarray(scales, dtype=np.float64)
    if v.shape != scales.shape:
        raise CrowdgenError(f"{v.shape} coefficients for {scales.shape} blend-shape scales")
    if not np.isfinite(v).all() or (np.abs(v) > scales).any():
        worst = float(np.nanmax(np.abs(v) / scales)) if np.isfinite(v).all() else float("nan")
        raise CrowdgenError(f"a geometry coefficient is beyond its blend-shape scale (|v| / s = {worst:.3g}): "
                            "the stage's scales come from blend_shape_scales over its characters")
    pairs = np.stack([np.maximum(v, 0.0), np.maximum(-v, 0.0)], axis=-1) / scales[..., None]
    return pairs.ravel().astype(np.float32)


def decode_blend_shape_weights(weights: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """The coefficients ``v`` (regions, components) back from :func:`encode_blend_shape_weights`'s
    weights: ``v = s · (w_pos − w_neg)``."""
    scales = np.asarray(scales, dtype=np.float64)
    pairs = np.asarray(weights, dtype=np.float64).reshape(*scales.shape, 2)
    return scales * (pairs[..., 0] - pairs[..., 1])


class HeadAsset:
    """The shared head: a SkelRoot with one joint and per-part meshes whose blend
    shapes are the region PCA geometry bases, two shapes per (region, component).

    Coefficient ``v[r, c]`` (θ's, in SDs) drives ``r{r}_c{c:02d}_pos``, offsets
    ``+s · basis[:, c] · sdev[c]`` (metres), and ``r{r}_c{c:02d}_neg``, offsets
    ``−s · basis[:, c] · sdev[c]``, with weights ``max(v, 0) / s`` and ``max(−v, 0) / s``,
    all in [0, 1] (``s`` = ``scales[r, c]``, :func:`blend_shape_scales`). The skinned
    points are ``mean + basis @ (v_r · sdev)`` — ``model.decode_geometry(θ)``.
    """

    def __init__(self, model, scales: np.ndarray | None = None):
        self.model = model
        m = model.n_components
        self.scales = blend_shape_scales(model) if scales is None else np.asarray(scales, dtype=np.float64)
        if self.scales.shape != (len(REGIONS), m) or not (self.scales > 0).all():
            raise CrowdgenError(f"blend-shape scales must be ({len(REGIONS)}, {m}) positive numbers")
        self.coefficient_names = [f"r{r}_c{c:02d}" for r in range(len(REGIONS)) for c in range(m)]
        self.shape_names = [f"{n}_{suffix}" for n in self.coefficient_names for suffix, _ in BLEND_SHAPE_SIGNS]
        n = len(model.v0)
        mean = np.empty((n, 3))
        region_of = np.empty(n, dtype=np.int64)
        slot = np.empty(n, dtype=np.int64)  # row of a vertex in its region's basis
        offsets = []
        for r in range(len(REGIONS)):
            idx = model.arrays[f"pca_geom_index_{r}"]
            mean[idx] = model.arrays[f"pca_geom_mean_{r}"].astype(np.float64).reshape(-1, 3)
            region_of[idx], slot[idx] = r, np.arange(len(idx))
            basis = model.arrays[f"pca_geom_basis_{r}"].astype(np.float64)
            sdev = model.arrays[f"pca_geom_sdev_{r}"].astype(np.float64)
            offsets.append((basis * sdev).reshape(len(idx), 3, m) * METRES_PER_UNIT)  # (n_r, 3, m): one SD
        self.mean_dm = mean  # the PCA mean head (decimetres, head-model rows)
        self.sources = {}  # head-model row of each vertex of a part
        self.parts = []  # (part, mean points m, triangles, uv, [(shape, vertices, offsets m, coefficient, ±s)])
        for pname, index in PARTS:
            src, uv, tris = model.part_mesh(index)
            shapes = []
            for r in np.unique(region_of[src]):
                k = np.flatnonzero(region_of[src] == r)
                block = offsets[r][slot[src[k]]]  # (len(k), 3, m)
                for c in range(m):
                    for suffix, sign in BLEND_SHAPE_SIGNS:
                        scale = sign * float(self.scales[r, c])
                        shapes.append((f"r{r}_c{c:02d}_{suffix}", k, block[:, :, c] * scale, f"r{r}_c{c:02d}", scale))
            self.sources[pname] = src
            self.parts.append((pname, mean[src] * METRES_PER_UNIT, tris, uv, shapes))

    def weights(self, theta: np.ndarray) -> np.ndarray:
        """Blend-shape weights of one character, in :attr:`shape_names` order, all in [0, 1]."""
        v, _ = self.model.split_theta(theta)
        return encode_blend_shape_weights(v, self.scales)

    def stage(self):
        """The head asset stage: ``/Head`` SkelRoot (default prim), ``/Head/Skel``, meshes."""
        stage, _ = skel_root_stage("/Head")
        skel = UsdSkel.Skeleton.Define(stage, "/Head/Skel")
        skel.CreateJointsAttr(["root"])
        skel.CreateBindTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1.0)]))
        skel.CreateRestTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1.0)]))
        UsdSkel.BindingAPI.Apply(skel.GetPrim())
        self.author_meshes(stage, "/Head", skel.GetPath())
        return stage

    def author_meshes(self, stage, root: str, skel_path, influences: dict | None = None,
                      geom_bind: np.ndarray | None = None, prefix: str = "") -> None:
        """``<root>/<prefix><part>`` meshes at the mean head with their blend shapes, bound
        to ``skel_path``: rigidly to its one joint, or with per-vertex ``influences``
        ({part: (joints (k, 4), weights (k, 4))}) and ``geom_bind`` (4×4, column vectors).
        ``skel_path`` None: the meshes name no skeleton (they inherit their SkelRoot's binding, and a
        character that references one of them on its own binds it to its skeleton)."""
        for pname, points, tris, uv, shapes in self.parts:
            path = f"{root}/{prefix}{pname}"
            mesh = define_mesh(stage, path, points, tris, uv, None)
            binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
            if skel_path is not None:
                binding.CreateSkeletonRel().SetTargets([skel_path])
            if influences is None:
                binding.CreateJointIndicesPrimvar(True, 1).Set(Vt.IntArray([0]))
                binding.CreateJointWeightsPrimvar(True, 1).Set(Vt.FloatArray([1.0]))
            else:
                joints, weights = influences[pname]
                binding.CreateJointIndicesPrimvar(False, joints.shape[1]).Set(
                    Vt.IntArray.FromNumpy(joints.astype(np.int32).ravel()))
                binding.CreateJointWeightsPrimvar(False, joints.shape[1]).Set(
                    Vt.FloatArray.FromNumpy(weights.astype(np.float32).ravel()))
            binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0) if geom_bind is None else gf_matrix(geom_bind))
            targets = []
            for sname, k, offs, coefficient, scale in shapes:
                shape = UsdSkel.BlendShape.Define(stage, f"{path}/{sname}")
                shape.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(offs.astype(np.float32)))
                shape.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(k.astype(np.int32)))
                set_custom_data(shape.GetPrim(), {"coefficient": coefficient, "scale": scale})
                targets.append(shape.GetPath())
            binding.CreateBlendShapesAttr([s[0] for s in shapes])
            binding.CreateBlendShapeTargetsRel().SetTargets(targets)

    def author_instance(self, stage, root: str, ch: StageCharacter, textures: dict[str, str],
                        shared_materials: dict, asset_path: str) -> None:
        """``<root>/<name>_head`` referencing the asset, with the character's weights and skin material."""
        if ch.theta is None:
            raise CrowdgenError(f"character {ch.name!r} has no θ for blend-shape mode")
        head_path = f"{root}/{ch.name}_head"
        head = stage.DefinePrim(head_path)
        head.GetReferences().AddReference(asset_path)
        anim = UsdSkel.Animation.Define(stage, f"{head_path}/Anim")
        anim.CreateBlendShapesAttr(self.shape_names)

        weights = Vt.FloatArray.FromNumpy(check_blend_shape_weights(self.weights(ch.theta)))
        attr = anim.CreateBlendShapeWeightsAttr()
        attr.Set(weights)
        attr.Set(weights, 0.0)  # a time sample: what Blender's importer reads as shape-key values
        skel = stage.OverridePrim(f"{head_path}/Skel")
        UsdSkel.BindingAPI.Apply(skel).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
        UsdGeom.Scope.Define(stage, f"{root}/Looks")
        skin = next(p for p in ch.parts if p.name == "skin")
        skin_mat = define_material(stage, f"{root}/Looks/{ch.name}_skin_mat", textures.get("skin"),
                                    skin.base_colour)
        for pname, *_ in self.parts:
            mesh = stage.OverridePrim(f"{head_path}/{pname}")
            bind_material(mesh, skin_mat if pname == "skin" else shared_materials[pname])


class BodyAsset:
    """The shared body asset of blend-shape mode with bodies (``body.usdc``).

    ``/Body`` (SkelRoot, default prim) holds ``Skel`` — the game-engine rig, bound at a
    reference body (default macro, mean head, rest pose; the root's ``skel:skeleton``) — and the
    head meshes ``head_skin``, ``head_eyes``, ``head_teeth`` at the PCA mean head with the face blend
    shapes of :class:`HeadAsset` (shapes ``r{r}_c{c:02d}_pos`` / ``_neg``, weights in [0, 1]
    that give back θ's ``v[r, c]`` as ``s · (w_pos − w_neg)``) and the rig's skin weights of
    the head vertices. The heavy part of a character (800 shapes) is authored once.

    A character (its component layer) authors its own skeleton ``<name>_skel`` (its fitted bind and
    rest transforms), a ``<name>_pose`` SkelAnimation (its pose and blend-shape weights), the body
    below the neck (``<name>_skin`` without the head, garments; the seam ring stays, so the head
    meets it), and its head meshes ``<name>_head_skin``, ``_head_eyes``, ``_head_teeth``, each a
    reference to one head mesh of the asset (so the name carries the character through importers
    that name objects after the mesh prim), bound to its skeleton, with the ``geomBindTransform``
    that stands the head-model head on its body, and its materials. Baked, the head is the
    character's synthesized head on its body, as in mesh mode.
    """

    def __init__(self, model, body_model=None, scales: np.ndarray | None = None):
        self.head = HeadAsset(model, scales)
        self.shape_names = self.head.shape_names
        body_model = body_model or load_body_model()
        self.reference = build_body(Macro(), BodyParams(), self.head.mean_dm, 0, face_model=model, model=body_model)
        a = body_model.arrays
        rows = {p: body_model.head_index[src] for p, src in self.head.sources.items()}
        # the rig's weights of the head vertices, with the jaw's and eyes' share (as every body has)
        self.influences = {p: face_weights(model, self.head.sources[p], a["joints"][r], a["weights"][r],
                                           self.reference.joint_names, self.head.mean_dm)
                           for p, r in rows.items()}

    @staticmethod
    def head_bind(body) -> np.ndarray:
        """The head meshes' geomBindTransform on ``body`` (head-model frame → body frame)."""
        m = np.eye(4)
        m[:3, 3] = np.asarray(body.offset_dm, dtype=np.float64) * METRES_PER_UNIT
        return m

    def stage(self):
        """The asset stage: ``/Body`` SkelRoot (default prim, bound to ``/Body/Skel``), the head meshes."""
        stage, root = skel_root_stage("/Body")
        Usd.ModelAPI(root.GetPrim()).SetKind(Kind.Tokens.component)
        skel = write_skeleton(stage, "/Body", self.reference)
        # bound at the root (inherited): a mesh referenced on its own names nothing outside itself
        UsdSkel.BindingAPI.Apply(root.GetPrim()).CreateSkeletonRel().SetTargets([skel.GetPath()])
        self.head.author_meshes(stage, "/Body", None, self.influences, self.head_bind(self.reference),
                                prefix="head_")
        return stage

    def author_instance(self, stage, root: str, ch: StageCharacter, textures: dict[str, str],
                        shared_materials: dict, asset_path: str) -> None:
        """The character at SkelRoot ``root``: its own skeleton, body below the neck, pose and
        weights and materials, and its head meshes ``<name>_head_<part>``, each referencing the
        asset's ``/Body/head_<part>``."""
        if ch.theta is None:
            raise CrowdgenError(f"character {ch.name!r} has no θ for blend-shape mode")
        UsdGeom.Scope.Define(stage, f"{root}/Looks")
        body = ch.body
        write_body_usd(stage, root, body.without_head(), {p: str(m.GetPath()) for p, m in shared_materials.items()},
                       textures, name=ch.name, blend_shapes=(self.shape_names, self.head.weights(ch.theta)),
                       extent_body=body, time_samples=True)
        skel_path = f"{root}/{ch.name}_skel"
        skin_mat = UsdShade.Material(stage.GetPrimAtPath(f"{root}/Looks/{ch.name}_skin_mat"))
        bind = gf_matrix(self.head_bind(body))
        for pname, *_ in self.head.parts:
            mesh = stage.DefinePrim(f"{root}/{ch.name}_head_{pname}")
            mesh.GetReferences().AddReference(asset_path, f"/Body/head_{pname}")
            binding = UsdSkel.BindingAPI.Apply(mesh)
            binding.CreateSkeletonRel().SetTargets([skel_path])
            binding.CreateGeomBindTransformAttr().Set(bind)
            bind_material(mesh, skin_mat if pname == "skin" else shared_materials[pname])
