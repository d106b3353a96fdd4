"""Procedural skin albedo in MakeHuman's UV layout.

MakeHuman ships no colour albedo, so one is built here. The texture vector T
of the paper is the RGB value of every *head texel*: each texel of the
``size × size`` atlas whose centre lies in a head-skin triangle. A texel knows
its triangle and barycentric coordinates, hence its 3-D position on the neutral
head, and every layer (lips, brows, beard shadow, flush, …) is a smooth field of
that position, confined to one region by the region falloff weights.

Everything is linear: ``T = T_skin(macro) + Σ_l s_l · F_l ⊗ c_l`` with fixed
per-texel fields ``F_l`` and colour directions ``c_l``, so texture attributes
are exact pairs ``(ΔT_a)`` and the texture PCA is well posed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from crowdgen.face.catalogue import TEXTURE_LAYERS
from crowdgen.face.regions import REGIONS

#: Default atlas resolution of T (texels per side of MakeHuman's UV square).
DEFAULT_TEXTURE_SIZE = 512

#: sRGB skin albedo of the three ethnicity poles, light (tone 0) and dark (tone 1).
SKIN_TONES = {
    "african": ((0.55, 0.38, 0.29), (0.30, 0.20, 0.15)),
    "asian": ((0.90, 0.75, 0.63), (0.74, 0.56, 0.43)),
    "caucasian": ((0.95, 0.80, 0.72), (0.80, 0.60, 0.50)),
}

#: Colour direction of each layer (added per unit of field strength).
LAYER_COLOURS = {
    "brow-darkness": (-0.42, -0.44, -0.44),
    "brow-density": (-0.30, -0.32, -0.32),
    "brow-thickness": (-0.38, -0.40, -0.40),
    "brow-warmth": (0.10, 0.02, -0.06),
    "lip-tint": (0.10, -0.10, -0.06),
    "lip-darkness": (-0.14, -0.14, -0.10),
    "moustache-shadow": (-0.16, -0.15, -0.12),
    "beard-shadow": (-0.18, -0.16, -0.13),
    "jaw-stubble": (-0.16, -0.15, -0.12),
    "under-eye-darkness": (-0.10, -0.12, -0.06),
    "eyelid-shadow": (-0.10, -0.12, -0.08),
    "cheek-flush": (0.06, -0.08, -0.06),
    "cheek-freckles": (-0.10, -0.14, -0.14),
    "nose-redness": (0.05, -0.08, -0.06),
    "nose-shine": (0.06, 0.06, 0.06),
    "forehead-lines": (-0.07, -0.075, -0.065),
    "temple-shadow": (-0.08, -0.09, -0.08),
    "chin-shadow": (-0.08, -0.08, -0.07),
    "nasolabial-shadow": (-0.07, -0.08, -0.06),
    "jaw-shadow": (-0.08, -0.08, -0.07),
}
LAYER_NAMES = tuple(TEXTURE_LAYERS)

#: The default brow centre line on the neutral head (decimetres): from the inner end at
#: |x| = BROW_INNER_X to the tail at BROW_OUTER_X, BROW_INNER_Y / BROW_OUTER_Y above the
#: eye centres plus an arch. Placed so that dlib's 68-point detector finds the brows of
#: a render where it finds them on the OMI photographs (mean brow landmarks relative to
#: the eyes, in units of the inter-ocular distance): about 7 mm below the middle of the
#: MakeHuman eyebrows region. Shared by the brow texture layers below and the brow hair
#: strips of :mod:`crowdgen.face.brows` (which are anchored to the eyebrows region, so
#: brow edits move them fully).
BROW_INNER_X = 0.115
BROW_OUTER_X = 0.585
BROW_INNER_Y = 0.115
BROW_OUTER_Y = 0.075
BROW_ARCH = 0.075


def brow_centre_y(t: np.ndarray, arch: float = BROW_ARCH) -> np.ndarray:
    """Height of the brow centre line above the eye centres at t ∈ [0, 1] (inner → outer)."""
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
    return BROW_INNER_Y + (BROW_OUTER_Y - BROW_INNER_Y) * t + arch * np.sin(np.pi * t**0.85)


@dataclass(frozen=True)
class TexelMap:
    """Which atlas texels belong to the head skin and where they lie on it."""

    size: int
    flat_index: np.ndarray  # (P,) row-major index into the size×size image
    triangle: np.ndarray  # (P,) index of the skin triangle the texel lies in
    bary: np.ndarray  # (P, 3) barycentric coordinates in that triangle
    region: np.ndarray  # (P,) region of the texel
    pad_index: np.ndarray  # (Q,) padding texels just outside the islands …
    pad_source: np.ndarray  # (Q,) … and the head texel each copies (avoids seams)

    @property
    def n_texels(self) -> int:
        return len(self.flat_index)


def rasterize_uv(tri_uv: np.ndarray, size: int, chunk: int = 4096) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Texel centres covered by UV triangles (vectorised over triangle chunks).

    ``tri_uv`` is (F, 3, 2) in [0, 1] with v up. Returns flat texel indices,
    triangle index and barycentrics; where triangles overlap the first wins.
    """
    px = np.stack([tri_uv[..., 0] * size - 0.5, (1.0 - tri_uv[..., 1]) * size - 0.5], axis=-1)
    lo = np.floor(px.min(axis=1)).astype(np.int64)
    hi = np.ceil(px.max(axis=1)).astype(np.int64)
    span = int((hi - lo).max()) + 1
    oy, ox = np.meshgrid(np.arange(span), np.arange(span), indexing="ij")
    offsets = np.stack([ox.ravel(), oy.ravel()], axis=1)  # (S², 2) as (x, y)
    out_idx, out_tri, out_bary = [], [], []
    for start in range(0, len(px), chunk):
        p = px[start : start + chunk]
        cand = lo[start : start + chunk, None, :] + offsets[None]  # (C, S², 2)
        a, b, c = p[:, 0], p[:, 1], p[:, 2]
        v0, v1 = b - a, c - a
        det = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
        ok = np.abs(det) > 1e-12
        d = cand - a[:, None, :]
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        l1 = (d[..., 0] * v1[:, None, 1] - d[..., 1] * v1[:, None, 0]) * inv[:, None]
        l2 = (v0[:, None, 0] * d[..., 1] - v0[:, None, 1] * d[..., 0]) * inv[:, None]
        l0 = 1.0 - l1 - l2
        eps = -1e-9
        inside = (l0 >= eps) & (l1 >= eps) & (l2 >= eps) & ok[:, None]
        inside &= (cand[..., 0] >= 0) & (cand[..., 0] < size) & (cand[..., 1] >= 0) & (cand[..., 1] < size)
        ti, si = np.nonzero(inside)
        out_idx.append(cand[ti, si, 1] * size + cand[ti, si, 0])
        out_tri.append(ti + start)
        out_bary.append(np.stack([l0[ti, si], l1[ti, si], l2[ti, si]], axis=1))
    flat = np.concatenate(out_idx)
    tri = np.concatenate(out_tri)
    bary = np.concatenate(out_bary)
    flat, first = np.unique(flat, return_index=True)
    return flat, tri[first], bary[first]


