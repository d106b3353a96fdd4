"""Hair: simple caps and curtains built around the head, chosen per character.

The training photographs all have hair, and hair carries much of what a
viewer (and a photo-trained classifier) reads as gender and age, so every
render has some. A style is built once on the neutral MakeHuman head:

1. the skull is sampled as a radius field ``r(φ, θ)`` around a centre inside the
   head (rays against the skin triangles; φ azimuth, 0 = the face, θ polar
   angle from the crown);
2. a *cap* follows the skull from the crown down to a hairline ``y_h(φ)``
   (forehead, temples, sideburns, above the ears, nape), offset by a style's
   thickness that tapers to nothing at the hairline;
3. long styles add a *curtain*: from the widest point of the head at the sides
   and back the hair falls vertically to a length (chin for a bob, below the
   frame for long hair), pushed out of the skin where it would cut into it.

Every hair vertex is then anchored to its four nearest skin vertices (inverse
square distance weights) plus a fixed offset, so the hair follows any head
shape: ``h = Σ w_k V[a_k] + o``. The hair texture (strands along the comb
direction) and a skin overlay that softens the hairline are generated from the
style, a colour and a seed. Everything is deterministic.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from crowdgen.errors import unknown_name
from crowdgen.face.derived import cached_arrays
from crowdgen.face.texture import smoothstep
from crowdgen.face.topology import vertex_normals

#: Hair styles a character can have ("auto" picks one from gender, age and a seed).
HAIR_STYLES = ("bald", "buzz", "crop", "side_part", "bob", "long")
MALE_STYLES = {"crop": 0.42, "side_part": 0.38, "buzz": 0.14, "bald": 0.06}
FEMALE_STYLES = {"long": 0.55, "bob": 0.45}


@dataclass(frozen=True)
class HairSpec:
    """Shape parameters of a style (lengths in decimetres, MakeHuman units)."""

    geometry: bool  # False: painted on the scalp only (buzz, bald fringe)
    top: float = 0.0  # thickness on the crown
    side: float = 0.0  # thickness above the ears
    back: float = 0.0  # thickness at the back
    front: float = 0.0  # thickness over the forehead hairline (volume of the front)
    sideburn: float = 0.0  # how far the hairline comes down in front of the ears (0…1)
    recession: float = 0.0  # temple recession (0…1), raises the hairline at the temples
    part: float = 0.0  # azimuth of a side parting in degrees (0: none)
    curtain: str = ""  # "" (none), "bob" or "long"
    crown_only: bool = False  # bald: hair only on the sides and back (horseshoe)


STYLE_SPECS: dict[str, HairSpec] = {
    "bald": HairSpec(geometry=False, recession=1.0, crown_only=True, sideburn=0.6),
    "buzz": HairSpec(geometry=False, recession=0.35, sideburn=0.8),
    "crop": HairSpec(geometry=True, top=0.06, side=0.02, back=0.03, front=0.05, sideburn=0.8, recession=0.45),
    "side_part": HairSpec(geometry=True, top=0.10, side=0.03, back=0.045, front=0.10, sideburn=0.7,
                          recession=0.35, part=38.0),
    "bob": HairSpec(geometry=True, top=0.16, side=0.10, back=0.12, front=0.12, sideburn=0.0, part=-30.0,
                    curtain="bob"),
    "long": HairSpec(geometry=True, top=0.14, side=0.09, back=0.11, front=0.10, sideburn=0.0, part=0.0,
                     curtain="long"),
}

N_PHI = 128  # columns around the head
N_THETA = 180  # ray samples from the crown down to THETA_MAX
THETA_MAX = 150.0
N_CAP = 36  # cap rows from the crown to the hairline
N_CURTAIN = 28  # curtain rows
TEXTURE_SHAPE = (256, 256)


def check_style(style: str) -> str:
    if style != "auto" and style not in HAIR_STYLES:
        raise unknown_name("hair style", style, ("auto",) + HAIR_STYLES)
    return style


#: Styles by length, for a face whose hair length is known (a reconstructed photo).
HAIR_LENGTHS = ("long", "short")
LONG_STYLES = frozenset(style for style, spec in STYLE_SPECS.items() if spec.curtain)


def choose_style(gender: float, age_years: float, seed: int, length: str | None = None) -> str:
    """The "auto" style: a seeded draw among the styles usual for the gender (bald more likely with age).

    ``length`` (``"long"`` or ``"short"``, e.g. read from a photo) keeps the draw to styles of that
    length: long hair is drawn as a woman's styles are, short as a man's (a woman's short hair is
    never bald)."""
    if length is not None and length not in HAIR_LENGTHS:
        raise unknown_name("hair length", length, HAIR_LENGTHS)
    rng = np.random.default_rng(seed)
    short = gender >= 0.5 if length is None else length == "short"
    styles = dict(MALE_STYLES if short else FEMALE_STYLES)
    if short and gender < 0.5:
        styles.pop("bald")
    elif short:
        older = float(np.clip((age_years - 45.0) / 30.0, 0.0, 1.0))
        styles["bald"] += 0.25 * older
        styles["buzz"] += 0.08 * older
    names = sorted(styles)
    p = np.array([styles[n] for n in names])
    return names[int(rng.choice(len(names), p=p / p.sum()))]


def hair_colour(ethnicity: np.ndarray, skin_tone: float, age_years: float, seed: int) -> tuple[float, float, float]:
    """A plausible sRGB hair colour: dark for African and Asian mixes, brown to blond for
    European mixes, greying from the mid-forties."""
    rng = np.random.default_rng(seed + 7)
    african, asian, caucasian = (float(e) for e in ethnicity)
    black = np.array([0.045, 0.038, 0.034])
    dark_brown = np.array([0.12, 0.085, 0.06])
    palette = [np.array(c) for c in ((0.12, 0.085, 0.06), (0.22, 0.15, 0.09), (0.36, 0.25, 0.15),
                                     (0.55, 0.42, 0.26), (0.42, 0.20, 0.10))]
    weights = np.array([0.34, 0.30, 0.18, 0.10, 0.08])
    light = palette[int(rng.choice(len(palette), p=weights))] * (1.0 - 0.5 * skin_tone) + dark_brown * 0.5 * skin_tone
    colour = (african + 0.85 * asian) * black + 0.15 * asian * dark_brown + caucasian * light
    grey = float(np.clip((age_years - 42.0) / 35.0, 0.0, 1.0)) ** 1.2 * rng.uniform(0.75, 1.0)
    colour = colour * (1 - grey) + np.array([0.62, 0.61, 0.60]) * grey
    return tuple(float(c) for c in colour)


# ------------------------------------------------------------------------ the skull
@dataclass(frozen=True)
class HeadRig:
    """Radius field of the neutral head around ``centre`` and the landmarks styles use."""

    centre: np.ndarray  # (3,)
    phi: np.ndarray  # (N_PHI + 1,) degrees, −180 … 180 (the last column repeats the first)
    theta: np.ndarray  # (N_THETA,) degrees
    radius: np.ndarray  # (N_PHI + 1, N_THETA) distance to the skin, NaN where the ray misses
    brow_y: float
    eye_y: float
    chin_y: float
    top_y: float
    skin_vertices: np.ndarray  # (S,) head-vertex indices of the skin
    skin_tree: cKDTree
    skin_normals: np.ndarray  # (S, 3)


def _directions(phi_deg: np.ndarray, theta_deg: np.ndarray) -> np.ndarray:
    p, t = np.radians(phi_deg), np.radians(theta_deg)
    return np.stack([np.sin(t) * np.sin(p), np.cos(t) + 0 * p, np.sin(t) * np.cos(p)], axis=-1)


def _ray_far_hits(origin: np.ndarray, dirs: np.ndarray, tris: np.ndarray, nearest: bool = False) -> np.ndarray:
    """Largest (or with ``nearest`` smallest) hit distance of each ray from one origin (NaN if
    none); Möller–Trumbore, vectorised. ``origin`` may also be (R, 3), one per ray."""
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    e1, e2 = b - a, c - a
    origins = np.broadcast_to(np.asarray(origin, dtype=np.float64), dirs.shape)
    out = np.full(len(dirs), np.nan)
    for start in range(0, len(dirs), 64):
        d = dirs[start:start + 64]  # (R, 3)
        s = origins[start:start + 64, None, :] - a[None]  # (R, F, 3)
        p = np.cross(d[:, None, :], e2[None])  # (R, F, 3)
        det = np.einsum("rfk,fk->rf", p, e1)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        u = np.einsum("rfk,rfk->rf", p, s) * inv
        q = np.cross(s, e1[None])  # (R, F, 3)
        v = np.einsum("rk,rfk->rf", d, q) * inv
        t = np.einsum("fk,rfk->rf", e2, q) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        if nearest:
            t = np.where(hit, t, np.inf).min(axis=1)
        else:
            t = np.where(hit, t, -np.inf).max(axis=1)
        out[start:start + 64] = np.where(np.isfinite(t), t, np.nan)
    return out


@lru_cache(maxsize=4)
def _rig_cached(key: int, model) -> HeadRig:
    v = model.v0
    skin = model.part == 0
    lm = model.landmarks
    eyes = model.arrays["anchor_eyes"]
    eye_y = float(eyes[:, 1].mean())
    brow_y = float(v[lm.ibug68[17:27], 1].mean()) if lm is not None else eye_y + 0.22
    chin_y = float(v[lm.ibug68[8], 1]) if lm is not None else eye_y - 1.1
    top_y = float(v[skin, 1].max())
    front = v[skin & (np.abs(v[:, 1] - (eye_y + 0.3)) < 0.08), 2]
    centre = np.array([0.0, eye_y + 0.17, 0.5 * (front.max() + front.min())])
    tri = model.triangles[model.triangle_part == 0]
    tv = v[tri]
    phi = np.linspace(-180.0, 180.0, N_PHI + 1)
    theta = np.linspace(0.0, THETA_MAX, N_THETA)
    # cull triangles by azimuth sector around each column (the skull is star-shaped from the centre)
    rel = tv - centre
    tri_phi = np.degrees(np.arctan2(rel[..., 0], rel[..., 2]))  # (F, 3)
    tri_theta = np.degrees(np.arccos(np.clip(rel[..., 1] / np.linalg.norm(rel, axis=2), -1, 1)))

    def cast() -> dict[str, np.ndarray]:
        radius = np.full((N_PHI + 1, N_THETA), np.nan)
        near_pole = tri_theta.min(axis=1) < 12.0
        wide = np.degrees(np.ptp(np.unwrap(np.radians(tri_phi), axis=1), axis=1)) > 20.0
        for j, ph in enumerate(phi[:-1]):
            dphi = np.abs(((tri_phi - ph) + 180.0) % 360.0 - 180.0)
            cand = (dphi.min(axis=1) < 6.0) | near_pole | wide
            dirs = _directions(np.full(N_THETA, ph), theta)
            radius[j] = _ray_far_hits(centre, dirs, tv[cand])
        radius[-1] = radius[0]
        return {"radius": radius}

    radius = cached_arrays(model, "skull_radius_grid", cast, depends=(__name__,))["radius"]
    skin_idx = np.flatnonzero(skin)
    normals = vertex_normals(v, model.triangles[model.triangle_part == 0])[skin_idx]
    return HeadRig(centre, phi, theta, radius, brow_y, eye_y, chin_y, top_y, skin_idx,
                   cKDTree(v[skin_idx]), normals)


def head_rig(model) -> HeadRig:
    return _rig_cached(id(model), model)


def _fill_nan(radius: np.ndarray) -> np.ndarray:
    out = radius.copy()
    for j in range(out.shape[0]):
        row = out[j]
        bad = ~np.isfinite(row)
        if bad.all():
            row[:] = np.nanmean(radius)
        elif bad.any():
            idx = np.flatnonzero(~bad)
            row[bad] = np.interp(np.flatnonzero(bad), idx, row[idx])
    return out


def hairline_y(rig: HeadRig, spec: HairSpec, phi_deg: np.ndarray, rng_offset: np.ndarray | None = None) -> np.ndarray:
    """Height of the hairline at each azimuth on the neutral head."""
    a = np.abs(((np.asarray(phi_deg) + 180.0) % 360.0) - 180.0)
    h = rig.top_y - rig.brow_y
    front = rig.brow_y + 0.56 * h + 0.10 * h * spec.recession * 0.5
    temple = rig.brow_y + (0.42 + 0.30 * spec.recession) * h
    sideburn = rig.eye_y + 0.25 - 0.32 * spec.sideburn
    recess = 0.22 * h * spec.recession  # the M of a receding hairline, deepest at ~35°
    knots = (0.0, 18.0, 36.0, 50.0, 62.0, 70.0, 77.0, 81.0, 118.0, 132.0, 155.0, 180.0)
    ys = (front, front - 0.012 + 0.4 * recess, front - 0.05 + recess, temple, rig.brow_y + 0.22 * h, sideburn,
          sideburn, rig.eye_y + 0.24, rig.eye_y + 0.20, rig.eye_y - 0.12, rig.eye_y - 0.45, rig.eye_y - 0.55)
    y = np.interp(a, knots, ys)
    if spec.crown_only:  # horseshoe: nothing above a line around the head at the temples
        y = np.maximum(y, 0)  # the upper limit is handled by crown_limit_y
    if rng_offset is not None:
        y = y + rng_offset
    return y


def crown_limit_y(rig: HeadRig, phi_deg: np.ndarray) -> np.ndarray:
    """Upper edge of a horseshoe (bald) fringe: low at the sides, higher at the back."""
    a = np.abs(((np.asarray(phi_deg) + 180.0) % 360.0) - 180.0)
    return np.interp(a, (0.0, 70.0, 110.0, 180.0), (rig.eye_y + 0.3, rig.eye_y + 0.35, rig.eye_y + 0.45,
                                                     rig.eye_y + 0.55))


# ------------------------------------------------------------------------ the mesh
@dataclass(frozen=True)
class HairMesh:
    """A hair mesh on the neutral head and its anchors to the skin."""

    style: str
    positions: np.ndarray  # (N, 3) on the neutral head
    triangles: np.ndarray  # (T, 3)
    uv: np.ndarray  # (N, 2)
    tangent: np.ndarray  # (N, 3) comb direction on the neutral head (for the sheen)
    anchor_index: np.ndarray  # (N, 4) head-vertex indices
    anchor_weight: np.ndarray  # (N, 4)
    offset: np.ndarray  # (N, 3)
    texture: np.ndarray  # (H, W, 3) uint8
    colour: tuple[float, float, float]
    alpha: np.ndarray | None = None  # (H, W) uint8 strand coverage, for exported strand cards

    def place(self, vertices: np.ndarray) -> np.ndarray:
        """(N, 3) hair vertices on a head with these (n, 3) vertices."""
        return np.einsum("nk,nkd->nd", self.anchor_weight, vertices[self.anchor_index]) + self.offset



def _thickness(spec: HairSpec, phi: np.ndarray, theta: np.ndarray) -> np.ndarray:
    p, t = np.radians(phi), np.radians(theta)
    up = np.clip(np.cos(t), 0, 1)
    side = np.abs(np.sin(p)) * np.sin(t)
    back = np.clip(-np.cos(p), 0, 1) * np.sin(t)
    front = np.clip(np.cos(p), 0, 1) * np.sin(t)
    w = up ** 1.5 + 1e-6
    total = w + side + back + front
    thick = (spec.top * w + spec.side * side + spec.back * back + spec.front * front) / total
    if spec.part:
        gap = np.abs(((phi - spec.part) + 180) % 360 - 180)
        groove = np.exp(-0.5 * (gap / 4.0) ** 2) * smoothstep((theta - 8.0) / 10.0) * smoothstep((70 - theta) / 20)
        swept = 1.0 + 0.25 * np.tanh((phi - spec.part) / 25.0) * np.sign(-spec.part)
        thick = thick * swept * (1 - 0.55 * groove)
    return thick


def _grid_triangles(n_cols: int, col_len: np.ndarray, start: np.ndarray) -> np.ndarray:
    tris = []
    for j in range(n_cols - 1):
        k = min(col_len[j], col_len[j + 1])
        for i in range(k - 1):
            a, b = start[j] + i, start[j] + i + 1
            c, d = start[j + 1] + i, start[j + 1] + i + 1
            tris.append((a, c, b))
            tris.append((b, c, d))
    return np.array(tris, dtype=np.int64)


def _hair_texture(colour, seed: int, curly: bool = False) -> np.ndarray:
    """Strands along v (the comb direction), clumps and a lighter sheen of individual hairs."""
    rng = np.random.default_rng(seed + 101)
    h, w = TEXTURE_SHAPE
    fine = ndimage.gaussian_filter(rng.standard_normal((h, w)), (6.0, 0.6), mode="wrap")
    clumps = ndimage.gaussian_filter(rng.standard_normal((h, w)), (20.0, 4.0), mode="wrap")
    fine /= fine.std() + 1e-9
    clumps /= clumps.std() + 1e-9
    shade = 0.78 + 0.16 * np.tanh(fine * 0.9) + 0.10 * np.tanh(clumps)
    base = np.asarray(colour, dtype=np.float64)
    lighter = np.clip(base * 1.6 + 0.04, 0, 1)
    strands = np.clip(fine - 1.2, 0, None) * 0.35
    img = base[None, None] * shade[..., None] + (lighter - base)[None, None] * strands[..., None]
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def _hair_alpha(seed: int) -> np.ndarray:
    """(H, W) uint8 coverage of :func:`_hair_texture`'s strands: the same fine strand field, open
    (0) in the darkest gaps between strands, so exported hair sheets read as strand cards under an
    alpha mask (cut-off 0.5: about an eighth of the sheet open). Renders do not use it."""
    rng = np.random.default_rng(seed + 101)
    h, w = TEXTURE_SHAPE
    fine = ndimage.gaussian_filter(rng.standard_normal((h, w)), (6.0, 0.6), mode="wrap")
    fine /= fine.std() + 1e-9
    return (np.clip((fine + 1.45) / 0.5, 0, 1) * 255 + 0.5).astype(np.uint8)


def _push_out(points: np.ndarray, rig: HeadRig, model, clearance: float, rounds: int = 4) -> np.ndarray:
    v = model.v0[rig.skin_vertices]
    for _ in range(rounds):
        _, idx = rig.skin_tree.query(points, k=6)
        s = v[idx]  # (N, 6, 3)
        n = rig.skin_normals[idx]
        depth = np.einsum("nkd,nkd->nk", points[:, None] - s, n)
        worst = depth.min(axis=1)
        k = depth.argmin(axis=1)
        push = np.clip(clearance - worst, 0, None)
        points = points + push[:, None] * n[np.arange(len(points)), k]
    return points


def _anchor(points: np.ndarray, rig: HeadRig, model) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d, idx = rig.skin_tree.query(points, k=4)
    w = 1.0 / np.maximum(d, 1e-4) ** 2
    w /= w.sum(axis=1, keepdims=True)
    head_idx = rig.skin_vertices[idx]
    offset = points - np.einsum("nk,nkd->nd", w, model.v0[head_idx])
    return head_idx, w, offset


@lru_cache(maxsize=32)
def _build_cached(key: int, model, style: str, seed: int, colour: tuple) -> HairMesh | None:
    spec = STYLE_SPECS[style]
    if not spec.geometry:
        return None
    rig = head_rig(model)
    rng = np.random.default_rng(seed)
    radius, hull, theta_end, curtain_cols = _scalp(rig, spec, rng)
    phi = rig.phi
    columns, uvs, tangents = [], [], []
    clump = ndimage.gaussian_filter(rng.standard_normal((len(phi), N_CAP + N_CURTAIN)), (1.0, 1.0),
                                    mode=("wrap", "nearest"))
    length_noise = ndimage.gaussian_filter1d(rng.standard_normal(len(phi)), 1.2, mode="wrap") * 0.05
    length_noise[-1] = length_noise[0]
    for j, ph in enumerate(phi):
        pts, uv, tan = _column(rig, spec, j, ph, radius, hull, theta_end[j], bool(curtain_cols[j]), clump[j],
                               length_noise[j])
        columns.append(pts)
        uvs.append(uv)
        tangents.append(tan)
    col_len = np.array([len(c) for c in columns])
    start = np.concatenate([[0], np.cumsum(col_len)[:-1]])
    positions = np.concatenate(columns)
    uv = np.concatenate(uvs)
    tangent = np.concatenate(tangents)
    if spec.curtain:  # keep the falling hair out of the face, neck and shoulders
        curtain_rows = np.concatenate([np.arange(n) >= N_CAP for n in col_len])
        moved = _push_out(positions[curtain_rows], rig, model, clearance=0.05)
        positions[curtain_rows] = moved
    triangles = _grid_triangles(len(columns), col_len, start)
    idx, w, off = _anchor(positions, rig, model)
    texture = _hair_texture(colour, seed)
    return HairMesh(style, positions, triangles, uv.astype(np.float32), tangent, idx, w, off, texture, colour,
                    _hair_alpha(seed))


def _scalp(rig, spec, rng):
    """Where the hair lies: the skull radius grid (holes filled), its smoothed hull, and per column
    of azimuth the polar angle the hair reaches (the hairline, or for a curtain the widest point of
    the head) and whether the column falls as a curtain."""
    radius = _fill_nan(rig.radius)
    modes = ("wrap", "nearest")  # φ goes round the head, θ does not
    hull = ndimage.maximum_filter(radius, size=(5, 9), mode=modes)
    hull = ndimage.gaussian_filter(hull, (1.5, 3.0), mode=modes)
    hull = np.maximum(hull, ndimage.gaussian_filter(radius, (1.0, 2.0), mode=modes))
    phi, theta = rig.phi, rig.theta
    dirs = _directions(phi[:, None], theta[None, :])  # (P, T, 3)
    skull = rig.centre + dirs * radius[..., None]
    # hairline per column: first θ at which the skull drops below y_h(φ)
    jitter = ndimage.gaussian_filter1d(rng.standard_normal(len(phi)), 1.5, mode="wrap") * 0.012
    jitter[-1] = jitter[0]
    y_h = hairline_y(rig, spec, phi, jitter)
    theta_end = np.empty(len(phi))
    for j in range(len(phi)):
        below = np.flatnonzero(skull[j, :, 1] < y_h[j])
        theta_end[j] = theta[below[0]] if below.size else theta[-1]
    theta_end = ndimage.gaussian_filter1d(theta_end, 0.8, mode="wrap")
    curtain_cols = np.zeros(len(phi), dtype=bool)
    if spec.curtain:
        a = np.abs(phi)
        curtain_cols = a >= 58.0
        # the hair falls from the widest point of the head at the sides and back
        horiz = np.linalg.norm((hull[..., None] * dirs)[..., [0, 2]] + rig.centre[[0, 2]] * 0, axis=-1)
        widest = np.array([theta[np.argmax(np.where((theta > 60) & (theta < 112), horiz[j], -1))]
                           for j in range(len(phi))])
        theta_end = np.where(curtain_cols, np.minimum(np.maximum(widest, 80.0), 100.0), theta_end)
    return radius, hull, theta_end, curtain_cols


def _column(rig, spec, j: int, ph: float, radius, hull, theta_end: float, curtain: bool, clump, length_noise: float):
    """One column of the hair grid at azimuth ``ph``: its points (crown to tip, then the curtain's fall),
    UVs (u round the head, v along the arc) and unit tangents."""
    theta = rig.theta
    fr = np.linspace(0.0, 1.0, N_CAP)
    th = theta_end * fr
    d = _directions(np.full_like(th, ph), th)
    r_raw = np.interp(th, theta, radius[j])
    r_hull = np.interp(th, theta, hull[j])
    edge = 1.0 - smoothstep((fr - 0.55) / 0.45) if not curtain else np.ones_like(fr)
    r_base = r_raw + (r_hull - r_raw) * edge
    thick = _thickness(spec, np.full_like(th, ph), th) * (1.0 + 0.12 * clump[:N_CAP])
    # every column meets at the crown: blend to one crown thickness there (no spike)
    crown = smoothstep(th / 18.0)
    thick = spec.top * (1 - crown) + thick * crown
    if not curtain:
        thick = thick * (0.04 + 0.96 * smoothstep((1.0 - fr) / 0.35))
    pts = rig.centre + d * (r_base + thick)[:, None]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    if curtain:
        bottom = (rig.chin_y + 0.12 if spec.curtain == "bob" else rig.chin_y - 1.0) + length_noise
        start = pts[-1]
        out = np.array([np.sin(np.radians(ph)), 0.0, np.cos(np.radians(ph))])
        s = np.linspace(0.0, 1.0, N_CURTAIN + 1)[1:]
        drop = (start[1] - bottom) * s
        flare = 0.05 * s + (0.03 * np.sin(np.pi * s) if spec.curtain == "bob" else 0.02 * s)
        tuck = (-0.06 * smoothstep((s - 0.8) / 0.2)) if spec.curtain == "bob" else 0.0
        cpts = start + np.outer(-drop, [0, 1, 0]) + np.outer(flare + tuck, out)
        pts = np.concatenate([pts, cpts])
        arc = np.concatenate([arc, arc[-1] + np.cumsum(np.linalg.norm(np.diff(pts[N_CAP - 1:], axis=0), axis=1))])
    tan = np.gradient(pts, axis=0)
    tan /= np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), 1e-9)
    uv = np.stack([np.full(len(pts), (ph + 180.0) / 360.0 * 4.0), arc / 1.5], axis=1)
    return pts, uv, tan


def build_hair(model, style: str, seed: int, colour) -> HairMesh | None:
    """The hair mesh of a style on this model's neutral head (cached); None for painted styles."""
    check_style(style)
    if style == "auto":
        raise ValueError("resolve 'auto' to a style first (choose_style)")
    return _build_cached(id(model), model, style, int(seed), tuple(round(float(c), 4) for c in colour))


# ------------------------------------------------------------------ scalp overlay
def scalp_overlay(model, style: str, seed: int, colour, texel_pos: np.ndarray) -> np.ndarray:
    """(P,) opacity of hair colour painted on the skin texels at ``texel_pos`` (neutral head).

    Under a cap it fills the scalp (no skin shows through thin hair); at the
    hairline it fades over a few millimetres with a stipple of fine hairs, so the
    edge of the cap does not look cut out. Buzz cuts and the bald fringe are only
    this overlay.
    """
    spec = STYLE_SPECS[style]
    rig = head_rig(model)
    rel = texel_pos - rig.centre
    phi = np.degrees(np.arctan2(rel[:, 0], rel[:, 2]))
    rng = np.random.default_rng(seed)
    jitter_cols = ndimage.gaussian_filter1d(rng.standard_normal(N_PHI + 1), 1.5, mode="wrap") * 0.012
    jitter = np.interp(phi, rig.phi, jitter_cols)
    y_h = hairline_y(rig, spec, phi, jitter)
    y = texel_pos[:, 1]
    # fine hairs a few millimetres beyond the edge of the cap, fading out
    band = 0.03 if spec.geometry else 0.02
    alpha = smoothstep((y - y_h + 1.6 * band) / (1.6 * band))
    if spec.crown_only:  # a horseshoe: sides behind the temples and the back only
        alpha = alpha * smoothstep((crown_limit_y(rig, phi) - y) / 0.06)
        alpha = alpha * smoothstep((np.abs(phi) - 66.0) / 8.0)
    stipple = np.random.default_rng(seed + 3).uniform(0.0, 1.0, len(y))
    density = 0.92 if spec.geometry else (0.55 if style == "buzz" else 0.35)
    return np.clip(alpha * density * (0.75 + 0.25 * stipple), 0.0, 1.0)
