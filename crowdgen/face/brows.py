"""Eyebrows: a parametric hair strip anchored to the brow-ridge vertices.

A painted brow is a blob of darker skin; a real brow is a band of short hairs
with a blunt inner head, an arch and a tapering tail, and its shape is one of
the strongest cues of gender and expression. Each brow here is a thin ribbon
that floats 1.5 mm above the skin along a centre curve given by parameters
(inner and outer height, arch, angle, thickness and taper, density, length,
colour) and carries an RGBA texture of individual hair strokes drawn from the
same parameters.

The ribbon's vertices are anchored to the nearest vertices of the eyebrows
region, weighted by the region's falloff (``b = Σ w_k V[a_k] + o``), so every
geometric brow attribute (``eyebrows-angle-down``, ``eyebrows-trans-down`` …)
moves the drawn brow with the brow ridge, as it moves the brow landmarks. Those
anchors are the region's strongly moved vertices, and the skin at the ribbon's
edges moves less: pushed back (``eyebrows-trans-forward`` below 0), the ribbon
sank under the skin and the brows vanished from the render. So the camera
framing of a character (fixed from its start face) records the depth of each
ribbon vertex and of the skin vertices around it there, and on an edit of that
face a ribbon vertex comes forward by as much as that skin came forward more
than it did: no edit sinks the brows deeper into the skin
(``BrowMesh.floor_for``, ``place(vertices, floor)``). The brow texture layers of
the face model (darkness, density, thickness, warmth) still tint the skin under
the hairs. Over the photo skin, whose albedo already holds the photographed
brows, only a share of the hairs is drawn, by gender (``drawn_over``:
``benchmarks/bench_brows.py`` measures it against OMI photographs). Everything
is deterministic in its seed.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from scipy.interpolate import LinearNDInterpolator
from scipy.spatial import cKDTree

from crowdgen.face import texture as tex
from crowdgen.face.derived import cached_arrays
from crowdgen.face.hair import _ray_far_hits
from crowdgen.face.regions import REGIONS
from crowdgen.face.topology import vertex_normals

N_ALONG = 64
N_ACROSS = 7
#: Lift of the ribbon above the neutral skin (decimetres: 1.5 mm).
LIFT = 0.015
TEXTURE_SHAPE = (64, 384)  # (across, along)
#: Share of a brow strip's hairs drawn over the photographed skin, per unit of male gender. That
#: skin's albedo already holds the brows of the photographed faces, and full strips on top drew
#: them twice. In the descriptor's aligned 150 px chips (``benchmarks/bench_brows.py``) the brow
#: band's summed darkness is 2.55 for 57 OMI women (rated gender < 30) and 3.92 for 60 men (> 70);
#: character starts gave 4.53 / 4.63 with full strips and 2.62 / 3.57 without; with a quarter of
#: the strip for men they give 2.67 / 3.89 (peak darkness 0.38 / 0.54, photographed 0.40 / 0.55).
#: The procedural skin keeps full strips.
PHOTO_SKIN_STRIP_SHARE = 0.25


@dataclass(frozen=True)
class BrowParams:
    """Shape and colour of both brows (lengths in decimetres on the neutral head)."""

    inner_height: float = 0.0  # raise (+) or lower (−) the inner end
    outer_height: float = 0.0  # raise or lower the tail
    arch: float = tex.BROW_ARCH  # height of the arch above the inner–outer chord
    angle: float = 0.0  # degrees; rotates the brow about its middle (+: outer end up)
    thickness: float = 0.085  # full height of the brow head
    taper: float = 0.35  # tail thickness / head thickness
    density: float = 0.8  # share of the band covered by hair
    length: float = 1.0  # scales the tail's reach toward the temple
    colour: tuple[float, float, float] = (0.14, 0.10, 0.08)

    def centre_y(self, t: np.ndarray) -> np.ndarray:
        """Height of the brow's centre line above the eye centres at t ∈ [0, 1] (inner → outer)."""
        x = brow_x(t, self.length)
        base = tex.brow_centre_y(t, self.arch)
        base = base + self.inner_height * (1 - t) + self.outer_height * t
        mid_x = 0.5 * (tex.BROW_INNER_X + tex.BROW_OUTER_X)
        return base + np.tan(np.radians(self.angle)) * (x - mid_x)

    def half_thickness(self, t: np.ndarray) -> np.ndarray:
        head = np.clip(t / 0.08, 0, 1) ** 0.5
        return 0.5 * self.thickness * (1.0 - (1.0 - self.taper) * np.clip(t, 0, 1) ** 1.3) * (0.55 + 0.45 * head)