def padding_map(flat_index: np.ndarray, size: int, width: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Texels within ``width`` of an island, each with the nearest head texel to copy."""
    covered = np.zeros(size * size, dtype=bool)
    covered[flat_index] = True
    covered = covered.reshape(size, size)
    dist, (iy, ix) = ndimage.distance_transform_edt(~covered, return_indices=True)
    pad = (dist > 0) & (dist <= width)
    source_flat = (iy * size + ix)[pad]
    lookup = np.full(size * size, -1, dtype=np.int64)
    lookup[flat_index] = np.arange(len(flat_index))
    return np.flatnonzero(pad.ravel()), lookup[source_flat]


def build_texel_map(tri_uv: np.ndarray, skin_triangles: np.ndarray, vertex_region: np.ndarray, size: int) -> TexelMap:
    flat, tri, bary = rasterize_uv(tri_uv, size)
    corner_region = vertex_region[skin_triangles[tri]]  # (P, 3)
    region = corner_region[np.arange(len(tri)), bary.argmax(axis=1)]
    pad_index, pad_source = padding_map(flat, size)
    return TexelMap(size, flat, tri, bary, region, pad_index, pad_source)


def smooth_noise(size: int, sigma: float, seed: int) -> np.ndarray:
    """Deterministic band-limited noise image with unit standard deviation."""
    rng = np.random.default_rng(seed)
    field = ndimage.gaussian_filter(rng.standard_normal((size, size)), sigma, mode="wrap")
    return (field - field.mean()) / (field.std() + 1e-12)


@dataclass(frozen=True)
class FaceAnchors:
    """Landmark-like anchor points on the neutral head (decimetres)."""

    eye_centre: np.ndarray  # (2, 3) left (+x), right (−x)
    eye_radius: float
    mouth_centre: np.ndarray  # (3,)
    mouth_half_width: float
    nose_tip: np.ndarray  # (3,)
    chin_bottom: np.ndarray  # (3,)


def _gauss(d2: np.ndarray, sigma: float) -> np.ndarray:
    return np.exp(-0.5 * d2 / sigma**2)


def smoothstep(x: np.ndarray) -> np.ndarray:
    """3x² − 2x³ of x clipped to [0, 1]: a soft 0 → 1 ramp."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


# One screen too long on purpose: a table of the 20 layers' formulas, which all read the same
# anchors and texel coordinates; split, each piece would take them all as arguments.
def layer_fields(
    pos: np.ndarray,
    normal_z: np.ndarray,
    region: np.ndarray,
    region_weight: np.ndarray,
    uv_pixel: np.ndarray,
    anchors: FaceAnchors,
    lip_field: np.ndarray,
    size: int,
) -> np.ndarray:
    """(L, P) fields in [0, 1]-ish for every layer of :data:`LAYER_NAMES`.

    ``pos`` are texel positions on the neutral head, ``normal_z`` how much the
    surface faces forward, ``region_weight`` (P,) the falloff weight of each
    texel's own region, ``uv_pixel`` the (row, col) of each texel (for noise),
    and ``lip_field`` a [0, 1] field that marks the lips.
    """
    x, y, z = pos[:, 0], pos[:, 1], pos[:, 2]
    ax = np.abs(x)
    er = anchors.eye_radius
    eye_y = anchors.eye_centre[0, 1]
    eye_x = abs(anchors.eye_centre[0, 0])
    front = smoothstep((normal_z - 0.1) / 0.5)
    rows, cols = uv_pixel[:, 0], uv_pixel[:, 1]

    def noise(sigma: float, seed: int) -> np.ndarray:
        return smooth_noise(size, sigma, seed)[rows, cols]

    def in_region(name: str) -> np.ndarray:
        return (region == REGIONS.index(name)) * region_weight

    # Eyebrow band under the brow hairs: the shared centre line, thick inside, thin outside.
    t = (ax - BROW_INNER_X) / (BROW_OUTER_X - BROW_INNER_X)  # 0 at the inner end, 1 at the outer end
    along = smoothstep((t + 0.04) / 0.1) * smoothstep((1.02 - t) / 0.2)
    centre_y = eye_y + brow_centre_y(t)
    half_thick = 0.045 - 0.025 * np.clip(t, 0, 1)
    across = np.abs(y - centre_y) / half_thick
    hairs = 0.75 + 0.25 * np.clip(noise(0.7, 11), -2, 2) / 2
    brow_core = along * smoothstep((1.15 - across) / 0.5) * front
    brow_wide = along * smoothstep((1.8 - across) / 0.6) * front

    lips = lip_field
    mouth_y = anchors.mouth_centre[1]
    mw = anchors.mouth_half_width
    stubble = np.clip(0.8 + 0.2 * noise(0.5, 23), 0, 1.2)
    below_nose = smoothstep((anchors.nose_tip[1] - 0.25 * er - y) / (0.5 * er))
    moustache = below_nose * smoothstep((y - mouth_y) / (0.25 * er)) * (1 - lip_field)
    lower_face = smoothstep((mouth_y - 0.2 * er - y) / (0.6 * er)) * (1 - lip_field)
    beard = lower_face
    jaw = smoothstep((mouth_y + 0.8 * er - y) / (1.0 * er))

    eye_dy = y - eye_y
    eye_dx = ax - eye_x
    under_eye = _gauss(eye_dx**2 / 1.6 + (eye_dy + 1.15 * er) ** 2, 0.45 * er)
    eyelid = _gauss(eye_dx**2 / 1.4 + (eye_dy - 0.85 * er) ** 2, 0.38 * er)

    cheek_c = (eye_x + 0.35 * er, eye_y - 2.4 * er)
    flush = _gauss((ax - cheek_c[0]) ** 2 + (y - cheek_c[1]) ** 2, 1.2 * er)
    freckle_dots = np.clip(noise(0.8, 37) - 1.0, 0, None)
    freckles = freckle_dots * _gauss((ax - cheek_c[0]) ** 2 + (y - cheek_c[1] - 0.6 * er) ** 2, 1.6 * er)
    nasolabial_line = ax - (mw * 1.05 + 0.55 * (y - mouth_y))
    nasolabial = (
        _gauss(nasolabial_line**2, 0.22 * er)
        * smoothstep((y - mouth_y + 0.4 * er) / (0.5 * er))
        * smoothstep((anchors.nose_tip[1] - y) / (0.5 * er))
    )

    tip = anchors.nose_tip
    nose_red = _gauss((x - tip[0]) ** 2 + (y - tip[1]) ** 2 + (z - tip[2]) ** 2, 0.9 * er)
    nose_shine = _gauss(x**2 * 4 + (y - tip[1] - 0.6 * er) ** 2, 1.0 * er)

    forehead_y0 = eye_y + 2.4 * er
    lines = (0.5 + 0.5 * np.cos(2 * np.pi * (y - forehead_y0) / (0.55 * er))) * (0.7 + 0.3 * noise(3.0, 41))
    forehead = (
        lines ** 3
        * smoothstep((y - forehead_y0) / (0.4 * er))
        * smoothstep((forehead_y0 + 3.0 * er - y) / (0.6 * er))
        * smoothstep((2.6 * er - ax) / (0.8 * er))
        * front
    )
    temples = (
        _gauss((ax - (eye_x + 2.6 * er)) ** 2 + (y - (eye_y + 1.2 * er)) ** 2, 1.3 * er)
    )
    chin_shadow = _gauss(x**2 + (y - anchors.chin_bottom[1] - 0.6 * er) ** 2, 1.0 * er)
    jaw_shadow = smoothstep((mouth_y - y) / (1.5 * er)) * smoothstep((1 - normal_z) / 0.6)

    fields = {
        "brow-darkness": brow_core * hairs,
        "brow-density": brow_core * np.clip(noise(0.5, 13), 0, 2) / 2,
        "brow-thickness": np.clip(brow_wide - brow_core, 0, 1) * hairs,
        "brow-warmth": brow_core,
        "lip-tint": lips,
        "lip-darkness": lips,
        "moustache-shadow": moustache * stubble,
        "beard-shadow": beard * stubble,
        "jaw-stubble": jaw * stubble,
        "under-eye-darkness": under_eye,
        "eyelid-shadow": eyelid,
        "cheek-flush": flush,
        "cheek-freckles": freckles,
        "nose-redness": nose_red,
        "nose-shine": nose_shine,
        "forehead-lines": forehead,
        "temple-shadow": temples,
        "chin-shadow": chin_shadow,
        "nasolabial-shadow": nasolabial,
        "jaw-shadow": jaw_shadow,
    }
    # each layer is confined to the region the catalogue gives it
    return np.stack([fields[name] * in_region(TEXTURE_LAYERS[name][0]) for name in LAYER_NAMES]).astype(np.float32)


def skin_colour(ethnicity: np.ndarray, tone: float) -> np.ndarray:
    """Mean skin albedo (sRGB) for ethnicity shares and a tone in [0, 1]."""
    poles = np.array([[SKIN_TONES[e][0], SKIN_TONES[e][1]] for e in ("african", "asian", "caucasian")])
    per_ethnicity = poles[:, 0] * (1 - tone) + poles[:, 1] * tone
    return ethnicity @ per_ethnicity


def baseline_strengths(gender: float, age_years: float) -> np.ndarray:
    """Layer strengths every face starts from, given gender (0…1) and age (years)."""
    adult = float(np.clip((age_years - 13.0) / 7.0, 0.0, 1.0))
    male = float(gender)
    older = float(np.clip((age_years - 30.0) / 40.0, 0.0, 1.0))
    base = {
        # the brow hairs are strips (crowdgen.face.brows); the layers tint the skin under them
        "brow-darkness": 0.30 + 0.10 * male,
        "brow-density": 0.2,
        "brow-thickness": 0.10 + 0.10 * male,
        "lip-tint": 0.45 + 0.2 * (1 - male),
        "lip-darkness": 0.2,
        "moustache-shadow": 0.55 * male * adult,
        "beard-shadow": 0.55 * male * adult,
        "jaw-stubble": 0.5 * male * adult,
        "under-eye-darkness": 0.25 + 0.35 * older,
        "eyelid-shadow": 0.3,
        "cheek-flush": 0.3 * (1 - male) + 0.15,
        "nasolabial-shadow": 0.1 + 0.6 * older,
        "forehead-lines": 0.85 * older,
        "temple-shadow": 0.2 + 0.3 * older,
        "chin-shadow": 0.2,
        "jaw-shadow": 0.2,
        "nose-redness": 0.25,
        "nose-shine": 0.2,
    }
    return np.array([base.get(name, 0.0) for name in LAYER_NAMES], dtype=np.float64)


def compose_texture(skin_rgb: np.ndarray, strengths: np.ndarray, fields: np.ndarray, detail: np.ndarray) -> np.ndarray:
    """T (P, 3) = skin colour · (1 + detail) + Σ strength_l · field_l ⊗ colour_l."""
    colours = np.array([LAYER_COLOURS[name] for name in LAYER_NAMES])
    texture = skin_rgb[None, :] * (1.0 + detail[:, None]) + (strengths[:, None] * fields).T @ colours
    return texture.astype(np.float32)


def texture_image(texture: np.ndarray, texel_map: TexelMap, background: np.ndarray | None = None) -> np.ndarray:
    """Scatter T into a (size, size, 3) uint8 sRGB atlas image, with seam padding."""
    size = texel_map.size
    image = np.empty((size * size, 3), dtype=np.float32)
    image[:] = texture.mean(axis=0) if background is None else background
    image[texel_map.flat_index] = texture
    image[texel_map.pad_index] = texture[texel_map.pad_source]
    return (np.clip(image, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8).reshape(size, size, 3)


#: Iris colour (sRGB) of the eyes; a brown-hazel that reads well at 224 px.
IRIS_COLOUR = (0.33, 0.22, 0.13)


def eye_texture(tri_uv: np.ndarray, tri_positions: np.ndarray, centres: np.ndarray, size: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """A sclera / iris / pupil texture for the eyeball helper meshes.

    ``tri_uv`` (F, 3, 2) and ``tri_positions`` (F, 3, 3) are the eyeball
    triangles; ``centres`` (F, 3) the centre of each triangle's eyeball. The
    iris is laid out by the angle from the eyeball's forward (+z) axis, so it is
    round and looks straight ahead. Returns the (size, size, 3) uint8 image and
    the UV box (u0, v0, u1, v1) it covers.
    """
    lo = tri_uv.reshape(-1, 2).min(axis=0)
    hi = tri_uv.reshape(-1, 2).max(axis=0)
    local = (tri_uv - lo) / (hi - lo)
    flat, tri, bary = rasterize_uv(local, size)
    pos = np.einsum("pk,pkd->pd", bary, tri_positions[tri]) - centres[tri]
    direction = pos / np.linalg.norm(pos, axis=1, keepdims=True)
    angle = np.degrees(np.arccos(np.clip(direction[:, 2], -1, 1)))
    sclera = np.array([0.93, 0.90, 0.86])
    iris = np.array(IRIS_COLOUR)
    ring = smoothstep((angle - 24.0) / 3.0)  # iris edge (limbal ring) ~ 6 mm on a 12 mm eyeball
    pupil = smoothstep((11.0 - angle) / 2.0)
    rng = np.random.default_rng(3)
    fibres = 1.0 + 0.18 * np.sin(np.radians(np.degrees(np.arctan2(direction[:, 1], direction[:, 0])) * 9)) * rng.uniform(0.6, 1.0, len(angle))
    colour = (iris[None] * fibres[:, None]) * (1 - ring[:, None]) + sclera[None] * ring[:, None]
    limbal = _gauss((angle - 24.0) ** 2, 1.6)[:, None]
    colour = colour * (1 - 0.5 * limbal) * (1 - pupil[:, None] * 0.95)
    image = np.empty((size * size, 3))
    image[:] = sclera
    image[flat] = colour
    return (np.clip(image, 0, 1) * 255 + 0.5).astype(np.uint8).reshape(size, size, 3), np.concatenate([lo, hi])
