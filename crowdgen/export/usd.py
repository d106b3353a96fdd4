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

import dataclasses
import hashlib
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from pxr import Gf, Kind, Usd, UsdGeom, UsdShade, UsdSkel, Vt

from crowdgen.errors import CrowdgenError, unknown_name
from crowdgen.export.character import StageCharacter, box_matrix, box_mesh, character_matrix, look_at
from crowdgen.export.obj import check_stem
from crowdgen.export.usd_assets import BodyAsset, HeadAsset, blend_shape_scales
from crowdgen.export.usd_skel import LOOP_START, write_body_usd
from crowdgen.export.usd_stage import (MODES, TEXTURE_DIR, author_character_meshes, bind_material, check_format,
                                       define_material, define_mesh, export_layer, gf_matrix, metric_stage,
                                       move_into_place, new_stage, package_usdz, save_stage, set_custom_data,
                                       texture_files)
from crowdgen.fileio import png_bytes, prim_name, write_files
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
    """The looks of :data:`SHARED_PARTS` (eyes, teeth) of bare heads: one per distinct texture and
    colour (:func:`shared_look`). Returns ``({stem: (part, texture path or None, colour)},
    {character: {part: stem}}, {texture path: PNG bytes})``; each texture is written once."""
    looks, chosen, files = {}, {}, {}
    for ch in characters:
        chosen[ch.name] = {}
        for part in ch.parts:
            if part.name in SHARED_PARTS:
                look, png = shared_look(part)
                if png is not None:
                    files[look.texture] = png
                looks[look.stem] = (look.part, look.texture, look.colour)
                chosen[ch.name][part.name] = look.stem
    return dict(sorted(looks.items())), chosen, files


def write_scene_usd(characters: Sequence[StageCharacter], out_dir: str | os.PathLike, *, template=None,
                    fmt: str = "usda", mode: str = "mesh", model=None, stem: str = "scene",
                    custom_data: dict | None = None) -> list[Path]:
    """The crowd stage ``out_dir/<stem>.<fmt>`` with its textures (and shared assets).

    ``characters`` are authored in the order given (callers pass recipe order, not
    completion order). Characters with a ``body`` are UsdSkel characters standing on their
    spawn points, each its own component layer ``characters/<name>.usdc`` that the stage loads
    as a payload (:class:`CrowdStageWriter`, which a build feeds one character at a time).
    Characters without a body are bare heads, lifted to head height and authored in the stage
    itself. ``mode="blendshapes"`` needs ``model`` and each character's ``theta``: every
    character then references the shared asset (``body.usdc``: the head with the face blend
    shapes; for bare heads ``head.usdc``) and carries its own blend-shape weights and skin texture.
    """
    with_body = _check_scene(characters, fmt, mode)
    if with_body:
        scales = None
        if mode == "blendshapes":
            if model is None:
                raise CrowdgenError("blend-shape mode needs the face model")
            scales = blend_shape_scales(model, [c.theta for c in characters if c.theta is not None])
        with CrowdStageWriter(out_dir, fmt=fmt, mode=mode, model=model, scales=scales, stem=stem) as writer:
            for ch in characters:
                writer.add(ch)
            return writer.finish(template, custom_data)
    return _write_head_stage(characters, Path(out_dir), template, fmt, mode, model, stem, custom_data)


#: Component layers of a crowd's characters (``characters/<name>.usdc``) and its shared assets
#: (``assets/looks.usdc``: the looks every character references), relative to the stage.
COMPONENT_DIR = "characters"
ASSET_DIR = "assets"
LOOKS_LAYER = f"{ASSET_DIR}/looks.usdc"


def _from_component(path: str) -> str:
    """A stage-relative asset path (``./textures/x.png``) as written in a layer one folder down."""
    return "../" + path[2:] if path.startswith("./") else path


@dataclass(frozen=True)
class SharedLook:
    """A look every character showing it shares (eyes of one iris colour, the teeth): ``stem`` names
    it after its content (``shared_<part>_<digest>``), so characters made apart agree on it."""

    part: str
    stem: str
    texture: str | None  # stage-relative PNG path (./textures/<stem>.png), or None for a plain colour
    colour: tuple