def brow_x(t: np.ndarray, length: float = 1.0) -> np.ndarray:
    return tex.BROW_INNER_X + (tex.BROW_OUTER_X - tex.BROW_INNER_X) * length * np.asarray(t)


def default_brows(gender: float, age_years: float, colour, seed: int) -> BrowParams:
    """Brows usual for a gender and age, varied by a seed: men's lower, straighter and
    thicker, women's higher, more arched and finer; sparser and lighter with age."""
    rng = np.random.default_rng(seed + 17)
    male = float(np.clip(gender, 0.0, 1.0))
    older = float(np.clip((age_years - 45.0) / 35.0, 0.0, 1.0))
    u = rng.uniform(-1.0, 1.0, size=6)
    colour = np.asarray(colour, dtype=np.float64)
    brow_colour = np.clip(colour * (0.8 + 0.1 * male), 0.02, 1.0)
    return BrowParams(
        # OMI photographs: women's tails sit ~5 mm higher, the inner ends alike
        inner_height=float(-0.024 * (1 - male) + 0.006 * u[0]),
        outer_height=float(-0.006 * male + 0.028 * (1 - male) + 0.008 * u[1]),
        arch=float(tex.BROW_ARCH * (0.8 + 0.05 * (1 - male)) * (1.0 + 0.15 * u[2])),
        thickness=float((0.064 + 0.036 * male) * (1.0 + 0.12 * u[3])),
        taper=float(0.42 - 0.14 * (1 - male) + 0.05 * u[4]),
        density=float(np.clip(0.85 - 0.25 * older + 0.06 * u[5] - 0.05 * (1 - male), 0.3, 1.0)),
        length=float(1.0 - 0.05 * (1 - male)),
        colour=tuple(float(c) for c in brow_colour),
    )


# ------------------------------------------------------------------------ geometry
@dataclass(frozen=True)
class BrowMesh:
    positions: np.ndarray  # (N, 3) on the neutral head, both brows
    triangles: np.ndarray
    uv: np.ndarray  # (N, 2)
    anchor_index: np.ndarray  # (N, 4)
    anchor_weight: np.ndarray
    offset: np.ndarray
    texture: np.ndarray  # (H, W, 4) uint8 RGBA
    near_index: np.ndarray  # (N, K) the skin vertices around each ribbon vertex (front view, neutral head)

    def _anchored(self, vertices: np.ndarray) -> np.ndarray:
        return np.einsum("nk,nkd->nd", self.anchor_weight, vertices[self.anchor_index]) + self.offset

    def floor_for(self, vertices: np.ndarray) -> np.ndarray:
        """(N, 1 + K) what :meth:`place` keeps on edits of the head ``vertices``: each anchored ribbon
        vertex's depth (z, toward the camera) there and the depths of the skin vertices around it."""
        v = np.asarray(vertices, dtype=np.float64)
        return np.column_stack([self._anchored(v)[:, 2], v[self.near_index, 2]])

    def place(self, vertices: np.ndarray, floor: np.ndarray | None = None) -> np.ndarray:
        """Ribbon vertices on a head: with the brow ridge; with ``floor`` (:meth:`floor_for` of the start
        face), also brought forward by as much as the skin around a vertex came forward more than the
        vertex did, so no edit sinks a brow into the skin deeper than the start face had it."""
        p = self._anchored(vertices)
        if floor is None:
            return p
        rise = (vertices[self.near_index, 2] - floor[:, 1:]).max(axis=1) - (p[:, 2] - floor[:, 0])
        p[:, 2] += np.maximum(rise, 0.0)
        return p


