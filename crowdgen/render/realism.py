"""What turns the parametric head into a render that reads as a photographed face.

Per character (an :class:`~crowdgen.face.model.Appearance`, fixed for a whole
optimisation) and cached:

* **skin overlay** on the head texels: hair painted on the scalp and fading at the
  hairline, the lash line on the lid margins, fine skin detail (pores, mottling)
  and age cues (crow's feet, under-eye and neck lines, uneven tint and spots, the
  fine-wrinkle network of aged skin, and folds anchored to the landmarks: nasolabial,
  marionette, tear trough, forehead, frown and lip lines, deepening with age). Applied
  to the albedo T of the face model as ``T' = (T · M) (1 − A) + C A``; T itself, the
  optimiser's variable, is untouched;
* **eye texture**: sclera, an iris with fibres and a dark limbal ring, pupil, the
  catchlight of the key light and the shadow the upper lid casts on the eyeball;
* **ambient occlusion** of the neutral head with its hair, per vertex (depth maps
  from 48 directions), so eye sockets, nostrils, the mouth line, the ears and the
  hairline darken as they do under a soft light.

Per render only cheap array work remains: placing the anchored hair and brow
strips, shading (SH diffuse × occlusion + a soft specular), composing the albedo.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from crowdgen.face import assets
from crowdgen.face import hair as hair_mod
from crowdgen.face.derived import cached_arrays
from crowdgen.face.model import Appearance
from crowdgen.face.regions import REGIONS
from crowdgen.face.texture import rasterize_uv, smooth_noise, smoothstep
from crowdgen.face.topology import vertex_normals
from crowdgen.render import gl_fixes

EYE_TEXTURE_SIZE = 512
AO_DIRECTIONS = 48
AO_RESOLUTION = 192
#: Darkening at the crease of the nasolabial fold at 75 years and older (about 25 %).
AGE_FOLD_DEPTH = 0.45
#: Darkening along the fine-wrinkle network of aged skin at 75 and older.
FINE_LINE_DEPTH = 0.12
#: Direction of the key light implied by the default SH light (x right, y up, z to the viewer).
KEY_LIGHT = np.array([0.06, 0.47, 0.88]) / np.linalg.norm([0.06, 0.47, 0.88])



# --------------------------------------------------------------- texel geometry
@dataclass(frozen=True)
class TexelGeometry:
    pos: np.ndarray  # (P, 3) texel positions on the neutral head
    normal: np.ndarray  # (P, 3)
    rows: np.ndarray
    cols: np.ndarray


@lru_cache(maxsize=4)
def _texel_geometry(key: int, model) -> TexelGeometry:
    tm = model.texel_map
    skin_tris = model.triangles[model.triangle_part == 0]
    corners = skin_tris[tm.triangle]
    pos = model.texel_positions
    normals = vertex_normals(model.v0, skin_tris)
    nrm = np.einsum("pk,pkd->pd", tm.bary, normals[corners])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-9)
    rows, cols = np.divmod(tm.flat_index, tm.size)
    return TexelGeometry(pos, nrm, rows, cols)


def texel_geometry(model) -> TexelGeometry:
    return _texel_geometry(id(model), model)


@lru_cache(maxsize=4)
def _lid_margins(key: int, model) -> tuple[np.ndarray, np.ndarray]:
    """Points along the upper and lower lid margins of both eyes (neutral head).

    MakeHuman places its eyelash helper cards on the lid margins; their roots (the
    card vertices nearest the skin) trace the margins, densified along each lid."""

    mesh = assets.load_base_mesh()
    groups = assets.vertex_groups()
    skin = cKDTree(model.v0[model.part == 0])
    out = []
    for suffix in ("2", "1"):  # 2: upper lashes, 1: lower lashes
        pts = []
        for side in ("l", "r"):
            lv = mesh.vertices[groups[f"helper-{side}-eyelashes-{suffix}"]]
            d, _ = skin.query(lv)
            root = lv[d <= np.percentile(d, 40)]
            root = root[np.argsort(root[:, 0])]
            fine = np.linspace(0, len(root) - 1, 8 * len(root))
            pts.append(np.stack([np.interp(fine, np.arange(len(root)), root[:, k]) for k in range(3)], axis=1))
        out.append(np.concatenate(pts))
    return out[0], out[1]


# ----------------------------------------------------------------- skin overlay
@dataclass(frozen=True)
class SkinOverlay:
    multiply: np.ndarray  # (P, 1) detail and age lines
    alpha: np.ndarray  # (P, 1) opacity of the painted colour
    colour: np.ndarray  # (P, 3)

    def apply(self, texture: np.ndarray) -> np.ndarray:
        return (texture * self.multiply) * (1.0 - self.alpha) + self.colour * self.alpha


def _field(size: int, sigma: float, seed: int, geo: TexelGeometry) -> np.ndarray:
    return smooth_noise(size, sigma, seed)[geo.rows, geo.cols]


def _polyline_distance(points: np.ndarray, line: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(distance, signed side, position along 0…1) of 2-D points to a polyline (K, 2).

    The side is +1 to the left of the line's direction of travel, −1 to its right."""
    a, b = line[:-1], line[1:]
    ab = b - a
    rel = points[:, None, :] - a[None]
    t = np.clip(np.einsum("psd,sd->ps", rel, ab) / np.einsum("sd,sd->s", ab, ab), 0.0, 1.0)
    near = a[None] + t[..., None] * ab[None]
    d = np.linalg.norm(points[:, None, :] - near, axis=2)
    seg = d.argmin(axis=1)
    idx = np.arange(len(points))
    cross = ab[seg, 0] * rel[idx, seg, 1] - ab[seg, 1] * rel[idx, seg, 0]
    lengths = np.linalg.norm(ab, axis=1)
    along = (np.concatenate([[0.0], np.cumsum(lengths)])[seg] + t[idx, seg] * lengths[seg]) / lengths.sum()
    return d[idx, seg], np.where(cross >= 0, 1.0, -1.0), along


