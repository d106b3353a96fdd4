"""Binary glTF (GLB) export through trimesh: one node and mesh per part."""
from __future__ import annotations

import json
import os
import shutil
import struct
from pathlib import Path
from typing import Sequence

import numpy as np
import trimesh
from PIL import Image
from trimesh.visual.material import PBRMaterial
from trimesh.visual.texture import TextureVisuals

from crowdgen.export.character import METADATA_KEY, box_matrix, box_mesh, character_metadata
from crowdgen.errors import CrowdgenError
from crowdgen.export.gltf_skin import GltfBuilder, _Buffer
from crowdgen.export.gltf_skin import glb_bytes as pack
from crowdgen.fileio import write_atomic
from crowdgen.mesh.part import MeshPart, part_name, srgb_to_linear

_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def _set_buffer_view_targets(tree: dict) -> None:
    """Mark vertex and index buffer views with their GL target (trimesh leaves it unset)."""
    views, accessors = tree.get("bufferViews", []), tree.get("accessors", [])
    for mesh in tree.get("meshes", []):
        for primitive in mesh["primitives"]:
            for accessor in primitive["attributes"].values():
                views[accessors[accessor]["bufferView"]]["target"] = _ARRAY_BUFFER
            if "indices" in primitive:
                views[accessors[primitive["indices"]]["bufferView"]]["target"] = _ELEMENT_ARRAY_BUFFER


def part_mesh(part: MeshPart, name: str) -> trimesh.Trimesh:
    """A trimesh mesh of one part with its explicit normals and PBR material."""
    colour = np.append(srgb_to_linear(part.base_colour), 1.0)  # glTF factors are linear
    material = PBRMaterial(
        name=name,
        baseColorFactor=colour,
        baseColorTexture=None if part.texture is None else Image.fromarray(np.ascontiguousarray(part.texture)),
        metallicFactor=0.0,
        roughnessFactor=part.roughness,
        doubleSided=False,
    )
    # UVs only where a texture reads them (an unread TEXCOORD_0 is just weight)
    visual = TextureVisuals(uv=np.array(part.uv) if part.texture is not None else None, material=material)
    # process=False keeps the seam-split vertices; normals passed here live in the
    # cache, which is exported as NORMAL (never go through Trimesh.copy(): it drops them)
    return trimesh.Trimesh(
        vertices=np.array(part.positions), faces=np.array(part.triangles), vertex_normals=np.array(part.normals),
        visual=visual, process=False, validate=False,
    )


def glb_scene(parts: Sequence[MeshPart], name_prefix: str | None = None) -> trimesh.Scene:
    """A scene with one node per part, nodes and meshes named ``{prefix}_{part}``."""
    scene = trimesh.Scene()
    for part in parts:
        name = part_name(part, name_prefix)
        scene.add_geometry(part_mesh(part, name), node_name=name, geom_name=name)
    return scene


def glb_bytes(parts: Sequence[MeshPart], name_prefix: str | None = None) -> bytes:
    """The GLB file contents of ``parts``."""
    return glb_scene(parts, name_prefix).export(
        file_type="glb", include_normals=True, tree_postprocessor=_set_buffer_view_targets)


def expression_glb_bytes(parts: Sequence[MeshPart], name_prefix: str | None, targets: dict[str, np.ndarray],
                         names: Sequence[str], weights: Sequence[float]) -> bytes:
    """A face GLB whose parts carry morph targets: ``targets`` maps a part name to its (T, k, 3)
    offsets (metres) of the named shapes ``names``, set at ``weights`` (the resting expression,
    kept apart from the identity so that an animator can zero it). trimesh writes no morph
    targets, so these files go through the body exporter's glTF builder."""
    builder = GltfBuilder()
    for part in parts:
        builder.add_mesh(part_name(part, name_prefix), part.positions, part.normals, part.triangles, part.base_colour,
                         uv=part.uv if part.texture is not None else None, texture=part.texture,
                         targets=targets.get(part.name), target_names=names, target_weights=weights, part=part)
    return pack(*builder.document(name_prefix or "face", generator="crowdgen"))


def export_glb(parts: Sequence[MeshPart], path: str | os.PathLike, *, name_prefix: str | None = None) -> Path:
    """Write ``parts`` to a GLB file (metres, Y up, +Z forward), atomically."""
    return write_atomic(Path(path), glb_bytes(parts, name_prefix))


