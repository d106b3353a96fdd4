"""The character's hair on its body: the face pipeline's anchored hair, skinned to the rig.

The hair mesh of the character's :class:`~crowdgen.face.model.Appearance` (style, colour,
seed: ``crowdgen.face.hair``) is anchored to head skin vertices (``h = Σ w_k V[a_k] + o``,
four anchors each). The body's head vertices *are* the synthesized head's
(``Body.vertices_dm[head_index]``), so the hair is placed on the synthesized head in the
head model's frame (decimetres) and stood on the body with the body's ``offset_dm``,
exactly as the head itself.

Skin weights: each hair vertex blends the rig weights of its four anchors with the anchor
weights, keeps the four largest and renormalises them. On the scalp that is weight 1 on
``head``; a curtain of long hair that hangs beside the neck also follows ``neck_01`` and the
shoulders, as the skin it lies against does, so posing does not push the skin through it
(measured against the hair re-placed on the posed skin: within 1.3 mm in ``idle``, 1.7 mm
in ``sit``, 5.3 mm in ``t-pose``; weight 1 on ``head`` gives 3.8, 4.8 and 7.0 mm).

Painted styles (``bald``, ``buzz``) have no geometry: their hair is the scalp overlay of
the skin texture (``crowdgen.mesh.realistic_albedo``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crowdgen.body.assets import top_influences
from crowdgen.body.skeleton import skin_points
from crowdgen.mesh.face import hair_sheets, welded_normals
from crowdgen.mesh.part import METRES_PER_UNIT, frozen_array

#: Rig influences kept per hair vertex (as for every body part).
INFLUENCES = 4
#: Hair stays this far out of the body and clothes below the head (decimetres: 4 mm) …
DRAPE_CLEARANCE_DM = 0.04
#: … where it comes within this reach of them (2.5 cm).
DRAPE_REACH_DM = 0.25


@dataclass(frozen=True)
class HairPiece:
    """The hair as a body part, in the head model's frame (decimetres)."""

    sources: np.ndarray  # (k,) hm08 vertex of each render vertex's strongest anchor
    positions_dm: np.ndarray  # (k, 3) both sides of each sheet
    normals: np.ndarray  # (k, 3)
    uv: np.ndarray  # (k, 2), strands repeat around the head (u in [0, 4])
    triangles: np.ndarray  # (t, 3)
    texture: np.ndarray  # (H, W, 3) uint8
    alpha: np.ndarray | None  # (H, W) uint8 strand coverage (exports only)
    joints: np.ndarray  # (k, 4) rig joint indices
    weights: np.ndarray  # (k, 4) float32, rows sum to 1
    style: str


def blended_influences(anchor_rows: np.ndarray, anchor_weight: np.ndarray, joints: np.ndarray,
                       weights: np.ndarray, n_joints: int, keep: int = INFLUENCES) -> tuple[np.ndarray, np.ndarray]:
    """Skin weights of points anchored to mesh vertices: ``Σ_k anchor_weight_k · W[anchor_k]``
    over the rig weights ``W`` (``joints``/``weights`` (V, m) per mesh vertex), the ``keep``
    largest per point, renormalised (:func:`crowdgen.body.assets.top_influences`: largest
    first, unused slots joint 0 with weight 0). Returns joints (n, keep) and float32 weights."""
    n = len(anchor_rows)
    j = joints[anchor_rows].reshape(n, -1)  # (n, k·m)
    w = (anchor_weight[:, :, None] * weights[anchor_rows].astype(np.float64)).reshape(n, -1)
    dense = np.zeros((n, n_joints))
    np.add.at(dense, (np.repeat(np.arange(n), j.shape[1]), j.ravel().astype(np.int64)), w.ravel())
    top, tw = top_influences(dense, keep)
    return top.astype(joints.dtype), tw.astype(np.float32)


