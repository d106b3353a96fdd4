"""A picture of a built crowd stage: every mesh as the stage composes it, skinned and posed.

``crowdgen scene render out/office --out docs/img/office_scene.png`` opens the stage
(``scene.usda|usdc|usdz`` of a build folder, or a stage file), bakes its skinning
(``UsdSkel.BakeSkinning`` on the session layer, so poses and face blend shapes are
applied as any USD reader would apply them; nothing is saved), reads every visible
mesh in world space with its bound UsdPreviewSurface (diffuse colour or texture, read
through the stage's asset resolver, so usdz packages work) and renders them with
pyrender (OSMesa on the CPU): one sun with shadows, a fill light and ambient light.

The default camera frames the characters (and what stands around them) from the
front, slightly raised; ``camera="stage"`` uses the stage's ``/World/Camera``.
"""
from __future__ import annotations

import functools
import io
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crowdgen.errors import CrowdgenError, unknown_name
from crowdgen.export.character import look_at
from crowdgen.face.topology import vertex_normals
from crowdgen.fileio import png_bytes, write_atomic
from crowdgen.render import gl_fixes

STAGE_NAMES = ("scene.usda", "scene.usdc", "scene.usdz")
CAMERAS = ("characters", "stage")
BACKGROUND = (0.82, 0.85, 0.88)
MAX_SIZE = 4096
#: The default camera also fits meshes at most this wide (metres) within this reach of a character.
FURNITURE_M = 3.5
NEARBY_M = 1.0


@dataclass
class SceneMesh:
    path: str
    positions: np.ndarray  # (n, 3) world, metres
    normals: np.ndarray  # (n, 3) unit
    triangles: np.ndarray  # (t, 3)
    uv: np.ndarray | None
    colour: tuple[float, float, float]  # linear base colour
    texture: np.ndarray | None  # (H, W, 3) uint8 sRGB
    character: str | None  # the /World/Characters child it belongs to


def find_stage(path: str | os.PathLike) -> Path:
    """The stage file of a build folder (or ``path`` itself when it is a stage file)."""
    path = Path(path)
    if path.is_dir():
        for name in STAGE_NAMES:
            if (path / name).is_file():
                return path / name
        raise CrowdgenError("no scene.usda, scene.usdc or scene.usdz in the folder", where=str(path),
                            hint="pass the --out folder of `crowdgen build` or a stage file")
    if not path.is_file():
        raise CrowdgenError("no such stage or build folder", where=str(path))
    return path


