"""USD export (usd-core): a single face, a crowd scene, the shared blend-shape head, validation.

Stages are Y up, ``metersPerUnit = 1`` (parts are in metres), default prim ``/World``.
A character is an Xform of kind *component* whose mesh prims are named
``<name>_skin``, ``<name>_eyes``, ``<name>_teeth`` so the character survives DCC
importers that merge an Xform into its mesh (Blender). Its customData holds a
``crowdgen`` dictionary, read with keypaths such as ``prim.GetCustomDataByKey(
"crowdgen:impressions")``; the keys are listed in :data:`CUSTOM_DATA_KEYS` and
``docs/usd.md``.

Everything is authored in a fixed order from sorted inputs, textures are PNGs
encoded by PIL, and files are written to a staging folder and renamed into place,
so the same input gives byte-identical files.
"""
from __future__ import annotations

import io
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
from PIL import Image

from crowdgen.errors import CrowdgenError
from crowdgen.export.parts import PARTS, MeshPart, srgb_to_linear, texture_wraps

FORMATS = ("usda", "usdc", "usdz")
MODES = ("mesh", "blendshapes")
#: Keys of the ``crowdgen`` customData dictionary on a character prim (stable).
CUSTOM_DATA_KEYS = ("impressions", "seed", "scores", "identityDistance", "lambda", "theta",
                    "group", "role", "iterations", "body")
#: A head-only character Xform sits this far above its spawn point: the hm08 head is
#: modelled at 0.58–0.85 m above the origin, the body's feet about 0.86 m below it.
#: (A character with a body stands on its spawn point: its soles are at y = 0.)
HEAD_ORIGIN_HEIGHT = 0.86
ROUGHNESS = 0.6
HEAD_ASSET_STEM = "head"
BODY_ASSET_STEM = "body"
TEXTURE_DIR = "textures"
#: Parts whose looks a crowd shares (one look per distinct texture: the eyes of one iris colour);
#: every other part's look is per character.
SHARED_PARTS = ("eyes", "teeth")
#: Blend-shape mode authors every weight in [0, 1] (Blender's shape-key slider range, the
#: convention of game engines): θ's geometry coefficient ``v[r, c]`` (population SDs, either
#: sign) drives two shapes, ``r{r}_c{c:02d}_pos`` with offsets ``+s · sdev · basis`` and
#: ``_neg`` with ``−s · sdev · basis``, weights ``max(v, 0) / s`` and ``max(−v, 0) / s``.
#: ``s`` is this many SDs unless a character of the stage goes further on that component
#: (then its |v| rounded up to a whole SD): nothing is ever clamped.
BLEND_SHAPE_SCALE = 6.0
#: Suffixes of the two shapes of a coefficient and their signs.
BLEND_SHAPE_SIGNS = (("pos", 1.0), ("neg", -1.0))


def _pxr():
    try:
        from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdShade, UsdSkel, UsdUtils, Vt
    except ImportError as exc:  # pragma: no cover - usd-core is a dependency
        raise CrowdgenError("USD export needs the usd-core package (pip install usd-core)") from exc
    return Gf, Kind, Sdf, Usd, UsdGeom, UsdShade, UsdSkel, UsdUtils, Vt


def check_format(fmt: str) -> str:
    if fmt not in FORMATS:
        from crowdgen.errors import unknown_name

        raise unknown_name("USD format", fmt, FORMATS)
    return fmt


