"""Garments cut from MakeHuman's helper geometry, fitted by the same targets as the skin.

hm08 carries a body-tight suit (``helper-tights``, 2,674 vertices, neck to
soles, open at the wrists) and a flared skirt (``helper-skirt``, waist to
ankles). Every macro/height/proportion target moves them with the body and
the rig's weights cover them, so garments are pieces of them:

* the tights are cut once, at build time, along clean curves — a neckline
  (a sphere about the neck joint), the waist, mid upper arm, the elbow, mid
  thigh and above the ankle — by clipping their triangles (new vertices are
  fixed blends of two mesh vertices, so they follow every target exactly);
  each piece is a label, and a garment is a set of labels (a top, trousers,
  shorts, shoes);
* the skirt is cut the same way at the waist and at three hem lengths.

Garments sit a few millimetres out along their normals; body skin lying well
inside a tights garment is dropped (it cannot show and would poke through
when the body bends).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from crowdgen.body.outfits import OUTFIT_NAMES, OUTFITS, Outfit, make_outfit
from crowdgen.errors import unknown_name

#: Tights pieces (labels of the refined triangles).
PIECES = ("neck", "torso", "hips", "sleeve", "upperarm", "lowerarm", "thigh", "knee", "calf", "foot")
#: Which body part a bone belongs to (the dominant one decides a triangle's part).
_PREFIX_GROUP = {"spine": "trunk", "clavicle": "trunk", "neck": "trunk", "head": "trunk", "pelvis": "trunk",
                 "upperarm": "arm", "lowerarm": "arm", "hand": "arm", "thigh": "thigh", "calf": "shin",
                 "foot": "shin", "ball": "shin"}
GROUPS = ("trunk", "arm", "thigh", "shin")
#: Cuts, on the base mesh (decimetres): neckline radius about the neck joint, waist
#: below the spine_01 joint, shoe top above the ankle joint; fractions along bones.
NECKLINE_RADIUS_DM = 0.9
WAIST_BELOW_SPINE_DM = 0.1
SHOE_ABOVE_ANKLE_DM = 0.2
SHORT_SLEEVE = 0.5  # of the shoulder → elbow length
SHORTS = 0.55  # of the hip → knee length
#: Skirt hems (fractions of the skirt helper's waist → ankle length) cut at build time.
SKIRT_HEMS = (0.45, 0.6, 0.85)
#: Outward offset of garments from their helper surface (decimetres).
TIGHTS_OFFSET_DM = 0.02
SKIRT_OFFSET_DM = 0.03
#: Skin vertices closer than this to an interior garment vertex are hidden (decimetres).
HIDE_DISTANCE_DM = 0.25


def joint_group(joint: str) -> str:
    return _PREFIX_GROUP.get(joint.split("_")[0], "trunk")


@dataclass(frozen=True)
class Garment:
    """One garment mesh: tights pieces, or the skirt cut at ``skirt_length``."""

    name: str
    colour: tuple[float, float, float]  # sRGB in [0, 1]
    pieces: tuple[str, ...] = ()
    skirt_length: float = 0.0  # > 0: the skirt from the waist to the nearest of SKIRT_HEMS

    def __post_init__(self):
        for p in self.pieces:
            if p not in PIECES:
                raise unknown_name("garment piece", p, PIECES)

    @property
    def helper(self) -> str:
        return "skirt" if self.skirt_length > 0 else "tights"


@dataclass(frozen=True)
class Clothing:
    """What a body wears: a MakeHuman outfit (``outfit``; ``style`` is its name), or garments cut
    from the tights and skirt helpers (``style`` one of :data:`STYLES`)."""

    style: str
    garments: tuple[Garment, ...] = field(default_factory=tuple)
    outfit: Outfit | None = None


TOP_LONG = ("torso", "sleeve", "upperarm", "lowerarm")
TOP_SHORT = ("torso", "sleeve")
TROUSERS = ("hips", "thigh", "knee", "calf")
#: style → garments as (name, pieces, skirt length, palette key)
STYLES: dict[str, tuple[tuple[str, tuple[str, ...], float, str], ...]] = {
    "suit": (("jacket", TOP_LONG, 0.0, "suit"), ("trousers", TROUSERS, 0.0, "suit"), ("shoes", ("foot",), 0.0, "shoes")),
    "uniform": (("jacket", TOP_LONG, 0.0, "uniform"), ("trousers", TROUSERS, 0.0, "uniform"),
                ("shoes", ("foot",), 0.0, "shoes")),
    "casual": (("top", TOP_LONG, 0.0, "top"), ("trousers", TROUSERS, 0.0, "trousers"), ("shoes", ("foot",), 0.0, "shoes")),
    "tshirt": (("top", TOP_SHORT, 0.0, "top"), ("trousers", TROUSERS, 0.0, "trousers"), ("shoes", ("foot",), 0.0, "shoes")),
    "shorts": (("top", TOP_SHORT, 0.0, "top"), ("shorts", ("hips", "thigh"), 0.0, "trousers"),
               ("shoes", ("foot",), 0.0, "shoes")),
    "skirt": (("top", TOP_LONG, 0.0, "top"), ("briefs", ("hips",), 0.0, "skirt"), ("skirt", (), 0.6, "skirt"),
              ("shoes", ("foot",), 0.0, "shoes")),
    "long-skirt": (("top", TOP_LONG, 0.0, "top"), ("briefs", ("hips",), 0.0, "skirt"), ("skirt", (), 0.85, "skirt"),
                   ("shoes", ("foot",), 0.0, "shoes")),
}
#: sRGB palettes a garment colour is drawn from.
PALETTES = {
    "suit": ((0.16, 0.17, 0.19), (0.12, 0.15, 0.25), (0.27, 0.27, 0.29), (0.22, 0.19, 0.16)),
    "uniform": ((0.10, 0.13, 0.22), (0.08, 0.08, 0.09), (0.20, 0.22, 0.17)),
    "top": ((0.70, 0.12, 0.12), (0.15, 0.32, 0.62), (0.20, 0.45, 0.25), (0.85, 0.70, 0.25), (0.88, 0.88, 0.86),
            (0.45, 0.45, 0.48), (0.55, 0.25, 0.50), (0.90, 0.50, 0.20), (0.30, 0.55, 0.60)),
    "trousers": ((0.18, 0.25, 0.42), (0.55, 0.47, 0.33), (0.12, 0.12, 0.13), (0.35, 0.36, 0.38), (0.30, 0.25, 0.20)),
    "skirt": ((0.15, 0.15, 0.18), (0.45, 0.12, 0.18), (0.18, 0.25, 0.42), (0.40, 0.38, 0.30), (0.55, 0.45, 0.60)),
    "shoes": ((0.06, 0.05, 0.05), (0.25, 0.15, 0.08), (0.85, 0.85, 0.83)),
    "dark": ((0.08, 0.08, 0.09), (0.30, 0.07, 0.08), (0.20, 0.22, 0.15), (0.15, 0.15, 0.17)),
}


#: Every name a recipe's ``outfit`` may take: the MakeHuman outfits, then the helper styles.
STYLE_NAMES = OUTFIT_NAMES + tuple(STYLES)


def make_clothing(style: str, rng: np.random.Generator, palettes: dict[str, str] | None = None,
                  outfit_palette: str | None = None) -> Clothing:
    """A :class:`Clothing` of ``style`` (a MakeHuman outfit name or a helper style) with colours
    drawn from the palettes (seeded).

    ``palettes`` maps a helper garment's palette key to another palette (e.g. ``{"top": "dark"}``);
    garments of one style key share a colour (a suit). ``outfit_palette`` draws an outfit's colours
    from another kind's palettes (:data:`crowdgen.body.outfits.PALETTES`, e.g. ``"dark"``).
    """
    if style in OUTFITS:
        return Clothing(style, (), make_outfit(style, rng, palette=outfit_palette))
    if style not in STYLES:
        raise unknown_name("clothing style", style, OUTFIT_NAMES + tuple(STYLES))
    palettes = palettes or {}
    chosen: dict[str, tuple[float, float, float]] = {}
    garments = []
    for name, pieces, length, key in STYLES[style]:
        if key not in chosen:
            options = PALETTES[palettes.get(key, key)]
            chosen[key] = tuple(float(c) for c in options[int(rng.integers(len(options)))])
        garments.append(Garment(name, chosen[key], tuple(pieces), float(length)))
    return Clothing(style, tuple(garments))


def default_clothing(gender: float, rng: np.random.Generator) -> Clothing:
    """A casual MakeHuman outfit for the gender, drawn from ``rng``."""
    options = [n for n, (kind, _) in OUTFITS.items() if kind == "casual" and n.startswith("female" if gender < 0.5
                                                                                            else "male")]
    return make_clothing(options[int(rng.integers(len(options)))], rng)


# ------------------------------------------------------ build-time cutting
def clip(blend: sp.csr_matrix, tri: np.ndarray, label: np.ndarray, f: np.ndarray, domain: np.ndarray):
    """Split the triangles of ``domain`` (mask over triangles) that cross ``f = 0``.

    ``blend`` (N, V) expresses each vertex as a blend of base-mesh vertices;
    new vertices are blends of an edge's ends (deduplicated per edge, so the
    mesh stays shut). Winding and labels are kept. Returns ``(blend, tri, label)``.
    """
    side = f[tri] > 0
    count = side.sum(axis=1)
    cross = domain & (count > 0) & (count < 3)
    lone = np.where(count == 1, side.argmax(axis=1), (~side).argmax(axis=1))[cross]
    rot = tri[cross][np.arange(len(lone))[:, None], (lone[:, None] + np.arange(3)) % 3]
    a, b, c = rot.T
    edges = np.concatenate([np.stack([a, b], 1), np.stack([a, c], 1)])
    key = np.sort(edges, axis=1)
    uniq, inverse = np.unique(key, axis=0, return_inverse=True)
    t = f[uniq[:, 0]] / (f[uniq[:, 0]] - f[uniq[:, 1]])
    rows = sp.diags(1 - t) @ blend[uniq[:, 0]] + sp.diags(t) @ blend[uniq[:, 1]]
    new = len(f) + inverse.ravel()
    ab, ac = new[: len(a)], new[len(a):]
    split = np.concatenate([np.stack([a, ab, ac], 1), np.stack([ab, b, c], 1), np.stack([ab, c, ac], 1)])
    keep = ~cross
    out_tri = np.concatenate([tri[keep], split])
    out_label = np.concatenate([label[keep], np.tile(label[cross], 3)])
    return sp.vstack([blend, rows]).tocsr(), out_tri, out_label


def cut_tights(v0: np.ndarray, tri: np.ndarray, group: np.ndarray, joint_at) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray]:
    """Cut the tights into :data:`PIECES`.

    ``tri`` (F, 3) base-mesh triangles, ``group`` (F,) index into :data:`GROUPS`
    of each triangle's dominant bone, ``joint_at(name)`` a joint's base-mesh
    position. Returns ``(blend (N, V), triangles into blend rows, piece codes)``.
    """
    used = np.unique(tri)
    blend = sp.csr_matrix((np.ones(len(used)), (np.arange(len(used)), used)), shape=(len(used), len(v0)))
    remap = np.full(len(v0), -1)
    remap[used] = np.arange(len(used))
    tri = remap[tri]

    def side(name, p):  # a left/right joint by the side of each point
        return np.where(p[:, :1] > 0, joint_at(name + "_l"), joint_at(name + "_r"))

    def along(p, start, end):
        s, e = side(start, p), side(end, p)
        return np.einsum("ij,ij->i", p - s, e - s) / np.einsum("ij,ij->i", e - s, e - s)

    neck, waist = joint_at("neck_01"), joint_at("spine_01")[1] - WAIST_BELOW_SPINE_DM
    cuts = (  # (group, field on positions): the zero set is the cut
        ("trunk", lambda p: np.linalg.norm(p - neck, axis=1) - NECKLINE_RADIUS_DM),
        ("trunk", lambda p: p[:, 1] - waist),
        ("arm", lambda p: along(p, "upperarm", "lowerarm") - SHORT_SLEEVE),
        ("arm", lambda p: along(p, "upperarm", "lowerarm") - 1.0),
        ("thigh", lambda p: along(p, "thigh", "calf") - SHORTS),
        ("shin", lambda p: p[:, 1] - side("foot", p)[:, 1] - SHOE_ABOVE_ANKLE_DM),
    )
    for name, field_of in cuts:
        blend, tri, group = clip(blend, tri, group, field_of(blend @ v0), group == GROUPS.index(name))
    c = (blend @ v0)[tri].mean(axis=1)
    f0, f1, f2, f3, f4, f5 = (fld(c) > 0 for _, fld in cuts)
    g = group
    code = np.select([(g == 0) & ~f0, (g == 0) & f1, g == 0, (g == 1) & ~f2, (g == 1) & ~f3, g == 1,
                      (g == 2) & ~f4, g == 2, (g == 3) & f5], [0, 1, 2, 3, 4, 5, 6, 7, 8], default=9)
    return blend, tri, code


def cut_skirt(v0: np.ndarray, tri: np.ndarray, waist_y: float) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray]:
    """Cut the skirt at the waist and at each of :data:`SKIRT_HEMS`. Returns
    ``(blend, triangles, band)``: band 0 above the waist, k ≥ 1 down to hem k, the
    last band below the longest hem."""
    used = np.unique(tri)
    blend = sp.csr_matrix((np.ones(len(used)), (np.arange(len(used)), used)), shape=(len(used), len(v0)))
    tri = np.searchsorted(used, tri)
    top, bottom = v0[used, 1].max(), v0[used, 1].min()
    levels = [waist_y] + [top - h * (top - bottom) for h in SKIRT_HEMS]
    band = np.zeros(len(tri), dtype=np.int64)
    for y in levels:
        blend, tri, band = clip(blend, tri, band, (blend @ v0)[:, 1] - y, np.ones(len(tri), dtype=bool))
    c = (blend @ v0)[tri].mean(axis=1)[:, 1]
    return blend, tri, (c[:, None] < np.array(levels)).sum(axis=1)


# --------------------------------------------------------------- geometry
def garment_triangles(arrays: dict[str, np.ndarray], garment: Garment) -> np.ndarray:
    """(F, 3) triangles of a garment, indices into its helper's vertex rows."""
    if garment.helper == "skirt":
        hem = 1 + int(np.argmin(np.abs(np.array(SKIRT_HEMS) - garment.skirt_length)))
        band = arrays["skirt_band"]
        return arrays["skirt_tri"][(band >= 1) & (band <= hem)]
    codes = [PIECES.index(p) for p in garment.pieces]
    return arrays["tights_tri"][np.isin(arrays["tights_piece"], codes)]


def hidden_skin(arrays: dict[str, np.ndarray], tights_triangles: list[np.ndarray], n_vertices: int) -> np.ndarray:
    """Mask (V,) of body skin vertices hidden inside the tights garments.

    A skin vertex is hidden when its nearest tights vertex belongs to a worn
    garment and lies at least one ring inside that garment's border.
    """
    hidden = np.zeros(n_vertices, dtype=bool)
    tights = [t for t in tights_triangles if len(t)]
    if not tights:
        return hidden
    tri = np.concatenate(tights)
    n = int(arrays["tights_n"])
    edges = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(edges[:, 0] * n + edges[:, 1], return_counts=True)
    border = np.zeros(n, dtype=bool)
    once = uniq[count == 1]
    border[np.concatenate([once // n, once % n])] = True
    inside = np.zeros(n, dtype=bool)
    inside[tri.ravel()] = True
    inside[tri[border[tri].any(axis=1)].ravel()] = False
    nn, dist = arrays["skin_nn"], arrays["skin_nn_dist"]
    hidden[: len(nn)] = inside[nn] & (dist < HIDE_DISTANCE_DM)
    return hidden
