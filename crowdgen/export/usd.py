"""USD export (usd-core): a single face and a crowd scene.

Stages are Y up, ``metersPerUnit = 1`` (parts are in metres), default prim ``/World``.
A character is an Xform of kind *component* whose mesh prims are named
``<name>_skin``, ``<name>_eyes``, ``<name>_teeth`` so the character survives DCC
importers that merge an Xform into its mesh (Blender). Its customData holds a
``crowdgen`` dictionary, read with keypaths such as ``prim.GetCustomDataByKey(
"crowdgen:impressions")``; the keys are listed in :data:`CUSTOM_DATA_KEYS` and
``docs/usd.md``.

The other USD modules: ``usd_stage`` (authoring and saving helpers), ``usd_skel`` (a rigged
body as UsdSkel), ``usd_assets`` (the shared blend-shape head and body), ``usd_check``
(validation and reading stages back).
"""
from __future__ import annotations

import hashlib
import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np
from pxr import Gf, Kind, Usd, UsdGeom, UsdSkel, Vt

from crowdgen.errors import CrowdgenError, unknown_name
from crowdgen.export.character import StageCharacter, box_matrix, box_mesh, look_at
from crowdgen.export.obj import check_stem
from crowdgen.export.usd_assets import BodyAsset, HeadAsset, blend_shape_scales
from crowdgen.export.usd_skel import LOOP_START, write_body_usd
from crowdgen.export.usd_stage import (MODES, TEXTURE_DIR, author_character_meshes, bind_material, check_format,
                                       define_material, define_mesh, gf_matrix, new_stage, save_stage, set_custom_data,
                                       texture_files)
from crowdgen.fileio import png_bytes, prim_name
from crowdgen.mesh.part import MeshPart, srgb_to_linear

#: Keys of the ``crowdgen`` customData dictionary on a character prim (stable).
CUSTOM_DATA_KEYS = ("impressions", "seed", "scores", "identityDistance", "lambda", "theta",
                    "group", "role", "iterations", "body", "reached", "strength", "levels", "expression")
HEAD_ASSET_STEM = "head"
BODY_ASSET_STEM = "body"
#: Parts whose looks a crowd shares (one look per distinct texture: the eyes of one iris colour);
#: every other part's look is per character.
SHARED_PARTS = ("eyes", "teeth")


# --------------------------------------------------------------- one face
def write_face_usd(parts: Sequence[MeshPart], path: str | os.PathLike, name: str = "face",
                   custom_data: dict | None = None) -> list[Path]:
    """A single-face stage at ``path`` (``.usda``, ``.usdc`` or ``.usdz``).

    ``/World/<name>`` is a component Xform with ``<name>_skin/_eyes/_teeth``
    meshes and UsdPreviewSurface materials; textures go to ``<name>_<part>.png`` beside
    the stage (the names ``export_obj`` uses; inside the package for usdz). ``custom_data``
    is stored under the ``crowdgen`` customData key (``"crowdgen:"`` prefixes accepted).
    Returns the files written.
    """
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    check_format(fmt)
    check_stem(name)
    name = prim_name(name)
    stage = new_stage()
    prim = UsdGeom.Xform.Define(stage, f"/World/{name}").GetPrim()
    Usd.ModelAPI(prim).SetKind(Kind.Tokens.component)
    set_custom_data(prim, custom_data)
    textures, files = texture_files(parts, name, folder="")
    author_character_meshes(stage, f"/World/{name}", name, parts, textures)
    return save_stage(stage, path.parent, path.stem, fmt, files)


# ------------------------------------------------------------- the scene


def _author_environment(stage, template) -> list[np.ndarray]:
    """``/World/Environment`` boxes of a scene template; returns their world corners."""
    env = UsdGeom.Xform.Define(stage, "/World/Environment")
    Usd.ModelAPI(env.GetPrim()).SetKind(Kind.Tokens.group)
    UsdGeom.Scope.Define(stage, "/World/Environment/Looks")
    corners_all, materials = [], {}
    for box in getattr(template, "boxes", ()):
        corners, tris = box_mesh(box.size)
        xf = UsdGeom.Xform.Define(stage, f"/World/Environment/{box.name}")
        xf.AddTransformOp().Set(gf_matrix(box_matrix(box.center, box.yaw)))
        mesh = define_mesh(stage, f"/World/Environment/{box.name}/{box.name}_mesh", corners, tris, None, None)
        mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(
            Vt.Vec3fArray([tuple(float(c) for c in srgb_to_linear(box.colour))]))
        key = tuple(round(float(c), 4) for c in box.colour)
        if key not in materials:
            materials[key] = define_material(stage, f"/World/Environment/Looks/colour_{len(materials)}", None, key)
        bind_material(mesh.GetPrim(), materials[key])
        m = box_matrix(box.center, box.yaw)
        corners_all.append(corners @ m[:3, :3].T + m[:3, 3])
    return corners_all