def _triangulate(counts: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """Fan triangles of polygons given by face-vertex counts and indices."""
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    if len(counts) and (counts == 3).all():
        return indices.reshape(-1, 3)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    tris = [np.stack([indices[s] * np.ones(n - 2, np.int64), indices[s + 1:s + n - 1], indices[s + 2:s + n]], 1)
            for s, n in zip(start, counts) if n >= 3]
    return np.concatenate(tris) if tris else np.zeros((0, 3), np.int64)


def _read_image(layer, asset) -> np.ndarray | None:
    """The image of an asset path (its resolved path, else relative to ``layer``), through
    the asset resolver (usdz package paths included)."""
    from PIL import Image
    from pxr import Ar, Sdf

    if not asset or not asset.path:
        return None
    resolver = Ar.GetResolver()
    resolved = asset.resolvedPath or str(resolver.Resolve(Sdf.ComputeAssetPathRelativeToLayer(layer, asset.path)))
    data = resolver.OpenAsset(Ar.ResolvedPath(resolved)) if resolved else None
    if data is None:
        return None
    image = Image.open(io.BytesIO(bytes(data.GetBuffer()))).convert("RGB")
    return np.asarray(image, dtype=np.uint8)


def _surface(prim, cache: dict):
    """(linear colour, texture image or None) of the UsdPreviewSurface bound to ``prim``."""
    from pxr import UsdGeom, UsdShade

    material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
    key = str(material.GetPath()) if material else None
    if key in cache:
        return cache[key]
    colour, image = None, None
    if material:
        shader = material.ComputeSurfaceSource()[0]
        diffuse = shader.GetInput("diffuseColor") if shader else None
        if diffuse:
            if diffuse.HasConnectedSource():
                source = diffuse.GetConnectedSources()[0][0].source
                tex = UsdShade.Shader(source.GetPrim())
                file_input = tex.GetInput("file")
                if file_input:
                    attr = file_input.GetAttr()
                    spec = attr.GetPropertyStack(0)
                    layer = spec[0].layer if spec else prim.GetStage().GetRootLayer()
                    image = _read_image(layer, attr.Get())
                colour = (1.0, 1.0, 1.0)
            elif diffuse.Get() is not None:
                colour = tuple(float(c) for c in diffuse.Get())
    if colour is None:
        display = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor")
        value = display.Get() if display else None
        colour = tuple(float(c) for c in value[0]) if value else (0.5, 0.5, 0.5)
    if key is not None:
        cache[key] = (colour, image)
    return colour, image


def stage_meshes(path: str | os.PathLike) -> list[SceneMesh]:
    """Every visible mesh of a stage at time 0, skinned, in world coordinates."""
    from pxr import Usd, UsdGeom, UsdSkel

    stage = Usd.Stage.Open(str(path))
    if stage is None:
        raise CrowdgenError("cannot open the stage", where=str(path))
    stage.SetEditTarget(stage.GetSessionLayer())
    if any(p.IsA(UsdSkel.Root) for p in stage.Traverse()) and not UsdSkel.BakeSkinning(stage.Traverse()):
        raise CrowdgenError("UsdSkel could not bake the stage's skinning", where=str(path))
    time = Usd.TimeCode(0.0)
    xf_cache = UsdGeom.XformCache(time)
    materials: dict = {}
    out = []
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(prim)
        if mesh.ComputeVisibility(time) == UsdGeom.Tokens.invisible:
            continue
        points = np.array(mesh.GetPointsAttr().Get(time), dtype=np.float64)
        if not len(points):
            continue
        tris = _triangulate(mesh.GetFaceVertexCountsAttr().Get(time), mesh.GetFaceVertexIndicesAttr().Get(time))
        m = np.array(xf_cache.GetLocalToWorldTransform(prim), dtype=np.float64)  # row vectors
        world = points @ m[:3, :3] + m[3, :3]
        normals = mesh.GetNormalsAttr().Get(time)
        if normals is not None and len(normals) == len(points) and \
                mesh.GetNormalsInterpolation() in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
            n = np.array(normals, dtype=np.float64) @ np.linalg.inv(m[:3, :3]).T
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        elif len(tris) <= 64:  # a box: flat faces
            world, tris = world[tris.ravel()], np.arange(3 * len(tris)).reshape(-1, 3)
            n = None
        else:
            n = None
        if n is None:
            n = vertex_normals(world, tris, fallback=(0.0, 1.0, 0.0))
        st = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st")
        uv = None
        if st and st.GetInterpolation() in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
            value = st.Get(time)
            if value is not None and len(value) == len(points):
                uv = np.array(value, dtype=np.float64)
        colour, image = _surface(prim, materials)
        parts = str(prim.GetPath()).split("/")
        character = parts[3] if len(parts) > 3 and parts[2] == "Characters" else None
        out.append(SceneMesh(str(prim.GetPath()), world, n, tris, uv, colour,
                             image if uv is not None else None, character))
    return out


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    return look_at(np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64))


def frame_points(points: np.ndarray, yfov: float, aspect: float, direction=(0.0, 0.7, 1.0),
                 margin: float = 1.08) -> np.ndarray:
    """Camera-to-world pose that looks along −``direction`` at ``points`` and fits them all."""
    d = np.asarray(direction, dtype=np.float64)
    d /= np.linalg.norm(d)
    centre = (points.min(0) + points.max(0)) / 2
    pose = _look_at(centre + d, centre)
    r, u, b = pose[:3, 0], pose[:3, 1], pose[:3, 2]
    rel = points - centre
    x, y, z = rel @ r, rel @ u, rel @ b  # camera frame (looking down −b)
    tx, ty = math.tan(yfov / 2) * aspect, math.tan(yfov / 2)
    distance = float(np.max(np.maximum(np.abs(x) * margin / tx, np.abs(y) * margin / ty) + z))
    return _look_at(centre + max(distance, 0.5) * d, centre)