def png_bytes(image: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(buffer, format="PNG")
    return buffer.getvalue()


# --------------------------------------------------------------- authoring
def metric_stage(path: Path | None = None):
    """A new stage, Y up, in metres: in memory, or a new layer file at ``path``."""
    _, _, _, Usd, UsdGeom, *_ = _pxr()
    stage = Usd.Stage.CreateNew(str(path)) if path is not None else Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    return stage


def _skel_root_stage(root_path: str):
    """An in-memory :func:`metric_stage` whose default prim is a SkelRoot at ``root_path``."""
    UsdSkel = _pxr()[6]
    stage = metric_stage()
    root = UsdSkel.Root.Define(stage, root_path)
    stage.SetDefaultPrim(root.GetPrim())
    return stage, root


def _new_stage(path: Path | None = None):
    _, Kind, _, Usd, UsdGeom, *_ = _pxr()
    stage = metric_stage(path)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    Usd.ModelAPI(world.GetPrim()).SetKind(Kind.Tokens.assembly)
    return stage


def _extent(points: np.ndarray):
    Vt = _pxr()[-1]
    return Vt.Vec3fArray.FromNumpy(np.stack([points.min(0), points.max(0)]).astype(np.float32))


def _define_mesh(stage, path: str, points: np.ndarray, triangles: np.ndarray, uv: np.ndarray | None,
                 normals: np.ndarray | None):
    """A triangle mesh prim with vertex normals and a vertex ``primvars:st``."""
    _, _, Sdf, _, UsdGeom, _, _, _, Vt = _pxr()
    mesh = UsdGeom.Mesh.Define(stage, path)
    points = np.asarray(points, dtype=np.float32)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(triangles), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(triangles, dtype=np.int32).ravel()))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateExtentAttr(_extent(points))
    if normals is not None:
        mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(normals, dtype=np.float32)))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    if uv is not None:
        st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                     UsdGeom.Tokens.vertex)
        st.Set(Vt.Vec2fArray.FromNumpy(np.asarray(uv, dtype=np.float32)))
    return mesh


def _define_material(stage, path: str, texture: str | None, colour: Sequence[float], wrap: str = "clamp"):
    """UsdPreviewSurface, its diffuse colour from a UsdUVTexture of ``texture`` when given
    (``wrap``: the texture's wrapS/wrapT, ``clamp`` or ``repeat``)."""
    Gf, _, Sdf, _, _, UsdShade, _, _, _ = _pxr()
    material = UsdShade.Material.Define(stage, path)
    surface = UsdShade.Shader.Define(stage, f"{path}/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(ROUGHNESS)
    surface.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    diffuse = surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    if texture is None:
        diffuse.Set(Gf.Vec3f(*(float(c) for c in srgb_to_linear(colour))))
    else:
        reader = UsdShade.Shader.Define(stage, f"{path}/StReader")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
        image = UsdShade.Shader.Define(stage, f"{path}/Texture")
        image.CreateIdAttr("UsdUVTexture")
        image.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(texture))
        image.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
        image.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set(wrap)
        image.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set(wrap)
        image.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
        image.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        diffuse.ConnectToSource(image.ConnectableAPI(), "rgb")
    surface.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    return material


def _bind(prim, material) -> None:
    UsdShade = _pxr()[5]
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material)


def _set_custom_data(prim, data: dict | None) -> None:
    """Store ``data`` as the ``crowdgen`` customData dictionary (keys given as
    ``"crowdgen:seed"`` or ``"seed"`` both land at keypath ``crowdgen:seed``)."""
    if data:
        plain = {(k[len("crowdgen:"):] if k.startswith("crowdgen:") else k): v for k, v in data.items()}
        prim.SetCustomDataByKey("crowdgen", _usd_value(plain))


def _usd_value(value):
    """Plain Python values for customData (numpy scalars → float/int, dicts sorted)."""
    if isinstance(value, dict):
        return {str(k): _usd_value(value[k]) for k in sorted(value)}
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, (list, tuple)):
        return [_usd_value(v) for v in value]
    return str(value)


def _texture_files(parts: Sequence[MeshPart], name: str, shared: dict[str, str] | None = None,
                   folder: str = TEXTURE_DIR) -> tuple[dict[str, str], dict[str, bytes]]:
    """Relative texture path per part and the PNG bytes to write (skin per character,
    other textured parts shared when ``shared`` names them)."""
    paths, files = {}, {}
    for part in parts:
        if part.texture is None:
            continue
        if shared and part.name in shared:
            paths[part.name] = shared[part.name]
            continue
        rel = f"./{folder}/{name}_{part.name}.png" if folder else f"./{name}_{part.name}.png"
        paths[part.name] = rel
        files[rel] = png_bytes(part.texture)
    return paths, files


def _author_character_meshes(stage, root: str, name: str, parts: Sequence[MeshPart],
                             textures: dict[str, str], materials: dict[str, object] | None = None) -> None:
    """``<root>/<name>_<part>`` meshes with materials under ``<root>/Looks``."""
    UsdGeom = _pxr()[4]
    UsdGeom.Scope.Define(stage, f"{root}/Looks")
    for part in parts:
        mesh = _define_mesh(stage, f"{root}/{name}_{part.name}", part.positions, part.triangles, part.uv,
                            part.normals)
        material = (materials or {}).get(part.name)
        if material is None:
            material = _define_material(stage, f"{root}/Looks/{name}_{part.name}_mat", textures.get(part.name),
                                        part.base_colour, "repeat" if texture_wraps(part) else "clamp")
        _bind(mesh.GetPrim(), material)