def _author_camera(stage, points: np.ndarray, focal: float = 35.0, aperture: float = 36.0) -> None:
    """``/World/Camera`` in front of the scene, raised, framing every point."""
    lo, hi = points.min(0), points.max(0)
    centre = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 0.5)
    half_fov = math.atan(aperture / (2 * focal))
    distance = 1.1 * radius / math.sin(half_fov)
    direction = np.array([0.0, 0.45, 1.0]) / np.linalg.norm([0.0, 0.45, 1.0])
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.AddTransformOp().Set(gf_matrix(look_at(centre + distance * direction, centre)))
    cam.CreateFocalLengthAttr(focal)
    cam.CreateHorizontalApertureAttr(aperture)
    cam.CreateVerticalApertureAttr(aperture * 9 / 16)

    cam.CreateClippingRangeAttr(Gf.Vec2f(0.05, float(distance + 4 * radius)))


def _shared_looks(characters: Sequence[StageCharacter]):
    """The looks of :data:`SHARED_PARTS` (eyes, teeth): one per distinct texture and colour, in
    character order, named ``shared_<part>`` (then ``shared_<part>_2`` …: eyes of another iris
    colour). Returns ``({stem: (part, texture path or None, colour)}, {character: {part: stem}},
    {texture path: PNG bytes})``; each texture is written once."""
    looks, chosen, files, seen = {}, {}, {}, {}
    for ch in characters:
        chosen[ch.name] = {}
        for part in ch.parts:
            if part.name not in SHARED_PARTS:
                continue
            digest = None if part.texture is None else hashlib.sha256(
                np.ascontiguousarray(part.texture).tobytes() + str(part.texture.shape).encode()).hexdigest()
            key = (part.name, digest, tuple(round(float(c), 6) for c in part.base_colour))
            if key not in seen:
                n = sum(k[0] == part.name for k in seen)
                stem = f"shared_{part.name}" + (f"_{n + 1}" if n else "")
                rel = None
                if part.texture is not None:
                    rel = f"./{TEXTURE_DIR}/{stem}.png"  # relative to the stage, as every texture
                    files[rel] = png_bytes(part.texture)
                seen[key] = stem
                looks[stem] = (part.name, rel, part.base_colour)
            chosen[ch.name][part.name] = seen[key]
    return looks, chosen, files