def _fold(points: np.ndarray, line: np.ndarray, width: float, outward: float) -> np.ndarray:
    """Shading of a skin fold along a polyline, as a multiplier offset (negative = darker):
    a narrow dark crease, a soft shadow on the side the fold overhangs (``outward`` = ±1 names
    the side, in the polyline's left/right sense) and a faint highlight on the bulge above
    it, tapered at both ends."""
    d, side, along = _polyline_distance(points, line)
    taper = smoothstep(along / 0.2) * smoothstep((1.0 - along) / 0.3)
    crease = np.exp(-0.5 * (d / width) ** 2)
    under = np.exp(-0.5 * (d / (3.5 * width)) ** 2) * (side != outward)
    bulge = np.exp(-0.5 * ((d - 3.5 * width) / (2.0 * width)) ** 2) * (side == outward)
    return taper * (-0.55 * crease - 0.35 * under + 0.15 * bulge)


def _fine_lines(size: int, geo: TexelGeometry) -> np.ndarray:
    """The fine-wrinkle network of aged skin, in [0, 1]: thin, curving lines along the zero
    crossings of two band-limited noises (a finer and a coarser mesh, the coarser fainter),
    the criss-cross pattern the skin surface shows at close range and that deepens with age."""
    fine = smooth_noise(size, 1.2, 75)[geo.rows, geo.cols]
    coarse = smooth_noise(size, 2.4, 76)[geo.rows, geo.cols]
    return np.maximum(np.exp(-(fine / 0.25) ** 2), 0.6 * np.exp(-(coarse / 0.2) ** 2))