@lru_cache(maxsize=4)
def _surface(key: int, model):
    """Front-surface height z(x, y) and normals of the neutral skin around the brows."""

    v = model.v0
    tri = model.triangles[model.triangle_part == 0]
    normals = vertex_normals(v, tri)
    sel = (model.part == 0) & (normals[:, 2] > 0.15) & (v[:, 1] > 7.0) & (v[:, 1] < 7.9)
    interp_z = LinearNDInterpolator(v[sel][:, :2], v[sel, 2])
    interp_n = LinearNDInterpolator(v[sel][:, :2], normals[sel])
    r = REGIONS.index("eyebrows")
    w = model.arrays["falloff"][:, r]
    brow_vertices = np.flatnonzero((model.region == r) & (w >= 0.5))
    return interp_z, interp_n, brow_vertices, cKDTree(v[brow_vertices]), w


@lru_cache(maxsize=4)
def _height_grid(key: int, model):
    """z(x, y) of the front skin around the brows: rays from the front on a 1 mm grid."""
    from scipy.interpolate import RegularGridInterpolator  # noqa: PLC0415

    eye_y = float(model.arrays["anchor_eyes"][:, 1].mean())
    xs = np.arange(-0.80, 0.801, 0.01)
    ys = np.arange(eye_y - 0.05, eye_y + 0.45, 0.01)

    def cast() -> dict[str, np.ndarray]:
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        skin_tris = model.v0[model.triangles[model.triangle_part == 0]]
        near = ((skin_tris[:, :, 1].max(axis=1) > ys[0] - 0.1) & (skin_tris[:, :, 1].min(axis=1) < ys[-1] + 0.1)
                & (skin_tris[:, :, 2].max(axis=1) > 0.4))
        origins = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, 3.0)])
        hit = _ray_far_hits(origins, np.tile([0.0, 0.0, -1.0], (gx.size, 1)), skin_tris[near], nearest=True)
        z = (3.0 - hit).reshape(gx.shape)
        bad = ~np.isfinite(z)
        if bad.any():
            z[bad] = np.nanmin(z)
        return {"z": z}

    z = cached_arrays(model, "brow_height_grid", cast, depends=(__name__, "crowdgen.face.hair"))["z"]
    return RegularGridInterpolator((xs, ys), z, bounds_error=False, fill_value=None)


def _strokes(params: BrowParams, seed: int) -> np.ndarray:
    """RGBA brow texture: hair strokes in the (along, across) plane of the ribbon."""
    rng = np.random.default_rng(seed + 29)
    h, w = TEXTURE_SHAPE
    half_width = _ribbon_half_width(params)
    alpha = np.zeros((h, w))
    n = int(1600 * params.density)
    t = rng.uniform(0.0, 1.0, n) ** 1.1
    centre = params.centre_y(t)
    half = params.half_thickness(t)
    across = centre + half * np.clip(rng.normal(0.0, 0.55, n), -1.1, 1.1)
    # growth direction: up and slightly outward at the head, along the brow toward the tail
    grow = np.radians(80.0 - 70.0 * np.clip(t / 0.45, 0, 1) ** 0.8) + rng.normal(0, 0.15, n)
    length = (0.035 + 0.025 * rng.uniform(size=n)) * (0.8 + 0.2 * params.thickness / 0.085)
    span = (tex.BROW_OUTER_X - tex.BROW_INNER_X) * params.length
    samples = np.linspace(0.0, 1.0, 9)
    xs = (t[:, None] * span + np.cos(grow)[:, None] * length[:, None] * samples) / span
    ys = across[:, None] + np.sin(grow)[:, None] * length[:, None] * (samples - 0.5)
    # keep strokes inside the band shape, fading where they leave it
    cy = params.centre_y(np.clip(xs, 0, 1))
    inside = np.clip(1.0 - (np.abs(ys - cy) / (params.half_thickness(np.clip(xs, 0, 1)) + 1e-6) - 0.8) / 0.6, 0, 1)
    inside *= (xs >= -0.02) & (xs <= 1.02)
    col = np.clip(xs * (w - 1), 0, w - 1)
    row = np.clip((1.0 - (ys - (params.centre_y(np.clip(xs, 0, 1)) - half_width)) / (2 * half_width)) * (h - 1), 0, h - 1)
    strength = inside * rng.uniform(0.55, 1.0, n)[:, None]
    c0, r0 = np.floor(col).astype(int), np.floor(row).astype(int)
    for dc in (0, 1):
        for dr in (0, 1):
            cc, rr = np.clip(c0 + dc, 0, w - 1), np.clip(r0 + dr, 0, h - 1)
            wgt = (1 - np.abs(col - (c0 + dc))) * (1 - np.abs(row - (r0 + dr)))
            np.add.at(alpha, (rr.ravel(), cc.ravel()), (strength * np.clip(wgt, 0, 1)).ravel() * 0.9)
    from scipy import ndimage  # noqa: PLC0415

    alpha = ndimage.gaussian_filter(alpha, (0.9, 1.1)) * 1.3
    # a soft underlayer so the brow reads as a band, not loose strokes
    tt = np.linspace(0, 1, w)[None, :]
    vv = np.linspace(1, 0, h)[:, None]
    yy = params.centre_y(tt) - half_width + vv * 2 * half_width
    band = np.clip(1.0 - (np.abs(yy - params.centre_y(tt)) / params.half_thickness(tt) - 0.6) / 0.5, 0, 1)
    band *= np.clip(tt / 0.03, 0, 1) * np.clip((1.0 - tt) / 0.08, 0, 1)
    alpha = np.clip(1.0 - (1.0 - np.clip(alpha, 0, 1)) * (1.0 - 0.55 * params.density * band), 0, 1)
    alpha[[0, -1], :] = 0.0
    alpha[:, [0, -1]] = 0.0
    colour = np.asarray(params.colour)
    shade = 0.85 + 0.3 * rng.uniform(size=(h, w))
    rgb = np.clip(colour[None, None] * shade[..., None], 0, 1)
    alpha = alpha * (0.85 + 0.1 * params.density)
    out = np.concatenate([rgb, alpha[..., None]], axis=2)
    return (out * 255 + 0.5).astype(np.uint8)