# ------------------------------------------------------------------ saving
def _export_layer(stage, path: Path) -> None:
    """Export the root layer to ``path`` (format from the suffix)."""
    if not stage.GetRootLayer().Export(str(path)):
        raise CrowdgenError("USD could not write the stage", where=str(path))


def _move_into_place(staging: Path, out: Path, names: Sequence[str]) -> list[Path]:
    written = []
    for rel in names:
        target = out / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(staging / rel, target)
        written.append(target)
    return written


def _write_files(folder: Path, files: dict[str, bytes]) -> None:
    for rel, data in sorted(files.items()):
        target = folder / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)


def _save_stage(stage, out_dir: Path, stem: str, fmt: str, files: dict[str, bytes],
                layers: dict[str, object] | None = None) -> list[Path]:
    """Write the stage (``stem.fmt``), its texture files and extra layers into ``out_dir``.

    ``stage`` is an in-memory stage or a callable ``(root_path) -> stage`` that
    authors the stage at its final path once ``layers`` (as usdc) and ``files`` are
    staged, so references resolve while it is authored. For ``usdz`` the root layer
    is written as usdc and packaged with every dependency by
    ``UsdUtils.CreateNewUsdzPackage``; only the ``.usdz`` is kept.
    """
    UsdUtils = _pxr()[7]
    check_format(fmt)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".usd-staging-", dir=out_dir))
    try:
        _write_files(staging, files)
        for lstem, lstage in sorted((layers or {}).items()):
            _export_layer(lstage, staging / f"{lstem}.usdc")
        layer_ext = "usdc" if fmt == "usdz" else fmt
        root = staging / f"{stem}.{layer_ext}"
        if callable(stage):
            authored = stage(root)
            authored.GetRootLayer().Save()
            del authored
        else:
            _export_layer(stage, root)
        if fmt == "usdz":
            package = staging / f"{stem}.usdz"
            if not UsdUtils.CreateNewUsdzPackage(str(root), str(package)):
                raise CrowdgenError("USD could not package the stage as usdz", where=str(package))
            _zero_zip_times(package)
            return _move_into_place(staging, out_dir, [package.name])
        names = sorted(files) + [f"{s}.usdc" for s in sorted(layers or {})] + [root.name]
        return _move_into_place(staging, out_dir, names)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _zero_zip_times(path: Path) -> None:
    """Set every zip entry's DOS date/time to 1980-01-01 00:00 in place (fixed-size fields,
    so the usdz 64-byte data alignment is kept): packages of equal input are byte-identical."""
    import struct

    data = bytearray(path.read_bytes())
    eocd = data.rfind(b"PK\x05\x06")
    if eocd < 0:
        raise CrowdgenError("usdz package has no zip directory", where=str(path))
    count, _, cd_offset = struct.unpack_from("<HII", data, eocd + 10)
    pos = cd_offset
    for _ in range(count):
        if data[pos:pos + 4] != b"PK\x01\x02":
            raise CrowdgenError("usdz package has a malformed zip directory", where=str(path))
        n, m, k = struct.unpack_from("<HHH", data, pos + 28)
        local = struct.unpack_from("<I", data, pos + 42)[0]
        struct.pack_into("<HH", data, pos + 12, 0, 0x21)
        struct.pack_into("<HH", data, local + 10, 0, 0x21)
        pos += 46 + n + m + k
    path.write_bytes(bytes(data))


def prim_name(name: str) -> str:
    """A valid USD prim identifier for ``name`` (other characters become ``_``)."""
    import re

    out = re.sub(r"[^A-Za-z0-9_]", "_", name)
    return out if out and not out[0].isdigit() else f"_{out}"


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
    from crowdgen.export.obj import check_stem

    _, Kind, _, Usd, UsdGeom, *_ = _pxr()
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    check_format(fmt)
    check_stem(name)
    name = prim_name(name)
    stage = _new_stage()
    prim = UsdGeom.Xform.Define(stage, f"/World/{name}").GetPrim()
    Usd.ModelAPI(prim).SetKind(Kind.Tokens.component)
    _set_custom_data(prim, custom_data)
    textures, files = _texture_files(parts, name, folder="")
    _author_character_meshes(stage, f"/World/{name}", name, parts, textures)
    return _save_stage(stage, path.parent, path.stem, fmt, files)


