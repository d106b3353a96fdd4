"""Jaw and eye joints on every body: ``jaw``, ``eye_l`` and ``eye_r``, children of ``head``.

They are appended after the ``game_engine`` rig's 53 joints (:data:`FACE_JOINTS`), so the rig's
own joint indices stay as they are and parents still precede children. All three are oriented
along the body axes at rest (X toward the character's left, Y up, Z forward): a positive turn
about local X drops the chin (opens the mouth) or turns an eye down, a positive turn about
local Y turns an eye toward the character's left. At rest (and in every built pose) they keep
their offset from ``head``, so their skinning matrices are the head's and nothing moves until
a clip or an engine turns them.

Placement, on each character's own head (the head model's vertices):

* ``eye_l`` / ``eye_r``: the centre of each eyeball, the mean of its vertices (the neutral
  eyeballs are spheres and this is their centre to 1e-5 dm), the point the ARKit ``eyeLook*``
  shapes turn about (``crowdgen.face.rig``); left is the character's left, +x.
* ``jaw``: the mandible's hinge (its condyles, between the ears). MakeHuman's default skeleton
  puts its ``jaw`` bone at the ``joint-mouth`` cube, just in front of the ear canal, below and
  behind the cheekbones; here that point is carried onto each face by the skin over the
  condyles: :data:`JAW_PATCH` picks, on the neutral head, the skin vertices on both sides of
  the face in front of the ears at the hinge's height, and the hinge is their mean plus the
  neutral head's offset from that mean to the cube. A wider, taller or longer face moves it
  with its cheeks; the patch is symmetric, so the hinge stays on the midline.

Skin weights move part of what the ``head`` joint carries (never what the neck carries):

* each eyeball's vertices wholly to its eye joint;
* to ``jaw``: the lower teeth wholly (upper teeth stay on ``head``) and the lower face by a
  smooth mask — MakeHuman's own painted ``jaw`` weights of its default rig (the jaw bone and
  the lower-lip bones hanging from it; the lips are split at the mouth's slit, so the lower lip
  goes with the jaw and the upper lip stays), rescaled so the lower lip and chin are wholly on
  the jaw (:data:`JAW_FULL`), joined (max) with the soft jaw mask of the facial rig
  (:func:`crowdgen.face.rig.jaw_mask`: the jaw and chin regions, fading toward the mouth line),
  then faded out toward the neck seam (:data:`NECK_FADE_DM`) and where the rig's ``head``
  already shares a vertex with the neck (:data:`HEAD_BLEND`), and above the line through the
  character's own mouth corners (:data:`ABOVE_MOUTH_DM`: from there up, nothing moves).

The masks are fixed per head-model vertex (made on the neutral head, as the rig's weights are
per hm08 vertex); only the mouth line is each head's own. Rows keep at most 4 influences and
sum to 1.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from scipy.spatial import cKDTree

from crowdgen.body import assets as body_assets
from crowdgen.body import skeleton as skel_mod
from crowdgen.face import assets as face_assets
from crowdgen.face.rig import jaw_mask
from crowdgen.face.texture import smoothstep
from crowdgen.mesh.part import METRES_PER_UNIT

#: Appended to the rig in this order, each a child of :data:`FACE_PARENT`.
FACE_JOINTS = ("jaw", "eye_l", "eye_r")
FACE_PARENT = "head"
#: MakeHuman's default-rig bone whose head is the jaw hinge, and the cube that places it.
DEFAULT_RIG, DEFAULT_JAW, HINGE_CUBE = "default", "jaw", "joint-mouth"
#: The skin over the condyles, on the neutral head, relative to the hinge (decimetres): within
#: this height of it, this far in front of it (clear of the ears, which reach about 0.08 dm in
#: front), and this far out from the midline (the side of the face, not the mouth's inside).
JAW_PATCH = {"height": 0.15, "front": (0.1, 0.4), "lateral": 0.55}
#: The default rig's jaw fraction at which a vertex is wholly on the jaw (its lower lip and chin
#: reach 0.85-0.89; the rest is on head-parented lip raisers a single jaw joint has no use for).
JAW_FULL = 0.85
#: Jaw weight fades to 0 this far above the line through the mouth corners …
ABOVE_MOUTH_DM = 0.1
#: … and within this distance of the neck seam (the head cut's border) …
NECK_FADE_DM = 0.4
#: … and where the body rig's ``head`` carries less of a vertex than the first (rising to the full
#: share at the second): the neck's blend stays as the rig paints it (its vertices there have up
#: to four influences, and a fifth would not fit).
HEAD_BLEND = (0.65, 0.95)



@lru_cache(maxsize=2)
def _default_rig_jaw(n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """(the fraction of each hm08 vertex's default-rig weight on the jaw bone and the bones that
    hang from it (V,), the jaw hinge on the unshaped base mesh (3,) decimetres)."""
    rig = body_assets.load_rig(DEFAULT_RIG)
    dense = body_assets.load_weight_matrix(rig, n_vertices)
    under = np.zeros(len(rig.joints), dtype=bool)
    under[rig.index(DEFAULT_JAW)] = True
    for j, p in enumerate(rig.parents):  # parents precede children
        under[j] |= p >= 0 and under[p]
    total = dense.sum(axis=1)
    fraction = np.where(total > 0, dense[:, under].sum(axis=1) / np.maximum(total, 1e-12), 0.0)
    mesh = face_assets.load_base_mesh()
    hinge = mesh.vertices[face_assets.vertex_groups()[HINGE_CUBE]].mean(axis=0)
    return fraction, np.asarray(hinge, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class FaceRigging:
    """What places the face joints and weights them, for one face model (:func:`face_rigging`)."""

    patch: np.ndarray  # head rows of the skin over both condyles
    hinge_offset: np.ndarray  # (3,) dm: the neutral hinge minus the patch's neutral mean
    eye_rows: tuple[np.ndarray, np.ndarray]  # head rows of the left (+x) and right eyeball
    jaw: np.ndarray  # (n_head,) the jaw's share of what the head joint carries, before the mouth line
    skin: np.ndarray  # (n_head,) bool: skin rows (not eyes or teeth)
    mouth_corners: np.ndarray  # the two mouth-corner rows
    v0: np.ndarray  # (n_head, 3) the neutral head

    def jaw_share(self, head_vertices: np.ndarray | None = None) -> np.ndarray:
        """(n_head,) the jaw's share on a head (default the neutral one): :attr:`jaw` faded out
        above the line through the head's own mouth corners (:data:`ABOVE_MOUTH_DM`)."""
        v = self.v0 if head_vertices is None else np.asarray(head_vertices, dtype=np.float64)
        mouth_y = float(v[self.mouth_corners, 1].mean())
        fade = smoothstep((mouth_y + ABOVE_MOUTH_DM - v[:, 1]) / ABOVE_MOUTH_DM)
        return np.where(self.skin, self.jaw * fade, self.jaw)


