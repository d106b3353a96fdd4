"""Render-ready mesh parts of a face, shared by every exporter.

A face is exported as three parts (skin, eyes, teeth), each split along its
UV seams so that position, normal and UV share one index, as OBJ faces with
``v/vt/vn`` triples and glTF primitives need. Given the character's
:class:`~crowdgen.face.model.Appearance`, the export matches the realistic
render: the skin texture carries the skin detail, lash lines, hairline and the
brow hairs (baked in: OBJ and opaque glTF readers have no blended strips), the
eyes the iris texture, and a fourth part "hair" holds the hair mesh (both sides
of its sheets, so no reader needs double-sided materials). Units are metres, Y up, the face
looking toward +Z (the glTF convention). UVs follow the OBJ convention (v up,
image row 0 at v = 1); glTF writers flip v themselves.
"""
from __future__ import annotations

import os
import secrets
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crowdgen.errors import CrowdgenError
from crowdgen.face import brows as brows_mod
from crowdgen.face import hair as hair_mod
from crowdgen.face.topology import split_by_uv
from crowdgen.render import realism
from crowdgen.render.renderer import TEETH_COLOUR, vertex_normals

#: MakeHuman units are decimetres.
METRES_PER_UNIT = 0.1
#: (name, triangle_part of the face model) of the exported parts, in order.
PARTS = (("skin", 0), ("eyes", 1), ("teeth", 2))  # plus "hair" when an appearance is given


@dataclass(frozen=True, eq=False)
class MeshPart:
    """One part of a face mesh; all arrays are read-only."""

    name: str  # "skin", "eyes", "teeth" or "hair"
    positions: np.ndarray  # (k, 3) float64, metres
    normals: np.ndarray  # (k, 3) float64, unit length
    uv: np.ndarray  # (k, 2) float64, OBJ convention (v up)
    triangles: np.ndarray  # (t, 3) int64 indices into positions, counter-clockwise seen from outside
    texture: np.ndarray | None  # (H, W, 3) uint8 sRGB base-colour image, or None
    base_colour: tuple[float, float, float]  # sRGB in [0, 1]; multiplies the texture

    @property
    def n_vertices(self) -> int:
        return len(self.positions)


def _frozen(array: np.ndarray, dtype=None) -> np.ndarray:
    out = np.array(array, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


def face_parts(model, vertices: np.ndarray, albedo: np.ndarray, appearance=None) -> list[MeshPart]:
    """Skin, eye and teeth parts of one face, and its hair when an ``appearance`` is given.

    ``vertices`` (n, 3) are head vertices in MakeHuman decimetres (from
    ``model.geometry``), ``albedo`` (P, 3) the head-texel albedo (from
    ``model.texture``), ``appearance`` the character's look
    (``crowdgen.face.model.appearance_for(face)``, or a framing's ``appearance``);
    without it the bare head is exported as before. The model's arrays are only read.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.shape != (len(model.part), 3):
        raise CrowdgenError(f"vertices must have shape ({len(model.part)}, 3) for this face model, got {vertices.shape}")
    normals = vertex_normals(vertices, model.triangles)
    # a vertex whose triangles are all degenerate has no direction: give it +Z
    # rather than a zero vector, which readers and validators reject
    flat = np.linalg.norm(normals, axis=1) < 0.5
    normals[flat] = (0.0, 0.0, 1.0)
    if appearance is None:
        textures = {"skin": model.texture_image(albedo), "eyes": model.arrays["eye_texture"], "teeth": None}
    else:
        textures = {"skin": model.texture_image(realistic_albedo(model, albedo, appearance)),
                    "eyes": realism.eye_texture(model, appearance), "teeth": None}
    box = np.asarray(model.arrays["eye_uv_box"], dtype=np.float64)

    parts = []
    for name, index in PARTS:
        sel = model.triangle_part == index
        src, uv_index, triangles = split_by_uv(model.triangles[sel], model.triangle_uv[sel])
        uv = model.uvs[uv_index].astype(np.float64)
        if name == "eyes":
            uv = (uv - box[:2]) / (box[2:] - box[:2])
        texture = textures[name]
        parts.append(MeshPart(
            name=name,
            positions=_frozen(vertices[src] * METRES_PER_UNIT),
            normals=_frozen(normals[src]),
            uv=_frozen(uv),
            triangles=_frozen(triangles, np.int64),
            texture=None if texture is None else _frozen(texture, np.uint8),
            base_colour=(1.0, 1.0, 1.0) if texture is not None else tuple(float(c) for c in TEETH_COLOUR),
        ))
    if appearance is not None:
        hair = hair_part(model, vertices, appearance)
        if hair is not None:
            parts.append(hair)
    return parts


def realistic_albedo(model, albedo: np.ndarray, appearance) -> np.ndarray:
    """Head-texel albedo with the render's skin overlay and the brow hairs painted in."""
    out = realism.skin_overlay(model, appearance).apply(np.asarray(albedo, dtype=np.float64))
    pos = realism.texel_geometry(model).pos
    alpha, colour = brows_mod.paint_on_texels(model, appearance.brows, appearance.seed, pos)
    return out * (1 - alpha[:, None]) + colour * alpha[:, None]


def hair_part(model, vertices: np.ndarray, appearance) -> MeshPart | None:
    """The "hair" part: the anchored hair mesh on this head, both faces of each sheet."""
    hair = hair_mod.build_hair(model, appearance.hair, appearance.seed, appearance.hair_colour)
    if hair is None:
        return None
    pos = hair.place(np.asarray(vertices, dtype=np.float64))
    nrm = vertex_normals(pos, hair.triangles)
    nrm[np.linalg.norm(nrm, axis=1) < 0.5] = (0.0, 1.0, 0.0)
    k = len(pos)
    positions = np.concatenate([pos, pos]) * METRES_PER_UNIT
    normals = np.concatenate([nrm, -nrm])
    uv = np.concatenate([hair.uv, hair.uv]).astype(np.float64)
    triangles = np.concatenate([hair.triangles, hair.triangles[:, ::-1] + k])
    return MeshPart(name="hair", positions=_frozen(positions), normals=_frozen(normals), uv=_frozen(uv),
                    triangles=_frozen(triangles, np.int64), texture=_frozen(hair.texture, np.uint8),
                    base_colour=(1.0, 1.0, 1.0))


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """The sRGB transfer function inverted (glTF colour factors are linear)."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def part_name(part: MeshPart, name_prefix: str | None) -> str:
    """``"{prefix}_{part}"``, or the bare part name without a prefix."""
    return f"{name_prefix}_{part.name}" if name_prefix else part.name


def write_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to a temporary file beside ``path``, then rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with open(tmp, "xb") as fh:  # normal permissions, unlike mkstemp's 0600
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