def framed_points(meshes: list[SceneMesh], reach: float = NEARBY_M) -> np.ndarray:
    """What the default camera fits: the characters and the furniture-sized meshes near
    them (less than :data:`FURNITURE_M` across, within ``reach`` of a character); floors,
    walls and roads are left to fill the frame."""
    chars = [m.positions for m in meshes if m.character is not None]
    if not chars:
        return np.concatenate([m.positions for m in meshes])
    feet = np.array([[c[:, 0].mean(), c[:, 2].mean()] for c in chars])
    points = list(chars)
    for m in meshes:
        if m.character is not None:
            continue
        lo, hi = m.positions.min(0), m.positions.max(0)
        if max(hi[0] - lo[0], hi[2] - lo[2]) > FURNITURE_M:
            continue
        nearest = np.clip(feet, lo[[0, 2]], hi[[0, 2]])  # the mesh's footprint point nearest each character
        if np.min(np.linalg.norm(nearest - feet, axis=1)) <= reach:
            points.append(m.positions)
    return np.concatenate(points)


def _pyrender_scene(meshes: list[SceneMesh], textures: dict, extra=()):
    import pyrender

    scene = pyrender.Scene(bg_color=(*BACKGROUND, 1.0), ambient_light=(0.28, 0.28, 0.3))
    for m in list(meshes) + list(extra):
        kw = {}
        if m.texture is not None:
            key = id(m.texture)
            if key not in textures:
                textures[key] = pyrender.Texture(source=m.texture, source_channels="RGB")
            kw["baseColorTexture"] = textures[key]
        material = pyrender.MetallicRoughnessMaterial(baseColorFactor=(*m.colour, 1.0), metallicFactor=0.0,
                                                      roughnessFactor=0.75, **kw)
        primitive = pyrender.Primitive(positions=m.positions.astype(np.float32), normals=m.normals.astype(np.float32),
                                       texcoord_0=None if m.texture is None else m.uv.astype(np.float32),
                                       indices=m.triangles.astype(np.uint32), material=material)
        scene.add(pyrender.Mesh([primitive]))
    return scene


def _shoot(renderer, scene, pose: np.ndarray, yfov: float, aspect: float) -> np.ndarray:
    """Add camera and lights (a sun with shadows from the upper left, a fill from the camera's
    side) and render; returns (H, W, 3) uint8."""
    import pyrender

    cam = scene.add(pyrender.PerspectiveCamera(yfov=yfov, aspectRatio=aspect, znear=0.05, zfar=200.0), pose=pose)
    sun = scene.add(pyrender.DirectionalLight(color=(1.0, 0.97, 0.92), intensity=3.2),
                    pose=_look_at(np.array([-4.0, 9.0, 6.0]), np.zeros(3)))
    fill = scene.add(pyrender.DirectionalLight(color=(0.85, 0.9, 1.0), intensity=1.0),
                     pose=_look_at(pose[:3, 3] + pose[:3, 0] * 3.0 + pose[:3, 1], pose[:3, 3] - pose[:3, 2]))
    try:
        colour, _ = renderer.render(scene, flags=pyrender.RenderFlags.SHADOWS_DIRECTIONAL)
    finally:
        for node in (cam, sun, fill):
            scene.remove_node(node)
    return np.asarray(colour[:, :, :3], dtype=np.uint8)


def _floor_under(points: np.ndarray, size: float = 2.4) -> SceneMesh:
    """A square of floor under a character (its lowest point), for its close-up."""
    x, z = (points[:, 0].min() + points[:, 0].max()) / 2, (points[:, 2].min() + points[:, 2].max()) / 2
    y, h = float(points[:, 1].min()), size / 2
    pos = np.array([[x - h, y, z - h], [x + h, y, z - h], [x + h, y, z + h], [x - h, y, z + h]])
    return SceneMesh("floor", pos, np.tile([0.0, 1.0, 0.0], (4, 1)), np.array([[0, 2, 1], [0, 3, 2]]), None,
                     (0.35, 0.34, 0.32), None, None)


