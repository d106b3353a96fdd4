"""A rigged body as binary glTF 2.0 (.glb) with a skin, written directly with numpy.

Layout: one node per joint (TRS of the body's pose; the skin's
``inverseBindMatrices`` hold the rest pose), one node per part (``{prefix}_{part}``)
with its mesh and the skin ``{prefix}_rig``, at the scene root or, for a crowd
character (:class:`GltfBuilder` with a ``parent``), under the character's node,
which places it and carries its metadata. Each primitive has
POSITION, NORMAL, JOINTS_0 (unsigned byte/short), WEIGHTS_0 (float, rows sum
to 1) and, for textured parts, TEXCOORD_0 and an embedded PNG (sampled clamped to
the edge, or repeating where the UVs run outside [0, 1]: the hair).
"""
from __future__ import annotations

import hashlib
import json
import os
import struct
from pathlib import Path

import numpy as np

from crowdgen.body.skeleton import quaternions
from crowdgen.fileio import png_bytes, write_atomic
from crowdgen.errors import CrowdgenError
from crowdgen.mesh.maps import vertex_tangents
from crowdgen.mesh.part import ROUGHNESS, part_name, srgb_to_linear, texture_wraps

_FLOAT, _UBYTE, _USHORT, _UINT = 5126, 5121, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_CLAMP, _REPEAT = 33071, 10497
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


def _tangents(part) -> np.ndarray | None:
    """TANGENT of a part whose material has a normal map (else none)."""
    if part.normal_map is None or part.texture is None:
        return None
    return vertex_tangents(part.positions, part.normals, part.uv, part.triangles)


#: Alpha below this cuts a textured part out (glTF alphaMode MASK, USD opacityThreshold).
ALPHA_CUTOFF = 0.5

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

    def sparse_vec3_targets(self, count: int, rows: np.ndarray, values: np.ndarray) -> list[int]:
        """One FLOAT VEC3 accessor per target of ``values`` (T, m, 3), stored sparsely: each an array of
        ``count`` rows that is zero except at ``rows`` (m,), ascending, and only its non-zero rows are
        written (a morph target moves a few hundred of a body part's thousands of vertices)."""
        values = np.ascontiguousarray(values, dtype=np.float32)
        rows = np.asarray(rows, dtype=np.int64)
        if not len(rows):
            values = np.zeros((len(values), 1, 3), np.float32)  # bounds of an all-zero target
        moved = np.abs(values).max(axis=2) > 0  # (T, m)
        lo, hi = values.min(axis=1), values.max(axis=1)
        if len(rows) < count:  # the rows not given are zero
            lo, hi = np.minimum(lo, 0.0), np.maximum(hi, 0.0)
        out = []
        for t in range(len(values)):
            acc = {"componentType": _FLOAT, "count": int(count), "type": "VEC3", "min": lo[t].tolist(),
                   "max": hi[t].tolist()}
            hit = np.flatnonzero(moved[t])
            if len(hit):
                acc["sparse"] = {"count": int(len(hit)),
                                 "indices": {"bufferView": self.view(rows[hit].astype(np.uint32).tobytes()),
                                             "componentType": _UINT},
                                 "values": {"bufferView": self.view(values[t, hit].tobytes())}}
            self.accessors.append(acc)
            out.append(len(self.accessors) - 1)
        return out

    def bytes(self) -> bytes:
        data = b"".join(self.chunks)
        return data + b"\0" * ((-len(data)) % 4)