def write_scene_usd(characters: Sequence[StageCharacter], out_dir: str | os.PathLike, *, template=None,
                    fmt: str = "usda", mode: str = "mesh", model=None, stem: str = "scene",
                    custom_data: dict | None = None) -> list[Path]:
    """The crowd stage ``out_dir/<stem>.<fmt>`` with its textures (and shared asset).

    ``characters`` are authored in the order given (callers pass recipe order, not
    completion order). A character with a ``body`` is a UsdSkel character standing on
    its spawn point; one without is a bare head, lifted to head height. ``mode="blendshapes"``
    needs ``model`` and each character's ``theta``: every character then references the
    shared asset (``body.usdc``: the rig and the head with the face blend shapes; for bare
    heads ``head.usdc``) and carries its own blend-shape weights and skin texture.
    """
    with_body = _check_scene(characters, fmt, mode)
    looks, shared_of, files = _shared_looks(characters)
    texture_paths = {}
    for ch in characters:
        shared_paths = {part: looks[stem][1] for part, stem in shared_of[ch.name].items()}
        texture_paths[ch.name], char_files = texture_files(ch.parts, ch.name, shared_paths)
        files.update(char_files)
    layers = {}
    asset = None
    if mode == "blendshapes":
        if model is None:
            raise CrowdgenError("blend-shape mode needs the face model")
        scales = blend_shape_scales(model, [c.theta for c in characters if c.theta is not None])
        asset = BodyAsset(model, scales=scales) if with_body else HeadAsset(model, scales)
        layers[BODY_ASSET_STEM if with_body else HEAD_ASSET_STEM] = asset.stage()
    asset_path = f"./{BODY_ASSET_STEM if with_body else HEAD_ASSET_STEM}.usdc"

    def author(root_path: Path):
        stage = new_stage(root_path)
        set_custom_data(stage.GetPrimAtPath("/World"), custom_data)
        points = _author_environment(stage, template)
        group = UsdGeom.Xform.Define(stage, "/World/Characters")
        Usd.ModelAPI(group.GetPrim()).SetKind(Kind.Tokens.group)
        UsdGeom.Scope.Define(stage, "/World/Looks")
        look_materials = {stem: define_material(stage, f"/World/Looks/{stem}_mat", rel, colour)
                          for stem, (_, rel, colour) in looks.items()}
        for ch in characters:
            shared_materials = {part: look_materials[stem] for part, stem in shared_of[ch.name].items()}
            _author_character(stage, ch, with_body, asset, asset_path, texture_paths[ch.name], shared_materials)
            m = ch.matrix
            points.append(ch.bounds() @ m[:3, :3].T + m[:3, 3])
        if asset is not None or with_body:  # poses and weights are sampled at time 0, loops after it
            loops = [c.clips[0] for c in characters if c.clips and asset is None]
            stage.SetStartTimeCode(0)
            stage.SetEndTimeCode(max((LOOP_START + c.n_frames - 1 for c in loops), default=0))
            if loops:
                stage.SetTimeCodesPerSecond(loops[0].fps)
        _author_camera(stage, np.concatenate(points) if points else np.zeros((1, 3)))
        return stage

    return save_stage(author, Path(out_dir), stem, fmt, files, layers)


def _check_scene(characters: Sequence[StageCharacter], fmt: str, mode: str) -> bool:
    """Refuse a format, mode or character list a stage cannot hold; returns whether the characters have bodies."""
    check_format(fmt)
    if mode not in MODES:
        raise unknown_name("USD mode", mode, MODES)
    names = [c.name for c in characters]
    if len(set(names)) != len(names):
        raise CrowdgenError("character names in a stage must be unique")
    with_body = {c.body is not None for c in characters}
    if len(with_body) > 1:
        raise CrowdgenError("either every character of a stage has a body or none has")
    return with_body == {True}


def _author_character(stage, ch: StageCharacter, with_body: bool, asset, asset_path: str, textures: dict[str, str],
                      shared_materials: dict) -> None:
    """``/World/Characters/<name>``: a component placed on its spawn point with its customData, holding
    a reference to the blend-shape asset, its UsdSkel body, or its head meshes."""
    root = f"/World/Characters/{ch.name}"
    xf = (UsdSkel.Root if with_body else UsdGeom.Xform).Define(stage, root)
    prim = xf.GetPrim()
    Usd.ModelAPI(prim).SetKind(Kind.Tokens.component)
    m = ch.matrix
    xf.AddTranslateOp().Set(tuple(float(x) for x in m[:3, 3]))
    xf.AddRotateYOp().Set(float(ch.yaw))
    set_custom_data(prim, ch.custom_data)
    if asset is not None:
        asset.author_instance(stage, root, ch, textures, shared_materials, asset_path)
    elif with_body:
        _author_body(stage, root, ch, textures, shared_materials)
    else:
        author_character_meshes(stage, root, ch.name, ch.parts, textures, shared_materials)


def _author_body(stage, root: str, ch: StageCharacter, textures: dict[str, str], shared_materials: dict) -> None:
    """Mesh mode: the character's whole body as UsdSkel under its SkelRoot ``root``
    (``<name>_skel``, ``<name>_pose``, ``<name>_<part>`` meshes, ``Looks/<name>_<part>_mat``)."""
    UsdGeom.Scope.Define(stage, f"{root}/Looks")
    write_body_usd(stage, root, ch.body, {p: str(m.GetPath()) for p, m in shared_materials.items()}, textures,
                   name=ch.name, time_samples=True, lods=ch.lods, clips=ch.clips)