def _age_fields(model, pos: np.ndarray, front: np.ndarray) -> dict:
    """Where age shows on the front of the face, anchored to the 68 landmarks of the neutral
    head: nasolabial folds (nose wing to past the mouth corner), marionette lines and jowls,
    tear troughs under puffy lower lids, forehead lines, frown lines between the brows and
    lip lines. Each a multiplier offset, scaled per character by age."""
    lm = model.landmarks
    if lm is None:  # before the landmarks are fitted (model build): no age folds
        zero = np.zeros(len(pos))
        return {"folds": zero, "forehead": zero, "frown": zero, "lips": zero}
    p = model.v0[lm.ibug68]
    xy = np.stack([np.abs(pos[:, 0]), pos[:, 1]], axis=1)  # mirrored: one half of the face
    eye_x = float(np.abs(p[[36, 39, 42, 45], 0]).mean())  # eye centre, mirrored
    eye_w = float(p[45, 0] - p[42, 0])
    iod = float(p[45, 0] - p[36, 0])  # outer eye corners
    ala = np.array([abs(p[35, 0]), p[35, 1]])
    corner = np.array([abs(p[54, 0]), p[54, 1]])
    chin = np.array([0.0, p[8, 1]])
    u = 0.1 * iod  # a tenth of the outer-corner distance: ≈ 9 mm on an adult head
    nasolabial = np.array([ala + [0.45 * u, 0.9 * u], ala + [0.9 * u, 0.1 * u], corner + [0.85 * u, 0.9 * u],
                           corner + [0.75 * u, -0.3 * u], corner + [0.55 * u, -1.1 * u]])
    marionette = np.array([corner + [0.1 * u, -0.2 * u], corner + [0.3 * u, -1.1 * u],
                           corner + [0.55 * u, -2.0 * u]])
    # tear trough: a crescent from the inner corner down and out under the lower lid
    lid_y = p[[40, 41, 46, 47], 1].mean()
    trough = np.array([[eye_x - 0.55 * eye_w, lid_y - 0.2 * u], [eye_x - 0.2 * eye_w, lid_y - 0.9 * u],
                       [eye_x + 0.25 * eye_w, lid_y - 1.05 * u], [eye_x + 0.65 * eye_w, lid_y - 0.6 * u]])
    width = 0.16 * u  # ≈ 1.4 mm: a soft fold at the 224 px render, not a drawn line (chosen by looking)
    folds = (_fold(xy, nasolabial, 1.2 * width, +1.0) + 0.8 * _fold(xy, marionette, width, +1.0)
             + 0.7 * _fold(xy, trough, width, -1.0))
    jowl = (np.exp(-0.5 * ((xy[:, 0] - (corner[0] + 1.6 * u)) / (0.9 * u)) ** 2)
            * np.exp(-0.5 * ((xy[:, 1] - (chin[1] + 1.0 * u)) / (0.8 * u)) ** 2))
    folds = folds - 0.12 * jowl
    brow_y = p[17:27, 1].max()
    fy = pos[:, 1] - (brow_y + 0.8 * u)
    forehead = ((0.5 + 0.5 * np.cos(2 * np.pi * fy / (0.75 * u))) ** 8 * smoothstep(fy / (0.6 * u))
                * smoothstep((3.6 * u - fy) / (1.2 * u)) * smoothstep((3.2 * u - xy[:, 0]) / (1.2 * u)))
    frown = (np.exp(-0.5 * ((xy[:, 0] - 0.35 * u) / (0.08 * u)) ** 2)
             * np.exp(-0.5 * ((pos[:, 1] - (p[21, 1] - 0.1 * u)) / (0.6 * u)) ** 2))
    upper_lip = p[51, 1]
    lip_lines = ((0.5 + 0.5 * np.cos(2 * np.pi * xy[:, 0] / (0.28 * u))) ** 6
                 * np.exp(-0.5 * ((pos[:, 1] - (upper_lip + 0.35 * u)) / (0.3 * u)) ** 2)
                 * smoothstep((corner[0] - xy[:, 0]) / (0.5 * u)))
    return {"folds": folds * front, "forehead": -forehead * front, "frown": -frown * front, "lips": -lip_lines * front}


