"""Build the face model from the MakeHuman assets into one versioned array file.

The build is deterministic (seeded) and takes about half a minute; its result is
cached under ``$CROWDGEN_CACHE_DIR`` (default ``~/.cache/crowdgen``) with a key
that changes whenever the build code, its configuration or the assets change.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass, field
from importlib import metadata
from pathlib import Path

import numpy as np

from crowdgen.errors import AssetError, unknown_name
from crowdgen.face import assets, catalogue, photo_space, regions, texture, topology
from crowdgen.face import macro as macro_mod

MODEL_FORMAT_VERSION = 1
#: The skin of the faces: "photo" (the region texture space learned from photographs,
#: crowdgen.face.photo_space; CC BY-NC-SA data) or "procedural" (the CC0-only procedural albedo).
APPEARANCES = ("photo", "procedural")
#: Environment variable that sets the appearance of the default face model (default "photo").
APPEARANCE_ENV = "CROWDGEN_APPEARANCE"


def default_appearance() -> str:
    """The appearance of the default model: ``$CROWDGEN_APPEARANCE`` or ``"photo"``."""
    value = os.environ.get(APPEARANCE_ENV, "photo")
    if value not in APPEARANCES:
        raise unknown_name("appearance", value, APPEARANCES, where=f"${APPEARANCE_ENV}")
    return value
_BUILD_MODULES = (assets, catalogue, macro_mod, regions, texture, topology)


@dataclass(frozen=True)
class BuildConfig:
    n_components: int = 40  # m: PCA components per region, geometry and texture each
    population: int = 1200  # sampled faces the PCA is fitted on
    held_out: int = 200  # further sampled faces for the reconstruction report
    texture_size: int = texture.DEFAULT_TEXTURE_SIZE
    attribute_scale: float = 0.7  # sampled |β| ≤ this: plausible, not caricature
    attribute_rate: float = 0.35  # chance that a slider is used in a sampled face
    seed: int = 0
    # "photo": θ's texture blocks are the region texture space learned from photographs;
    # "procedural": the PCA of the procedural albedo (see APPEARANCES)
    appearance: str = field(default_factory=default_appearance)


def cache_dir() -> Path:
    return Path(os.environ.get("CROWDGEN_CACHE_DIR", Path.home() / ".cache" / "crowdgen"))


def build_key(config: BuildConfig) -> str:
    digest = hashlib.sha256()
    digest.update(json.dumps({"format": MODEL_FORMAT_VERSION, **asdict(config)}, sort_keys=True).encode())
    for module in _BUILD_MODULES + (__import__(__name__, fromlist=["x"]),):
        digest.update(Path(module.__file__).read_bytes())
    try:
        digest.update(metadata.version("anny").encode())
    except metadata.PackageNotFoundError:
        digest.update(str(assets.asset_root()).encode())
    if config.appearance == "photo":
        digest.update(Path(photo_space.__file__).read_bytes())
        for data in (photo_space.SPACE_PATH, photo_space.DIRECTIONS_PATH):
            digest.update(data.read_bytes() if data.is_file() else b"missing")
    return digest.hexdigest()[:16]


def _dense(idx_off: tuple[np.ndarray, np.ndarray], remap: np.ndarray, n: int) -> np.ndarray:
    idx, off = idx_off
    out = np.zeros((n, 3))
    keep = remap[idx] >= 0
    out[remap[idx[keep]]] = off[keep]
    return out


def _relative(delta: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(delta, axis=1)
    peak = norm.max()
    return norm / peak if peak > 0 else norm


def _boundary_vertices(triangles: np.ndarray, n: int) -> np.ndarray:
    edges = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(edges, axis=0, return_counts=True)
    mask = np.zeros(n, dtype=bool)
    mask[uniq[count == 1].ravel()] = True
    return mask


def _pca(z: np.ndarray, generator: np.ndarray, offset: np.ndarray, m: int):
    """PCA of samples ``x = z @ generator + offset`` without forming them.

    Every sampled face is linear in its generating parameters ``z`` (macro
    weights and β for geometry, skin colour and layer strengths for texture),
    so ``cov(x) = Gᵀ cov(z) G`` and its eigenvectors follow from a k × k
    problem (k ≤ 300): exact, and far cheaper than an SVD of 10⁵-dimensional
    texture samples. Returns the mean, an orthonormal
    basis (d, m) and the component standard deviations (m,).
    """
    z = z.astype(np.float64)
    g = generator.astype(np.float64)
    z_mean = z.mean(axis=0)
    cov_z = np.cov(z, rowvar=False)  # (k, k)
    dz, qz = np.linalg.eigh(cov_z)
    root = qz * np.sqrt(np.clip(dz, 0.0, None))  # cov_z = root @ root.T
    small = root.T @ (g @ g.T) @ root  # (k, k): same non-zero spectrum as cov(x)
    evals, evecs = np.linalg.eigh(small)
    order = np.argsort(evals)[::-1][:m]
    var = np.clip(evals[order], 0.0, None)
    # directions with (numerically) no population variance are dropped: a whitened
    # coefficient along them would be rounding noise divided by ~0
    order = order[var > 1e-8 * max(var[0], 1e-30)]
    var = var[: len(order)]
    sdev = np.sqrt(var)
    basis = (g.T @ (root @ evecs[:, order])) / np.where(sdev > 1e-12, sdev, np.inf)
    # a fixed sign convention keeps the build deterministic across BLAS versions
    flip = np.sign(basis[np.abs(basis).argmax(axis=0), np.arange(basis.shape[1])])
    basis *= np.where(flip == 0, 1.0, flip)
    mean = z_mean @ g + offset
    if basis.shape[1] < m:  # the region varies in fewer than m directions: pad with inert columns
        basis = np.pad(basis, ((0, 0), (0, m - basis.shape[1])))
        sdev = np.pad(sdev, (0, m - len(sdev)), constant_values=1.0)
    return mean.astype(np.float32), basis.astype(np.float32), sdev.astype(np.float32)


def sample_population(rng: np.random.Generator, n: int, specs, config: BuildConfig):
    """Random macro settings, geometry β and texture layer strengths for ``n`` faces."""
    macros = []
    for _ in range(n):
        eth = rng.dirichlet((0.6, 0.6, 0.6))
        macros.append(
            macro_mod.Macro(
                gender=float(rng.uniform()), age=float(rng.uniform(0.15, 1.0)),
                african=float(eth[0]), asian=float(eth[1]), caucasian=float(eth[2]),
                muscle=float(rng.uniform(0.3, 0.7)), weight=float(rng.uniform(0.3, 0.7)),
            )
        )
    # one signed slider per attribute pair: the +/− ends are separate attributes
    betas = np.zeros((n, len(specs)))
    index = {s.name: i for i, s in enumerate(specs)}
    for i, s in enumerate(specs):
        if s.direction != "+":
            continue
        partner = _partner(s.name, index)
        use = rng.uniform(size=n) < config.attribute_rate
        value = rng.uniform(-config.attribute_scale, config.attribute_scale, size=n) * use
        if partner is None:
            betas[:, i] = np.abs(value)
        else:
            betas[:, i] = np.clip(value, 0, None)
            betas[:, partner] = np.clip(-value, 0, None)
    tones = rng.uniform(0.0, 1.0, size=n)
    layer_offsets = rng.uniform(-0.5, 0.5, size=(n, len(texture.LAYER_NAMES))) * (
        rng.uniform(size=(n, len(texture.LAYER_NAMES))) < 0.5
    )
    return macros, betas, tones, layer_offsets


_PAIRS = (("-incr", "-decr"), ("-up", "-down"), ("-in", "-out"), ("-forward", "-backward"),
          ("-compress", "-uncompress"), ("-concave", "-convex"), ("-more", "-less"))


def _partner(name: str, index: dict[str, int]) -> int | None:
    for a, b in _PAIRS:
        for x, y in ((a, b), (b, a)):
            if name.endswith(x) and name[: -len(x)] + y in index:
                return index[name[: -len(x)] + y]
    return None


def build_arrays(config: BuildConfig = BuildConfig(), progress=None) -> tuple[dict[str, np.ndarray], dict]:
    """Compute every array of the face model. Returns ``(arrays, metadata)``."""
    t0 = time.perf_counter()
    log = progress or (lambda msg: None)
    mesh = assets.load_base_mesh()
    topo = topology.build_head_topology(mesh)
    n = topo.n_vertices
    v0 = mesh.vertices[topo.base_index]
    log("macro and attribute targets")
    macro_names, macro_deltas, geo_specs, raw = _targets(mesh, topo)

    log("regions")
    label, weights, attr_geom = _regions(topo, raw, geo_specs)

    log("texture layers")
    layers = _texture_layers(topo, v0, label, weights, raw, geo_specs, config.texture_size)
    tmap, fields, detail, anchors = layers["tmap"], layers["fields"], layers["detail"], layers["anchors"]
    skin_tri_mask, eyes, lip_idx = layers["skin_tri_mask"], layers["eyes"], layers["lip_idx"]
    eye_image, eye_box = layers["eye_image"], layers["eye_box"]

    log("population")
    z_geom, z_tex = _population(config, geo_specs)
    geometry_generator, texture_generator = _generators(macro_deltas, attr_geom, v0, detail, fields)

    log("region PCA")
    arrays, report = _region_pca(config, label, tmap.region, z_geom, z_tex, geometry_generator, texture_generator)
    if config.appearance == "photo":
        log("photo texture space")
        report = _photo_texture_blocks(config, tmap, arrays, report)

    arrays.update(
        base_index=topo.base_index, part=topo.part, triangles=topo.triangles, triangle_uv=topo.triangle_uv,
        triangle_part=topo.triangle_part, uvs=topo.uvs.astype(np.float32), region=label,
        falloff=weights.astype(np.float32), v0=v0.astype(np.float32), macro_deltas=macro_deltas.astype(np.float32),
        attr_geom=attr_geom, texel_flat=tmap.flat_index, texel_triangle=tmap.triangle,
        texel_bary=tmap.bary.astype(np.float32), texel_region=tmap.region, texel_pad_index=tmap.pad_index,
        texel_pad_source=tmap.pad_source, layer_fields=fields, detail=detail,
        anchor_eyes=anchors.eye_centre.astype(np.float32), skin_triangle_mask=skin_tri_mask,
        eye_texture=eye_image, eye_uv_box=eye_box.astype(np.float32),
        eye_left_vertices=eyes[0], eye_right_vertices=eyes[1],
        mouth_corner_vertices=np.array([lip_idx[np.argmax(v0[lip_idx, 0])], lip_idx[np.argmin(v0[lip_idx, 0])]]),
    )
    meta = {
        "format": MODEL_FORMAT_VERSION,
        "config": asdict(config),
        "macro_targets": macro_names,
        "geometry_attributes": [asdict(s) for s in geo_specs],
        "texture_layers": list(texture.LAYER_NAMES),
        "reconstruction_held_out": report,
        "n_vertices": int(n),
        "n_skin_vertices": int((topo.part == 0).sum()),
        "n_texels": int(tmap.n_texels),
        "build_seconds": round(time.perf_counter() - t0, 1),
        "source": "MakeHuman hm08 (CC0) assets shipped in the anny package",
    }
    return arrays, meta


def _targets(mesh, topo) -> tuple[list[str], np.ndarray, list, np.ndarray]:
    """(macro target names, their offsets (K, n, 3), the geometry attributes, their summed target
    offsets (A, n, 3)) on the head's vertices."""
    n = topo.n_vertices
    remap = np.full(len(mesh.vertices), -1, dtype=np.int64)
    remap[topo.base_index] = np.arange(n)
    macro_names = macro_mod.macro_target_names()
    macro_deltas = np.stack(
        [_dense(assets.load_target(f"targets/macrodetails/{k}", len(mesh.vertices)), remap, n) for k in macro_names]
    )
    geo_specs = catalogue.geometry_attributes(assets.target_names)
    raw = np.stack(
        [sum(_dense(assets.load_target(src, len(mesh.vertices)), remap, n) for src in s.sources) for s in geo_specs]
    )
    return macro_names, macro_deltas, geo_specs, raw