def drape(points: np.ndarray, surface: np.ndarray, normals: np.ndarray, clearance: float, reach: float,
          rounds: int = 4) -> np.ndarray:
    """``points`` pushed out of a surface (its vertices and unit normals) to ``clearance`` along
    the normal of the nearest vertex they lie behind (among the 6 nearest within ``reach``)."""
    from scipy.spatial import cKDTree

    points = np.array(points, dtype=np.float64)
    tree = cKDTree(surface)
    rows = np.arange(len(points))
    for _ in range(rounds):
        dist, idx = tree.query(points, k=6, distance_upper_bound=reach)
        ok = np.isfinite(dist)
        if not ok.any():
            break
        safe = np.where(ok, idx, 0)
        depth = np.where(ok, np.einsum("nkd,nkd->nk", points[:, None] - surface[safe], normals[safe]), np.inf)
        k = depth.argmin(axis=1)
        push = np.clip(clearance - depth[rows, k], 0, None)
        if not push.any():
            break
        points += push[:, None] * normals[safe[rows, k]]
    return points


def drape_on_body(body):
    """``body`` with its hair kept out of its clothes and the skin below its head *in its pose*
    (:data:`DRAPE_CLEARANCE_DM` where they come within :data:`DRAPE_REACH_DM`), so long hair lies on
    the shoulders the character stands with. The draped points are moved back to the bind pose
    through their own skinning (the inverse of each vertex's blended matrix), so skinning the
    stored hair gives the draped hair exactly; hair that clears the body is unchanged."""
    from dataclasses import replace

    names = [p.name for p in body.parts]
    if "hair" not in names:
        return body
    h = names.index("hair")
    mats = body.skeleton.skinning_matrices()
    surface, normals = [], []
    for i, (part, j, w) in enumerate(zip(body.parts, body.joints, body.weights)):
        if part.name in ("hair", "eyes", "teeth"):
            continue
        keep = slice(None) if part.name != "skin" else body.head_rows("skin") < 0  # not the head's own skin
        pts, nrm = skin_points(part.positions[keep], j[keep], w[keep].astype(np.float64), mats, part.normals[keep])
        surface.append(pts)
        normals.append(nrm)
    hair, j, w = body.parts[h], body.joints[h], body.weights[h].astype(np.float64)
    n = len(hair.positions) // 2  # the two sides of each sheet share their points
    blend = np.einsum("ki,kiab->kab", w[:n], mats[j[:n].astype(np.int64)])  # (n, 4, 4)
    posed = np.einsum("kab,kb->ka", blend[:, :3, :3], hair.positions[:n]) + blend[:, :3, 3]
    draped = drape(posed, np.concatenate(surface), np.concatenate(normals), DRAPE_CLEARANCE_DM * METRES_PER_UNIT,
                   DRAPE_REACH_DM * METRES_PER_UNIT)
    moved = np.flatnonzero(np.any(draped != posed, axis=1))
    if not len(moved):
        return body
    bind = hair.positions[:n].copy()
    bind[moved] = np.linalg.solve(blend[moved, :3, :3], (draped[moved] - blend[moved, :3, 3])[:, :, None])[:, :, 0]
    nrm = welded_normals(bind, hair.triangles[: len(hair.triangles) // 2])
    new = replace(hair, positions=frozen_array(np.concatenate([bind, bind])),
                  normals=frozen_array(np.concatenate([nrm, -nrm])))
    parts = tuple(new if i == h else p for i, p in enumerate(body.parts))
    body.metrics["hair_draped_vertices"] = int(len(moved))
    return replace(body, parts=parts)


def hair_piece(face_model, body_model, head_vertices: np.ndarray, appearance) -> HairPiece | None:
    """The hair of ``appearance`` on the synthesized head ``head_vertices`` (decimetres, head
    model rows) with its skin weights on ``body_model``'s rig; None for painted styles."""
    sheets = hair_sheets(face_model, head_vertices, appearance)
    if sheets is None:
        return None
    hair, positions, normals, uv, triangles = sheets
    a = body_model.arrays
    rows = body_model.head_index[hair.anchor_index]  # (N, 4) hm08 vertices of the anchors
    joints, weights = blended_influences(rows, hair.anchor_weight, a["joints"], a["weights"],
                                         len(body_model.rig.joints))
    strongest = rows[np.arange(len(rows)), hair.anchor_weight.argmax(axis=1)]
    twice = lambda x: np.concatenate([x, x])  # noqa: E731 - the two sides of each sheet
    return HairPiece(sources=twice(strongest).astype(np.int64), positions_dm=positions, normals=normals, uv=uv,
                     triangles=triangles, texture=hair.texture, alpha=hair.alpha, joints=twice(joints),
                     weights=twice(weights),
                     style=hair.style)