@lru_cache(maxsize=4)
def _static_fields(key: int, model) -> dict:
    """Fields of the skin overlay that do not depend on the character (cached per model)."""
    geo = texel_geometry(model)
    size = model.texture_size
    pos = geo.pos
    x, y, z = pos[:, 0], pos[:, 1], pos[:, 2]
    ax = np.abs(x)
    eyes = model.arrays["anchor_eyes"]
    eye_y, eye_x = float(eyes[:, 1].mean()), float(np.abs(eyes[:, 0]).mean())
    dx, dy = ax - eye_x, y - eye_y
    crow = np.exp(-0.5 * ((dx - 0.24) / 0.07) ** 2) * (0.5 + 0.5 * np.cos(np.arctan2(dy, dx + 0.05) * 9.0)) ** 4
    crow *= np.exp(-0.5 * (dy / 0.09) ** 2) * (dx > 0.12)
    under = np.exp(-0.5 * ((dy + 0.155) / 0.014) ** 2) * np.exp(-0.5 * ((dx + 0.01) / 0.13) ** 2)
    neck = (0.5 + 0.5 * np.cos((y - 6.0) / 0.09 * 2 * np.pi)) ** 6 * smoothstep((6.05 - y) / 0.2) * (z > 0.2)
    upper, lower = _lid_margins(key, model)
    return {
        "pores": _field(size, 0.55, 71, geo), "mottle": _field(size, 3.0, 72, geo),
        "blotch": _field(size, 9.0, 73, geo), "spots": _field(size, 0.9, 74, geo),
        "front": smoothstep(geo.normal[:, 2] / 0.6), "fine_lines": _fine_lines(size, geo),
        "crow": crow, "under": under, "neck": neck,
        "lid_upper": cKDTree(upper).query(pos)[0], "lid_lower": cKDTree(lower).query(pos)[0],
        "lash_span": (ax > eye_x - 0.22) & (ax < eye_x + 0.26),
        **_age_fields(model, pos, smoothstep(geo.normal[:, 2] / 0.4)),
    }


@lru_cache(maxsize=16)
def _overlay_cached(key: int, model, app: Appearance) -> SkinOverlay:
    f = _static_fields(key, model)
    pos = texel_geometry(model).pos
    male = float(np.clip(app.gender, 0, 1))
    older = float(np.clip((app.age_years - 30.0) / 45.0, 0.0, 1.0))
    # fine detail: pores and mottling (multiplicative, mean 1); age lines and spots
    multiply = 1.0 + 0.012 * f["pores"] + 0.008 * f["mottle"] + (0.004 + 0.02 * older) * f["blotch"]
    multiply = multiply * (1.0 - older * (0.10 * f["crow"] + 0.10 * f["under"] + 0.07 * f["neck"]))
    multiply = multiply * (1.0 - np.clip(f["spots"] - 1.9, 0, None) * older * 0.07 * f["front"])
    # folds and lines deepen with age: the creases at rest from 40 (full at 75), forehead lines from 30
    creased = float(np.clip((app.age_years - 40.0) / 35.0, 0.0, 1.0))
    lined = creased ** 1.3
    multiply = multiply * (1.0 + AGE_FOLD_DEPTH * lined * f["folds"] + 0.22 * older * f["forehead"]
                           + 0.15 * lined * f["frown"] + 0.12 * lined * f["lips"])
    # the fine-wrinkle network of the skin surface, from 40 on the front of the face
    multiply = multiply * (1.0 - FINE_LINE_DEPTH * creased * f["fine_lines"] * f["front"])
    # scalp hair and hairline
    alpha = hair_mod.scalp_overlay(model, app.hair, app.seed, app.hair_colour, pos)
    colour = np.tile(np.asarray(app.hair_colour) * 0.85, (len(pos), 1))
    # lash line: dark along the upper lid margin (a little past the outer corner), faint below
    lash_w = 0.011 + 0.004 * (1 - male)
    lash = np.exp(-0.5 * (f["lid_upper"] / lash_w) ** 2) * (0.80 + 0.12 * (1 - male))
    lash = np.maximum(lash, np.exp(-0.5 * (f["lid_lower"] / 0.008) ** 2) * 0.35) * f["lash_span"]
    blend = lash / np.maximum(alpha + lash, 1e-9)
    colour = colour * (1 - blend[:, None]) + np.array([0.05, 0.04, 0.035]) * blend[:, None]
    alpha = 1.0 - (1.0 - alpha) * (1.0 - lash)
    return SkinOverlay(multiply[:, None].astype(np.float32), alpha[:, None].astype(np.float32),
                       colour.astype(np.float32))