_RIGGING: dict[int, tuple] = {}


def face_rigging(face_model) -> FaceRigging:
    """The face joints' placement and weight masks for ``face_model`` (cached per model)."""
    key = id(face_model)
    if key in _RIGGING and _RIGGING[key][0] is face_model:
        return _RIGGING[key][1]
    a = face_model.arrays
    v0 = np.asarray(face_model.v0, dtype=np.float64)
    base_index = np.asarray(a["base_index"], dtype=np.int64)
    part = np.asarray(face_model.part)
    fraction, hinge = _default_rig_jaw(len(face_assets.load_base_mesh().vertices))
    # the hinge's patch: skin beside the face in front of the ears, at the hinge's height
    lo, hi = JAW_PATCH["front"]
    rel = v0 - hinge
    patch = np.flatnonzero((part == 0) & (np.abs(rel[:, 1]) < JAW_PATCH["height"]) & (rel[:, 2] > lo)
                           & (rel[:, 2] < hi) & (np.abs(v0[:, 0]) > JAW_PATCH["lateral"]))
    if not (len(patch) and (v0[patch, 0] > 0).any() and (v0[patch, 0] < 0).any()):
        raise RuntimeError("no skin over the jaw hinge on the head model")
    # the jaw mask, on the neutral head
    skin = part == 0
    jaw = np.maximum(np.clip(fraction[base_index] / JAW_FULL, 0.0, 1.0), jaw_mask(face_model, v0))
    tri = face_model.triangles[face_model.triangle_part == 0]
    edges = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(edges, axis=0, return_counts=True)
    seam = np.unique(uniq[count == 1])
    to_seam, _ = cKDTree(v0[seam]).query(v0)
    jaw = np.where(skin, jaw * smoothstep(to_seam / NECK_FADE_DM), jaw)
    jaw = np.where(part == 2, np.round(fraction[base_index]), jaw)  # teeth: the lower row only, wholly
    jaw[part == 1] = 0.0
    eyes = tuple(np.asarray(a[f"eye_{side}_vertices"], dtype=np.int64) for side in ("left", "right"))
    out = FaceRigging(patch=patch, hinge_offset=hinge - v0[patch].mean(axis=0), eye_rows=eyes,
                      jaw=jaw.astype(np.float64), skin=skin,
                      mouth_corners=np.asarray(a["mouth_corner_vertices"], dtype=np.int64), v0=v0)
    _RIGGING.clear()
    _RIGGING[key] = (face_model, out)
    return out


