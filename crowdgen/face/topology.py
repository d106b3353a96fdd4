"""The head sub-mesh of hm08: head and neck skin, eyeballs and teeth.

The head is cut out of the full-body base mesh once; every later array in the
face model is indexed by *head vertex* (0 … n-1) and :attr:`HeadTopology.base_index`
maps back to hm08 vertex numbers, so MakeHuman targets and the body share
vertices exactly.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from crowdgen.face.assets import BaseMesh

#: Quads of the body group whose vertices all lie above this height (decimetres,
#: between the clavicles at 5.19 and the neck joint at 5.89) form the head and neck.
NECK_CUT_Y = 5.75
#: Helper meshes that move with the face; each belongs to one region.
HELPER_PARTS = {
    "helper-l-eye": "eyes",
    "helper-r-eye": "eyes",
    "helper-upper-teeth": "mouth",
    "helper-lower-teeth": "mouth",
}


@dataclass(frozen=True)
class HeadTopology:
    """Index bookkeeping of the head mesh."""

    base_index: np.ndarray  # (n,) hm08 vertex index of each head vertex
    part: np.ndarray  # (n,) int: 0 skin, 1 eyeball, 2 teeth
    triangles: np.ndarray  # (F, 3) head vertex indices
    triangle_uv: np.ndarray  # (F, 3) indices into ``uvs``
    triangle_part: np.ndarray  # (F,) part of each triangle
    uvs: np.ndarray  # (T, 2)
    neighbours: sp.csr_matrix  # (n, n) vertex adjacency of the skin

    @property
    def n_vertices(self) -> int:
        return len(self.base_index)

    @property
    def skin(self) -> np.ndarray:
        return self.part == 0


PART_NAMES = ("skin", "eyeball", "teeth")


def _quads_to_triangles(quads: np.ndarray) -> np.ndarray:
    return np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])


def build_head_topology(mesh: BaseMesh) -> HeadTopology:
    """Cut head, neck and helper parts out of the body mesh."""
    groups = {name: i for i, name in enumerate(mesh.group_names)}
    body = mesh.face_groups == groups["body"]
    above = mesh.vertices[mesh.quads[:, :], 1].min(axis=1) > NECK_CUT_Y
    candidate = np.flatnonzero(body & above)
    # keep the connected piece that holds the top of the head (drops stray shoulder bits)
    quads = mesh.quads[candidate]
    n_all = len(mesh.vertices)
    edges = np.concatenate([quads[:, [0, 1]], quads[:, [1, 2]], quads[:, [2, 3]], quads[:, [3, 0]]])
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n_all, n_all))
    _, label = csgraph.connected_components(graph, directed=False)
    top = quads.ravel()[np.argmax(mesh.vertices[quads.ravel(), 1])]
    skin_quads = candidate[label[quads[:, 0]] == label[top]]

    quad_sets = [(skin_quads, 0)]
    for name, _region in HELPER_PARTS.items():
        part = 1 if "eye" in name else 2
        quad_sets.append((np.flatnonzero(mesh.face_groups == groups[name]), part))

    all_quads = np.concatenate([q for q, _ in quad_sets])
    quad_part = np.concatenate([np.full(len(q), p) for q, p in quad_sets])
    base_index = np.unique(mesh.quads[all_quads])
    remap = np.full(n_all, -1, dtype=np.int64)
    remap[base_index] = np.arange(len(base_index))

    tri = _quads_to_triangles(remap[mesh.quads[all_quads]])
    tri_uv = _quads_to_triangles(mesh.quad_uvs[all_quads])
    tri_part = np.concatenate([quad_part, quad_part])
    part = np.zeros(len(base_index), dtype=np.int64)
    part[tri[:, 0]] = tri_part
    part[tri[:, 1]] = tri_part
    part[tri[:, 2]] = tri_part

    n = len(base_index)
    skin_tri = tri[tri_part == 0]
    e = np.concatenate([skin_tri[:, [0, 1]], skin_tri[:, [1, 2]], skin_tri[:, [2, 0]]])
    adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    adj = ((adj + adj.T) > 0).astype(np.float64).tocsr()
    return HeadTopology(
        base_index=base_index,
        part=part,
        triangles=tri,
        triangle_uv=tri_uv,
        triangle_part=tri_part,
        uvs=mesh.uvs.copy(),
        neighbours=adj,
    )


def split_by_uv(triangles: np.ndarray, triangle_uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split vertices along UV seams, as renderers and glTF need.

    Returns ``(render_vertex_source, render_uv_index, render_triangles)``: render
    vertex k copies head vertex ``render_vertex_source[k]`` with UV
    ``render_uv_index[k]``.
    """
    pairs = np.stack([triangles.ravel(), triangle_uv.ravel()], axis=1)
    unique, inverse = np.unique(pairs, axis=0, return_inverse=True)
    return unique[:, 0], unique[:, 1], inverse.reshape(-1, 3)


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray, fallback=None) -> np.ndarray:
    """Area-weighted unit vertex normals (vectorised; the one implementation every package uses).

    Each vertex sums the cross products of its triangles in triangle order (``bincount``), so the
    result is the same to the bit on every call. Vertices with no (or only degenerate) triangles
    get ``fallback`` when one is given, else a zero vector."""
    vertices = np.asarray(vertices)
    triangles = np.asarray(triangles)
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    face_n = np.repeat(np.cross(b - a, c - a), 3, axis=0)
    corners = triangles.ravel()
    normals = np.stack([np.bincount(corners, face_n[:, k], minlength=len(vertices)) for k in range(3)], axis=1)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    unit = normals / np.maximum(length, 1e-12)
    return unit if fallback is None else np.where(length > 1e-12, unit, fallback)
