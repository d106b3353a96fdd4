"""USD authoring helpers shared by the face, scene, body and blend-shape writers (usd-core).

Stages are Y up, ``metersPerUnit = 1``; everything is authored in a fixed order and written
to a staging folder, then renamed into place (:func:`save_stage`), so the same input gives
byte-identical files. USD matrices are row-vector (the transpose of numpy's column-vector ones).
"""
from __future__ import annotations

import os
import shutil
import struct
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np
from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdShade, UsdSkel, UsdUtils, Vt

from crowdgen.errors import CrowdgenError, unknown_name
from crowdgen.export.character import METADATA_KEY, character_metadata
from crowdgen.fileio import png_bytes
from crowdgen.mesh.part import ROUGHNESS, MeshPart, srgb_to_linear, texture_wraps

FORMATS = ("usda", "usdc", "usdz")
MODES = ("mesh", "blendshapes")
TEXTURE_DIR = "textures"


def check_format(fmt: str) -> str:
    """``fmt`` if it is a USD format this writes (usda, usdc, usdz), else an error naming the choices."""
    if fmt not in FORMATS:
        raise unknown_name("USD format", fmt, FORMATS)
    return fmt


def metric_stage(path: Path | None = None, load=Usd.Stage.LoadAll):
    """A new stage, Y up, in metres: in memory, or a new layer file at ``path`` (``load``:
    ``Usd.Stage.LoadNone`` authors a stage of payloads without opening them)."""
    stage = Usd.Stage.CreateNew(str(path), load) if path is not None else Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    return stage


def skel_root_stage(root_path: str):
    """An in-memory :func:`metric_stage` whose default prim is a SkelRoot at ``root_path``."""
    stage = metric_stage()
    root = UsdSkel.Root.Define(stage, root_path)
    stage.SetDefaultPrim(root.GetPrim())
    return stage, root


def new_stage(path: Path | None = None, load=Usd.Stage.LoadAll):
    stage = metric_stage(path, load)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    Usd.ModelAPI(world.GetPrim()).SetKind(Kind.Tokens.assembly)
    return stage


def _extent(points: np.ndarray):
    return Vt.Vec3fArray.FromNumpy(np.stack([points.min(0), points.max(0)]).astype(np.float32))


def define_mesh(stage, path: str, points: np.ndarray, triangles: np.ndarray, uv: np.ndarray | None,
                 normals: np.ndarray | None):
    """A triangle mesh prim with vertex normals and a vertex ``primvars:st``."""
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


def define_material(stage, path: str, texture: str | None, colour: Sequence[float], wrap: str = "clamp", *,
                    alpha: bool = False, normal_map: str | None = None, roughness: float = ROUGHNESS):
    """UsdPreviewSurface, its diffuse colour from a UsdUVTexture of ``texture`` when given
    (``wrap``: the texture's wrapS/wrapT, ``clamp`` or ``repeat``); ``alpha``: the texture's alpha
    is the opacity, cut out below 0.5 (hair strand cards); ``normal_map`` a tangent-space normal
    texture (raw, mapped from [0, 1] to [−1, 1])."""
    material = UsdShade.Material.Define(stage, path)
    surface = UsdShade.Shader.Define(stage, f"{path}/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(float(roughness))
    surface.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    diffuse = surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    if texture is None:
        diffuse.Set(Gf.Vec3f(*(float(c) for c in srgb_to_linear(colour))))
    else:
        reader = UsdShade.Shader.Define(stage, f"{path}/StReader")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
        image = _uv_texture(stage, f"{path}/Texture", texture, "sRGB", wrap, reader)
        diffuse.ConnectToSource(image.ConnectableAPI(), "rgb")
        if alpha:
            image.CreateOutput("a", Sdf.ValueTypeNames.Float)
            surface.CreateInput("opacity", Sdf.ValueTypeNames.Float).ConnectToSource(image.ConnectableAPI(), "a")
            surface.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(0.5)
        if normal_map is not None:
            bump = _uv_texture(stage, f"{path}/NormalTexture", normal_map, "raw", wrap, reader)
            bump.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(2.0, 2.0, 2.0, 1.0))
            bump.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(-1.0, -1.0, -1.0, 0.0))
            surface.CreateInput("normal", Sdf.ValueTypeNames.Normal3f).ConnectToSource(bump.ConnectableAPI(), "rgb")
    surface.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    return material


def _uv_texture(stage, path: str, file: str, colour_space: str, wrap: str, reader):
    """A UsdUVTexture at ``path`` reading ``file`` (``colour_space`` sRGB or raw) through the
    material's ``st`` reader, with its ``rgb`` output."""
    image = UsdShade.Shader.Define(stage, path)
    image.CreateIdAttr("UsdUVTexture")
    image.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(file))
    image.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(colour_space)
    image.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set(wrap)
    image.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set(wrap)
    image.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    image.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    return image


