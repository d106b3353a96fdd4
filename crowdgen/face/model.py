"""The region face model: θ ↔ mesh and texture, attributes, macro identity.

``FaceModel`` holds the arrays built by :mod:`crowdgen.face.build` and offers
pure array operations over them:

* ``geometry(face)`` / ``texture(face)``: the exact parametric face,
  ``V0 + Σ w_k(macro) D_k + Σ β_a ΔV_a`` and ``T_skin + Σ s_l F_l c_l``;
* ``encode`` / ``decode``: the paper's θ = (v₁…v₈, t₁…t₈), per-region PCA
  coefficients in units of each component's population standard deviation;
* ``attribute_delta_theta``: attribute deltas expressed in θ space.
"""
from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from crowdgen.checked_npz import load_sidecar_npz, save_sidecar_npz
from crowdgen.errors import AssetError, UnknownNameError, ValueRangeError, unknown_name
from crowdgen.face import brows as brows_mod
from crowdgen.face import build as build_mod
from crowdgen.face import hair as hair_mod
from crowdgen.face import photo_space
from crowdgen.face import texture as tex
from crowdgen.face.catalogue import (BETA_RANGE, AttributeSpec, photo_direction_attributes, photo_direction_of,
                                    texture_attributes)
from crowdgen.face.landmarks import load_landmarks
from crowdgen.face.macro import Macro, macro_weights
from crowdgen.face.regions import REGIONS
from crowdgen.face.topology import split_by_uv


#: Share of the photographed population's residual skin SD a random face draws. On the 24 character
#: starts of benchmarks/bench_photo_skin.py the reader's age correlates with the asked age at
#: r = 0.87 / 0.82 / 0.76 / 0.69 for 0 / 0.5 / 0.75 / 1 (the residual also holds what the photos'
#: light removal and masks left), with the same gender gap (34–36): 0.5 keeps a crowd varied.
PHOTO_RESIDUAL_SCALE = 0.5


@dataclass(frozen=True)
class Face:
    """A parametric face: macro identity, skin tone, attribute values β, a hair style and, for the
    photo appearance, its skin's own part (a seed or coefficients)."""

    macro: Macro = field(default_factory=Macro)
    skin_tone: float = 0.5  # 0 lightest … 1 darkest within the ethnicity mix
    attributes: dict[str, float] = field(default_factory=dict)
    hair: str = "auto"  # "auto" (from gender, age and a seed) or one of crowdgen.face.hair.HAIR_STYLES
    # photo appearance (crowdgen.face.photo_space; the procedural albedo ignores both): the skin's
    # coefficients in the photo texture space (e.g. of a reconstructed photo), else its demographic
    # mean plus a residual drawn from skin_seed (None: the mean alone)
    skin_seed: int | None = None
    skin_code: tuple[float, ...] | None = None

    def __post_init__(self):
        hair_mod.check_style(self.hair)

    def to_dict(self) -> dict:
        out = {"macro": self.macro.to_dict(), "skin_tone": self.skin_tone, "attributes": dict(self.attributes)}
        if self.hair != "auto":  # omitted when automatic, so existing face files and hashes are unchanged
            out["hair"] = self.hair
        if self.skin_seed is not None:
            out["skin_seed"] = self.skin_seed
        if self.skin_code is not None:
            out["skin_code"] = [round(float(c), 4) for c in self.skin_code]
        return out

    @classmethod
    def from_dict(cls, data: dict) -> "Face":
        seed, code = data.get("skin_seed"), data.get("skin_code")
        return cls(Macro.from_dict(data.get("macro", {})), float(data.get("skin_tone", 0.5)),
                   {str(k): float(v) for k, v in data.get("attributes", {}).items()},
                   str(data.get("hair", "auto")), None if seed is None else int(seed),
                   None if code is None else tuple(float(c) for c in code))


#: Iris colours (sRGB) an appearance draws from.
IRIS_COLOURS = {
    "dark brown": (0.16, 0.09, 0.05), "brown": (0.30, 0.18, 0.09), "hazel": (0.38, 0.30, 0.14),
    "green": (0.30, 0.36, 0.22), "blue": (0.30, 0.42, 0.55), "grey": (0.42, 0.45, 0.47),
}