def _ribbon_half_width(params: BrowParams) -> float:
    return 0.6 * params.thickness + 0.045


@lru_cache(maxsize=64)
def _build_cached(key: int, model, params: BrowParams, seed: int) -> BrowMesh:
    _, interp_n, brow_vertices, tree, falloff = _surface(key, model)
    t = np.linspace(-0.02, 1.03, N_ALONG)
    s = np.linspace(-1.0, 1.0, N_ACROSS)
    hw = _ribbon_half_width(params)
    x = brow_x(t, params.length)
    eye_y = float(model.arrays["anchor_eyes"][:, 1].mean())
    y = eye_y + params.centre_y(np.clip(t, 0, 1))[:, None] + hw * s[None, :]
    xx = np.repeat(x[:, None], N_ACROSS, axis=1)
    pts2 = np.stack([xx.ravel(), y.ravel()], axis=1)
    # the skin's height under each ribbon vertex, from a fine ray-cast grid of the brow area
    z = _height_grid(key, model)(pts2)
    n = interp_n(pts2)
    bad = ~np.isfinite(n).all(axis=1)
    if bad.any():  # outside the sampled surface: nearest valid normal
        good = np.flatnonzero(~bad)
        n[bad] = n[good[cKDTree(pts2[good]).query(pts2[bad])[1]]]
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    right = np.column_stack([pts2, z]) + LIFT * n
    left = right * np.array([-1.0, 1.0, 1.0])
    positions = np.concatenate([right, left])
    near_index = _skin_around(model, positions[:, :2])
    u = np.clip((t - 0.0) / 1.0, 0, 1)
    uv_one = np.stack([np.repeat(u, N_ACROSS), np.tile((s + 1) / 2, N_ALONG)], axis=1)
    uv = np.concatenate([uv_one, uv_one])
    tris = []
    for i in range(N_ALONG - 1):
        for j in range(N_ACROSS - 1):
            a, b, c, d = i * N_ACROSS + j, i * N_ACROSS + j + 1, (i + 1) * N_ACROSS + j, (i + 1) * N_ACROSS + j + 1
            tris += [(a, c, b), (b, c, d)]
    tris = np.array(tris, dtype=np.int64)
    half = N_ALONG * N_ACROSS
    triangles = np.concatenate([tris, tris[:, ::-1] + half])  # the mirrored brow keeps facing out
    d, idx = tree.query(positions, k=4)
    anchor = brow_vertices[idx]
    w = falloff[anchor] / np.maximum(d, 1e-3) ** 2
    w /= w.sum(axis=1, keepdims=True)
    offset = positions - np.einsum("nk,nkd->nd", w, model.v0[anchor])
    return BrowMesh(positions, triangles, uv.astype(np.float32), anchor, w, offset, _strokes(params, seed),
                    near_index)