# ------------------------------------------------------------- the scene
@dataclass
class StageCharacter:
    """One character of a scene stage."""

    name: str
    parts: list[MeshPart]  # local coordinates, metres (from ``face_parts``)
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)  # spawn point on the floor, metres
    yaw: float = 0.0  # degrees about +Y; 0 faces +Z
    custom_data: dict = field(default_factory=dict)
    theta: np.ndarray | None = None  # needed in blend-shape mode
    body: object | None = None  # a crowdgen.body.Body; then ``parts`` are the body's parts

    @property
    def matrix(self) -> np.ndarray:
        """The character's placement (a body stands on its point, a bare head is lifted)."""
        return character_matrix(self.position, self.yaw, 0.0 if self.body is not None else HEAD_ORIGIN_HEIGHT)

    def bounds(self) -> np.ndarray:
        """(2, 3) local corners of the character as it stands (posed body, or the head parts)."""
        if self.body is not None:
            from crowdgen.body.usd import posed_bounds

            return np.array(posed_bounds(self.body))
        lo = np.min([p.positions.min(0) for p in self.parts], axis=0)
        hi = np.max([p.positions.max(0) for p in self.parts], axis=0)
        return np.array([lo, hi])


def character_matrix(position: Sequence[float], yaw: float, lift: float = HEAD_ORIGIN_HEIGHT) -> np.ndarray:
    """4×4 column-vector transform of a character: rotate about Y, then translate
    (``lift`` metres above ``position``)."""
    c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
    m = np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])
    m[:3, 3] = np.asarray(position, dtype=np.float64) + (0.0, lift, 0.0)
    return m


def box_mesh(size: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """(8, 3) corners and (12, 3) outward counter-clockwise triangles of a box centred at 0."""
    corners = (np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij")).reshape(3, -1).T - 0.5) * size
    quads = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]])
    tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    return corners, tris


def box_matrix(center: Sequence[float], yaw: float) -> np.ndarray:
    return character_matrix(center, yaw, 0.0)


def _gf_matrix(m: np.ndarray):
    Gf = _pxr()[0]
    return Gf.Matrix4d(*[float(x) for x in m.T.ravel()])  # USD matrices are row-vector (transposed)


def _author_environment(stage, template) -> list[np.ndarray]:
    """``/World/Environment`` boxes of a scene template; returns their world corners."""
    _, Kind, Sdf, Usd, UsdGeom, _, _, _, Vt = _pxr()
    env = UsdGeom.Xform.Define(stage, "/World/Environment")
    Usd.ModelAPI(env.GetPrim()).SetKind(Kind.Tokens.group)
    UsdGeom.Scope.Define(stage, "/World/Environment/Looks")
    corners_all, materials = [], {}
    for box in getattr(template, "boxes", ()):
        corners, tris = box_mesh(box.size)
        xf = UsdGeom.Xform.Define(stage, f"/World/Environment/{box.name}")
        xf.AddTransformOp().Set(_gf_matrix(box_matrix(box.center, box.yaw)))
        mesh = _define_mesh(stage, f"/World/Environment/{box.name}/{box.name}_mesh", corners, tris, None, None)
        mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(
            Vt.Vec3fArray([tuple(float(c) for c in srgb_to_linear(box.colour))]))
        key = tuple(round(float(c), 4) for c in box.colour)
        if key not in materials:
            materials[key] = _define_material(stage, f"/World/Environment/Looks/colour_{len(materials)}", None, key)
        _bind(mesh.GetPrim(), materials[key])
        m = box_matrix(box.center, box.yaw)
        corners_all.append(corners @ m[:3, :3].T + m[:3, 3])
    return corners_all


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """4×4 column-vector camera-to-world transform (USD cameras look down −Z, +Y up)."""
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross((0.0, 1.0, 0.0), back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, up, back, eye
    return m


def _author_camera(stage, points: np.ndarray, focal: float = 35.0, aperture: float = 36.0) -> None:
    """``/World/Camera`` in front of the scene, raised, framing every point."""
    _, _, _, _, UsdGeom, *_ = _pxr()
    lo, hi = points.min(0), points.max(0)
    centre = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 0.5)
    half_fov = math.atan(aperture / (2 * focal))
    distance = 1.1 * radius / math.sin(half_fov)
    direction = np.array([0.0, 0.45, 1.0]) / np.linalg.norm([0.0, 0.45, 1.0])
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.AddTransformOp().Set(_gf_matrix(look_at(centre + distance * direction, centre)))
    cam.CreateFocalLengthAttr(focal)
    cam.CreateHorizontalApertureAttr(aperture)
    cam.CreateVerticalApertureAttr(aperture * 9 / 16)
    from pxr import Gf

    cam.CreateClippingRangeAttr(Gf.Vec2f(0.05, float(distance + 4 * radius)))