def skin_overlay(model, app: Appearance) -> SkinOverlay:
    return _overlay_cached(id(model), model, app)


# ------------------------------------------------------------------ eye texture
@lru_cache(maxsize=4)
def _eye_directions(key: int, model) -> tuple[np.ndarray, np.ndarray]:
    """Texels of the eye texture and the direction of each from its eyeball's centre."""
    def compute() -> dict[str, np.ndarray]:
        sel = model.triangle_part == 1
        tri_v = model.triangles[sel]
        tri_uv = model.uvs[model.triangle_uv[sel]]
        box = model.arrays["eye_uv_box"].astype(np.float64)
        local = (tri_uv - box[:2]) / (box[2:] - box[:2])
        flat, tri, bary = rasterize_uv(local, EYE_TEXTURE_SIZE)
        v0 = model.v0
        eyes = model.arrays["anchor_eyes"]
        centre = np.where((v0[tri_v[tri, 0], 0] > 0)[:, None], eyes[0], eyes[1])
        pos = np.einsum("pk,pkd->pd", bary, v0[tri_v[tri]]) - centre
        return {"texels": flat, "directions": pos / np.linalg.norm(pos, axis=1, keepdims=True)}

    out = cached_arrays(model, "eye_texel_directions", compute, params={"size": EYE_TEXTURE_SIZE},
                        depends=(__name__, "crowdgen.face.texture"))
    return out["texels"], out["directions"]


@lru_cache(maxsize=32)
def _eye_texture_cached(key: int, model, iris_colour: tuple, seed: int) -> np.ndarray:
    size = EYE_TEXTURE_SIZE
    flat, d = _eye_directions(key, model)
    angle = np.degrees(np.arccos(np.clip(d[:, 2], -1, 1)))
    around = np.arctan2(d[:, 1], d[:, 0])
    rng = np.random.default_rng(seed + 41)
    iris = np.asarray(iris_colour)
    r_iris, r_pupil = 23.5, 7.5  # 11.7 mm iris and a 4 mm pupil on MakeHuman's 15 mm eyeball
    rad = np.clip(angle / r_iris, 0, 1)
    fibres = 1.0 + 0.22 * np.sin(around * 37 + rng.uniform(0, 6)) * np.sin(around * 11 + 3 * rad) + 0.1 * np.sin(rad * 30)
    collarette = 1.0 + 0.35 * np.exp(-0.5 * ((rad - 0.5) / 0.08) ** 2)
    iris_rgb = iris[None] * (fibres * collarette)[:, None] * (0.75 + 0.35 * rad)[:, None]
    sclera = np.array([0.80, 0.76, 0.72])
    pink = np.array([0.80, 0.62, 0.58])
    corner = smoothstep((np.abs(d[:, 0]) - 0.45) / 0.4)[:, None]
    sclera_rgb = sclera * (1 - 0.5 * corner) + pink * 0.5 * corner
    edge = smoothstep((angle - (r_iris - 1.2)) / 2.4)[:, None]
    colour = iris_rgb * (1 - edge) + sclera_rgb * edge
    limbal = np.exp(-0.5 * ((angle - r_iris) / 1.6) ** 2)[:, None]
    colour = colour * (1 - 0.65 * limbal)
    pupil = smoothstep((r_pupil + 0.8 - angle) / 1.6)[:, None]
    colour = colour * (1 - pupil) + np.array([0.02, 0.02, 0.025]) * pupil
    # the upper lid's shadow on the eyeball, and darker corners
    lid = smoothstep((d[:, 1] + 0.05) / 0.45)[:, None]
    colour = colour * (1 - 0.5 * lid) * (1 - 0.3 * corner)
    # catchlight: the key light mirrored by the cornea, toward the half vector
    h = KEY_LIGHT + np.array([0.0, 0.0, 1.0])
    h /= np.linalg.norm(h)
    spot = np.exp(-0.5 * (np.degrees(np.arccos(np.clip(d @ h, -1, 1))) / 2.4) ** 2)[:, None]
    colour = colour * (1 - 0.9 * spot) + 0.97 * spot
    image = np.empty((size * size, 3))
    image[:] = sclera * 0.8
    image[flat] = colour
    img = image.reshape(size, size, 3)
    return (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)