def shared_look(part: MeshPart) -> tuple[SharedLook, bytes | None]:
    """The shared look of an eyes or teeth part and its PNG bytes (None without a texture)."""
    png = None if part.texture is None else png_bytes(part.texture)
    colour = tuple(round(float(c), 6) for c in part.base_colour)
    digest = hashlib.sha256((png or b"") + repr(colour).encode()).hexdigest()[:12]
    stem = f"shared_{part.name}_{digest}"
    return SharedLook(part.name, stem, None if png is None else f"./{TEXTURE_DIR}/{stem}.png", colour), png


@dataclass
class ComponentLayer:
    """A character's component layer as bytes: what :meth:`CrowdStageWriter.add_layer` writes
    (made by :func:`component_layer`, in a worker process where a build has several)."""

    name: str
    files: dict[str, bytes]  # stage-relative path (characters/<name>.usdc, textures/…) → bytes
    looks: tuple[SharedLook, ...]  # the shared looks it references (their PNGs are in ``files``)
    position: tuple[float, float, float]
    yaw: float
    custom_data: dict
    bounds: np.ndarray  # (2, 3) local corners
    loop_frames: int = 0  # its idle loop's frame count (0: none)
    fps: float | None = None


def _write_looks(looks, folder: Path) -> None:
    """``folder/assets/looks.usdc``: ``/Looks/<stem>_mat`` of each shared look, in stem order."""
    stage = metric_stage()
    scope = UsdGeom.Scope.Define(stage, "/Looks")
    stage.SetDefaultPrim(scope.GetPrim())
    for look in sorted(looks, key=lambda look: look.stem):
        define_material(stage, f"/Looks/{look.stem}_mat", None if look.texture is None else
                        _from_component(look.texture), look.colour)
    (folder / ASSET_DIR).mkdir(parents=True, exist_ok=True)
    export_layer(stage, folder / LOOKS_LAYER)


def component_layer(ch: StageCharacter, asset: BodyAsset | None = None) -> ComponentLayer:
    """A body character's component layer ``characters/<name>.usdc`` (default prim ``/<name>``:
    SkelRoot, kind component, its customData, skeleton, pose, meshes, its own looks, the ``LOD``
    variant set in mesh mode; ``asset``: the shared :class:`BodyAsset` of blend-shape mode) and its
    textures, as bytes. It is authored in a scratch folder beside a looks layer of its own shared
    looks, so its references resolve while it is written."""
    if ch.body is None:
        raise CrowdgenError(f"character {ch.name!r} has no body: a crowd stage of components needs bodies")
    files: dict[str, bytes] = {}
    shared: dict[str, SharedLook] = {}
    for part in ch.parts:
        if part.name in SHARED_PARTS:
            look, png = shared_look(part)
            shared[part.name] = look
            if png is not None:
                files[look.texture[2:]] = png
    paths, textures_bytes = texture_files(ch.parts, ch.name, {p: "shared" for p in shared})
    files.update((rel[2:] if rel.startswith("./") else rel, data) for rel, data in textures_bytes.items())
    textures = {p: _from_component(rel) for p, rel in paths.items() if p not in shared}
    rel = f"{COMPONENT_DIR}/{ch.name}.usdc"
    loop = ch.clips[0] if ch.clips and asset is None else None
    with tempfile.TemporaryDirectory(prefix="crowdgen-layer-") as scratch:
        scratch = Path(scratch)
        _write_looks(shared.values(), scratch)
        (scratch / COMPONENT_DIR).mkdir()
        stage = metric_stage(scratch / rel)
        root = f"/{ch.name}"
        prim = UsdSkel.Root.Define(stage, root).GetPrim()
        stage.SetDefaultPrim(prim)
        Usd.ModelAPI(prim).SetKind(Kind.Tokens.component)
        set_custom_data(prim, ch.custom_data)
        UsdGeom.Scope.Define(stage, f"{root}/Looks")
        materials = {}
        for part, look in shared.items():
            material = UsdShade.Material.Define(stage, f"{root}/Looks/{ch.name}_{part}_mat")
            material.GetPrim().GetReferences().AddReference(f"../{LOOKS_LAYER}", f"/Looks/{look.stem}_mat")
            material.GetPrim().SetInstanceable(True)  # identical in every character: one prototype
            materials[part] = material
        if asset is not None:
            asset.author_instance(stage, root, ch, textures, materials, f"../{BODY_ASSET_STEM}.usdc")
        else:
            write_body_usd(stage, root, ch.body, {p: str(m.GetPath()) for p, m in materials.items()}, textures,
                           name=ch.name, time_samples=True, lods=ch.lods, clips=ch.clips)
        _set_time_codes(stage, [loop] if loop is not None else [])
        stage.GetRootLayer().Save()
        del stage, prim, materials
        files[rel] = (scratch / rel).read_bytes()
    return ComponentLayer(ch.name, files, tuple(shared.values()), tuple(float(x) for x in ch.position),
                          float(ch.yaw), ch.custom_data, np.asarray(ch.bounds()),
                          loop.n_frames if loop is not None else 0, loop.fps if loop is not None else None)