@dataclass(frozen=True)
class Appearance:
    """What a render adds to the parametric face: hair, brows, eye colour and the identity cues
    (gender, age, ethnicity, tone) the skin detail is drawn for. Fixed per character; hashable."""

    gender: float
    age_years: float
    ethnicity: tuple[float, float, float]
    skin_tone: float
    hair: str  # a resolved style (never "auto")
    hair_colour: tuple[float, float, float]
    iris_colour: tuple[float, float, float]
    brows: brows_mod.BrowParams
    seed: int

    @classmethod
    def create(cls, gender: float, age_years: float, ethnicity, skin_tone: float, hair: str = "auto",
               seed: int | None = None) -> "Appearance":
        eth = np.asarray(ethnicity, dtype=np.float64)
        eth = eth / max(eth.sum(), 1e-9)
        key = (round(float(gender), 2), round(float(age_years), 1), tuple(np.round(eth, 2)), round(float(skin_tone), 2))
        if seed is None:
            seed = int.from_bytes(hashlib.sha256(repr(key).encode()).digest()[:4], "little")
        style = hair_mod.check_style(hair)
        if style == "auto":
            style = hair_mod.choose_style(gender, age_years, seed)
        colour = hair_mod.hair_colour(eth, skin_tone, age_years, seed)
        rng = np.random.default_rng(seed + 5)
        names = list(IRIS_COLOURS)
        light = eth[2] * (1.0 - 0.6 * skin_tone)
        p = (np.array([0.58, 0.34, 0.06, 0.01, 0.005, 0.005]) * (1 - light)
             + np.array([0.08, 0.22, 0.18, 0.14, 0.28, 0.10]) * light)
        iris = IRIS_COLOURS[names[int(rng.choice(len(names), p=p / p.sum()))]]
        # brows grey later and less than the hair: half the greying of the head hair
        young = np.asarray(hair_mod.hair_colour(eth, skin_tone, min(age_years, 40.0), seed))
        brows = brows_mod.default_brows(gender, age_years, 0.5 * (young + np.asarray(colour)), seed)
        return cls(float(gender), float(age_years), tuple(float(e) for e in eth), float(skin_tone), style,
                   colour, iris, brows, int(seed))

    def with_hair(self, style: str) -> "Appearance":
        style = hair_mod.check_style(style)
        if style == "auto":
            style = hair_mod.choose_style(self.gender, self.age_years, self.seed)
        return replace(self, hair=style)


def appearance_for(face: Face, seed: int | None = None) -> Appearance:
    """The appearance of a parametric face (deterministic in its identity and hair style).

    ``seed`` fixes the draws (hair style and colour, brows, iris) instead of deriving them
    from the identity: the same person at another age keeps them (greying, sparser brows
    and, for men, a likelier bald head still follow the age)."""
    m = face.macro
    return Appearance.create(m.gender, m.age_years, m.ethnicity, face.skin_tone, face.hair, seed=seed)