# ------------------------------------------------------------------ crowd scenes
def box_part(size) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A flat-shaded box centred at 0: (24, 3) positions, (24, 3) face normals, (12, 3) triangles."""
    corners, tris = box_mesh(size)
    positions = corners[tris.ravel()]
    a, b, c = positions[0::3], positions[1::3], positions[2::3]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    # the 36 corner copies → 24 unique (two triangles per face share their diagonal)
    key = np.round(np.concatenate([positions, np.repeat(n, 3, axis=0)], axis=1), 9)
    uniq, inverse = np.unique(key, axis=0, return_inverse=True)
    return uniq[:, :3], uniq[:, 3:], inverse.reshape(-1, 3)


def character_extras(ch) -> dict | None:
    """The glTF ``extras`` of a character's node: ``{"crowdgen": metadata}``, the same dictionary
    as the USD customData of its prim (:func:`~crowdgen.export.character.character_metadata` of
    ``ch.custom_data``), or None when it has none."""
    metadata = character_metadata(ch.custom_data)
    return {METADATA_KEY: metadata} if metadata else None


def add_character(builder: GltfBuilder, ch, transform: np.ndarray | None = None) -> int:
    """A stage character in ``builder``: a node named ``ch.name`` (placed by ``transform``; its
    extras the character's metadata) holding its root joint and skinned part nodes, or its head
    parts. Returns the node's index."""
    node = builder.add_node(ch.name, transform, character_extras(ch))
    if ch.body is not None:
        builder.add_body(ch.body, ch.name, parent=node, clips=ch.clips)
    else:
        for part in ch.parts:
            builder.add_mesh(part_name(part, ch.name), part.positions, part.normals, part.triangles,
                             part.base_colour, uv=part.uv, texture=part.texture, parent=node, part=part)
    return node


def character_glb_bytes(ch) -> bytes:
    """``glb/<name>.glb`` of a stage character: one root node ``<name>`` (at the origin, its extras
    the character's metadata) with its skinned body (or its head parts) under it."""
    builder = GltfBuilder()
    add_character(builder, ch)
    return pack(*builder.document(ch.name, generator="crowdgen"))


def scene_glb_bytes(characters, template=None) -> bytes:
    """``scene.glb``: the template's boxes (flat-shaded, one PBR colour each) and every
    character at its place (the stage's transforms) as a node ``<name>`` holding its parts and
    skeleton, its extras the character's metadata; identical textures stored once."""
    builder = GltfBuilder()
    for box in getattr(template, "boxes", ()):
        positions, normals, tris = box_part(box.size)
        builder.add_mesh(box.name, positions, normals, tris, box.colour, box_matrix(box.center, box.yaw))
    for ch in characters:
        add_character(builder, ch, ch.matrix)
    return pack(*builder.document(getattr(template, "name", None) or "scene", generator="crowdgen"))


class _SpooledBuffer(_Buffer):
    """A glTF binary chunk written to a file as it grows (a crowd's scene.glb never sits in memory)."""

    def __init__(self, file):
        super().__init__()
        self.file = file

    def view(self, data: bytes, target: int | None = None) -> int:
        pad = (-self.size) % 4
        self.file.write(b"\0" * pad + data)
        view = {"buffer": 0, "byteOffset": self.size + pad, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.size += pad + len(data)
        self.views.append(view)
        return len(self.views) - 1


class _RawJson(str):
    """A JSON value already serialised: :func:`_json_text` writes it as it is."""


def _json_text(value) -> str:
    """``json.dumps(value, separators=(",", ":"))`` with :class:`_RawJson` values written as they are."""
    if isinstance(value, _RawJson):
        return value
    if isinstance(value, dict):
        return "{" + ",".join(json.dumps(str(k)) + ":" + _json_text(v) for k, v in value.items()) + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_json_text(v) for v in value) + "]"
    return json.dumps(value, separators=(",", ":"))


class SceneGlbWriter:
    """``scene.glb`` written one character at a time: :meth:`add` puts a character's buffers into a
    spool file beside ``path`` (only the JSON, a few KB a character, stays in memory); :meth:`finish`
    adds the template's boxes and writes the GLB. The same document as :func:`scene_glb_bytes`, the
    boxes after the characters. A context manager: leaving without finishing removes the spool."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.spool_path = self.path.with_name(f".{self.path.name}.bin")
        self.spool = open(self.spool_path, "wb")
        self.builder = GltfBuilder()
        self.builder.buf = _SpooledBuffer(self.spool)

    def __enter__(self) -> "SceneGlbWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.spool.close()
        self.spool_path.unlink(missing_ok=True)

    def add(self, ch) -> None:
        add_character(self.builder, ch, ch.matrix)
        self._freeze()

    def add_glb(self, data: bytes, transform: np.ndarray) -> None:
        """A character's own .glb (:func:`character_glb_bytes`) placed by ``transform`` (its
        ``matrix``): the same character as :meth:`add` gives, from bytes a worker made."""
        self.builder.add_glb(data, transform)
        self._freeze()

    def _freeze(self) -> None:
        """The accessors, buffer views and animation channels added so far held as JSON text (~1,500
        small dicts a character, ~2 MB of Python objects: a quarter of that as text)."""
        b = self.builder
        for items in (b.buf.accessors, b.buf.views, *(a[k] for a in b.animations for k in ("samplers", "channels"))):
            for i in range(len(items) - 1, -1, -1):
                if isinstance(items[i], _RawJson):
                    break
                items[i] = _RawJson(json.dumps(items[i], separators=(",", ":")))

    def finish(self, template=None) -> Path:
        for box in getattr(template, "boxes", ()):
            positions, normals, tris = box_part(box.size)
            self.builder.add_mesh(box.name, positions, normals, tris, box.colour, box_matrix(box.center, box.yaw))
        buf = self.builder.buf
        self.spool.write(b"\0" * ((-buf.size) % 4))
        buf.size += (-buf.size) % 4
        self.spool.close()
        buf.chunks = []  # document() asks the buffer for its bytes: the spool is copied below instead
        doc, _ = self.builder.document(getattr(template, "name", None) or "scene", generator="crowdgen")
        doc["buffers"] = [{"byteLength": buf.size}]
        text = _json_text(doc).encode()
        text += b" " * ((-len(text)) % 4)
        total = 12 + 8 + len(text) + 8 + buf.size
        if total >= 2**32:
            raise CrowdgenError(f"scene.glb would be {total / 2**30:.1f} GiB, over glTF's 4 GiB limit",
                                hint="build without --glb for the scene, or with fewer characters")
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        with open(tmp, "wb") as out, open(self.spool_path, "rb") as spool:
            out.write(struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(text), b"JSON") + text
                      + struct.pack("<I4s", buf.size, b"BIN\0"))
            shutil.copyfileobj(spool, out, 1 << 20)
        os.replace(tmp, self.path)
        return self.path


def write_character_glb(ch, path: str | os.PathLike) -> Path:
    return write_atomic(Path(path), character_glb_bytes(ch))
