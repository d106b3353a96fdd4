"""Levels of detail: the same character with fewer triangles, for the distance.

LOD0 is the body as built. LOD1 and LOD2 decimate every part to its share of the level's
triangle budget (:data:`LOD_BUDGETS`) by quadric edge collapse (``fast-simplification``),
keeping every border (UV seams, a sleeve's hem, the neck cut) where the budget allows and
otherwise welding the seams shut first, so they never open (:func:`decimate`). Every vertex of a
level stands for one vertex of LOD0 (its source in the collapse), from which it takes its UV,
skin weights and hm08 source, so the level is skinned by the same skeleton, carries the same
textures, and the face's blend shapes apply to it (``Body.head_rows``). :func:`lod_levels` makes
each level from the one before (LOD2 from LOD1's 10,000 triangles instead of the body's ~36,000:
half the time, the same triangle counts).
"""
from __future__ import annotations

from dataclasses import replace

import fast_simplification
import numpy as np

from crowdgen.face.topology import vertex_normals
from crowdgen.mesh.part import frozen_array

#: Triangle budget of each level, and each part's share of it (parts absent from a body give
#: theirs to none; a part with a zero share is left out of that level).
LOD_BUDGETS = {1: 10_000, 2: 2_000}
PART_SHARES = {
    1: {"skin": 0.40, "outfit": 0.26, "shoes": 0.06, "hair": 0.14, "eyes": 0.028, "teeth": 0.0},
    2: {"skin": 0.40, "outfit": 0.28, "shoes": 0.07, "hair": 0.14, "eyes": 0.04, "teeth": 0.0},
}
#: Any other part (a helper garment: top, trousers, skirt …) shares this of the level's budget.
OTHER_SHARE = 0.08


def _weld(positions: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(welded positions, welded triangles, welded index of each render vertex): render vertices at
    the same place (split along UV seams) become one."""
    key = np.round(np.asarray(positions, dtype=np.float64) * 1e6).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    tri = inverse[triangles]
    keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    return np.array(positions, dtype=np.float64)[first], tri[keep], inverse


def _collapse(points: np.ndarray, tri: np.ndarray, target: int, keep_borders: bool):
    """Quadric edge collapse to ``target`` triangles: ``(points, triangles, old → new vertex map)``."""
    _, faces, collapses = fast_simplification.simplify(points, tri.astype(np.int32), target_count=target,
                                                       return_collapses=True, preserve_border=keep_borders)
    return fast_simplification.replay_simplification(points, tri.astype(np.int32), collapses)


def _compact(points: np.ndarray, faces: np.ndarray, mapping: np.ndarray, rep_of_old: np.ndarray):
    """Drop unused vertices; each kept one's representative LOD0 render vertex (the first old vertex
    mapped to it, through ``rep_of_old``)."""
    first = np.full(len(points), -1, dtype=np.int64)
    order = np.arange(len(mapping))[::-1]
    first[mapping[order]] = order
    used = np.unique(faces)
    remap = np.full(len(points), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return points[used], remap[faces], rep_of_old[first[used]]


def decimate(positions: np.ndarray, triangles: np.ndarray, target: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decimate a render mesh to about ``target`` triangles. Returns ``(positions (k, 3), triangles
    (t, 3), representative (k,))``: each new vertex's LOD0 render vertex, whose attributes it takes.

    First with every border kept (UV seams and open edges stay exactly where they are, so textures
    do not smear); where that cannot get near the target, the seams are welded shut and the
    borders may collapse too (a seam's triangles then take one side's UVs)."""
    positions = np.array(positions, dtype=np.float64)  # a writable copy: the extension refuses read-only arrays
    if len(triangles) <= target:
        return positions, np.asarray(triangles, dtype=np.int64), np.arange(len(positions))
    points, faces, mapping = _collapse(positions, triangles, target, keep_borders=True)
    if len(faces) <= target * 1.05:
        return _compact(points, faces, mapping, np.arange(len(positions)))
    welded, tri, render_to_weld = _weld(positions, triangles)
    points, faces, mapping = _collapse(welded, tri, target, keep_borders=False)
    return _compact(points, faces, mapping, np.unique(render_to_weld, return_index=True)[1])


def lod_body(body, level: int):
    """The body at a level of detail (:data:`LOD_BUDGETS`): a :class:`~crowdgen.body.model.Body`
    with decimated parts, the same skeleton, textures and expression; level 0 is the body itself."""
    if level == 0:
        return body
    if level not in LOD_BUDGETS:
        raise ValueError(f"LOD level must be 0, {', '.join(map(str, LOD_BUDGETS))}, got {level}")
    shares = PART_SHARES[level]
    parts, sources, joints, weights = [], [], [], []
    for part, src, j, w in zip(body.parts, body.sources, body.joints, body.weights):
        share = shares.get(part.name, OTHER_SHARE)
        if share <= 0:
            continue
        target = max(int(LOD_BUDGETS[level] * share), 12)
        pos, tri, rep = decimate(part.positions, part.triangles, target)
        normals = vertex_normals(pos, tri, fallback=np.array([0.0, 0.0, 1.0]))
        parts.append(replace(part, positions=frozen_array(pos), normals=frozen_array(normals),
                             uv=frozen_array(part.uv[rep]), triangles=frozen_array(tri, np.int64)))
        sources.append(frozen_array(src[rep], np.int64))
        joints.append(frozen_array(j[rep]))
        weights.append(frozen_array(w[rep], np.float32))
    metrics = {**body.metrics, "lod": level, "triangles": int(sum(len(p.triangles) for p in parts))}
    return replace(body, parts=tuple(parts), sources=tuple(sources), joints=tuple(joints), weights=tuple(weights),
                   metrics=metrics)


def lod_levels(body) -> tuple:
    """The body at every level of :data:`LOD_BUDGETS` (ascending), each decimated from the previous
    level (:func:`lod_body`); every level's vertices still stand for LOD0 vertices."""
    levels, previous = [], body
    for level in sorted(LOD_BUDGETS):
        previous = lod_body(previous, level)
        levels.append(previous)
    return tuple(levels)