def _shared_looks(characters: Sequence[StageCharacter]):
    """The looks of :data:`SHARED_PARTS` (eyes, teeth): one per distinct texture and colour, in
    character order, named ``shared_<part>`` (then ``shared_<part>_2`` …: eyes of another iris
    colour). Returns ``({stem: (part, texture path or None, colour)}, {character: {part: stem}},
    {texture path: PNG bytes})``; each texture is written once."""
    import hashlib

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
                    rel = f"{TEXTURE_DIR}/{stem}.png"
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
    its spawn point; one without is a bare head (the earlier layout). ``mode="blendshapes"``
    needs ``model`` and each character's ``theta``: every character then references the
    shared asset (``body.usdc``: the rig and the head with the face blend shapes; for bare
    heads ``head.usdc``) and carries its own blend-shape weights and skin texture.
    """
    _, Kind, _, Usd, UsdGeom, _, UsdSkel, *_ = _pxr()
    check_format(fmt)
    if mode not in MODES:
        from crowdgen.errors import unknown_name

        raise unknown_name("USD mode", mode, MODES)
    names = [c.name for c in characters]
    if len(set(names)) != len(names):
        raise CrowdgenError("character names in a stage must be unique")
    with_body = {c.body is not None for c in characters}
    if len(with_body) > 1:
        raise CrowdgenError("either every character of a stage has a body or none has")
    with_body = with_body == {True}
    looks, shared_of, files = _shared_looks(characters)
    texture_paths = {}
    for ch in characters:
        shared_paths = {part: looks[stem][1] for part, stem in shared_of[ch.name].items()}
        texture_paths[ch.name], char_files = _texture_files(ch.parts, ch.name, shared_paths)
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
        stage = _new_stage(root_path)
        _set_custom_data(stage.GetPrimAtPath("/World"), custom_data)
        points = _author_environment(stage, template)
        group = UsdGeom.Xform.Define(stage, "/World/Characters")
        Usd.ModelAPI(group.GetPrim()).SetKind(Kind.Tokens.group)
        UsdGeom.Scope.Define(stage, "/World/Looks")
        look_materials = {stem: _define_material(stage, f"/World/Looks/{stem}_mat", rel, colour)
                          for stem, (_, rel, colour) in looks.items()}
        for ch in characters:
            root = f"/World/Characters/{ch.name}"
            xf = (UsdSkel.Root if with_body else UsdGeom.Xform).Define(stage, root)
            prim = xf.GetPrim()
            Usd.ModelAPI(prim).SetKind(Kind.Tokens.component)
            m = ch.matrix
            xf.AddTranslateOp().Set(tuple(float(x) for x in m[:3, 3]))
            xf.AddRotateYOp().Set(float(ch.yaw))
            _set_custom_data(prim, ch.custom_data)
            shared_materials = {part: look_materials[stem] for part, stem in shared_of[ch.name].items()}
            if asset is not None:
                asset.author_instance(stage, root, ch, texture_paths[ch.name], shared_materials, asset_path)
            elif with_body:
                _author_body(stage, root, ch, texture_paths[ch.name], shared_materials)
            else:
                _author_character_meshes(stage, root, ch.name, ch.parts, texture_paths[ch.name], shared_materials)
            points.append(ch.bounds() @ m[:3, :3].T + m[:3, 3])
        if asset is not None or with_body:  # poses and weights are sampled at time 0
            stage.SetStartTimeCode(0)
            stage.SetEndTimeCode(0)
        _author_camera(stage, np.concatenate(points) if points else np.zeros((1, 3)))
        return stage

    return _save_stage(author, Path(out_dir), stem, fmt, files, layers)


def _author_body(stage, root: str, ch: StageCharacter, textures: dict[str, str], shared_materials: dict) -> None:
    """Mesh mode: the character's whole body as UsdSkel under its SkelRoot ``root``
    (``<name>_skel``, ``<name>_pose``, ``<name>_<part>`` meshes, ``Looks/<name>_<part>_mat``)."""
    from crowdgen.body.usd import write_body_usd

    UsdGeom = _pxr()[4]
    UsdGeom.Scope.Define(stage, f"{root}/Looks")
    write_body_usd(stage, root, ch.body, {p: str(m.GetPath()) for p, m in shared_materials.items()}, textures,
                   name=ch.name, time_samples=True)


# ------------------------------------------------------- blend-shape head
def blend_shape_scales(model, thetas: Sequence[np.ndarray] = (), base: float = BLEND_SHAPE_SCALE) -> np.ndarray:
    """(regions, components) scale ``s`` of every coefficient's pair of shapes, in SDs:
    ``base``, raised to ``ceil(max |v|)`` where a θ of ``thetas`` goes beyond it, so every
    weight ``|v| / s`` is in [0, 1]. A θ with a NaN or infinite coefficient is refused."""
    from crowdgen.face.regions import REGIONS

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


def geometry_coefficients(path: str | os.PathLike, character: str) -> np.ndarray:
    """θ's geometry coefficients ``v`` (regions × components, flattened: θ's first half) of a
    character, read back from a blend-shape stage: every shape of the character's head meshes
    carries customData ``crowdgen = {coefficient: "r{r}_c{c:02d}", scale: ±s}`` (its offsets are
    ``scale`` SDs of that component), and ``v = Σ weight · scale`` over the coefficient's shapes."""
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(path))
    root = stage.GetPrimAtPath(f"/World/Characters/{prim_name(character)}")
    if not root:
        raise CrowdgenError(f"no character {character!r} in the stage", where=str(path))
    scale, coefficient, weights = {}, {}, None
    for prim in Usd.PrimRange(root):
        if prim.IsA(UsdSkel.BlendShape):
            data = prim.GetCustomDataByKey("crowdgen") or {}
            if "coefficient" in data:
                coefficient[prim.GetName()], scale[prim.GetName()] = data["coefficient"], float(data["scale"])
        elif prim.IsA(UsdSkel.Animation) and UsdSkel.Animation(prim).GetBlendShapesAttr().HasValue():
            anim = UsdSkel.Animation(prim)
            weights = dict(zip(anim.GetBlendShapesAttr().Get(), anim.GetBlendShapeWeightsAttr().Get(0.0)))
    if weights is None or not coefficient:
        raise CrowdgenError(f"character {character!r} has no face blend shapes (a mesh-mode stage?)", where=str(path))
    rc = {shape: tuple(int(x) for x in name[1:].split("_c")) for shape, name in coefficient.items()}
    v = np.zeros((max(r for r, _ in rc.values()) + 1, max(c for _, c in rc.values()) + 1))
    for shape, w in weights.items():
        if shape not in rc:
            raise CrowdgenError(f"blend shape {shape!r} of {character!r} has no crowdgen:coefficient", where=str(path))
        v[rc[shape]] += float(w) * scale[shape]
    return v.ravel()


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
        from crowdgen.export.parts import METRES_PER_UNIT
        from crowdgen.face.regions import REGIONS
        from crowdgen.face.topology import split_by_uv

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
            sel = model.triangle_part == index
            src, uv_index, tris = split_by_uv(model.triangles[sel], model.triangle_uv[sel])
            uv = model.uvs[uv_index].astype(np.float64)
            if pname == "eyes":
                box = np.asarray(model.arrays["eye_uv_box"], dtype=np.float64)
                uv = (uv - box[:2]) / (box[2:] - box[:2])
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
        Gf, _, _, _, _, _, UsdSkel, _, Vt = _pxr()
        stage, _ = _skel_root_stage("/Head")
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
        ({part: (joints (k, 4), weights (k, 4))}) and ``geom_bind`` (4×4, column vectors)."""
        Gf, _, _, _, _, _, UsdSkel, _, Vt = _pxr()
        for pname, points, tris, uv, shapes in self.parts:
            path = f"{root}/{prefix}{pname}"
            mesh = _define_mesh(stage, path, points, tris, uv, None)
            binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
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
            binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0) if geom_bind is None else _gf_matrix(geom_bind))
            targets = []
            for sname, k, offs, coefficient, scale in shapes:
                shape = UsdSkel.BlendShape.Define(stage, f"{path}/{sname}")
                shape.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(offs.astype(np.float32)))
                shape.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(k.astype(np.int32)))
                _set_custom_data(shape.GetPrim(), {"coefficient": coefficient, "scale": scale})
                targets.append(shape.GetPath())
            binding.CreateBlendShapesAttr([s[0] for s in shapes])
            binding.CreateBlendShapeTargetsRel().SetTargets(targets)

    def author_instance(self, stage, root: str, ch: StageCharacter, textures: dict[str, str],
                        shared_materials: dict, asset_path: str) -> None:
        """``<root>/<name>_head`` referencing the asset, with the character's weights and skin material."""
        _, _, Sdf, _, UsdGeom, _, UsdSkel, _, Vt = _pxr()
        if ch.theta is None:
            raise CrowdgenError(f"character {ch.name!r} has no θ for blend-shape mode")
        head_path = f"{root}/{ch.name}_head"
        head = stage.DefinePrim(head_path)
        head.GetReferences().AddReference(asset_path)
        anim = UsdSkel.Animation.Define(stage, f"{head_path}/Anim")
        anim.CreateBlendShapesAttr(self.shape_names)
        from crowdgen.body.usd import check_blend_shape_weights

        weights = Vt.FloatArray.FromNumpy(check_blend_shape_weights(self.weights(ch.theta)))
        attr = anim.CreateBlendShapeWeightsAttr()
        attr.Set(weights)
        attr.Set(weights, 0.0)  # a time sample: what Blender's importer reads as shape-key values
        skel = stage.OverridePrim(f"{head_path}/Skel")
        UsdSkel.BindingAPI.Apply(skel).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
        UsdGeom.Scope.Define(stage, f"{root}/Looks")
        skin = next(p for p in ch.parts if p.name == "skin")
        skin_mat = _define_material(stage, f"{root}/Looks/{ch.name}_skin_mat", textures.get("skin"),
                                    skin.base_colour)
        for pname, *_ in self.parts:
            mesh = stage.OverridePrim(f"{head_path}/{pname}")
            _bind(mesh, skin_mat if pname == "skin" else shared_materials[pname])