class CrowdStageWriter:
    """A crowd stage of bodies, written one character at a time, so a build holds one character
    in memory, never the crowd.

    :meth:`add` writes a character's component layer (:func:`component_layer`; :meth:`add_layer`
    takes one made elsewhere, e.g. in a worker) and its textures, and keeps only its placement;
    :meth:`finish` writes the stage: ``/World/Characters/<name>`` placed on its spawn point
    (translate, rotateY, extentsHint, the same customData, so a crowd tool reads them without
    loading) with the layer as its **payload**, and moves everything into ``out_dir``. Eyes and
    teeth looks are shared: one Material per distinct texture and colour in ``assets/looks.usdc``
    (named after its content, :func:`shared_look`), referenced by each character as
    ``Looks/<name>_<part>_mat`` and marked ``instanceable`` (they are identical: one prototype).
    Skinned meshes are never instanced (each is fitted to its own body). Use it as a context
    manager: leaving without :meth:`finish` (an error) removes everything written.
    """

    def __init__(self, out_dir: str | os.PathLike, *, fmt: str = "usda", mode: str = "mesh", model=None,
                 scales: np.ndarray | None = None, stem: str = "scene", asset: BodyAsset | None = None):
        check_format(fmt)
        if mode not in MODES:
            raise unknown_name("USD mode", mode, MODES)
        self.out, self.fmt, self.mode, self.stem = Path(out_dir), fmt, mode, stem
        self.out.mkdir(parents=True, exist_ok=True)
        self.staging = Path(tempfile.mkdtemp(prefix=".usd-staging-", dir=self.out))
        (self.staging / COMPONENT_DIR).mkdir()
        self.files: set[str] = set()  # written, relative to the stage
        self.looks: dict[str, SharedLook] = {}  # stem → look
        self.placed: dict[str, ComponentLayer] = {}  # name → its layer, files dropped
        self.asset = None
        if mode == "blendshapes":
            if model is None and asset is None:
                raise CrowdgenError("blend-shape mode needs the face model")
            self.asset = asset or BodyAsset(model, scales=scales)
            export_layer(self.asset.stage(), self.staging / f"{BODY_ASSET_STEM}.usdc")
            self.files.add(f"{BODY_ASSET_STEM}.usdc")

    def __enter__(self) -> "CrowdStageWriter":
        return self

    def __exit__(self, *exc) -> None:
        shutil.rmtree(self.staging, ignore_errors=True)

    def add(self, ch: StageCharacter) -> None:
        """Write one character's component layer and textures; keep only its placement."""
        if ch.name in self.placed:
            raise CrowdgenError("character names in a stage must be unique")
        self.add_layer(component_layer(ch, self.asset))

    def add_layer(self, layer: ComponentLayer) -> None:
        """Write a component layer's files (a shared look's texture once); keep its placement."""
        if layer.name in self.placed:
            raise CrowdgenError("character names in a stage must be unique")
        shared = {look.texture[2:] for look in layer.looks if look.texture is not None}
        fresh = {rel: data for rel, data in layer.files.items()  # a shared look's texture once (named by content)
                 if not (rel in shared and rel in self.files)}
        write_files(self.staging, fresh)
        self.files.update(fresh)
        for look in layer.looks:
            self.looks.setdefault(look.stem, look)
        self.placed[layer.name] = dataclasses.replace(layer, files={})

    def finish(self, template=None, custom_data: dict | None = None, order: Sequence[str] | None = None
               ) -> list[Path]:
        """Write the looks and the stage (payloads to the component layers; characters in ``order``,
        default the order added), package a usdz, move it all into place."""
        if self.looks:
            _write_looks(self.looks.values(), self.staging)
            self.files.add(LOOKS_LAYER)
        placed = [self.placed[name] for name in (order if order is not None else self.placed)]
        layer_ext = "usdc" if self.fmt == "usdz" else self.fmt
        root_path = self.staging / f"{self.stem}.{layer_ext}"
        stage = new_stage(root_path, Usd.Stage.LoadNone)  # the payloads stay closed while authoring
        set_custom_data(stage.GetPrimAtPath("/World"), custom_data)
        points = _author_environment(stage, template)
        group = UsdGeom.Xform.Define(stage, "/World/Characters")
        Usd.ModelAPI(group.GetPrim()).SetKind(Kind.Tokens.group)
        for layer in placed:
            xf = UsdSkel.Root.Define(stage, f"/World/Characters/{layer.name}")
            prim = xf.GetPrim()
            Usd.ModelAPI(prim).SetKind(Kind.Tokens.component)
            m = character_matrix(layer.position, layer.yaw, 0.0)
            xf.AddTranslateOp().Set(tuple(float(x) for x in m[:3, 3]))
            xf.AddRotateYOp().Set(layer.yaw)
            set_custom_data(prim, layer.custom_data)
            bounds = layer.bounds
            UsdGeom.ModelAPI(prim).SetExtentsHint(Vt.Vec3fArray([Gf.Vec3f(*map(float, bounds[0])),
                                                                  Gf.Vec3f(*map(float, bounds[1]))]))
            prim.GetPayloads().AddPayload(f"./{COMPONENT_DIR}/{layer.name}.usdc")
            points.append(bounds @ m[:3, :3].T + m[:3, 3])
        stage.SetStartTimeCode(0)
        stage.SetEndTimeCode(max((LOOP_START + c.loop_frames - 1 for c in placed if c.loop_frames), default=0))
        fps = [c.fps for c in placed if c.fps is not None]
        if fps:
            stage.SetTimeCodesPerSecond(fps[0])
        _author_camera(stage, np.concatenate(points) if points else np.zeros((1, 3)))
        stage.GetRootLayer().Save()
        del stage
        if self.fmt == "usdz":
            package = package_usdz(root_path)
            return move_into_place(self.staging, self.out, [package.name])
        return move_into_place(self.staging, self.out, sorted(self.files) + [root_path.name])


