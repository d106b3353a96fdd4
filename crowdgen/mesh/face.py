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

import numpy as np

from crowdgen.errors import CrowdgenError
from crowdgen.face import brows as brows_mod
from crowdgen.face import hair as hair_mod
from crowdgen.face.topology import vertex_normals
from crowdgen.mesh.part import METRES_PER_UNIT, NO_NORMAL, MeshPart, frozen_array
from crowdgen.render import realism
from crowdgen.render.renderer import TEETH_COLOUR

#: (name, triangle_part of the face model) of the exported parts, in order.
PARTS = (("skin", 0), ("eyes", 1), ("teeth", 2))  # plus "hair" when an appearance is given


def face_parts(model, vertices: np.ndarray, albedo: np.ndarray, appearance=None) -> list[MeshPart]:
    """Skin, eye and teeth parts of one face, and its hair when an ``appearance`` is given.

    ``vertices`` (n, 3) are head vertices in MakeHuman decimetres (from
    ``model.geometry``), ``albedo`` (P, 3) the head-texel albedo (from
    ``model.texture``), ``appearance`` the character's look
    (``crowdgen.face.model.appearance_for(face)``, or a framing's ``appearance``);
    without it the bare head is exported (no hair, no painted overlay). The model's arrays are only read.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.shape != (len(model.part), 3):
        raise CrowdgenError(f"vertices must have shape ({len(model.part)}, 3) for this face model, got {vertices.shape}")
    normals = vertex_normals(vertices, model.triangles, fallback=NO_NORMAL)
    if appearance is None:
        textures = {"skin": model.texture_image(albedo), "eyes": model.arrays["eye_texture"], "teeth": None}
    else:
        textures = {"skin": model.texture_image(realistic_albedo(model, albedo, appearance)),
                    "eyes": realism.eye_texture(model, appearance), "teeth": None}
    parts = []
    for name, index in PARTS:
        src, uv, triangles = model.part_mesh(index)
        texture = textures[name]
        parts.append(MeshPart(
            name=name,
            positions=frozen_array(vertices[src] * METRES_PER_UNIT),
            normals=frozen_array(normals[src]),
            uv=frozen_array(uv),
            triangles=frozen_array(triangles, np.int64),
            texture=None if texture is None else frozen_array(texture, np.uint8),
            base_colour=(1.0, 1.0, 1.0) if texture is not None else tuple(float(c) for c in TEETH_COLOUR),
        ))
    if appearance is not None:
        hair = hair_part(model, vertices, appearance)
        if hair is not None:
            parts.append(hair)
    return parts


def part_sources(model) -> dict[str, np.ndarray]:
    """Per exported head part (skin, eyes, teeth), the head-model vertex of each part vertex
    (``face_parts`` positions are ``vertices[src] * METRES_PER_UNIT``)."""
    out = {}
    for name, index in PARTS:
        out[name] = model.part_mesh(index)[0]
    return out


def realistic_albedo(model, albedo: np.ndarray, appearance) -> np.ndarray:
    """Head-texel albedo with the render's skin overlay and the brow hairs painted in."""
    out = realism.skin_overlay(model, appearance).apply(np.asarray(albedo, dtype=np.float64))
    pos = realism.texel_geometry(model).pos
    drawn = brows_mod.drawn_over(model, appearance.brows, appearance.gender)
    alpha, colour = brows_mod.paint_on_texels(model, drawn, appearance.seed, pos)
    return out * (1 - alpha[:, None]) + colour * alpha[:, None]


def hair_sheets(model, vertices: np.ndarray, appearance):
    """The anchored hair mesh of ``appearance`` placed on a head with these ``vertices``
    (decimetres), both faces of each sheet: ``(hair, positions (2N, 3) dm, normals, uv,
    triangles)`` with vertex ``i`` and ``N + i`` the two sides of hair vertex ``i`` of
    ``hair`` (a :class:`crowdgen.face.hair.HairMesh`); None for painted styles (bald, buzz)."""
    hair = hair_mod.build_hair(model, appearance.hair, appearance.seed, appearance.hair_colour)
    if hair is None:
        return None
    pos = close_back_seam(hair.place(np.asarray(vertices, dtype=np.float64)), hair.uv)
    nrm = welded_normals(pos, hair.triangles)
    k = len(pos)
    triangles = np.concatenate([hair.triangles, hair.triangles[:, ::-1] + k])
    return (hair, np.concatenate([pos, pos]), np.concatenate([nrm, -nrm]),
            np.concatenate([hair.uv, hair.uv]).astype(np.float64), triangles)


#: Columns of the hair grid on each side of the back over which :func:`close_back_seam` spreads its correction.
SEAM_TAPER_COLUMNS = 4


def close_back_seam(positions: np.ndarray, uv: np.ndarray, taper: int = SEAM_TAPER_COLUMNS) -> np.ndarray:
    """Hair positions with the grid closed at the back of the head.

    The hair grid runs in columns of azimuth from −180° to 180° (``u`` grows with the
    column); the first and last columns lie at the same azimuth but their noise, fall and
    side-parting sweep are drawn apart, so they stand up to ~1 cm apart (a crack down the
    back: invisible in the face renders, which look at the front, but not on a body seen
    from behind). Both move to their mean, and the correction fades out over ``taper``
    columns on each side."""
    u = np.asarray(uv)[:, 0]
    values, column = np.unique(u, return_inverse=True)
    column = column.ravel()
    n = len(values)
    if n < 2 * taper + 2:
        return positions
    rows = [np.flatnonzero(column == j) for j in (0, n - 1)]  # vertices of a column, crown first
    k = min(len(rows[0]), len(rows[1]))
    gap = positions[rows[1][:k]] - positions[rows[0][:k]]
    out = positions.copy()
    for j in range(taper):
        w = 0.5 * (1.0 - j / taper)
        first, last = np.flatnonzero(column == j), np.flatnonzero(column == n - 1 - j)
        m = min(k, len(first), len(last))
        out[first[:m]] += w * gap[:m]
        out[last[:m]] -= w * gap[:m]
    out[rows[1][:k]] = out[rows[0][:k]]  # the same points, bit for bit
    return out


def welded_normals(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit vertex normals of a hair sheet, averaged over vertices at the same place (the hair
    grid's columns meet at the crown and close where the azimuth wraps at the back: without
    it each copy shades from one side only and the seam shows)."""
    nrm = vertex_normals(positions, triangles)
    nrm[np.linalg.norm(nrm, axis=1) < 0.5] = 0.0
    _, group = np.unique(np.round(positions, 9), axis=0, return_inverse=True)
    group = group.ravel()
    total = np.zeros((group.max() + 1, 3))
    np.add.at(total, group, nrm)
    out = total[group]
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return np.where(length > 1e-9, out / np.maximum(length, 1e-9), (0.0, 1.0, 0.0))


def hair_part(model, vertices: np.ndarray, appearance) -> MeshPart | None:
    """The "hair" part: the anchored hair mesh on this head, both faces of each sheet."""
    sheets = hair_sheets(model, vertices, appearance)
    if sheets is None:
        return None
    hair, positions, normals, uv, triangles = sheets
    return MeshPart(name="hair", positions=frozen_array(positions * METRES_PER_UNIT), normals=frozen_array(normals),
                    uv=frozen_array(uv), triangles=frozen_array(triangles, np.int64),
                    texture=frozen_array(hair.texture, np.uint8), base_colour=(1.0, 1.0, 1.0),
                    alpha=None if hair.alpha is None else frozen_array(hair.alpha, np.uint8))