class GltfBuilder:
    """A glTF document assembled from skinned bodies and plain meshes (one binary buffer).

    A body adds one node per joint (pose TRS; the skin's ``inverseBindMatrices`` hold the
    rest pose) and one node per part with its mesh and the skin. Nodes go at the scene root,
    or under ``parent`` (a node of :meth:`add_node`: a character's node, whose transform moves
    the skinned parts through their root joint; glTF ignores a skinned mesh node's own and its
    parents' transforms). Byte-identical images are stored once and shared by every material
    that shows them.
    """

    def __init__(self):
        self.buf = _Buffer()
        self.nodes: list[dict] = []
        self.scene_nodes: list[int] = []
        self.meshes: list[dict] = []
        self.materials: list[dict] = []
        self.textures: list[dict] = []
        self.images: list[dict] = []
        self.samplers: list[dict] = []
        self.skins: list[dict] = []
        self.animations: list[dict] = []
        self._image_of: dict[str, int] = {}  # SHA-256 of the PNG bytes → image index

    def _attach(self, index: int, parent: int | None) -> None:
        """Node ``index`` at the scene root (``parent`` None) or as the last child of ``parent``."""
        if parent is None:
            self.scene_nodes.append(index)
        else:
            self.nodes[parent].setdefault("children", []).append(index)

    def add_node(self, name: str, transform: np.ndarray | None = None, extras: dict | None = None,
                 parent: int | None = None) -> int:
        """A named node (``transform``: a rigid 4×4, column vectors; ``extras``: its glTF extras)
        with no mesh, to hold other nodes; returns its index."""
        node = {"name": name}
        if transform is not None:
            node.update(_trs(transform))
        if extras:
            node["extras"] = extras
        self.nodes.append(node)
        self._attach(len(self.nodes) - 1, parent)
        return len(self.nodes) - 1

    def _sampler(self, repeat: bool) -> int:
        """The sampler index (linear, mipmapped) clamping to the edge or repeating, added on first use."""
        wrap = _REPEAT if repeat else _CLAMP
        sampler = {"magFilter": 9729, "minFilter": 9987, "wrapS": wrap, "wrapT": wrap}
        if sampler not in self.samplers:
            self.samplers.append(sampler)
        return self.samplers.index(sampler)

    def _texture(self, image: np.ndarray, name: str, repeat: bool) -> int:
        """The texture index of ``image`` read through the clamping or repeating sampler. Its PNG
        is stored once per content (the image named after the first material using it), and a
        texture once per image and sampler."""
        data = png_bytes(image)
        digest = hashlib.sha256(data).hexdigest()
        if digest not in self._image_of:
            self.images.append({"bufferView": self.buf.view(data), "mimeType": "image/png", "name": name})
            self._image_of[digest] = len(self.images) - 1
        texture = {"sampler": self._sampler(repeat), "source": self._image_of[digest]}
        if texture not in self.textures:
            self.textures.append(texture)
        return self.textures.index(texture)

    def _material(self, name: str, colour, texture: np.ndarray | None = None, repeat: bool = False,
                  normal_map: np.ndarray | None = None, roughness: float = ROUGHNESS) -> int:
        """A metallic-roughness material; an RGBA ``texture`` is cut out by its alpha (MASK at 0.5:
        hair strand cards), ``normal_map`` a tangent-space normal texture."""
        material = {"name": name, "pbrMetallicRoughness": {
            "baseColorFactor": np.append(srgb_to_linear(colour), 1.0).tolist(),
            "metallicFactor": 0.0, "roughnessFactor": float(roughness)}}
        if texture is not None:
            material["pbrMetallicRoughness"]["baseColorTexture"] = {"index": self._texture(texture, name, repeat)}
            if texture.ndim == 3 and texture.shape[2] == 4:
                material.update(alphaMode="MASK", alphaCutoff=ALPHA_CUTOFF)
        if normal_map is not None:
            material["normalTexture"] = {"index": self._texture(normal_map, f"{name}_normal", repeat)}
        self.materials.append(material)
        return len(self.materials) - 1

    def _part_material(self, name: str, part) -> int:
        return self._material(name, part.base_colour, part.texture_rgba(), texture_wraps(part), part.normal_map,
                              part.roughness)

    def _primitive(self, positions, normals, triangles, material: int, uv=None, joints=None, weights=None,
                   targets=None, tangents=None) -> dict:
        """One primitive; ``targets`` ``(rows (m,), offsets (T, m, 3))`` are morph-target position offsets
        at the rows that may move (:meth:`~crowdgen.body.model.Body.expression_rows`), ``tangents`` (k, 4)
        the TANGENT attribute of a normal-mapped material."""
        buf = self.buf
        attributes = {
            "POSITION": buf.accessor(np.asarray(positions, np.float32), _FLOAT, _ARRAY_BUFFER, bounds=True),
            "NORMAL": buf.accessor(np.asarray(normals, np.float32), _FLOAT, _ARRAY_BUFFER),
        }
        if uv is not None:
            flipped = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]]).astype(np.float32)  # glTF v runs down
            attributes["TEXCOORD_0"] = buf.accessor(flipped, _FLOAT, _ARRAY_BUFFER)
        if tangents is not None:
            attributes["TANGENT"] = buf.accessor(np.asarray(tangents, np.float32), _FLOAT, _ARRAY_BUFFER)
        if joints is not None:
            jtype, jdtype = (_UBYTE, np.uint8) if joints.max(initial=0) < 256 else (_USHORT, np.uint16)
            attributes["JOINTS_0"] = buf.accessor(joints.astype(jdtype), jtype, _ARRAY_BUFFER)
            attributes["WEIGHTS_0"] = buf.accessor(normalised_weights(weights), _FLOAT, _ARRAY_BUFFER)
        indices = np.asarray(triangles).astype(np.uint16 if len(positions) < 65536 else np.uint32).ravel()
        primitive = {"attributes": attributes, "material": material, "mode": 4,
                     "indices": buf.accessor(indices, _USHORT if indices.dtype == np.uint16 else _UINT,
                                             _ELEMENT_ARRAY_BUFFER)}
        if targets is not None and len(targets[1]):
            rows, offsets = targets
            primitive["targets"] = [{"POSITION": a} for a in buf.sparse_vec3_targets(len(positions), rows, offsets)]
        return primitive

    def add_body(self, body, name_prefix: str | None = None, parent: int | None = None, clips=()) -> None:
        """A skinned body: its joint tree and part nodes at the scene root or under ``parent``;
        ``clips`` (``crowdgen.body.animation.Clip`` of its skeleton) join the animations named after
        them (one ``idle`` for a whole crowd, so importers that play one animation play everyone's)."""
        skin = body.gltf_skin()
        n_joints = len(skin["joints"])
        base = len(self.nodes)
        morphed: list[int] = []
        children: dict[int, list[int]] = {}
        for j, p in enumerate(skin["parents"]):
            children.setdefault(p, []).append(base + j)
        for j, name in enumerate(skin["joints"]):
            node = {"name": name, "translation": skin["translations"][j].tolist(),
                    "rotation": skin["rotations"][j].tolist()}
            if j in children:
                node["children"] = children[j]
            self.nodes.append(node)
        roots = children[-1]
        for root in roots:
            self._attach(root, parent)
        ibm = np.swapaxes(skin["inverse_bind"], 1, 2).reshape(n_joints, 16).astype(np.float32)  # column-major
        self.skins.append({"name": f"{name_prefix or 'body'}_rig", "joints": list(range(base, base + n_joints)),
                           "skeleton": roots[0], "inverseBindMatrices": self.buf.accessor(ibm, _FLOAT)})
        for part, joints, weights in zip(body.parts, body.joints, body.weights):
            name = part_name(part, name_prefix)
            textured = part.texture is not None
            material = self._part_material(name, part)
            targets = body.expression_rows(part.name)
            moved = bool(np.abs(targets[1]).max(initial=0.0) > 0)
            primitive = self._primitive(part.positions, part.normals, part.triangles, material,
                                        part.uv if textured else None, joints, weights, targets if moved else None,
                                        _tangents(part))
            mesh = {"name": name, "primitives": [primitive]}
            if moved:  # the face rig and resting expression: named morph targets at their weights
                mesh["weights"] = [w for _, w in body.expression]
                mesh["extras"] = {"targetNames": [n for n, _ in body.expression]}
            self.meshes.append(mesh)
            self.nodes.append({"name": name, "mesh": len(self.meshes) - 1, "skin": len(self.skins) - 1})
            self._attach(len(self.nodes) - 1, parent)
            if moved:
                morphed.append(len(self.nodes) - 1)
        for clip in clips:
            self.add_clip(clip.name, clip, base, body, morphed)

    def add_clip(self, name: str, clip, joint_base: int, body, morph_nodes=()) -> None:
        """A body's clip in the animation ``name`` (made on first use): a rotation channel per joint
        (nodes ``joint_base + j``), a translation channel per joint that moves, and, where the clip
        has blend-shape weights, a weights channel per morphed part (every target at its resting
        weight but the clip's)."""
        if list(clip.joints) != list(body.joint_names):
            raise CrowdgenError(f"clip {clip.name!r} is for another skeleton")
        buf = self.buf
        times = buf.accessor(clip.times, _FLOAT, bounds=True)
        animation = next((a for a in self.animations if a["name"] == name), None)
        if animation is None:
            animation = {"name": name, "samplers": [], "channels": []}
            self.animations.append(animation)
        samplers, channels = animation["samplers"], animation["channels"]

        def channel(node: int, path: str, values: np.ndarray) -> None:
            samplers.append({"input": times, "output": buf.accessor(np.asarray(values, np.float32), _FLOAT),
                             "interpolation": "LINEAR"})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": path}})

        for j in range(len(clip.joints)):
            channel(joint_base + j, "rotation", clip.rotations[:, j])
            moves = np.ptp(clip.translations[:, j], axis=0).max() > 1e-7
            if moves or clip.n_frames == 1:
                channel(joint_base + j, "translation", clip.translations[:, j])
        if clip.morph_weights:
            names = [n for n, _ in body.expression]
            weights = np.tile(np.array([w for _, w in body.expression], np.float32), (clip.n_frames, 1))
            for shape, track in clip.morph_weights.items():
                if shape in names:
                    weights[:, names.index(shape)] = track
            for node in morph_nodes:
                channel(node, "weights", weights.reshape(-1))  # frame-major: all targets of frame 0, …

    def add_mesh(self, name: str, positions, normals, triangles, colour, transform: np.ndarray | None = None,
                 uv: np.ndarray | None = None, texture: np.ndarray | None = None,
                 targets: np.ndarray | None = None, target_names=(), target_weights=(),
                 parent: int | None = None, part=None) -> None:
        """A plain (unskinned) mesh with one colour, or a texture read through ``uv``; ``targets``
        (T, k, 3) are named morph targets (``target_names``) at ``target_weights``; the node goes
        at the scene root or under ``parent``. ``part`` (a MeshPart) gives the material its maps
        and roughness."""
        if part is not None:
            material = self._part_material(name, part)
        else:
            wraps = texture is not None and uv is not None and len(uv) > 0 and bool(
                np.min(uv) < -1e-6 or np.max(uv) > 1.0 + 1e-6)  # hair strands repeat around the head
            material = self._material(name, colour, texture, wraps)
        sparse = None if targets is None else (np.arange(len(positions)), np.asarray(targets))
        primitive = self._primitive(positions, normals, triangles, material, uv if texture is not None else None,
                                    targets=sparse, tangents=None if part is None else _tangents(part))
        mesh = {"name": name, "primitives": [primitive]}
        if targets is not None and len(targets):
            mesh["weights"] = [float(w) for w in target_weights]
            mesh["extras"] = {"targetNames": list(target_names)}
        self.meshes.append(mesh)
        node = {"name": name, "mesh": len(self.meshes) - 1}
        if transform is not None:
            node.update(_trs(transform))
        self.nodes.append(node)
        self._attach(len(self.nodes) - 1, parent)

    def add_glb(self, data: bytes, transform: np.ndarray | None = None) -> None:
        """Everything of another GLB (one this module wrote: one buffer, one scene) in this document:
        its scene's root nodes placed by ``transform`` (a rigid 4×4 given to each root, which must
        have none of its own: a character's node of :func:`character_glb_bytes`). Indices are offset;
        images already here (same PNG bytes), samplers and textures are shared; animations join this
        document's animation of the same name. A crowd's ``scene.glb`` is its characters' .glb files
        merged so, which lets each character be made in a worker process."""
        doc, binary = unpack_glb(data)
        image_views = {img["bufferView"] for img in doc.get("images", ())}
        views = {}
        for i, v in enumerate(doc.get("bufferViews", ())):
            if i not in image_views:
                start = v.get("byteOffset", 0)
                views[i] = self.buf.view(binary[start:start + v["byteLength"]], v.get("target"))
        accessors = []
        for acc in doc.get("accessors", ()):
            acc = json.loads(json.dumps(acc))  # a deep copy
            if "bufferView" in acc:
                acc["bufferView"] = views[acc["bufferView"]]
            for part in (acc["sparse"]["indices"], acc["sparse"]["values"]) if "sparse" in acc else ():
                part["bufferView"] = views[part["bufferView"]]
            self.buf.accessors.append(acc)
            accessors.append(len(self.buf.accessors) - 1)
        images = []
        for img in doc.get("images", ()):
            v = doc["bufferViews"][img["bufferView"]]
            start = v.get("byteOffset", 0)
            png = binary[start:start + v["byteLength"]]
            digest = hashlib.sha256(png).hexdigest()
            if digest not in self._image_of:
                self.images.append(dict(img, bufferView=self.buf.view(png)))
                self._image_of[digest] = len(self.images) - 1
            images.append(self._image_of[digest])
        samplers = []
        for sampler in doc.get("samplers", ()):
            if sampler not in self.samplers:
                self.samplers.append(sampler)
            samplers.append(self.samplers.index(sampler))
        textures = []
        for tex in doc.get("textures", ()):
            tex = {"sampler": samplers[tex["sampler"]], "source": images[tex["source"]]}
            if tex not in self.textures:
                self.textures.append(tex)
            textures.append(self.textures.index(tex))
        materials = len(self.materials)
        for mat in doc.get("materials", ()):
            self.materials.append(_retextured(mat, textures))
        meshes = len(self.meshes)
        for mesh in doc.get("meshes", ()):
            mesh = json.loads(json.dumps(mesh))
            for prim in mesh["primitives"]:
                prim["attributes"] = {k: accessors[a] for k, a in prim["attributes"].items()}
                if "indices" in prim:
                    prim["indices"] = accessors[prim["indices"]]
                if "material" in prim:
                    prim["material"] += materials
                if "targets" in prim:
                    prim["targets"] = [{k: accessors[a] for k, a in t.items()} for t in prim["targets"]]
            self.meshes.append(mesh)
        nodes, skins = len(self.nodes), len(self.skins)
        for node in doc.get("nodes", ()):
            node = dict(node)
            if "children" in node:
                node["children"] = [c + nodes for c in node["children"]]
            if "mesh" in node:
                node["mesh"] += meshes
            if "skin" in node:
                node["skin"] += skins
            self.nodes.append(node)
        for skin in doc.get("skins", ()):
            skin = dict(skin, joints=[j + nodes for j in skin["joints"]])
            if "skeleton" in skin:
                skin["skeleton"] += nodes
            if "inverseBindMatrices" in skin:
                skin["inverseBindMatrices"] = accessors[skin["inverseBindMatrices"]]
            self.skins.append(skin)
        for anim in doc.get("animations", ()):
            into = next((a for a in self.animations if a["name"] == anim["name"]), None)
            if into is None:
                into = {"name": anim["name"], "samplers": [], "channels": []}
                self.animations.append(into)
            base = len(into["samplers"])
            into["samplers"].extend(dict(s, input=accessors[s["input"]], output=accessors[s["output"]])
                                    for s in anim["samplers"])
            into["channels"].extend({"sampler": c["sampler"] + base,
                                     "target": dict(c["target"], node=c["target"]["node"] + nodes)}
                                    for c in anim["channels"])
        for root in doc["scenes"][doc.get("scene", 0)]["nodes"]:
            if transform is not None:
                if any(k in self.nodes[root + nodes] for k in ("matrix", "translation", "rotation", "scale")):
                    raise CrowdgenError("a merged glTF root node that has its own transform cannot be placed")
                self.nodes[root + nodes].update(_trs(transform))
            self.scene_nodes.append(root + nodes)

    def document(self, scene_name: str = "scene", generator: str = "crowdgen.body") -> tuple[dict, bytes]:
        doc = {"asset": {"version": "2.0", "generator": generator}, "scene": 0,
               "scenes": [{"name": scene_name, "nodes": self.scene_nodes}], "nodes": self.nodes,
               "meshes": self.meshes, "materials": self.materials, "accessors": self.buf.accessors,
               "bufferViews": self.buf.views}
        if self.skins:
            doc["skins"] = self.skins
        if self.images:
            doc.update(images=self.images, textures=self.textures, samplers=self.samplers)
        if self.animations:
            doc["animations"] = self.animations
        binary = self.buf.bytes()
        doc["buffers"] = [{"byteLength": len(binary)}]
        return doc, binary