class FaceModel:
    """Arrays of the face model and the pure functions over them."""

    def __init__(self, arrays: dict[str, np.ndarray], meta: dict):
        self.arrays = arrays
        self.meta = meta
        self._fingerprints: dict[bool, str] = {}
        a = arrays
        self.n_components = int(meta["config"]["n_components"])
        self.texture_size = int(meta["config"]["texture_size"])
        self.v0 = a["v0"].astype(np.float64)
        self.triangles = a["triangles"]
        self.triangle_uv = a["triangle_uv"]
        self.triangle_part = a["triangle_part"]
        self.uvs = a["uvs"]
        self.part = a["part"]
        self.region = a["region"]
        self.macro_deltas = a["macro_deltas"]
        self.attr_geom = a["attr_geom"]
        self.layer_fields = a["layer_fields"]
        self.detail = a["detail"]
        self.texel_map = tex.TexelMap(
            self.texture_size, a["texel_flat"], a["texel_triangle"], a["texel_bary"], a["texel_region"],
            a["texel_pad_index"], a["texel_pad_source"],
        )
        geo_specs = [AttributeSpec(**{**d, "sources": tuple(d["sources"])}) for d in meta["geometry_attributes"]]
        # the named photo directions exist where the model's texture space is the photo one
        self._photo_directions = {str(n): k for k, n in enumerate(a.get("photo_direction_names", ()))}
        self.attributes: list[AttributeSpec] = (geo_specs + texture_attributes()
                                                + photo_direction_attributes(tuple(self._photo_directions)))
        self._index = {s.name: i for i, s in enumerate(self.attributes)}
        self._n_geometry = len(geo_specs)
        self._layer_index = {name: i for i, name in enumerate(tex.LAYER_NAMES)}
        self._colours = np.array([tex.LAYER_COLOURS[n] for n in tex.LAYER_NAMES])
        m = self.n_components
        self._geo_blocks = [
            (a[f"pca_geom_index_{r}"], a[f"pca_geom_mean_{r}"].astype(np.float64),
             a[f"pca_geom_basis_{r}"].astype(np.float64), a[f"pca_geom_sdev_{r}"].astype(np.float64))
            for r in range(len(REGIONS))
        ]
        self._tex_blocks = [
            (a[f"pca_tex_index_{r}"], a[f"pca_tex_mean_{r}"].astype(np.float64),
             a[f"pca_tex_basis_{r}"].astype(np.float64), a[f"pca_tex_sdev_{r}"].astype(np.float64))
            for r in range(len(REGIONS))
        ]
        self.theta_size = 2 * len(REGIONS) * m
        self.appearance = str(meta["config"].get("appearance", "procedural"))

    # ----------------------------------------------------------------- naming
    @property
    def attribute_names(self) -> list[str]:
        return [s.name for s in self.attributes]

    @property
    def base_attribute_names(self) -> list[str]:
        """The attributes every appearance has (geometry and texture layers), without the named
        photo directions: what random faces draw from and the model's signature covers (the data
        files built on the model do not depend on the photo directions)."""
        return [s.name for s in self.attributes if photo_direction_of(s) is None]

    def attribute(self, name: str) -> AttributeSpec:
        try:
            return self.attributes[self._index[name]]
        except KeyError:
            raise self._unknown_attribute(name) from None

    def _unknown_attribute(self, name: str) -> UnknownNameError:
        if str(name).startswith("tex-photo-") and not self._photo_directions:
            return UnknownNameError(f"unknown attribute {name!r}: the named photo directions (tex-photo-*) "
                                    f"need the photo skin, this face model's is {self.appearance!r}",
                                    hint="use the photo skin (crowdgen --appearance photo), or drop the attribute")
        return unknown_name("attribute", name, self._index)

    def check_beta(self, name: str, beta: float) -> float:
        self.attribute(name)
        try:
            value = float(beta)
        except (TypeError, ValueError):
            raise ValueRangeError(f"attribute {name!r}: β must be a number, got {beta!r}") from None
        lo, hi = BETA_RANGE
        if not (lo <= value <= hi) or not np.isfinite(value):
            raise ValueRangeError(f"attribute {name!r}: β = {value} is outside [{lo}, {hi}]",
                                  hint="β = ±1 is the full MakeHuman target; larger values are caricature")
        return value

    # ------------------------------------------------------- parametric faces
    def macro_geometry(self, macro: Macro) -> np.ndarray:
        """(n, 3) vertices of a macro face, no attributes applied."""
        w = macro_weights(macro)
        nz = np.flatnonzero(w)
        return self.v0 + np.tensordot(w[nz], self.macro_deltas[nz], axes=1)

    def attribute_delta(self, name: str) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(ΔV_a (n, 3) or None, ΔT_a (P, 3) or None) of one attribute at β = 1."""
        i = self._index.get(name)
        if i is None:
            raise self._unknown_attribute(name)
        if i < self._n_geometry:
            return self.attr_geom[i].astype(np.float64), None
        spec = self.attributes[i]
        sign = 1.0 if spec.direction == "+" else -1.0
        if photo_direction_of(spec) is not None:  # a named photo direction: every region's block
            code = sign * self._photo_direction_code(spec)
            delta = np.zeros((self.texel_map.n_texels, 3))
            m = self.n_components
            for r, (idx, _, basis, sd) in enumerate(self._tex_blocks):
                delta[idx] = (basis @ (code[r * m:(r + 1) * m] * sd)).reshape(-1, 3)
            return None, delta
        layer = self._layer_index[spec.sources[0]]
        delta = sign * self.layer_fields[layer][:, None].astype(np.float64) * self._colours[layer]
        if self.appearance == "photo":  # what the photo texture space holds of it: its region's projection
            idx, _, basis, _ = self._tex_blocks[spec.region_index]
            projected = np.zeros_like(delta)
            projected[idx] = (basis @ (basis.T @ delta[idx].ravel())).reshape(-1, 3)
            delta = projected
        return None, delta

    def _betas(self, face: Face) -> tuple[np.ndarray, np.ndarray]:
        geo = np.zeros(self._n_geometry)
        layers = np.zeros(len(tex.LAYER_NAMES))
        for name, beta in face.attributes.items():
            value = self.check_beta(name, beta)
            i = self._index[name]
            if i < self._n_geometry:
                geo[i] += value
            else:
                spec = self.attributes[i]
                if spec.sources[0] in self._layer_index:  # photo directions act through θ (_photo_texture)
                    layers[self._layer_index[spec.sources[0]]] += value if spec.direction == "+" else -value
        return geo, layers

    def _photo_direction_code(self, spec: AttributeSpec) -> np.ndarray:
        """(R·m,) the coefficient change of a named photo direction at β = 1 (its + end)."""
        k = self._photo_directions[photo_direction_of(spec)]
        return np.asarray(self.arrays["photo_direction_codes"][k], dtype=np.float64)

    def geometry(self, face: Face) -> np.ndarray:
        geo, _ = self._betas(face)
        nz = np.flatnonzero(geo)
        out = self.macro_geometry(face.macro)
        if nz.size:
            out = out + np.tensordot(geo[nz], self.attr_geom[nz].astype(np.float64), axes=1)
        return out

    def texture(self, face: Face) -> np.ndarray:
        """(P, 3) albedo of the head texels (sRGB, nominally in [0, 1]).

        Procedural appearance: skin colour, detail and the layers of the face's gender, age and
        texture attributes. Photo appearance: the photo texture space's skin for the face's gender,
        age, ethnicity and tone (plus its residual drawn from ``skin_seed``, or the face's own
        ``skin_code``), and its texture attributes' layers as the space holds them (their projection
        into their region's block)."""
        if not 0.0 <= face.skin_tone <= 1.0:
            raise ValueRangeError(f"skin_tone must be in [0, 1], got {face.skin_tone}")
        if self.appearance == "photo":
            return self._photo_texture(face)
        _, layers = self._betas(face)
        skin = tex.skin_colour(face.macro.ethnicity, face.skin_tone)
        strengths = tex.baseline_strengths(face.macro.gender, face.macro.age_years) + layers
        return tex.compose_texture(skin, strengths, self.layer_fields, self.detail).astype(np.float64)

    def photo_code(self, face: Face) -> np.ndarray:
        """(R·m,) the photo texture coefficients of a face (photo appearance only)."""
        if face.skin_code is not None:
            code = np.asarray(face.skin_code, dtype=np.float64)
            if code.shape != (self.theta_size // 2,):
                raise ValueRangeError(f"skin_code must have {self.theta_size // 2} values, got {code.size}")
            return code
        a = self.arrays
        m = face.macro
        code = photo_space.demographic_code(a["photo_centre"], a["photo_intercept"], a["photo_slopes"],
                                            m.gender, m.age_years, m.ethnicity, face.skin_tone)
        if face.skin_seed is not None:
            code = code + PHOTO_RESIDUAL_SCALE * photo_space.residual(a["photo_residual_factor"], m.gender,
                                                                      face.skin_seed)
        return code

    def _photo_texture(self, face: Face) -> np.ndarray:
        """The photo skin of the face, with its texture attributes as they are in θ (each layer's
        projection into its region's block), so that ``decode(encode_face(face))`` is exact."""
        code = self.photo_code(face)
        half = self.theta_size // 2
        for name, beta in face.attributes.items():
            i = self._index[name]
            if i >= self._n_geometry:
                code = code + self.check_beta(name, beta) * self._delta_theta_table[i, half:]
        code = code.reshape(len(REGIONS), self.n_components)
        out = np.empty((self.texel_map.n_texels, 3))
        for r, (idx, mu, basis, sd) in enumerate(self._tex_blocks):
            # einsum, not BLAS: a threaded GEMV sums in another order, and a face must come out
            # bit-identical in a worker process and in the main one
            out[idx] = (mu + np.einsum("ij,j->i", basis, code[r] * sd)).reshape(-1, 3)
        return out

    # -------------------------------------------------------------- θ space
    def encode(self, vertices: np.ndarray, texture: np.ndarray) -> np.ndarray:
        """Project a mesh (n, 3) and texture (P, 3) into θ (16·m,)."""
        v = [((vertices[idx].ravel() - mu) @ basis) / sd for idx, mu, basis, sd in self._geo_blocks]
        t = [((texture[idx].ravel() - mu) @ basis) / sd for idx, mu, basis, sd in self._tex_blocks]
        return np.concatenate(v + t)

    def encode_face(self, face: Face) -> np.ndarray:
        return self.encode(self.geometry(face), self.texture(face))

    def part_mesh(self, part: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(source vertex (k,), uv (k, 2) float64, triangles (t, 3))`` of triangle part ``part``
        (0 skin, 1 eyes, 2 teeth) split along its UV seams, so that a position, its normal and its
        UV share one index (as OBJ ``v/vt/vn`` triples and glTF primitives need). The eyes' UVs are
        stretched from their box in the head atlas to the whole eye texture."""
        sel = self.triangle_part == part
        src, uv_index, triangles = split_by_uv(self.triangles[sel], self.triangle_uv[sel])
        uv = self.uvs[uv_index].astype(np.float64)
        if part == 1:
            box = np.asarray(self.arrays["eye_uv_box"], dtype=np.float64)
            uv = (uv - box[:2]) / (box[2:] - box[:2])
        return src, uv, triangles

    @property
    def texture_blocks(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """Per region, θ's texture block: (texel index, mean (3k,), basis (3k, m), component SDs (m,));
        shared arrays, not to be modified."""
        return self._tex_blocks

    def live_components(self) -> np.ndarray:
        """(2 × regions,) how many PCA components of each θ block carry variance (geometry blocks,
        then texture blocks): a region with fewer samples than components has dead ones."""
        return np.array([int((np.abs(basis).sum(axis=0) > 0).sum())
                         for _, _, basis, _ in (*self._geo_blocks, *self._tex_blocks)])

    def split_theta(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """θ → (v (8, m), t (8, m))."""
        theta = np.asarray(theta, dtype=np.float64)
        if theta.shape != (self.theta_size,):
            raise ValueRangeError(f"θ must have {self.theta_size} values, got shape {theta.shape}")
        m = self.n_components
        half = len(REGIONS) * m
        return theta[:half].reshape(len(REGIONS), m), theta[half:].reshape(len(REGIONS), m)

    def decode_geometry(self, theta: np.ndarray) -> np.ndarray:
        v, _ = self.split_theta(theta)
        out = np.empty((len(self.v0), 3))
        for r, (idx, mu, basis, sd) in enumerate(self._geo_blocks):
            out[idx] = (mu + basis @ (v[r] * sd)).reshape(-1, 3)
        return out

    def decode_texture(self, theta: np.ndarray) -> np.ndarray:
        _, t = self.split_theta(theta)
        out = np.empty((self.texel_map.n_texels, 3))
        for r, (idx, mu, basis, sd) in enumerate(self._tex_blocks):
            out[idx] = (mu + basis @ (t[r] * sd)).reshape(-1, 3)
        return out

    def decode_texture_regions(self, theta: np.ndarray, regions, out: np.ndarray) -> np.ndarray:
        """Update only the texels of ``regions`` in ``out`` (P, 3): the cheap path when a
        move changed one region's block of θ."""
        _, t = self.split_theta(theta)
        for r in regions:
            idx, mu, basis, sd = self._tex_blocks[r]
            out[idx] = (mu + basis @ (t[r] * sd)).reshape(-1, 3)
        return out

    def decode(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.decode_geometry(theta), self.decode_texture(theta)

    def attribute_delta_theta(self, name: str) -> np.ndarray:
        """Δθ_a: the attribute's delta projected into its region's θ block."""
        i = self._index.get(name)
        if i is None:
            raise self._unknown_attribute(name)
        return self._delta_theta_table[i]

    @property
    def delta_theta_table(self) -> np.ndarray:
        """(A, D) Δθ of every attribute, in :attr:`attributes` order (read-only view)."""
        view = self._delta_theta_table.view()
        view.flags.writeable = False
        return view

    @cached_property
    def _delta_theta_table(self) -> np.ndarray:
        m = self.n_components
        half = len(REGIONS) * m
        table = np.zeros((len(self.attributes), self.theta_size))
        for i, spec in enumerate(self.attributes):
            r = spec.region_index
            dv, dt = self.attribute_delta(spec.name)
            if dv is not None:
                idx, _, basis, sd = self._geo_blocks[r]
                table[i, r * m : (r + 1) * m] = (dv[idx].ravel() @ basis) / sd
            elif photo_direction_of(spec) is not None:  # given in θ's texture coordinates, all regions
                table[i, half:] = (1.0 if spec.direction == "+" else -1.0) * self._photo_direction_code(spec)
            else:
                idx, _, basis, sd = self._tex_blocks[r]
                table[i, half + r * m : half + (r + 1) * m] = (dt[idx].ravel() @ basis) / sd
        return table

    # ----------------------------------------------------------- appearance
    @cached_property
    def _identity_regressor(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Ridge map from skin vertices to (gender, age in years, 3 ethnicity shares), fitted on
        seeded macro faces; used to give a render an appearance when only θ is known."""
        rng = np.random.default_rng(11)
        sel = np.flatnonzero(self.part == 0)[::3]
        rows, targets = [], []
        for _ in range(300):
            eth = rng.dirichlet((0.7, 0.7, 0.7))
            macro = Macro(gender=float(rng.uniform()), age=float(rng.uniform(0.3, 1.0)), african=float(eth[0]),
                          asian=float(eth[1]), caucasian=float(eth[2]), muscle=float(rng.uniform(0.3, 0.7)),
                          weight=float(rng.uniform(0.3, 0.7)))
            rows.append(self.macro_geometry(macro)[sel].ravel())
            targets.append([macro.gender, macro.age_years / 100.0, *macro.ethnicity])
        x, y = np.asarray(rows), np.asarray(targets)
        mu, ymu = x.mean(axis=0), y.mean(axis=0)
        u, s, vt = np.linalg.svd(x - mu, full_matrices=False)
        alpha = 1e-3 * s[0] ** 2
        coef = vt.T @ ((s / (s**2 + alpha))[:, None] * (u.T @ (y - ymu)))
        return sel, mu, coef, ymu

    def estimate_identity(self, vertices: np.ndarray) -> tuple[float, float, np.ndarray]:
        """(gender 0…1, age in years, ethnicity shares) that best explain a head's shape."""
        sel, mu, coef, ymu = self._identity_regressor
        g, age, *eth = (np.asarray(vertices)[sel].ravel() - mu) @ coef + ymu
        eth = np.clip(np.asarray(eth), 0.0, None) + 1e-3
        return float(np.clip(g, 0, 1)), float(np.clip(age * 100.0, 1.0, 90.0)), eth / eth.sum()

    def estimate_appearance(self, vertices: np.ndarray, texture: np.ndarray | None = None) -> Appearance:
        """An appearance for a face known only by its arrays (θ): identity from the head shape,
        skin tone from the mean albedo. Rounded, so nearby faces of one optimisation agree."""
        gender, age, eth = self.estimate_identity(vertices)
        tone = 0.5
        if texture is not None:
            light, dark = tex.skin_colour(eth, 0.0), tex.skin_colour(eth, 1.0)
            mean = np.median(np.asarray(texture), axis=0)
            tone = float(np.clip((mean - light) @ (dark - light) / max((dark - light) @ (dark - light), 1e-9), 0, 1))
        return Appearance.create(round(gender), round(age / 5.0) * 5.0, np.round(eth, 1) + 1e-3, round(tone, 1))

    @cached_property
    def texel_positions(self) -> np.ndarray:
        """(P, 3) read-only: where each head texel lies on the neutral head (decimetres)."""
        tm = self.texel_map
        skin = self.triangles[self.triangle_part == 0]
        pos = np.einsum("pk,pkd->pd", tm.bary, self.v0[skin[tm.triangle]])
        pos.flags.writeable = False
        return pos

    def with_photo_space(self, space: photo_space.PhotoTextureSpace) -> "FaceModel":
        """This model with another photo texture space (e.g. one fitted without some faces, for a
        cross-validated check); the geometry is shared."""
        arrays = {**self.arrays, **build_mod.photo_space_arrays(space, self._directions_in(space))}
        meta = {**self.meta, "config": {**self.meta["config"], "appearance": "photo"}}
        return FaceModel(arrays, meta)

    def _directions_in(self, space: photo_space.PhotoTextureSpace) -> dict[str, np.ndarray]:
        """This model's named photo directions carried into another texture space: each one's albedo
        change, projected onto the space's blocks."""
        out = {}
        for spec in self.attributes:
            name = photo_direction_of(spec)
            if name is not None and spec.direction == "+":
                _, delta = self.attribute_delta(spec.name)
                out[name] = np.concatenate(
                    [(delta[idx].ravel() @ basis) / np.where(sd > 0, sd, 1.0) for idx, _, basis, sd in space.blocks])
        return out

    # ------------------------------------------------------------ utilities
    def fingerprint(self, theta_only: bool = False) -> str:
        """SHA-256 (16 hex) of the model's arrays (``theta_only``: the θ (PCA) basis alone),
        computed once per model. Data files built on the model record it; the derived-data
        cache (:mod:`crowdgen.face.derived`) keys its entries by it."""
        if theta_only not in self._fingerprints:
            h = hashlib.sha256()
            for name in sorted(self.arrays):
                if theta_only and not name.startswith("pca_"):
                    continue
                h.update(name.encode())
                h.update(np.ascontiguousarray(self.arrays[name]).tobytes())
            self._fingerprints[theta_only] = h.hexdigest()[:16]
        return self._fingerprints[theta_only]

    def texture_image(self, texture: np.ndarray) -> np.ndarray:
        return tex.texture_image(texture, self.texel_map)

    def region_vertices(self, region: str) -> np.ndarray:
        return np.flatnonzero(self.region == REGIONS.index(region))

    @cached_property
    def landmarks(self):
        return load_landmarks()


# --------------------------------------------------------------------- cache
def default_model_path(config: build_mod.BuildConfig | None = None) -> Path:
    config = config or build_mod.BuildConfig()
    return build_mod.cache_dir() / f"face_model_v{build_mod.MODEL_FORMAT_VERSION}_{build_mod.build_key(config)}.npz"


def save_model(arrays: dict[str, np.ndarray], meta: dict, path: Path) -> None:
    """Write the model atomically with a SHA-256 checksum sidecar."""
    save_sidecar_npz(path, arrays, meta)


def load_model_file(path: Path) -> FaceModel:
    """Load a model file, refusing it if its checksum does not match."""
    return FaceModel(*load_sidecar_npz(path, "face model"))


_DEFAULT: dict[str, FaceModel] = {}


def load_face_model(path: str | Path | None = None, *, progress=None, appearance: str | None = None) -> FaceModel:
    """The default face model of an appearance (``"photo"`` or ``"procedural"``; default
    :func:`~crowdgen.face.build.default_appearance`), built into the cache on first use (~10 s)."""
    if path is not None:
        return load_model_file(Path(path))
    config = build_mod.BuildConfig()
    if appearance is not None:
        if appearance not in build_mod.APPEARANCES:
            raise unknown_name("appearance", appearance, build_mod.APPEARANCES)
        config = replace(config, appearance=appearance)
    if config.appearance in _DEFAULT:
        return _DEFAULT[config.appearance]
    target = default_model_path(config)
    if not target.exists():
        t0 = time.perf_counter()
        arrays, meta = build_mod.build_arrays(config, progress=progress)
        save_model(arrays, meta, target)
        if progress:
            progress(f"face model built in {time.perf_counter() - t0:.1f} s → {target}")
    try:
        model = load_model_file(target)
    except AssetError:
        target.unlink(missing_ok=True)  # corrupt cache entry: rebuild once
        arrays, meta = build_mod.build_arrays(config, progress=progress)
        save_model(arrays, meta, target)
        model = load_model_file(target)
    _DEFAULT[config.appearance] = model
    return model
