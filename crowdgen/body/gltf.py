"""A rigged body as binary glTF 2.0 (.glb) with a skin, written directly with numpy.

Layout: one node per joint (TRS of the body's pose; the skin's
``inverseBindMatrices`` hold the rest pose), one root-level node per part
(``{prefix}_{part}``) with its mesh and the skin. Each primitive has
POSITION, NORMAL, JOINTS_0 (unsigned byte/short), WEIGHTS_0 (float, rows sum
to 1) and, for textured parts, TEXCOORD_0 and an embedded PNG.
"""
from __future__ import annotations

import io
import json
import os
import struct
from pathlib import Path

import numpy as np
from PIL import Image

from crowdgen.export.parts import part_name, srgb_to_linear, write_atomic

ROUGHNESS = 0.6
_FLOAT, _UBYTE, _USHORT, _UINT = 5126, 5121, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_TYPES = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}


def normalised_weights(weights: np.ndarray) -> np.ndarray:
    """float32 weights whose rows sum to 1 as closely as float32 allows."""
    w = np.asarray(weights, dtype=np.float64)
    w = (w / w.sum(axis=1, keepdims=True)).astype(np.float32)
    top = w.argmax(axis=1)
    rows = np.arange(len(w))
    rest = w.astype(np.float64).sum(axis=1) - w[rows, top]
    w[rows, top] = (1.0 - rest).astype(np.float32)
    return w


class _Buffer:
    """Accumulates bufferViews/accessors into one binary chunk."""

    def __init__(self):
        self.chunks: list[bytes] = []
        self.size = 0
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def view(self, data: bytes, target: int | None = None) -> int:
        pad = (-self.size) % 4
        if pad:
            self.chunks.append(b"\0" * pad)
            self.size += pad
        view = {"buffer": 0, "byteOffset": self.size, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.chunks.append(data)
        self.size += len(data)
        self.views.append(view)
        return len(self.views) - 1

    def accessor(self, array: np.ndarray, component: int, target: int | None = None, bounds: bool = False,
                 normalized: bool = False) -> int:
        array = np.ascontiguousarray(array)
        width = 1 if array.ndim == 1 else int(np.prod(array.shape[1:]))
        acc = {"bufferView": self.view(array.tobytes(), target), "componentType": component,
               "count": int(len(array)), "type": _TYPES[width]}
        if normalized:
            acc["normalized"] = True
        if bounds:
            flat = array.reshape(len(array), -1)
            acc["min"], acc["max"] = flat.min(axis=0).tolist(), flat.max(axis=0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def bytes(self) -> bytes:
        data = b"".join(self.chunks)
        return data + b"\0" * ((-len(data)) % 4)


def _png(image: np.ndarray) -> bytes:
    out = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(out, format="PNG")
    return out.getvalue()


def body_gltf(body, name_prefix: str | None = None) -> tuple[dict, bytes]:
    """The glTF JSON document and binary chunk of a :class:`crowdgen.body.Body`."""
    buf = _Buffer()
    skin = body.gltf_skin()
    n_joints = len(skin["joints"])
    children: dict[int, list[int]] = {}
    for j, p in enumerate(skin["parents"]):
        children.setdefault(p, []).append(j)
    nodes = []
    for j, name in enumerate(skin["joints"]):
        node = {"name": name, "translation": skin["translations"][j].tolist(), "rotation": skin["rotations"][j].tolist()}
        if j in children:
            node["children"] = children[j]
        nodes.append(node)
    ibm = np.swapaxes(skin["inverse_bind"], 1, 2).reshape(n_joints, 16).astype(np.float32)  # column-major
    skins = [{"name": f"{name_prefix or 'body'}_skin", "joints": list(range(n_joints)), "skeleton": 0,
              "inverseBindMatrices": buf.accessor(ibm, _FLOAT)}]
    joint_type, joint_dtype = (_UBYTE, np.uint8) if n_joints <= 256 else (_USHORT, np.uint16)

    meshes, materials, textures, images = [], [], [], []
    mesh_nodes = []
    for part, joints, weights in zip(body.parts, body.joints, body.weights):
        name = part_name(part, name_prefix)
        material = {"name": name, "pbrMetallicRoughness": {
            "baseColorFactor": np.append(srgb_to_linear(part.base_colour), 1.0).tolist(),
            "metallicFactor": 0.0, "roughnessFactor": ROUGHNESS}}
        attributes = {
            "POSITION": buf.accessor(part.positions.astype(np.float32), _FLOAT, _ARRAY_BUFFER, bounds=True),
            "NORMAL": buf.accessor(part.normals.astype(np.float32), _FLOAT, _ARRAY_BUFFER),
        }
        if part.texture is not None:
            uv = np.column_stack([part.uv[:, 0], 1.0 - part.uv[:, 1]]).astype(np.float32)  # glTF v runs down
            attributes["TEXCOORD_0"] = buf.accessor(uv, _FLOAT, _ARRAY_BUFFER)
            images.append({"bufferView": buf.view(_png(part.texture)), "mimeType": "image/png", "name": name})
            textures.append({"sampler": 0, "source": len(images) - 1})
            material["pbrMetallicRoughness"]["baseColorTexture"] = {"index": len(textures) - 1}
        attributes["JOINTS_0"] = buf.accessor(joints.astype(joint_dtype), joint_type, _ARRAY_BUFFER)
        attributes["WEIGHTS_0"] = buf.accessor(normalised_weights(weights), _FLOAT, _ARRAY_BUFFER)
        indices = part.triangles.astype(np.uint16 if part.n_vertices < 65536 else np.uint32).ravel()
        primitive = {"attributes": attributes, "material": len(materials), "mode": 4,
                     "indices": buf.accessor(indices, _USHORT if indices.dtype == np.uint16 else _UINT,
                                             _ELEMENT_ARRAY_BUFFER)}
        materials.append(material)
        meshes.append({"name": name, "primitives": [primitive]})
        nodes.append({"name": name, "mesh": len(meshes) - 1, "skin": 0})
        mesh_nodes.append(len(nodes) - 1)

    doc = {
        "asset": {"version": "2.0", "generator": "crowdgen.body"},
        "scene": 0,
        "scenes": [{"name": name_prefix or "body", "nodes": [0] + mesh_nodes}],
        "nodes": nodes, "meshes": meshes, "materials": materials, "skins": skins,
        "accessors": buf.accessors, "bufferViews": buf.views,
    }
    if images:
        doc.update(images=images, textures=textures,
                   samplers=[{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}])
    binary = buf.bytes()
    doc["buffers"] = [{"byteLength": len(binary)}]
    return doc, binary


def glb_bytes(doc: dict, binary: bytes) -> bytes:
    """Pack a glTF document and its binary chunk into GLB container bytes."""
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * ((-len(text)) % 4)
    total = 12 + 8 + len(text) + 8 + len(binary)
    return (struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(text), b"JSON") + text
            + struct.pack("<I4s", len(binary), b"BIN\0") + binary)


def write_body_glb(body, path: str | os.PathLike, *, name_prefix: str | None = None) -> Path:
    """Write a rigged body as .glb (metres, Y up, +Z forward), atomically."""
    return write_atomic(Path(path), glb_bytes(*body_gltf(body, name_prefix)))