def check_png_target(out) -> Path:
    """Refuse, before any work, an ``--out`` that is not a writable PNG file path."""

    text = os.fspath(out) if out is not None else ""
    if not str(text).strip():
        raise CrowdgenError("--out is empty", hint="give a PNG file name, e.g. --out out/office.png")
    path = Path(text)
    if path.is_dir():
        raise CrowdgenError("is a folder; --out names the PNG file to write", where=str(path),
                            hint=f"for example --out {path / 'scene.png'}")
    if path.suffix.lower() != ".png":
        raise CrowdgenError("--out must name a .png file", where=str(path))
    if path.parent.exists() and not path.parent.is_dir():
        raise CrowdgenError("its folder is a file", where=str(path))
    return path


def render_scene(stage_path: str | os.PathLike, out: str | os.PathLike, *, size: tuple[int, int] = (1600, 900),
                 camera: str = "characters", closeups: bool = True) -> Path:
    """Render a stage to a PNG at ``out``; returns the path.

    With ``closeups`` a strip below the view shows every character alone, full length,
    from a little to the side of its front (on a patch of floor), in stage order.
    """
    check_png_target(out)
    if camera not in CAMERAS:
        raise unknown_name("camera", camera, CAMERAS)
    w, h = size
    if not (16 <= w <= MAX_SIZE and 16 <= h <= MAX_SIZE):
        raise CrowdgenError(f"image size must be within 16..{MAX_SIZE} pixels, got {w}x{h}")
    stage_path = find_stage(stage_path)
    meshes = stage_meshes(stage_path)
    if not meshes:
        raise CrowdgenError("the stage has no meshes to render", where=str(stage_path))
    gl_fixes.prepare_opengl()
    import pyrender
    from pxr import Usd, UsdGeom
    aspect = w / h
    if camera == "stage":
        stage = Usd.Stage.Open(str(stage_path))
        cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
        if not cam:
            raise CrowdgenError("the stage has no /World/Camera", where=str(stage_path))
        g = cam.GetCamera(Usd.TimeCode.Default())
        yfov = 2 * math.atan(g.verticalAperture / (2 * g.focalLength))
        aspect = g.horizontalAperture / g.verticalAperture
        pose = np.array(g.transform, dtype=np.float64).T
        h = int(round(w / aspect))
    else:
        yfov = math.radians(30.0)
        pose = frame_points(framed_points(meshes), yfov, aspect)
    textures: dict = {}
    renderer = pyrender.OffscreenRenderer(w, h)
    try:
        image = _shoot(renderer, _pyrender_scene(meshes, textures), pose, yfov, aspect)
        names = list(dict.fromkeys(m.character for m in meshes if m.character is not None))
        if closeups and names:
            cw = w // len(names)
            ch = min(int(cw * 2.2), h)
            renderer.viewport_width, renderer.viewport_height = cw, ch
            tiles = []
            for name in names:
                own = [m for m in meshes if m.character == name]
                points = np.concatenate([m.positions for m in own])
                front = _character_front(stage_path, name)
                side = np.cross((0.0, 1.0, 0.0), front)
                direction = front + 0.45 * side + np.array([0.0, 0.25, 0.0])
                yfov_c = math.radians(24.0)
                shot = frame_points(points, yfov_c, cw / ch, direction=direction, margin=1.05)
                tiles.append(_shoot(renderer, _pyrender_scene(own, textures, [_floor_under(points)]), shot, yfov_c,
                                    cw / ch))
            strip = np.concatenate(tiles, axis=1)
            pad = np.full((ch, w - strip.shape[1], 3), 255, dtype=np.uint8)
            image = np.concatenate([image, np.concatenate([strip, pad], axis=1)], axis=0)
    finally:
        renderer.delete()

    return write_atomic(Path(out), png_bytes(image))


@functools.lru_cache(maxsize=64)
def _stage(path: str):
    from pxr import Usd

    return Usd.Stage.Open(path)


def _character_front(stage_path: Path, name: str) -> np.ndarray:
    """The world direction a character faces (its local +Z), horizontal and unit."""
    from pxr import Usd, UsdGeom

    prim = _stage(str(stage_path)).GetPrimAtPath(f"/World/Characters/{name}")
    m = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode(0.0)), dtype=np.float64)
    front = m[2, :3] * (1.0, 0.0, 1.0)
    return front / max(np.linalg.norm(front), 1e-9)