def _generators(macro_deltas: np.ndarray, attr_geom: np.ndarray, v0: np.ndarray, detail: np.ndarray,
                fields: np.ndarray):
    """The linear generators of a region's geometry and texture: for the vertices (texels) of a
    region, ``(G, offset)`` with ``x = z @ G + offset`` for the population coefficients ``z``."""
    colours = np.array([texture.LAYER_COLOURS[name] for name in texture.LAYER_NAMES])

    def geometry_generator(vidx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g = np.concatenate([macro_deltas[:, vidx], attr_geom[:, vidx]]).reshape(len(macro_deltas) + len(attr_geom), -1)
        return g, v0[vidx].ravel()

    def texture_generator(tidx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = len(tidx)
        skin_rows = np.zeros((3, p, 3))
        for c in range(3):
            skin_rows[c, :, c] = 1.0 + detail[tidx]
        layer_rows = fields[:, tidx, None].astype(np.float64) * colours[:, None, :]
        return np.concatenate([skin_rows, layer_rows]).reshape(3 + len(colours), -1), np.zeros(p * 3)

    return geometry_generator, texture_generator


def _regions(topo, raw: np.ndarray, geo_specs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(region label per vertex, falloff weights (n, regions), attribute offsets faded at the region
    borders (attributes, n, 3)) from the attribute targets ``raw``."""
    n = topo.n_vertices
    # A vertex goes to the region whose targets move it most; targets that act on
    # a small area (lip middle, chin cleft) outrank broad ones (chin height, jaw
    # jut), else broad targets would swallow the small features they also move.
    influence = np.zeros((n, len(regions.REGIONS) - 1))
    claimed = np.zeros((n, len(regions.REGIONS) - 1), dtype=bool)
    supports = {i: max(int((_relative(d) >= regions.CLAIM_THRESHOLD).sum()), 1) for i, d in enumerate(raw)}
    typical = float(np.median(list(supports.values())))
    for r, name in enumerate(regions.REGIONS[:-1]):
        for i, (s, delta) in enumerate(zip(geo_specs, raw)):
            if s.region == name:
                rel = _relative(delta)
                claimed[:, r] |= rel >= regions.CLAIM_THRESHOLD
                influence[:, r] = np.maximum(influence[:, r], rel * np.sqrt(typical / supports[i]))
    influence[topo.part != 0] = 0.0
    influence[~claimed] = 0.0
    fixed = {
        regions.REGIONS.index("eyes"): np.flatnonzero(topo.part == 1),
        regions.REGIONS.index("mouth"): np.flatnonzero(topo.part == 2),
    }
    label = regions.assign_regions(influence, topo.neighbours, fixed)
    boundary = _boundary_vertices(topo.triangles[topo.triangle_part == 0], n)
    # the neck cut counts as outside every region: edits never move the seam to the body
    fade_labels = np.where(boundary, -1, label)
    weights = regions.falloff_weights(fade_labels, topo.neighbours, isolated=np.flatnonzero(topo.part != 0))
    attr_region = np.array([regions.REGIONS.index(s.region) for s in geo_specs])
    attr_geom = (raw * weights[:, attr_region].T[:, :, None]).astype(np.float32)
    return label, weights, attr_geom


def _texture_layers(topo, v0: np.ndarray, label: np.ndarray, weights: np.ndarray, raw: np.ndarray, geo_specs,
                    texture_size: int) -> dict:
    """The skin texels (texel map), their layer fields and detail, the face anchors and the eye texture."""
    skin_tri_mask = topo.triangle_part == 0
    skin_tris = topo.triangles[skin_tri_mask]
    tri_uv = topo.uvs[topo.triangle_uv[skin_tri_mask]]
    tmap = texture.build_texel_map(tri_uv, skin_tris, label, texture_size)
    corners = skin_tris[tmap.triangle]  # (P, 3)
    texel_pos = np.einsum("pk,pkd->pd", tmap.bary, v0[corners])
    normals = topology.vertex_normals(v0, skin_tris)
    texel_nz = np.einsum("pk,pk->p", tmap.bary, normals[corners, 2])
    texel_w = np.einsum("pk,pk->p", tmap.bary, weights[corners, tmap.region[:, None]].reshape(-1, 3))
    lip_names = ("mouth-upperlip-volume-incr", "mouth-lowerlip-volume-incr")
    lip_vertex = np.max([_relative(raw[[s.name for s in geo_specs].index(nm)]) for nm in lip_names], axis=0)
    lip_vertex = np.clip((lip_vertex - 0.35) / 0.3, 0, 1)
    lip_texel = np.einsum("pk,pk->p", tmap.bary, lip_vertex[corners])
    lips = lip_vertex > 0.5
    lip_idx = np.flatnonzero(lips)
    eyes = [np.flatnonzero((topo.part == 1) & (np.sign(v0[:, 0]) == sgn)) for sgn in (1, -1)]
    nose_vertices = np.flatnonzero(label == regions.REGIONS.index("nose"))
    chin_vertices = np.flatnonzero((label == regions.REGIONS.index("chin")) & (normals[:, 2] > 0.5))
    anchors = texture.FaceAnchors(
        eye_centre=np.stack([v0[e].mean(axis=0) for e in eyes]),
        eye_radius=float(np.ptp(v0[eyes[0], 1]) / 2),
        mouth_centre=v0[lips].mean(axis=0),
        mouth_half_width=float(np.abs(v0[lips, 0]).max()),
        nose_tip=v0[nose_vertices[np.argmax(v0[nose_vertices, 2])]],
        chin_bottom=v0[chin_vertices[np.argmin(v0[chin_vertices, 1])]],
    )
    rows, cols = np.divmod(tmap.flat_index, texture_size)
    fields = texture.layer_fields(
        texel_pos, texel_nz, tmap.region, texel_w, np.stack([rows, cols], 1), anchors, lip_texel, texture_size
    )
    detail = (0.015 * texture.smooth_noise(texture_size, 0.6, 5)[rows, cols]
              + 0.006 * texture.smooth_noise(texture_size, 4.0, 6)[rows, cols]).astype(np.float32)

    eye_tris = topo.triangle_part == 1
    eye_tri_v = topo.triangles[eye_tris]
    eye_centre_of = np.where(v0[eye_tri_v[:, 0], 0] > 0, 0, 1)
    eye_image, eye_box = texture.eye_texture(
        topo.uvs[topo.triangle_uv[eye_tris]], v0[eye_tri_v], anchors.eye_centre[eye_centre_of]
    )
    return {"tmap": tmap, "fields": fields, "detail": detail, "anchors": anchors, "skin_tri_mask": skin_tri_mask,
            "eyes": eyes, "lip_idx": lip_idx, "eye_image": eye_image, "eye_box": eye_box}


def _region_pca(config: BuildConfig, label: np.ndarray, texel_region: np.ndarray, z_geom: np.ndarray,
                z_tex: np.ndarray, geometry_generator, texture_generator) -> tuple[dict[str, np.ndarray], dict]:
    """Per region, the PCA of geometry and texture over the sampled population, and the held-out
    reconstruction error of each (``(arrays, report)``)."""
    total = config.population + config.held_out
    m = config.n_components
    arrays: dict[str, np.ndarray] = {}
    report = {}
    train = slice(0, config.population)
    test = slice(config.population, total)
    for r, name in enumerate(regions.REGIONS):
        vidx = np.flatnonzero(label == r)
        tidx = np.flatnonzero(texel_region == r)
        for kind, (gen, offset), z, idx in (
            ("geom", geometry_generator(vidx), z_geom, vidx),
            ("tex", texture_generator(tidx), z_tex, tidx),
        ):
            mean, basis, sdev = _pca(z[train], gen, offset, m)
            x_test = z[test] @ gen + offset
            rec = ((x_test - mean) @ basis) @ basis.T + mean
            err = rec - x_test
            cov_z = np.cov(z[train].astype(np.float64), rowvar=False)
            total_var = float(np.einsum("ij,ji->", cov_z, gen.astype(np.float64) @ gen.T.astype(np.float64)))
            if kind == "geom":
                per_vertex = np.linalg.norm(err.reshape(len(err), -1, 3), axis=2) * 100.0  # dm → mm
                stats = {"rms_mm": float(np.sqrt((per_vertex**2).mean())), "max_mm": float(per_vertex.max())}
            else:
                stats = {"rms_8bit": float(np.sqrt((err**2).mean()) * 255), "max_8bit": float(np.abs(err).max() * 255)}
            var = float((sdev.astype(np.float64) ** 2).sum())
            stats["explained"] = var / total_var if total_var > 0 else 1.0
            report[f"{name}/{kind}"] = stats
            arrays[f"pca_{kind}_index_{r}"] = idx
            arrays[f"pca_{kind}_mean_{r}"] = mean
            arrays[f"pca_{kind}_basis_{r}"] = basis
            arrays[f"pca_{kind}_sdev_{r}"] = sdev
    return arrays, report


def _photo_texture_blocks(config: BuildConfig, tmap, arrays: dict, report: dict) -> dict:
    """Replace the texture blocks of ``arrays`` by the shipped photo texture space's; returns the
    report with the space's fit statistics for the texture blocks."""
    space = photo_space.load_photo_space_for(tmap.flat_index, tmap.region)
    if space.n_components != config.n_components:
        raise AssetError(f"the photo texture space has {space.n_components} components per region, the model "
                         f"{config.n_components}", where=str(photo_space.SPACE_PATH))
    arrays.update(photo_space_arrays(space, photo_space.load_directions_for(space)))
    stats = space.meta.get("stats", {})
    out = {k: v for k, v in report.items() if not k.endswith("/tex")}
    for name in regions.REGIONS:
        out[f"{name}/tex"] = {"rms_8bit": stats.get("rms_8bit", {}).get(name),
                              "explained": stats.get("explained", {}).get(name), "source": "photo texture space"}
    return out


def photo_space_arrays(space: photo_space.PhotoTextureSpace, directions: dict[str, np.ndarray]
                       ) -> dict[str, np.ndarray]:
    """The face-model arrays of a photo texture space: its blocks as θ's texture blocks, its
    demographic regression and the named directions (name → coefficient change) in it."""
    out: dict[str, np.ndarray] = {}
    names = [n for n in catalogue.PHOTO_DIRECTIONS if n in directions]
    out["photo_direction_names"] = np.array(names, dtype="U32")
    out["photo_direction_codes"] = np.array([directions[n] for n in names], dtype=np.float64).reshape(
        len(names), len(space.blocks) * space.n_components)
    for r, (idx, mean, basis, sd) in enumerate(space.blocks):
        out[f"pca_tex_index_{r}"] = idx
        out[f"pca_tex_mean_{r}"] = mean.astype(np.float32)
        out[f"pca_tex_basis_{r}"] = basis.astype(np.float32)
        out[f"pca_tex_sdev_{r}"] = np.where(sd > 0, sd, 0.0).astype(np.float32)
    out.update(photo_centre=space.centre, photo_intercept=space.intercept, photo_slopes=space.slopes,
               photo_residual_factor=space.residual_factor.astype(np.float32))
    return out


def _population(config: BuildConfig, geo_specs) -> tuple[np.ndarray, np.ndarray]:
    """The sampled population's generating coefficients: geometry (macro weights, attribute βs) and
    texture (skin colour, layer strengths), training faces then held-out ones."""
    rng = np.random.default_rng(config.seed)
    total = config.population + config.held_out
    macros, betas, tones, layer_offsets = sample_population(rng, total, geo_specs, config)
    mw = np.stack([macro_mod.macro_weights(m) for m in macros])  # (N, K)
    eth = np.stack([m.ethnicity for m in macros])
    skin = np.stack([texture.skin_colour(e, t) for e, t in zip(eth, tones)])  # (N, 3)
    strengths = np.stack([texture.baseline_strengths(m.gender, m.age_years) for m in macros]) + layer_offsets
    z_geom = np.concatenate([mw, betas], axis=1)
    z_tex = np.concatenate([skin, strengths], axis=1)
    return z_geom, z_tex