def eye_texture(model, app: Appearance) -> np.ndarray:
    return _eye_texture_cached(id(model), model, tuple(app.iris_colour), 0)


# ----------------------------------------------------------- ambient occlusion
def _sphere_directions(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.cos(phi), np.sin(theta) * np.sin(phi)], axis=1)


def ambient_occlusion(points: np.ndarray, normals: np.ndarray, triangles: np.ndarray,
                      n_directions: int = AO_DIRECTIONS, resolution: int = AO_RESOLUTION) -> np.ndarray:
    """Cosine-weighted visibility of each point over the sphere of directions, from depth
    maps of the mesh (orthographic, one per direction), in [0, 1]."""
    gl_fixes.prepare_opengl()
    import pyrender  # noqa: PLC0415 - heavy, and only after the OpenGL platform is chosen
    dirs = _sphere_directions(n_directions)
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    radius = float(np.linalg.norm(points - centre, axis=1).max()) * 1.02
    mesh = pyrender.Mesh([pyrender.Primitive(positions=points.astype(np.float32), indices=triangles.astype(np.uint32),
                                             material=pyrender.MetallicRoughnessMaterial(doubleSided=True))])
    renderer = pyrender.OffscreenRenderer(resolution, resolution)
    vis = np.zeros(len(points))
    wsum = np.zeros(len(points))
    try:
        for d in dirs:
            z = d
            up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
            xa = np.cross(up, z)
            xa /= np.linalg.norm(xa)
            ya = np.cross(z, xa)
            pose = np.eye(4)
            pose[:3, 0], pose[:3, 1], pose[:3, 2] = xa, ya, z
            pose[:3, 3] = centre + z * (radius + 1.0)
            scene = pyrender.Scene()
            scene.add(mesh)
            scene.add(pyrender.OrthographicCamera(xmag=radius, ymag=radius, znear=0.05, zfar=2 * radius + 2.0), pose=pose)
            raw = renderer.render(scene, flags=pyrender.RenderFlags.DEPTH_ONLY)
            # pyrender linearises depth as if the camera were perspective; undo that for ortho
            near, far_plane = 0.05, 2 * radius + 2.0
            depth = np.where(raw > 0, near + far_plane - near * far_plane / np.where(raw > 0, raw, 1.0), 0.0)
            rel = points - pose[:3, 3]
            px = (rel @ xa / radius * 0.5 + 0.5) * resolution
            py = (0.5 - rel @ ya / radius * 0.5) * resolution
            dist = -(rel @ z)
            ix = np.clip(px.astype(int), 0, resolution - 1)
            iy = np.clip(py.astype(int), 0, resolution - 1)
            # the farthest surface in a 3×3 neighbourhood: a point is not hidden by its own pixel's slope
            far = ndimage.grey_dilation(depth, size=(3, 3))
            seen = (depth[iy, ix] == 0) | (dist <= far[iy, ix] + 0.01)
            cosw = np.clip(normals @ d, 0.0, None)
            vis += seen * cosw
            wsum += cosw
    finally:
        renderer.delete()
    return np.clip(vis / np.maximum(wsum, 1e-9), 0.0, 1.0)