def define_part_material(stage, path: str, part: MeshPart, texture_paths: dict[str, str]):
    """:func:`define_material` of a part: its texture and normal map (paths of :func:`texture_files`),
    alpha and roughness."""
    texture = texture_paths.get(part.name) if part.texture is not None else None
    return define_material(stage, path, texture, part.base_colour, "repeat" if texture_wraps(part) else "clamp",
                           alpha=texture is not None and part.alpha is not None,
                           normal_map=texture_paths.get(normal_key(part.name)) if texture is not None else None,
                           roughness=part.roughness)


def normal_key(part: str) -> str:
    """The key of a part's normal map among :func:`texture_files`' paths."""
    return f"{part}#normal"


def bind_material(prim, material) -> None:
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material)


def set_custom_data(prim, data: dict | None) -> None:
    """Store ``data`` as the ``crowdgen`` customData dictionary (keys given as
    ``"crowdgen:seed"`` or ``"seed"`` both land at keypath ``crowdgen:seed``), in the plain form
    of :func:`~crowdgen.export.character.character_metadata` that glTF extras hold too."""
    if data:
        prim.SetCustomDataByKey(METADATA_KEY, character_metadata(data))


def texture_files(parts: Sequence[MeshPart], name: str, shared: dict[str, str] | None = None,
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
        files[rel] = png_bytes(part.texture_rgba())
        if part.normal_map is not None:
            paths[normal_key(part.name)] = rel.replace(".png", "_normal.png")
            files[paths[normal_key(part.name)]] = png_bytes(part.normal_map)
    return paths, files


def author_character_meshes(stage, root: str, name: str, parts: Sequence[MeshPart],
                             textures: dict[str, str], materials: dict[str, object] | None = None) -> None:
    """``<root>/<name>_<part>`` meshes with materials under ``<root>/Looks``."""
    UsdGeom.Scope.Define(stage, f"{root}/Looks")
    for part in parts:
        mesh = define_mesh(stage, f"{root}/{name}_{part.name}", part.positions, part.triangles, part.uv,
                            part.normals)
        material = (materials or {}).get(part.name)
        if material is None:
            material = define_part_material(stage, f"{root}/Looks/{name}_{part.name}_mat", part, textures)
        bind_material(mesh.GetPrim(), material)


def export_layer(stage, path: Path) -> None:
    """Export the root layer to ``path`` (format from the suffix)."""
    if not stage.GetRootLayer().Export(str(path)):
        raise CrowdgenError("USD could not write the stage", where=str(path))


def move_into_place(staging: Path, out: Path, names: Sequence[str]) -> list[Path]:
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


def save_stage(stage, out_dir: Path, stem: str, fmt: str, files: dict[str, bytes],
                layers: dict[str, object] | None = None) -> list[Path]:
    """Write the stage (``stem.fmt``), its texture files and extra layers into ``out_dir``.

    ``stage`` is an in-memory stage or a callable ``(root_path) -> stage`` that
    authors the stage at its final path once ``layers`` (as usdc) and ``files`` are
    staged, so references resolve while it is authored. For ``usdz`` the root layer
    is written as usdc and packaged with every dependency by
    ``UsdUtils.CreateNewUsdzPackage``; only the ``.usdz`` is kept.
    """
    check_format(fmt)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".usd-staging-", dir=out_dir))
    try:
        _write_files(staging, files)
        for lstem, lstage in sorted((layers or {}).items()):
            export_layer(lstage, staging / f"{lstem}.usdc")
        layer_ext = "usdc" if fmt == "usdz" else fmt
        root = staging / f"{stem}.{layer_ext}"
        if callable(stage):
            authored = stage(root)
            authored.GetRootLayer().Save()
            del authored
        else:
            export_layer(stage, root)
        if fmt == "usdz":
            package = package_usdz(root)
            return move_into_place(staging, out_dir, [package.name])
        names = sorted(files) + [f"{s}.usdc" for s in sorted(layers or {})] + [root.name]
        return move_into_place(staging, out_dir, names)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def package_usdz(root: Path) -> Path:
    """``root`` (a usdc layer) and every layer, payload and texture it depends on packed into
    ``<stem>.usdz`` beside it (``UsdUtils.CreateNewUsdzPackage``), zip times zeroed."""
    package = root.with_suffix(".usdz")
    if not UsdUtils.CreateNewUsdzPackage(str(root), str(package)):
        raise CrowdgenError("USD could not package the stage as usdz", where=str(package))
    _zero_zip_times(package)
    return package


def _zero_zip_times(path: Path) -> None:
    """Set every zip entry's DOS date/time to 1980-01-01 00:00 in place (fixed-size fields,
    so the usdz 64-byte data alignment is kept): packages of equal input are byte-identical."""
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


def gf_matrix(m: np.ndarray):
    return Gf.Matrix4d(*[float(x) for x in m.T.ravel()])  # USD matrices are row-vector (transposed)