#: Skin vertices around a ribbon vertex whose forward motion the ribbon follows (2.5 mm around it, seen from
#: the front); at most NEAR_SKIN of them.
NEAR_RADIUS = 0.025
NEAR_SKIN = 12


def _skin_around(model, points: np.ndarray) -> np.ndarray:
    """(N, NEAR_SKIN) front skin vertices of the neutral head nearest each (x, y) of ``points``, seen from
    the front (a vertex's own index repeated where fewer lie within NEAR_RADIUS)."""
    front, tree = _front_skin(id(model), model)
    d, idx = tree.query(points, k=NEAR_SKIN)
    idx = np.where(d <= NEAR_RADIUS, idx, idx[:, :1])
    return front[idx]


@lru_cache(maxsize=4)
def _front_skin(key: int, model) -> tuple[np.ndarray, cKDTree]:
    """The neutral head's front-facing skin vertices around the brows and a tree of their (x, y)."""
    normals = vertex_normals(model.v0, model.triangles[model.triangle_part == 0])
    eye_y = float(model.arrays["anchor_eyes"][:, 1].mean())
    front = np.flatnonzero((model.part == 0) & (normals[:, 2] > 0.2) & (np.abs(model.v0[:, 1] - eye_y) < 0.8))
    return front, cKDTree(model.v0[front, :2])


def build_brows(model, params: BrowParams, seed: int) -> BrowMesh:
    """Both brows of these parameters on the model's neutral head (cached)."""
    return _build_cached(id(model), model, params, int(seed))


def with_changes(params: BrowParams, **changes) -> BrowParams:
    return replace(params, **changes)


def drawn_over(model, params: BrowParams, gender: float) -> BrowParams:
    """The strip drawn over ``model``'s skin for a face of this gender (0 woman … 1 man): all of
    it over the procedural skin, :data:`PHOTO_SKIN_STRIP_SHARE` × gender of its hairs over the photo skin."""
    if getattr(model, "appearance", "procedural") != "photo":
        return params
    share = PHOTO_SKIN_STRIP_SHARE * float(np.clip(gender, 0.0, 1.0))
    return replace(params, density=params.density * share)


def paint_on_texels(model, params: BrowParams, seed: int, texel_pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The brows as (alpha (P,), colour (P, 3)) on skin texels at ``texel_pos`` (neutral head).

    The same strokes as the strip, looked up through the strip's parameterisation, for
    exports whose readers have no alpha-blended strips (the brows are baked into the skin
    texture there)."""
    rgba = build_brows(model, params, seed).texture.astype(np.float64) / 255.0
    h, w = rgba.shape[:2]
    eye_y = float(model.arrays["anchor_eyes"][:, 1].mean())
    span = (tex.BROW_OUTER_X - tex.BROW_INNER_X) * params.length
    t = (np.abs(texel_pos[:, 0]) - tex.BROW_INNER_X) / span
    hw = _ribbon_half_width(params)
    v = (texel_pos[:, 1] - (eye_y + params.centre_y(np.clip(t, 0, 1))) + hw) / (2 * hw)
    ok = (t >= 0) & (t <= 1) & (v >= 0) & (v <= 1) & (texel_pos[:, 2] > 0.6)
    col = np.clip(t, 0, 1) * (w - 1)
    row = (1.0 - np.clip(v, 0, 1)) * (h - 1)
    c0, r0 = np.floor(col).astype(int), np.floor(row).astype(int)
    c1, r1 = np.minimum(c0 + 1, w - 1), np.minimum(r0 + 1, h - 1)
    fc, fr = (col - c0)[:, None], (row - r0)[:, None]
    sample = (rgba[r0, c0] * (1 - fc) * (1 - fr) + rgba[r0, c1] * fc * (1 - fr)
              + rgba[r1, c0] * (1 - fc) * fr + rgba[r1, c1] * fc * fr)
    alpha = np.where(ok, sample[:, 3], 0.0)
    return alpha, sample[:, :3]