class BodyAsset:
    """The shared body asset of blend-shape mode with bodies (``body.usdc``).

    ``/Body`` (SkelRoot, default prim) holds ``Skel`` — the game-engine rig, bound at a
    reference body (default macro, mean head, rest pose) — and the head meshes
    ``head_skin``, ``head_eyes``, ``head_teeth`` at the PCA mean head with the face blend
    shapes of :class:`HeadAsset` (shapes ``r{r}_c{c:02d}_pos`` / ``_neg``, weights in [0, 1]
    that give back θ's ``v[r, c]`` as ``s · (w_pos − w_neg)``) and the rig's skin weights of
    the head vertices. The heavy part of a character (640 shapes) is authored once.

    A character references the asset and authors what is its own: the ``Skel``'s bind
    and rest transforms (its fitted skeleton), a ``<name>_pose`` SkelAnimation (its pose
    and blend-shape weights), the body below the neck (``<name>_skin`` without the head,
    garments; the seam ring stays, so the head meets it) and, on the head meshes, the
    ``geomBindTransform`` that stands the head-model head on its body, and its materials.
    Baked, the head is the character's synthesized head on its body, as in mesh mode.
    """

    def __init__(self, model, body_model=None, scales: np.ndarray | None = None):
        from crowdgen.body.model import BodyParams, build_body, load_body_model
        from crowdgen.face.macro import Macro

        self.head = HeadAsset(model, scales)
        self.shape_names = self.head.shape_names
        body_model = body_model or load_body_model()
        self.reference = build_body(Macro(), BodyParams(), self.head.mean_dm, 0, face_model=model, model=body_model)
        a = body_model.arrays
        rows = {p: body_model.head_index[src] for p, src in self.head.sources.items()}
        self.influences = {p: (a["joints"][r], a["weights"][r]) for p, r in rows.items()}

    @staticmethod
    def head_bind(body) -> np.ndarray:
        """The head meshes' geomBindTransform on ``body`` (head-model frame → body frame)."""
        from crowdgen.export.parts import METRES_PER_UNIT

        m = np.eye(4)
        m[:3, 3] = np.asarray(body.offset_dm, dtype=np.float64) * METRES_PER_UNIT
        return m

    def stage(self):
        """The asset stage: ``/Body`` SkelRoot (default prim), ``/Body/Skel``, the head meshes."""
        _, Kind, _, Usd, *_ = _pxr()
        from crowdgen.body.usd import write_skeleton

        stage, root = _skel_root_stage("/Body")
        Usd.ModelAPI(root.GetPrim()).SetKind(Kind.Tokens.component)
        skel = write_skeleton(stage, "/Body", self.reference)
        self.head.author_meshes(stage, "/Body", skel.GetPath(), self.influences, self.head_bind(self.reference),
                                prefix="head_")
        return stage

    def author_instance(self, stage, root: str, ch: StageCharacter, textures: dict[str, str],
                        shared_materials: dict, asset_path: str) -> None:
        """The character at SkelRoot ``root``: a reference to the asset and its own body, pose,
        weights and materials."""
        from crowdgen.body.usd import write_body_usd

        _, _, _, _, UsdGeom, UsdShade, UsdSkel, _, _ = _pxr()
        if ch.theta is None:
            raise CrowdgenError(f"character {ch.name!r} has no θ for blend-shape mode")
        stage.GetPrimAtPath(root).GetReferences().AddReference(asset_path)
        UsdGeom.Scope.Define(stage, f"{root}/Looks")
        body = ch.body
        write_body_usd(stage, root, body.without_head(), {p: str(m.GetPath()) for p, m in shared_materials.items()},
                       textures, name=ch.name, skel_name="Skel",
                       blend_shapes=(self.shape_names, self.head.weights(ch.theta)), extent_body=body,
                       time_samples=True)
        skin_mat = UsdShade.Material(stage.GetPrimAtPath(f"{root}/Looks/{ch.name}_skin_mat"))
        bind = _gf_matrix(self.head_bind(body))
        for pname, *_ in self.head.parts:
            mesh = stage.OverridePrim(f"{root}/head_{pname}")
            UsdSkel.BindingAPI(mesh).GetGeomBindTransformAttr().Set(bind)
            _bind(mesh, skin_mat if pname == "skin" else shared_materials[pname])


