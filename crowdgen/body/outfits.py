"""MakeHuman's CC0 outfits and shoes, fitted onto any body by their ``.mhclo`` rule.

Each garment vertex is tied to three vertices of the hm08 mesh (MakeHuman's proxy fitting):
``p = Σ_k w_k V[r_k] + S o``, with the offset ``o`` scaled per axis by how far apart two
reference vertices are on this body (``S = diag(|V[a_x] − V[b_x]|_x / l_x, …)``). Every body
target moves ``V``, so the garment follows any macro shape; it is skinned with its reference
vertices' rig weights (blended, the 4 largest kept), and hides the body vertices its file lists
(``delete_verts``), so no skin shows through.

The meshes and fitting data come from ``crowdgen/data/outfits.npz`` (CC0; built by
``scripts/import_makehuman_outfits.py`` from ``../shared/assets/makehuman_cc0``). That copy
has no images, so the fabric is painted here in the garments' own UVs: each UV island of a
garment (a panel of the jacket, shirt front, trouser leg, tie …) gets the colour of its kind
(outer, inner, lower, shoes: :func:`piece_kinds`), drawn from its outfit's palettes with the
character's seed, on a woven, slightly mottled cloth.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from crowdgen.body.hair import blended_influences
from crowdgen.checked_npz import load_checked_npz
from crowdgen.errors import unknown_name
from crowdgen.face import texture as tex
from crowdgen.face.topology import split_by_uv, vertex_normals

OUTFITS_PATH = Path(__file__).resolve().parents[1] / "data" / "outfits.npz"
OUTFITS_FORMAT = "crowdgen-outfits-v1"

#: outfit → (kind, shoes it comes with). Kinds pick the palettes below.
OUTFITS: dict[str, tuple[str, str]] = {
    "male_casualsuit01": ("casual", "shoes01"),
    "male_casualsuit02": ("casual", "shoes02"),
    "male_casualsuit03": ("casual", "shoes03"),
    "male_casualsuit04": ("casual", "shoes05"),
    "male_casualsuit05": ("casual", "shoes01"),
    "male_casualsuit06": ("casual", "shoes02"),
    "male_elegantsuit01": ("suit", "shoes06"),
    "male_worksuit01": ("work", "shoes03"),
    "female_casualsuit01": ("casual", "shoes04"),
    "female_casualsuit02": ("casual", "shoes05"),
    "female_elegantsuit01": ("suit", "shoes06"),
    "female_sportsuit01": ("sport", "shoes04"),
}
OUTFIT_NAMES = tuple(OUTFITS)
SHOE_NAMES = ("shoes01", "shoes02", "shoes03", "shoes04", "shoes05", "shoes06")
#: The kinds of a garment's connected pieces, in the order of a palette row.
PIECE_KINDS = ("outer", "inner", "lower", "shoes")
#: kind of outfit → per piece kind, the sRGB colours a character's colour is drawn from.
PALETTES: dict[str, dict[str, tuple[tuple[float, float, float], ...]]] = {
    "suit": {"outer": ((0.13, 0.14, 0.16), (0.11, 0.14, 0.24), (0.26, 0.26, 0.28), (0.21, 0.18, 0.15)),
             "inner": ((0.92, 0.92, 0.90), (0.74, 0.82, 0.92), (0.88, 0.86, 0.80)),
             "lower": ("outer",), "shoes": ((0.05, 0.04, 0.04), (0.20, 0.12, 0.07))},
    "work": {"outer": ((0.12, 0.18, 0.32), (0.28, 0.30, 0.24), (0.32, 0.33, 0.35), (0.55, 0.33, 0.16)),
             "inner": ((0.30, 0.30, 0.32), (0.85, 0.85, 0.82)),
             "lower": ("outer",), "shoes": ((0.06, 0.05, 0.05), (0.22, 0.14, 0.08))},
    "casual": {"outer": ((0.62, 0.12, 0.12), (0.15, 0.30, 0.58), (0.20, 0.42, 0.25), (0.82, 0.66, 0.24),
                         (0.86, 0.86, 0.84), (0.42, 0.42, 0.45), (0.50, 0.24, 0.46), (0.30, 0.52, 0.56)),
               "inner": ((0.88, 0.88, 0.86), (0.12, 0.12, 0.13), (0.70, 0.72, 0.78)),
               "lower": ((0.16, 0.23, 0.40), (0.52, 0.45, 0.32), (0.11, 0.11, 0.12), (0.33, 0.34, 0.36)),
               "shoes": ((0.06, 0.05, 0.05), (0.26, 0.16, 0.09), (0.84, 0.84, 0.82))},
    "dark": {"outer": ((0.08, 0.08, 0.09), (0.24, 0.07, 0.08), (0.17, 0.19, 0.13), (0.14, 0.14, 0.16)),
             "inner": ((0.10, 0.10, 0.11), (0.30, 0.30, 0.32)), "lower": ((0.07, 0.07, 0.08), (0.16, 0.17, 0.20)),
             "shoes": ((0.05, 0.04, 0.04),)},
    "sport": {"outer": ((0.10, 0.10, 0.12), (0.15, 0.30, 0.58), (0.62, 0.12, 0.20), (0.40, 0.42, 0.46)),
              "inner": ((0.86, 0.86, 0.84),), "lower": ((0.10, 0.10, 0.12), (0.25, 0.25, 0.28)),
              "shoes": ((0.84, 0.84, 0.82), (0.10, 0.10, 0.12))},
}
#: A UV island of an outfit's top is an inner layer (a shirt under the jacket) when its mean
#: offset from the body is under this share of the largest top island's.
INNER_OFFSET_SHARE = 0.6
#: Texture sizes (pixels): outfits, shoes.
OUTFIT_TEXTURE = 512
SHOE_TEXTURE = 256
#: Garments sit this far out from their fitted position (decimetres), so skin left under an
#: edge does not z-fight with the cloth.
LIFT_DM = 0.008


@dataclass(frozen=True)
class Outfit:
    """What a character wears: a MakeHuman outfit, its shoes and one colour per piece kind."""

    name: str
    shoes: str
    colours: tuple[tuple[float, float, float], ...]  # sRGB per PIECE_KINDS

    def __post_init__(self):
        if self.name not in OUTFITS:
            raise unknown_name("outfit", self.name, OUTFIT_NAMES)
        if self.shoes not in SHOE_NAMES:
            raise unknown_name("shoes", self.shoes, SHOE_NAMES)
        if len(self.colours) != len(PIECE_KINDS):
            raise ValueError(f"an outfit needs {len(PIECE_KINDS)} colours, got {len(self.colours)}")

    @property
    def kind(self) -> str:
        return OUTFITS[self.name][0]


def make_outfit(name: str, rng: np.random.Generator, shoes: str | None = None, palette: str | None = None) -> Outfit:
    """An outfit with colours drawn from its kind's palettes, or those of ``palette`` (one draw per
    piece kind, in order)."""
    if name not in OUTFITS:
        raise unknown_name("outfit", name, OUTFIT_NAMES)
    if palette is not None and palette not in PALETTES:
        raise unknown_name("outfit palette", palette, PALETTES)
    palette = PALETTES[palette or OUTFITS[name][0]]
    colours: dict[str, tuple[float, float, float]] = {}
    for kind in PIECE_KINDS:
        options = palette[kind]
        if isinstance(options[0], str):  # the same colour as another kind (a suit's trousers)
            colours[kind] = colours[options[0]]
            continue
        colours[kind] = tuple(float(c) for c in options[int(rng.integers(len(options)))])
    return Outfit(name, shoes or OUTFITS[name][1], tuple(colours[k] for k in PIECE_KINDS))


@dataclass(frozen=True)
class GarmentAsset:
    """One garment of the data file, with what every fit of it shares."""

    name: str
    refs: np.ndarray  # (N, 3) hm08 vertices each garment vertex is tied to
    ref_weights: np.ndarray  # (N, 3)
    offsets: np.ndarray  # (N, 3) decimetres on the reference body
    scale: np.ndarray  # (3, 3) per axis: vertex a, vertex b, reference length
    hidden: np.ndarray  # (K,) body vertices the garment covers
    render_source: np.ndarray  # (k,) garment vertex of each render vertex (split along UV seams)
    uv: np.ndarray  # (k, 2)
    triangles: np.ndarray  # (t, 3) into render vertices
    mesh_triangles: np.ndarray  # (t, 3) into garment vertices (normals are welded over these)
    piece_kind: np.ndarray  # (t,) index into PIECE_KINDS of each triangle (by its UV island)
    texel_flat: np.ndarray  # texels its UV triangles cover (texture size below), and each one's
    texel_kind: np.ndarray  # piece kind
    texel_pad: tuple[np.ndarray, np.ndarray]  # padding texels and the covered texel each copies
    cloth: np.ndarray  # (size, size) float32 weave × mottling, mean 1
    size: int


@lru_cache(maxsize=1)
def _data(path: str = str(OUTFITS_PATH)) -> tuple[dict[str, np.ndarray], dict]:
    return load_checked_npz(path, OUTFITS_FORMAT, what="outfit data")


def _pieces(tri: np.ndarray, n: int) -> tuple[int, np.ndarray]:
    """Connected pieces of a mesh: (count, label per vertex)."""
    rows = np.repeat(np.arange(len(tri)), 3)
    adj = sp.coo_matrix((np.ones(len(rows)), (tri.ravel(), rows)), shape=(n, len(tri))).tocsr()
    graph = adj @ adj.T
    return sp.csgraph.connected_components(graph, directed=False)


def piece_kinds(name: str, tri: np.ndarray, tri_uv: np.ndarray, refs: np.ndarray, offsets: np.ndarray,
                limb: np.ndarray) -> np.ndarray:
    """(t,) index into :data:`PIECE_KINDS` of each triangle.

    ``limb`` (V,) says for each hm08 vertex whether its strongest bone is on the trunk (0), an
    arm (1) or a leg (2). Shoes are ``shoes``. A garment's UV islands (its panels: jacket front,
    sleeve, shirt front, collar, trouser leg …) whose reference vertices are mostly on the legs
    are ``lower``. Of the rest, a separate mesh piece beside the largest (a shirt under overalls)
    is ``inner``, and so is a trunk island lying much closer to the body than its piece's
    largest island (mean offset under :data:`INNER_OFFSET_SHARE` of its: the shirt front under
    a jacket, a tie); the others are ``outer``."""
    if name in SHOE_NAMES:
        return np.full(len(tri), PIECE_KINDS.index("shoes"), dtype=np.int8)
    src, _, render_tri = split_by_uv(tri, tri_uv)
    count, label = _pieces(render_tri, len(src))
    island = label[render_tri[:, 0]]
    _, mesh_label = _pieces(tri, len(refs))
    piece = mesh_label[tri[:, 0]]
    garment_vertex = src[render_tri]                                   # (t, 3)
    size = np.bincount(island, minlength=count).astype(float)

    def share(mask: np.ndarray) -> np.ndarray:  # per island, the share of its references on a limb
        return np.bincount(island, weights=mask[refs[garment_vertex]].mean(axis=(1, 2)), minlength=count) / size

    lower = share(limb == 2) > 0.5
    trunk = share(limb == 0) > 0.5
    offset = np.bincount(island, weights=np.linalg.norm(offsets, axis=1)[garment_vertex].mean(axis=1),
                         minlength=count) / size
    island_piece = np.zeros(count, dtype=np.int64)
    island_piece[island] = piece
    kind = np.where(lower, PIECE_KINDS.index("lower"), PIECE_KINDS.index("outer"))
    upper_size = np.bincount(island_piece, weights=np.where(lower, 0.0, size))
    if upper_size.max() > 0:
        main_piece = int(np.argmax(upper_size))
        kind[~lower & (island_piece != main_piece)] = PIECE_KINDS.index("inner")
        for p in np.unique(island_piece[~lower]):
            own = ~lower & (island_piece == p)
            largest = int(np.argmax(np.where(own, size, -1.0)))
            kind[own & trunk & (offset < INNER_OFFSET_SHARE * offset[largest])] = PIECE_KINDS.index("inner")
    return kind[island].astype(np.int8)


def _cloth(size: int, seed: int) -> np.ndarray:
    """A woven cloth's brightness (mean 1): a fine twill, thread-to-thread variation and a soft
    mottling, deterministic in ``seed``."""
    y, x = np.mgrid[0:size, 0:size].astype(np.float64)
    period = max(size / 128.0, 2.0)
    twill = np.cos(2 * np.pi * (x + y) / (1.5 * period))
    warp = np.cos(2 * np.pi * x / period) * np.cos(2 * np.pi * y / period)
    threads = tex.smooth_noise(size, 0.6, seed)
    mottle = tex.smooth_noise(size, size / 24.0, seed + 1)
    out = 1.0 + 0.035 * twill + 0.025 * warp + 0.02 * threads + 0.04 * mottle
    return (out / out.mean()).astype(np.float32)


@lru_cache(maxsize=32)
def garment_asset(name: str) -> GarmentAsset:
    """A garment of the data file (cached)."""
    arrays, _ = _data()
    if f"{name}/refs" not in arrays:
        raise unknown_name("garment", name, OUTFIT_NAMES + SHOE_NAMES)
    refs = arrays[f"{name}/refs"].astype(np.int64)
    tri = arrays[f"{name}/triangles"].astype(np.int64)
    tri_uv = arrays[f"{name}/triangle_uv"].astype(np.int64)
    uvs = arrays[f"{name}/uv"].astype(np.float64)
    src, uv_index, render_tri = split_by_uv(tri, tri_uv)
    kind = arrays[f"{name}/piece_kind"].astype(np.int64)
    size = SHOE_TEXTURE if name in SHOE_NAMES else OUTFIT_TEXTURE
    uv = uvs[uv_index]
    flat, texel_tri, _ = tex.rasterize_uv(uv[render_tri], size)
    pad = tex.padding_map(flat, size, width=6)
    seed = zlib.crc32(name.encode())
    return GarmentAsset(name, refs, arrays[f"{name}/weights"].astype(np.float64),
                        arrays[f"{name}/offsets"].astype(np.float64), arrays[f"{name}/scale"].astype(np.float64),
                        arrays[f"{name}/hidden"].astype(np.int64), src, uv, render_tri, tri, kind, flat,
                        kind[texel_tri], pad, _cloth(size, seed), size)


def fit_vertices(asset: GarmentAsset, body_dm: np.ndarray) -> np.ndarray:
    """(N, 3) the garment's vertices on a body (the shaped hm08 mesh, decimetres): MakeHuman's
    proxy rule, ``Σ w_k V[r_k] + S o``."""
    a, b, length = asset.scale[:, 0].astype(np.int64), asset.scale[:, 1].astype(np.int64), asset.scale[:, 2]
    s = np.abs(body_dm[a, np.arange(3)] - body_dm[b, np.arange(3)]) / length
    return np.einsum("nk,nkd->nd", asset.ref_weights, body_dm[asset.refs]) + asset.offsets * s


def garment_texture(asset: GarmentAsset, outfit: Outfit) -> np.ndarray:
    """(size, size, 3) uint8 sRGB: each piece in its colour, on the cloth pattern."""
    size = asset.size
    colours = np.asarray(outfit.colours, dtype=np.float64)
    image = np.empty((size * size, 3))
    image[:] = colours[asset.texel_kind].mean(axis=0) if len(asset.texel_kind) else 0.5
    image[asset.texel_flat] = colours[asset.texel_kind]
    pad_index, pad_source = asset.texel_pad
    image[pad_index] = image[asset.texel_flat[pad_source]]
    image *= asset.cloth.reshape(-1, 1)
    return np.clip(np.round(image * 255), 0, 255).astype(np.uint8).reshape(size, size, 3)


@dataclass(frozen=True)
class FittedGarment:
    """A garment on one body, as a body part (decimetres, the body's frame before grounding)."""

    name: str  # the part name: "outfit" or "shoes"
    asset: str
    sources: np.ndarray  # (k,) hm08 vertex each render vertex follows most
    positions_dm: np.ndarray
    normals: np.ndarray
    uv: np.ndarray
    triangles: np.ndarray
    texture: np.ndarray
    joints: np.ndarray
    weights: np.ndarray


def fit_garment(part: str, asset: GarmentAsset, outfit: Outfit, body_dm: np.ndarray, joints: np.ndarray,
                weights: np.ndarray, n_joints: int) -> FittedGarment:
    """One garment fitted to a body: positions, welded normals, skin weights (from the rig weights
    ``joints``/``weights`` (V, 4) of the hm08 vertices) and its painted texture."""
    pos = fit_vertices(asset, body_dm)
    normals = vertex_normals(pos, asset.mesh_triangles, fallback=np.array([0.0, 0.0, 1.0]))
    pos = pos + LIFT_DM * normals
    gj, gw = _influences(asset.name, asset, joints, weights, n_joints)
    src = asset.render_source
    strongest = asset.refs[np.arange(len(asset.refs)), asset.ref_weights.argmax(axis=1)]
    return FittedGarment(part, asset.name, strongest[src], pos[src], normals[src], asset.uv, asset.triangles,
                         garment_texture(asset, outfit), gj[src], gw[src])


_INFLUENCES: dict[tuple, tuple] = {}


def _influences(name: str, asset: GarmentAsset, joints: np.ndarray, weights: np.ndarray, n_joints: int):
    """Skin weights of a garment's vertices (blended from its reference vertices); they depend on
    the asset and the rig only, so they are computed once per garment and rig weights."""
    key = (name, id(joints))
    if key not in _INFLUENCES or _INFLUENCES[key][0] is not joints:
        if len(_INFLUENCES) > 64:
            _INFLUENCES.clear()
        _INFLUENCES[key] = (joints, blended_influences(asset.refs, asset.ref_weights, joints, weights, n_joints))
    return _INFLUENCES[key][1]


def hidden_body_vertices(assets: list[GarmentAsset], n_vertices: int) -> np.ndarray:
    """(V,) mask of the hm08 vertices the garments cover."""
    hidden = np.zeros(n_vertices, dtype=bool)
    for asset in assets:
        hidden[asset.hidden[asset.hidden < n_vertices]] = True
    return hidden