def _retextured(material: dict, textures: list[int]) -> dict:
    """A copy of a glTF material whose texture references (``{"index": i}`` under any key ending in
    ``Texture``, at any depth) point at ``textures[i]``."""
    out = {}
    for key, value in material.items():
        if isinstance(value, dict):
            value = _retextured(value, textures)
            if key.endswith("Texture") and "index" in value:
                value["index"] = textures[value["index"]]
        out[key] = value
    return out


def unpack_glb(data: bytes) -> tuple[dict, bytes]:
    """The JSON document and binary chunk of GLB bytes (the inverse of :func:`glb_bytes`)."""
    magic, version, length = struct.unpack_from("<4sII", data)
    if magic != b"glTF" or version != 2 or length != len(data):
        raise CrowdgenError("not a GLB 2.0 file (bad header)")
    n_json, kind = struct.unpack_from("<I4s", data, 12)
    if kind != b"JSON":
        raise CrowdgenError("a GLB file's first chunk must be JSON")
    doc = json.loads(data[20:20 + n_json])
    binary = b""
    if 20 + n_json < len(data):
        n_bin, kind = struct.unpack_from("<I4s", data, 20 + n_json)
        binary = data[28 + n_json:28 + n_json + n_bin]
    return doc, binary


def _trs(m: np.ndarray) -> dict:
    """glTF node translation/rotation of a rigid 4×4 (column vectors)."""
    m = np.asarray(m, dtype=np.float64)
    return {"translation": m[:3, 3].tolist(), "rotation": quaternions(m[:3, :3]).tolist()}


def body_gltf(body, name_prefix: str | None = None) -> tuple[dict, bytes]:
    """The glTF JSON document and binary chunk of a :class:`crowdgen.body.Body`."""
    builder = GltfBuilder()
    builder.add_body(body, name_prefix)
    return builder.document(name_prefix or "body")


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