def baked_points(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Skinned points (metres, character-local) at time 0 of every skinned mesh of a stage,
    by prim path: ``UsdSkel.BakeSkinning`` on a freshly opened stage, never saved."""
    from pxr import Usd, UsdGeom, UsdSkel

    stage = Usd.Stage.Open(str(path))
    stage.SetEditTarget(stage.GetSessionLayer())
    roots = [p for p in stage.Traverse() if p.IsA(UsdSkel.Root)]
    meshes = [str(m.GetPath()) for r in roots for m in Usd.PrimRange(r) if m.IsA(UsdGeom.Mesh)]
    if not UsdSkel.BakeSkinning(stage.Traverse()):
        raise CrowdgenError("UsdSkel could not bake the stage's skinning", where=str(path))
    return {m: np.array(UsdGeom.Mesh(stage.GetPrimAtPath(m)).GetPointsAttr().Get(0.0), dtype=np.float64)
            for m in meshes}


# -------------------------------------------------------------- validation
def validate_usd(path: str | os.PathLike) -> list[str]:
    """Errors from the ``pxr.UsdValidation`` validators (those ``usdchecker`` runs) on a
    stage, as ``"validator: message (site)"`` strings; empty when the stage is clean.
    The usdz validators run on ``.usdz`` files only."""
    from pxr import Usd, UsdValidation

    path = Path(path)
    if not path.is_file():
        raise CrowdgenError("no such USD file to validate", where=str(path))
    registry = UsdValidation.ValidationRegistry()
    names = [m.name for m in registry.GetAllValidatorMetadata()
             if not m.isSuite and (path.suffix == ".usdz" or "UsdzValidators" not in list(m.GetKeywords()))]
    validators = registry.GetOrLoadValidatorsByName(sorted(names))
    stage = Usd.Stage.Open(str(path))
    if stage is None:
        return [f"cannot open {path}"]
    context = UsdValidation.ValidationContext(list(validators))
    errors = []
    for error in context.Validate(stage):
        if error.GetType() == UsdValidation.ValidationErrorType.Error or \
                error.GetType() == UsdValidation.ValidationErrorType.Warn:
            sites = "; ".join(str(s.GetPrim().GetPath()) if s.IsPrim() else str(s.GetLayer().identifier
                                                                                  if s.GetLayer() else "")
                              for s in error.GetSites())
            errors.append(f"{error.GetValidator().GetMetadata().name if error.GetValidator() else '?'}: "
                          f"{error.GetMessage()} ({sites})")
    return sorted(errors)