@lru_cache(maxsize=8)
def _ao_cached(key: int, model, style: str) -> tuple[np.ndarray, np.ndarray | None]:
    v = model.v0

    def compute() -> dict[str, np.ndarray]:
        tris = [model.triangles]
        pts = [v]
        hair = hair_mod.build_hair(model, style, 0, (0.1, 0.1, 0.1)) if style != "auto" else None
        if hair is not None:
            tris.append(hair.triangles + len(v))
            pts.append(hair.positions)
        points = np.concatenate(pts)
        triangles = np.concatenate(tris)
        normals = np.concatenate([vertex_normals(v, model.triangles)] +
                                 ([vertex_normals(hair.positions, hair.triangles)] if hair is not None else []))
        ao = ambient_occlusion(points, normals, triangles)
        ao = ao / np.percentile(ao[: len(v)][model.part == 0], 95)
        return {"ao": np.clip(ao, 0, 1), "has_hair": np.array(hair is not None)}

    out = cached_arrays(model, "ambient_occlusion", compute,
                        params={"style": style, "directions": AO_DIRECTIONS, "resolution": AO_RESOLUTION,
                                "gl_platform": os.environ.get("PYOPENGL_PLATFORM", "")},
                        depends=(__name__, "crowdgen.face.hair", "crowdgen.render.renderer", "crowdgen.render.gl_fixes"))
    ao = out["ao"]
    return ao[: len(v)], (ao[len(v):] if bool(out["has_hair"]) else None)


def occlusion(model, style: str) -> tuple[np.ndarray, np.ndarray | None]:
    """(head-vertex AO (n,), hair-vertex AO or None) for a hair style, cached."""
    return _ao_cached(id(model), model, style)


# ------------------------------------------------------------------ specular
@lru_cache(maxsize=4)
def _shininess(key: int, model) -> np.ndarray:
    """Per-vertex specular strength: oilier T-zone, glossy lips, dull neck and ears."""
    v = model.v0
    eyes = model.arrays["anchor_eyes"]
    eye_y = float(eyes[:, 1].mean())
    x, y = v[:, 0], v[:, 1]
    s = 0.045 * np.ones(len(v))
    s += 0.05 * np.exp(-0.5 * (x / 0.22) ** 2) * smoothstep((y - (eye_y + 0.25)) / 0.2) * (y < eye_y + 1.0)  # forehead
    s += 0.06 * np.exp(-0.5 * (x / 0.12) ** 2) * np.exp(-0.5 * ((y - (eye_y - 0.35)) / 0.3) ** 2)  # nose
    s += 0.03 * np.exp(-0.5 * ((np.abs(x) - 0.42) / 0.15) ** 2) * np.exp(-0.5 * ((y - (eye_y - 0.35)) / 0.2) ** 2)
    mouth = REGIONS.index("mouth")
    s[model.region == mouth] += 0.04
    s[y < eye_y - 1.15] *= 0.5
    s[np.abs(x) > 0.7] *= 0.4
    s[model.part == 1] = 0.0  # the catchlight is in the eye texture
    s[model.part == 2] = 0.0
    return s


def shininess(model) -> np.ndarray:
    return _shininess(id(model), model)


def blinn(normals: np.ndarray, light: np.ndarray = KEY_LIGHT, power: float = 18.0) -> np.ndarray:
    h = light + np.array([0.0, 0.0, 1.0])
    h /= np.linalg.norm(h)
    return np.clip(normals @ h, 0.0, 1.0) ** power


def hair_sheen(tangents: np.ndarray, light: np.ndarray = KEY_LIGHT, power: float = 40.0) -> np.ndarray:
    """Kajiya–Kay highlight of hair with comb direction ``tangents`` (a band across the strands)."""
    h = light + np.array([0.0, 0.0, 1.0])
    h /= np.linalg.norm(h)
    th = np.clip(tangents @ h, -1, 1)
    return np.sqrt(np.clip(1 - th * th, 0, 1)) ** power