def face_joint_positions(face_model, head_vertices: np.ndarray) -> np.ndarray:
    """(3, 3) positions of :data:`FACE_JOINTS` on a head (``head_vertices`` (n, 3), the head
    model's frame, decimetres; the result in the same frame)."""
    r = face_rigging(face_model)
    v = np.asarray(head_vertices, dtype=np.float64)
    return np.stack([v[r.patch].mean(axis=0) + r.hinge_offset] + [v[rows].mean(axis=0) for rows in r.eye_rows])


def with_face_joints(skeleton: skel_mod.Skeleton, positions_m: np.ndarray) -> skel_mod.Skeleton:
    """``skeleton`` with :data:`FACE_JOINTS` appended at ``positions_m`` (3, 3) (body frame,
    metres), oriented along the body axes, each at its rest offset from the head."""
    if any(name in skeleton.joints for name in FACE_JOINTS):
        raise ValueError("the skeleton already has face joints")
    head = skeleton.index(FACE_PARENT)
    bind = skel_mod.rigid(np.tile(np.eye(3), (len(FACE_JOINTS), 1, 1)), np.asarray(positions_m, dtype=np.float64))
    rest = skel_mod.rigid_inverse(skeleton.bind[head]) @ bind
    return replace(skeleton, joints=skeleton.joints + FACE_JOINTS,
                   parents=np.concatenate([skeleton.parents, np.full(len(FACE_JOINTS), head)]),
                   bind=np.concatenate([skeleton.bind, bind]), local=np.concatenate([skeleton.local, rest]))


def face_skeleton(skeleton: skel_mod.Skeleton, face_model, head_vertices: np.ndarray,
                  offset_dm: np.ndarray) -> skel_mod.Skeleton:
    """:func:`with_face_joints` on a body whose head-model vertices ``head_vertices`` stand on the
    ground by ``offset_dm`` (as ``Body.offset_dm``)."""
    dm = face_joint_positions(face_model, head_vertices) + np.asarray(offset_dm, dtype=np.float64)
    return with_face_joints(skeleton, dm * METRES_PER_UNIT)


def face_weights(face_model, head_rows: np.ndarray, joints: np.ndarray, weights: np.ndarray,
                 joint_names: tuple[str, ...], head_vertices: np.ndarray | None = None):
    """The 4-influence ``joints``/``weights`` (k, 4) of k vertices (``head_rows`` (k,): each one's
    head-model row, −1 off the head) with the face joints' share moved off the head joint (see
    the module docstring); ``head_vertices`` (the head model's, default its neutral head) place
    the mouth line. Rows keep summing to 1; a vertex's other influences are untouched. A row with
    all four slots taken would drop its smallest non-head influence for the jaw (and be
    renormalised); :data:`HEAD_BLEND` keeps the rig's weights clear of that."""
    r = face_rigging(face_model)
    jaw_share = r.jaw_share(head_vertices)
    head_rows = np.asarray(head_rows, dtype=np.int64)
    joints = np.array(joints, dtype=np.uint16)
    weights = np.array(weights, dtype=np.float64)
    head, jaw, eye_l, eye_r = (joint_names.index(n) for n in (FACE_PARENT,) + FACE_JOINTS)
    is_head = (joints == head) & (weights > 0)
    lo, hi = HEAD_BLEND
    on = head_rows >= 0
    share = np.zeros(len(head_rows))
    share[on] = jaw_share[head_rows[on]]
    share *= smoothstep((np.where(is_head, weights, 0.0).sum(axis=1) - lo) / (hi - lo))
    target = np.full(len(head_rows), jaw)
    for rows, eye in zip(r.eye_rows, (eye_l, eye_r)):
        hit = np.isin(head_rows, rows)
        share[hit], target[hit] = 1.0, eye
    slot = is_head.argmax(axis=1)  # the head's slot (a row names a joint once)
    rows = np.flatnonzero((share > 0) & is_head.any(axis=1))
    slot, share, target = slot[rows], share[rows], target[rows]
    carried = weights[rows, slot]
    whole = share >= 1.0  # the head's slot becomes the new joint's
    joints[rows[whole], slot[whole]] = target[whole]
    part_rows, part_slot = rows[~whole], slot[~whole]
    weights[part_rows, part_slot] *= 1.0 - share[~whole]
    # a free slot, else (four influences already) the smallest other one gives way
    key = np.where(weights[part_rows] > 0, weights[part_rows], -1.0)
    key[np.arange(len(part_rows)), part_slot] = np.inf
    free = key.argmin(axis=1)
    joints[part_rows, free] = target[~whole]
    weights[part_rows, free] = carried[~whole] * share[~whole]
    weights[rows] /= weights[rows].sum(axis=1, keepdims=True)
    joints[weights <= 0] = 0
    return joints, weights