def _set_time_codes(stage, loops: Sequence) -> None:
    """Start 0 (the built pose), end the last loop frame, and the loops' frame rate (a component
    layer's rate must equal the stage's, or USD rescales its time samples)."""
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(max((LOOP_START + c.n_frames - 1 for c in loops), default=0))
    if loops:
        stage.SetTimeCodesPerSecond(loops[0].fps)


def _write_head_stage(characters: Sequence[StageCharacter], out_dir: Path, template, fmt: str, mode: str, model,
                      stem: str, custom_data: dict | None) -> list[Path]:
    """A stage of bare heads (the API's characters without bodies), authored in the stage itself."""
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
        asset = HeadAsset(model, blend_shape_scales(model, [c.theta for c in characters if c.theta is not None]))
        layers[HEAD_ASSET_STEM] = asset.stage()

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
            _author_character(stage, ch, asset, f"./{HEAD_ASSET_STEM}.usdc", texture_paths[ch.name],
                              shared_materials)
            m = ch.matrix
            points.append(ch.bounds() @ m[:3, :3].T + m[:3, 3])
        if asset is not None:  # weights are sampled at time 0
            stage.SetStartTimeCode(0)
            stage.SetEndTimeCode(0)
        _author_camera(stage, np.concatenate(points) if points else np.zeros((1, 3)))
        return stage

    return save_stage(author, out_dir, stem, fmt, files, layers)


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


def _author_character(stage, ch: StageCharacter, asset, asset_path: str, textures: dict[str, str],
                      shared_materials: dict) -> None:
    """``/World/Characters/<name>`` of a bare head: a component placed above its spawn point with its
    customData, holding a reference to the blend-shape head asset or its head meshes."""
    root = f"/World/Characters/{ch.name}"
    xf = UsdGeom.Xform.Define(stage, root)
    prim = xf.GetPrim()
    Usd.ModelAPI(prim).SetKind(Kind.Tokens.component)
    m = ch.matrix
    xf.AddTranslateOp().Set(tuple(float(x) for x in m[:3, 3]))
    xf.AddRotateYOp().Set(float(ch.yaw))
    set_custom_data(prim, ch.custom_data)
    if asset is not None:
        asset.author_instance(stage, root, ch, textures, shared_materials, asset_path)
    else:
        author_character_meshes(stage, root, ch.name, ch.parts, textures, shared_materials)
