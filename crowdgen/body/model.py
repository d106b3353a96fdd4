"""Full-body characters on the hm08 base mesh, carrying a synthesized head exactly.

``BodyModel`` holds arrays built once from the MakeHuman assets (all
macrodetails targets of the body — gender × age × ethnicity, muscle × weight,
height, proportions — the ``game_engine`` rig and weights, garment helper
geometry) and cached under ``$CROWDGEN_CACHE_DIR`` (default ``~/.cache/crowdgen``)
with a key of the build code, config and assets. :func:`build_body` then shapes
one character in a few tens of milliseconds:

1. ``V = V0 + Σ_k w_k(macro, height, proportions) · D_k`` over the whole mesh;
2. the head model's vertices replace the hm08 vertices the head shares
   (``base_index``), so the head *is* the synthesized head. Height and
   proportion targets also move and scale the head; that residual is taken out
   of the body: a translation of everything, plus the seam ring's remainder
   faded out over the neck (1 dm), so the neck meets the head ring exactly;
3. garments from the tights/skirt helpers, the skeleton fitted to the shaped
   mesh (with jaw and eye joints on the head: ``crowdgen.body.face_joints``),
   per-vertex skin weights, and a pose; the soles stand on y = 0.
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field, replace
from importlib import metadata
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from crowdgen.body import assets as body_assets
from crowdgen.body import clothing as clothing_mod
from crowdgen.body import face_joints
from crowdgen.body import outfits as outfits_mod
from crowdgen.body import skeleton as skel_mod
from crowdgen.body.hair import drape_on_body, hair_piece
from crowdgen.checked_npz import load_sidecar_npz, save_sidecar_npz
from crowdgen.errors import AssetError, CrowdgenError, ValueRangeError, unknown_name
from crowdgen.face import assets as face_assets
from crowdgen.face import macro as macro_mod
from crowdgen.face import texture as tex
from crowdgen.face import topology as topo_mod
from crowdgen.face.build import cache_dir
from crowdgen.face.macro import Macro
from crowdgen.face.model import load_face_model
from crowdgen.face.topology import vertex_normals
from crowdgen.mesh.face import realistic_albedo
from crowdgen.mesh.maps import detail_normal_map
from crowdgen.mesh.part import METRES_PER_UNIT, NO_NORMAL, MeshPart, frozen_array
from crowdgen.render import realism
from crowdgen.render.renderer import TEETH_COLOUR

MODEL_FORMAT_VERSION = 1
RIG = "game_engine"
#: Below the neck seam the head/body residual fades out over this height (decimetres).
NECK_FADE_DM = 1.0
_BUILD_MODULES = (body_assets, clothing_mod, face_assets, macro_mod, topo_mod)


@dataclass(frozen=True)
class BodyParams:
    """Body-only controls, each in [0, 1] (0.5 = MakeHuman's average).

    ``muscle``/``weight`` override the macro's for the body (None: the face macro's);
    ``clothing`` None picks a style for the gender from the seed.
    """

    height: float = 0.5
    proportions: float = 0.5  # 0 uncommon … 0.5 neutral … 1 idealised
    muscle: float | None = None
    weight: float | None = None
    clothing: clothing_mod.Clothing | None = None
    pose: str = "rest"  # rest, idle, sit, t-pose

    def __post_init__(self):
        for name in ("height", "proportions", "muscle", "weight"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, (int, float)) and 0.0 <= float(value) <= 1.0):
                raise ValueRangeError(f"body {name} must be a number in [0, 1], got {value!r}")
        if self.pose not in skel_mod.POSES:
            raise unknown_name("pose", self.pose, skel_mod.POSES)


# ------------------------------------------------------------------ build
def build_key() -> str:
    digest = hashlib.sha256(json.dumps({"format": MODEL_FORMAT_VERSION, "rig": RIG, "fade": NECK_FADE_DM}).encode())
    for module in _BUILD_MODULES + (__import__(__name__, fromlist=["x"]),):
        digest.update(Path(module.__file__).read_bytes())
    try:
        digest.update(metadata.version("anny").encode())
    except metadata.PackageNotFoundError:
        digest.update(str(face_assets.asset_root()).encode())
    return digest.hexdigest()[:16]


def target_names() -> list[str]:
    """All body targets (paths under ``targets/``) in the order of the model's rows."""
    return ([f"macrodetails/{k}" for k in macro_mod.macro_target_names()]
            + body_assets.height_target_names() + body_assets.proportion_target_names())


def _triangles(quads: np.ndarray) -> np.ndarray:
    return np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])


def _outward(tri: np.ndarray, v: np.ndarray, skin_tree, skin_normals: np.ndarray) -> np.ndarray:
    """Flip a helper's winding if its normals point into the body."""
    used = np.unique(tri)
    n = vertex_normals(v, tri, fallback=NO_NORMAL)[used]
    _, nn = skin_tree.query(v[used])
    return tri[:, ::-1] if np.median(np.einsum("ij,ij->i", n, skin_normals[nn])) < 0 else tri


def _neck_seam(topo, v0: np.ndarray):
    """``(seam rows of the head model, their body vertices, each body vertex's nearest seam vertex,
    the fade of the head/body residual below the seam)``: the seam is the head cut's open border."""
    skin_tri = topo.triangles[topo.triangle_part == 0]
    edges = np.sort(np.concatenate([skin_tri[:, [0, 1]], skin_tri[:, [1, 2]], skin_tri[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(edges, axis=0, return_counts=True)
    seam_rows = np.unique(uniq[count == 1])
    seam = topo.base_index[seam_rows]
    _, seam_nn = cKDTree(v0[seam]).query(v0)
    below = v0[seam[seam_nn], 1] - v0[:, 1]
    x = np.clip(1.0 - below / NECK_FADE_DM, 0.0, 1.0)
    return seam_rows, seam, seam_nn, x * x * (3 - 2 * x)


def _garment_helpers(mesh, groups: dict, rig, dense) -> dict:
    """The garment helpers cut from MakeHuman's tights and skirt helper meshes: name → (blend of body
    vertices, triangles, extra arrays)."""
    v0 = mesh.vertices
    groups_w = dense @ np.eye(len(clothing_mod.GROUPS))[[clothing_mod.GROUPS.index(clothing_mod.joint_group(j))
                                                          for j in rig.joints]]
    tights_tri = _triangles(mesh.quads[mesh.face_groups == groups["helper-tights"]])
    rig_heads = v0[rig.head_index].mean(axis=1)
    blend, tri, piece = clothing_mod.cut_tights(v0, tights_tri, groups_w[tights_tri].sum(axis=1).argmax(axis=1),
                                                lambda name: rig_heads[rig.index(name)])
    helpers = {"tights": (blend, tri, {"tights_piece": piece})}
    skirt_tri = _triangles(mesh.quads[mesh.face_groups == groups["helper-skirt"]])
    waist = rig_heads[rig.index("spine_01"), 1] - clothing_mod.WAIST_BELOW_SPINE_DM
    blend, tri, band = clothing_mod.cut_skirt(v0, skirt_tri, waist)
    helpers["skirt"] = (blend, tri, {"skirt_band": band})
    return helpers


def build_arrays(progress=None) -> tuple[dict[str, np.ndarray], dict]:
    """Every array of the body model (about 10 s). Returns ``(arrays, metadata)``."""
    t0 = time.perf_counter()
    log = progress or (lambda msg: None)
    mesh = face_assets.load_base_mesh()
    v0 = mesh.vertices
    n = len(v0)
    groups = {name: i for i, name in enumerate(mesh.group_names)}
    topo = topo_mod.build_head_topology(mesh)

    log("body targets")
    names = target_names()
    targets = np.zeros((len(names), n, 3), dtype=np.float32)
    for k, name in enumerate(names):
        idx, off = face_assets.load_target(f"targets/{name}", n)
        targets[k, idx] = off

    log("rig and weights")
    rig = body_assets.load_rig(RIG)
    dense = body_assets.load_weight_matrix(rig, n)
    joints, weights = body_assets.top_influences(dense)

    log("seam and garments")
    seam_rows, seam, seam_nn, fade = _neck_seam(topo, v0)

    body_quads = mesh.face_groups == groups["body"]
    body_tri = _triangles(mesh.quads[body_quads])
    body_tri_uv = _triangles(mesh.quad_uvs[body_quads])
    skin_src, skin_uv, skin_render_tri = topo_mod.split_by_uv(body_tri, body_tri_uv)
    n_body = int(mesh.quads[body_quads].max()) + 1
    skin_tree = cKDTree(v0[:n_body])
    skin_normals = vertex_normals(v0, body_tri, fallback=NO_NORMAL)[:n_body]

    helpers = _garment_helpers(mesh, groups, rig, dense)
    arrays = {}
    for name, (blend, tri, extra) in helpers.items():
        base = blend @ v0
        hj, hw = body_assets.top_influences(blend @ dense)
        arrays.update({f"{name}_tri": _outward(tri, base, skin_tree, skin_normals), f"{name}_n": np.array(len(base)),
                       f"{name}_blend_data": blend.data, f"{name}_blend_indices": blend.indices,
                       f"{name}_blend_indptr": blend.indptr, f"{name}_joints": hj, f"{name}_weights": hw,
                       f"{name}_source": np.asarray(blend.argmax(axis=1)).ravel(), **extra})
        if name == "tights":
            d_nn, i_nn = cKDTree(base).query(v0[:n_body])
    arrays.update(
        v0=v0, targets=targets, head_index=topo.base_index, head_part=topo.part, seam=seam, seam_rows=seam_rows,
        seam_nn=seam_nn, fade=fade, joints=joints, weights=weights,
        rig_parents=rig.parents, rig_head=rig.head_index, rig_tail=rig.tail_index, rig_roll=rig.roll,
        body_tri=body_tri, skin_src=skin_src, skin_uv=mesh.uvs[skin_uv], skin_tri=skin_render_tri,
        skin_nn=i_nn, skin_nn_dist=d_nn,
    )
    meta = {
        "format": MODEL_FORMAT_VERSION, "rig": RIG, "joints": list(rig.joints), "targets": names,
        "n_vertices": int(n), "n_seam": int(len(seam)), "build_seconds": round(time.perf_counter() - t0, 1),
        "source": "MakeHuman hm08 (CC0) assets shipped in the anny package",
    }
    return arrays, meta


# ------------------------------------------------------------------ model
class BodyModel:
    """The cached body arrays and the operations over them."""

    def __init__(self, arrays: dict[str, np.ndarray], meta: dict):
        self.arrays = arrays
        self.meta = meta
        self.v0 = arrays["v0"]
        self.targets = arrays["targets"].reshape(len(arrays["targets"]), -1)
        self.head_index = arrays["head_index"]
        self.helpers = {h: sp.csr_matrix((arrays[f"{h}_blend_data"], arrays[f"{h}_blend_indices"],
                                          arrays[f"{h}_blend_indptr"]), shape=(int(arrays[f"{h}_n"]), len(self.v0)))
                        for h in ("tights", "skirt")}
        self.rig = body_assets.RigDef(RIG, tuple(meta["joints"]), arrays["rig_parents"], arrays["rig_head"],
                                      arrays["rig_tail"], arrays["rig_roll"])

    @property
    def n_vertices(self) -> int:
        return len(self.v0)

    def target_weights(self, macro: Macro, height: float = 0.5, proportions: float = 0.5) -> np.ndarray:
        """Weights of :func:`target_names` (MakeHuman's modifier memberships)."""
        g = np.array([1.0 - macro.gender, macro.gender])
        a = np.array([np.interp(macro.age, macro_mod.AGE_KNOTS, e) for e in np.eye(4)])
        m = np.array([np.interp(macro.muscle, (0, 0.5, 1), e) for e in np.eye(3)])
        w = np.array([np.interp(macro.weight, (0, 0.5, 1), e) for e in np.eye(3)])
        h = np.array([max(0.0, 1 - 2 * height), max(0.0, 2 * height - 1)])
        p = np.array([max(0.0, 1 - 2 * proportions), max(0.0, 2 * proportions - 1)])
        return np.concatenate([macro_mod.macro_weights(macro), np.einsum("g,a,m,w,h->gamwh", g, a, m, w, h).ravel(),
                               np.einsum("g,a,m,w,p->gamwp", g, a[1:], m, w, p).ravel()])

    def shape(self, macro: Macro, height: float = 0.5, proportions: float = 0.5) -> np.ndarray:
        """(V, 3) hm08 vertices of the body targets alone (decimetres)."""
        w = self.target_weights(macro, height, proportions)
        nz = np.flatnonzero(w > 1e-12)
        return self.v0 + (w[nz].astype(np.float32) @ self.targets[nz]).reshape(-1, 3)

    def fit_head(self, shaped: np.ndarray, head_vertices: np.ndarray) -> np.ndarray:
        """Put the head model's vertices into a shaped body (see the module docstring)."""
        a = self.arrays
        residual = shaped[a["seam"]] - head_vertices[a["seam_rows"]]
        shift = residual.mean(axis=0)
        out = shaped - shift - a["fade"][:, None] * (residual - shift)[a["seam_nn"]]
        out[self.head_index] = head_vertices
        return out


def save_model(arrays: dict[str, np.ndarray], meta: dict, path: Path) -> None:
    save_sidecar_npz(path, arrays, meta)


def load_model_file(path: Path) -> BodyModel:
    return BodyModel(*load_sidecar_npz(path, "body model"))


_DEFAULT: BodyModel | None = None


def default_model_path() -> Path:
    return cache_dir() / f"body_model_v{MODEL_FORMAT_VERSION}_{build_key()}.npz"


def load_body_model(progress=None) -> BodyModel:
    """The body model, built into the cache on first use (~10 s, 80 MB)."""
    global _DEFAULT
    if _DEFAULT is None:
        target = default_model_path()
        for attempt in range(2):
            if not target.exists():
                save_model(*build_arrays(progress), target)
            try:
                _DEFAULT = load_model_file(target)
                break
            except AssetError:
                if attempt:
                    raise
                target.unlink(missing_ok=True)  # corrupt entry: rebuild once
    return _DEFAULT


# ------------------------------------------------------------------- body
@dataclass(frozen=True, eq=False)
class Body:
    """A rigged, clothed character. Positions in metres, Y up, face toward +Z, soles on y = 0.

    Parts: ``skin`` (whole body with the head, the face texture on a body-coloured
    atlas), ``eyes``, ``teeth``, the garments, then ``hair`` when the character's
    appearance has a hair style with geometry. Part ``i`` has ``sources[i]``
    (the hm08 vertex of each render vertex; for a garment vertex cut between two
    helper vertices, the nearer one; for hair, its strongest head-skin anchor) and
    ``joints[i]``/``weights[i]`` (4
    influences, rows summing to 1). ``vertices_dm`` is the shaped hm08 mesh in
    the head model's frame (decimetres): its rows ``head_index`` are the head
    model's vertices bit for bit, and for skin, eyes and teeth
    ``positions == (vertices_dm[sources] + offset_dm) * 0.1``.
    """

    parts: tuple[MeshPart, ...]
    sources: tuple[np.ndarray, ...]
    joints: tuple[np.ndarray, ...]
    weights: tuple[np.ndarray, ...]
    skeleton: skel_mod.Skeleton
    vertices_dm: np.ndarray
    head_index: np.ndarray
    offset_dm: np.ndarray
    macro: Macro
    params: BodyParams
    clothing: clothing_mod.Clothing
    skin_colour: tuple[float, float, float]
    metrics: dict = field(default_factory=dict)
    #: the resting expression, kept apart from the identity: (channel, weight) pairs and their
    #: offsets at weight 1 on the head model's vertices, (C, n_head, 3) metres
    expression: tuple[tuple[str, float], ...] = ()
    expression_offsets: np.ndarray | None = None

    def with_expression(self, weights: dict[str, float], offsets_dm: np.ndarray) -> "Body":
        """This body with a resting expression (channel → weight; ``offsets_dm`` (C, n_head, 3)
        decimetres at weight 1, in the same channel order) exported as blend shapes / morph targets."""
        offsets = np.asarray(offsets_dm, dtype=np.float64)
        if offsets.shape != (len(weights), len(self.head_index), 3):
            raise CrowdgenError(f"expression offsets must have shape ({len(weights)}, {len(self.head_index)}, 3), "
                                f"got {offsets.shape}")
        return replace(self, expression=tuple((str(k), float(v)) for k, v in weights.items()),
                       expression_offsets=frozen_array(offsets * METRES_PER_UNIT))

    def expression_targets(self, name: str) -> np.ndarray:
        """(C, k, 3) metres: each expression channel's offset at every render vertex of part ``name``
        (zero off the head); (0, k, 3) without an expression."""
        k = len(self.parts[self.part_index(name)].positions)
        rows, offsets = self.expression_rows(name)
        out = np.zeros((len(offsets), k, 3))
        out[:, rows] = offsets
        return out

    def expression_rows(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """The sparse form of :meth:`expression_targets`: ``(rows (m,), offsets (C, m, 3))``, the part's
        render vertices on the head (ascending; the others never move) and each channel's offset at
        them, metres. Exporters read this: a body's skin has ~8,000 vertices, ~4,500 on the head."""
        if not self.expression:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 0, 3))
        rows = self.head_rows(name)
        on = np.flatnonzero(rows >= 0)
        return on, self.expression_offsets[:, rows[on]]

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.skeleton.joints

    @property
    def parents(self) -> np.ndarray:
        return self.skeleton.parents

    @property
    def rest_transforms(self) -> np.ndarray:
        """(J, 4, 4) rest (bind) pose, joint → parent; ``skeleton.bind`` has them joint → body."""
        return self.skeleton.rest_local

    def part_index(self, name: str) -> int:
        names = [p.name for p in self.parts]
        if name not in names:
            raise unknown_name("body part", name, names)
        return names.index(name)

    def head_rows(self, name: str = "skin") -> np.ndarray:
        """(k,) head-model row of each render vertex of a part, −1 off the head
        (where face blend shapes apply)."""
        rows = np.full(len(self.vertices_dm), -1, dtype=np.int64)
        rows[self.head_index] = np.arange(len(self.head_index))
        return rows[self.sources[self.part_index(name)]]

    def gltf_skin(self) -> dict:
        """Skin data in glTF terms: joint names and parents, inverse bind matrices
        (J, 4, 4; column vectors) and the pose as node TRS (translations (J, 3),
        rotations (J, 4) as x, y, z, w)."""
        local = self.skeleton.local
        return {"joints": list(self.joint_names), "parents": self.parents.tolist(),
                "inverse_bind": skel_mod.rigid_inverse(self.skeleton.bind),
                "translations": local[:, :3, 3].copy(), "rotations": skel_mod.quaternions(local[:, :3, :3])}

    def without_head(self) -> "Body":
        """The body below the neck seam: skin without the head's triangles (the seam
        ring stays, so a separate head mesh meets it), no eyes or teeth. Used where the
        head is a shared blend-shape mesh (``--usd-mode blendshapes``)."""
        i = self.part_index("skin")
        skin = self.parts[i]
        on_head = self.head_rows("skin") >= 0
        keep = ~on_head[skin.triangles].all(axis=1)
        used, tri = np.unique(skin.triangles[keep], return_inverse=True)
        cut = replace(skin, positions=frozen_array(skin.positions[used]), normals=frozen_array(skin.normals[used]),
                      uv=frozen_array(skin.uv[used]), triangles=frozen_array(tri.reshape(-1, 3), np.int64))
        drop = {self.part_index("eyes"), self.part_index("teeth")}
        rows = [k for k in range(len(self.parts)) if k not in drop]
        pick = lambda seq, new: tuple(new if k == i else seq[k] for k in rows)  # noqa: E731
        return replace(self, parts=pick(self.parts, cut),
                       sources=pick(self.sources, frozen_array(self.sources[i][used])),
                       joints=pick(self.joints, frozen_array(self.joints[i][used])),
                       weights=pick(self.weights, frozen_array(self.weights[i][used])),
                       # the shared head mesh carries the face; the expression is not on this body
                       expression=(), expression_offsets=None)

    def posed_parts(self) -> list[MeshPart]:
        """The parts deformed into the skeleton's pose (linear blend skinning)."""
        mats = self.skeleton.skinning_matrices()
        out = []
        for part, j, w in zip(self.parts, self.joints, self.weights):
            p, n = skel_mod.skin_points(part.positions, j, w.astype(np.float64), mats, part.normals)
            out.append(replace(part, positions=frozen_array(p), normals=frozen_array(n)))
        return out


_FACE_CACHE: dict[int, tuple] = {}


def _face_pieces(face_model) -> dict:
    """Per face model: eye/teeth render splits and the neck-band texels (cached)."""
    key = id(face_model)
    if key not in _FACE_CACHE or _FACE_CACHE[key][0] is not face_model:
        tri, tri_uv, part = face_model.triangles, face_model.triangle_uv, face_model.triangle_part
        pieces = {}
        for name, code in (("eyes", 1), ("teeth", 2)):
            src, uv_index, t = topo_mod.split_by_uv(tri[part == code], tri_uv[part == code])
            pieces[name] = (src, face_model.uvs[uv_index].astype(np.float64), t)
        skin_tri = tri[part == 0]
        corners = skin_tri[face_model.texel_map.triangle]
        y = face_model.v0[:, 1]
        low = y[face_model.part == 0].min()
        pieces["neck_texels"] = np.flatnonzero((y[corners] < low + 0.3).all(axis=1))
        _FACE_CACHE.clear()
        _FACE_CACHE[key] = (face_model, pieces)
    return _FACE_CACHE[key][1]


def body_colour(macro: Macro, albedo: np.ndarray | None, face_model, skin_tone: float = 0.5) -> np.ndarray:
    """sRGB body skin colour: the median of the face albedo over the lowest neck
    texels (what the body meets), else :func:`crowdgen.face.texture.skin_colour`."""
    if albedo is None:
        return np.asarray(tex.skin_colour(macro.ethnicity, skin_tone), dtype=np.float64)
    return np.median(np.asarray(albedo)[_face_pieces(face_model)["neck_texels"]], axis=0).astype(np.float64)


def _pieces(model: BodyModel, face_model, verts: np.ndarray, head_vertices: np.ndarray, clothing, albedo,
            colour: np.ndarray, appearance) -> list[tuple]:
    """The body's parts before placement: ``(name, source rows, positions dm, normals, uv, triangles,
    texture, colour)`` of the skin (without what garments cover), the eyes and teeth, and each garment."""
    a = model.arrays
    # garments: helper vertices are fixed blends of mesh vertices; the outward offset uses
    # normals of the whole helper, so garments sharing a border stay shut
    garments = [(g, clothing_mod.garment_triangles(a, g)) for g in clothing.garments]
    helper_pos = {h: blend @ verts for h, blend in model.helpers.items()}
    helper_normals = {h: vertex_normals(p, a[f"{h}_tri"], fallback=NO_NORMAL) for h, p in helper_pos.items()}
    hidden = clothing_mod.hidden_skin(a, [t for g, t in garments if g.helper == "tights"], model.n_vertices)
    hidden[model.head_index] = False
    outfit = clothing.outfit
    assets = [] if outfit is None else [outfits_mod.garment_asset(outfit.name), outfits_mod.garment_asset(outfit.shoes)]
    covered = outfits_mod.hidden_body_vertices(assets, model.n_vertices)
    covered[model.head_index] = False

    skin_tri = a["skin_tri"]
    # a skin triangle goes when a helper garment covers all its corners, or an outfit any of them
    # (MakeHuman's rule for its delete_verts)
    keep = ~hidden[a["skin_src"]][skin_tri].all(axis=1) & ~covered[a["skin_src"]][skin_tri].any(axis=1)
    used, skin_tri = np.unique(skin_tri[keep], return_inverse=True)
    skin_tri = skin_tri.reshape(-1, 3)
    skin_src = a["skin_src"][used]
    normals = vertex_normals(verts, a["body_tri"], fallback=NO_NORMAL)

    pieces = []  # (name, src, positions_dm, normals, uv, triangles, texture, colour)
    image = None if albedo is None else tex.texture_image(np.asarray(albedo, np.float32), face_model.texel_map,
                                                          background=colour)
    pieces.append(("skin", skin_src, verts[skin_src], normals[skin_src], a["skin_uv"][used], skin_tri, image,
                   (1.0, 1.0, 1.0) if image is not None else tuple(colour)))
    face = _face_pieces(face_model)
    head_normals = vertex_normals(head_vertices, face_model.triangles, fallback=NO_NORMAL)
    box = np.asarray(face_model.arrays["eye_uv_box"], dtype=np.float64)
    for name in ("eyes", "teeth"):
        src, uv, t = face[name]
        if name == "eyes":
            uv = (uv - box[:2]) / (box[2:] - box[:2])
        texture = None
        if name == "eyes":  # the iris colour of the renders, or the model's plain eyes
            texture = face_model.arrays["eye_texture"] if appearance is None else realism.eye_texture(face_model,
                                                                                                       appearance)
        pieces.append((name, model.head_index[src], head_vertices[src], head_normals[src], uv, t, texture,
                       (1.0, 1.0, 1.0) if name == "eyes" else tuple(float(c) for c in TEETH_COLOUR)))
    for g, tri in garments:
        if not len(tri):
            continue
        h = g.helper
        src, t = np.unique(tri, return_inverse=True)
        offset = clothing_mod.SKIRT_OFFSET_DM if h == "skirt" else clothing_mod.TIGHTS_OFFSET_DM
        n = helper_normals[h][src]
        pieces.append((g.name, (h, src), helper_pos[h][src] + offset * n, n, np.zeros((len(src), 2)),
                       t.reshape(-1, 3), None, g.colour))
    for part, asset in zip(("outfit", "shoes"), assets):
        fitted = outfits_mod.fit_garment(part, asset, outfit, verts, a["joints"], a["weights"], len(model.rig.joints))
        pieces.append((part, fitted, fitted.positions_dm, fitted.normals, fitted.uv, fitted.triangles,
                       fitted.texture, (1.0, 1.0, 1.0)))

    return pieces


def _skinned_parts(a: dict, pieces: list[tuple], offset_dm: np.ndarray) -> tuple[list, list, list, list]:
    """(parts, source rows, joints, weights) of the pieces, stood on the ground by ``offset_dm``."""
    parts, sources, joints, weights = [], [], [], []
    for name, src, pos, nrm, uv, t, texture, col in pieces:
        parts.append(MeshPart(name=name, positions=frozen_array((pos + offset_dm) * METRES_PER_UNIT),
                              normals=frozen_array(nrm), uv=frozen_array(uv), triangles=frozen_array(t, np.int64),
                              texture=None if texture is None else frozen_array(texture, np.uint8),
                              base_colour=tuple(float(c) for c in col)))
        if isinstance(src, tuple):  # a garment: rows of a helper
            h, rows = src
            src, j, w = a[f"{h}_source"][rows], a[f"{h}_joints"][rows], a[f"{h}_weights"][rows]
        elif hasattr(src, "joints"):  # hair or an outfit: its own weights, blended from its anchors
            src, j, w = src.sources, src.joints, src.weights
        else:
            j, w = a["joints"][src], a["weights"][src]
        sources.append(frozen_array(src, np.int64))
        joints.append(frozen_array(j))
        weights.append(frozen_array(w, np.float32))

    return parts, sources, joints, weights


def _with_material_maps(parts: list[MeshPart], hair) -> list[MeshPart]:
    """The exporters' maps: the hair's strand coverage (an alpha mask) and the skin's detail as a
    normal map (``crowdgen.mesh.maps``)."""
    out = []
    for part in parts:
        if part.name == "hair" and hair is not None and hair.alpha is not None:
            part = replace(part, alpha=frozen_array(hair.alpha, np.uint8))
        elif part.name == "skin" and part.texture is not None:
            part = replace(part, normal_map=frozen_array(detail_normal_map(part.texture), np.uint8))
        out.append(part)
    return out


def _rest_skeleton(model: BodyModel, face_model, verts: np.ndarray, head_vertices: np.ndarray,
                   offset_dm: np.ndarray) -> skel_mod.Skeleton:
    """The rig fitted to the body with the jaw and eye joints on its head (``crowdgen.body.face_joints``)."""
    skeleton = skel_mod.fit_skeleton(model.rig, (verts + offset_dm) * METRES_PER_UNIT)
    return face_joints.face_skeleton(skeleton, face_model, head_vertices, offset_dm)


def _with_face_weights(model: BodyModel, face_model, head_vertices: np.ndarray, parts, sources, joints, weights,
                       joint_names) -> tuple[list, list]:
    """The skin's, eyes' and teeth's weights with the face joints' share (``face_joints.face_weights``)."""
    rows = np.full(model.n_vertices, -1, dtype=np.int64)
    rows[model.head_index] = np.arange(len(model.head_index))
    joints, weights = list(joints), list(weights)
    for k, part in enumerate(parts):
        if part.name in ("skin", "eyes", "teeth"):
            j, w = face_joints.face_weights(face_model, rows[sources[k]], joints[k], weights[k], joint_names,
                                            head_vertices)
            joints[k], weights[k] = frozen_array(j), frozen_array(w, np.float32)
    return joints, weights


def _posed_skeleton(skeleton: skel_mod.Skeleton, parts, joints, weights, body_params: BodyParams):
    """The rest ``skeleton`` in the body's pose with the soles back on the ground, with the posed
    heights of every part's points and how far the pose had dropped the soles (None, 0 at rest)."""
    posed_y, low = None, 0.0
    if body_params.pose != "rest":
        local = skel_mod.pose_locals(skeleton, body_params.pose)
        posed = replace(skeleton, local=local)
        mats = posed.skinning_matrices()
        posed_y = [skel_mod.skin_points(p.positions, j, w.astype(np.float64), mats)[:, 1]
                   for p, j, w in zip(parts, joints, weights)]
        low = min(y.min() for y in posed_y)
        local[0, 1, 3] -= low  # the root joint carries the whole body: soles back on the ground
        skeleton = replace(skeleton, local=local)
    return skeleton, posed_y, low


def _metrics(parts, joints, skeleton, posed_y, low: float, body_params: BodyParams, appearance) -> dict:
    """The standing height (the top of the head, not of the hair), the hair style and, seated, the
    height of the thighs' underside (what a chair must meet)."""
    metrics = {"height_m": float(max(p.positions[:, 1].max() for p in parts if p.name != "hair"))}
    if appearance is not None:
        metrics["hair"] = appearance.hair
    if body_params.pose == "sit":
        seat = [skeleton.index(n) for n in ("pelvis", "thigh_l", "thigh_r")]
        metrics["seat_height_m"] = float(min(y[np.isin(j[:, 0], seat)].min() for y, j in zip(posed_y, joints)
                                             if np.isin(j[:, 0], seat).any()) - low)
    return metrics


def build_body(macro: Macro, body_params: BodyParams, head_vertices: np.ndarray, seed: int = 0, *,
               albedo: np.ndarray | None = None, skin_tone: float = 0.5, face_model=None,
               model: BodyModel | None = None, appearance=None) -> Body:
    """One rigged, clothed character around a synthesized head.

    ``head_vertices`` (n, 3) are the head model's vertices (decimetres, from
    ``FaceModel.geometry``/``decode_geometry``), ``albedo`` (P, 3) its texture
    (then the skin part carries the face texture on a body-coloured atlas);
    ``seed`` draws what ``body_params`` leaves open (clothing colours).
    ``appearance`` (``crowdgen.face.model.appearance_for(face)``) dresses the head as
    the face renders and exports do: the skin texture gets the skin detail, lash lines,
    scalp hair and hairline and the brows baked in (``crowdgen.mesh.realistic_albedo``),
    the eyes its iris colour (``render.realism.eye_texture``), and a ``hair`` part
    carries the hair mesh of its style, skinned to the head and draped on the pose
    (``crowdgen.body.hair``); without it the head is bald and unpainted.
    """

    model = model or load_body_model()
    face_model = face_model or load_face_model()
    a = model.arrays
    head_vertices = np.asarray(head_vertices, dtype=np.float64)
    if head_vertices.shape != (len(model.head_index), 3):
        raise CrowdgenError(f"head_vertices must have shape ({len(model.head_index)}, 3), got {head_vertices.shape}")
    if not np.array_equal(face_model.arrays["base_index"], model.head_index):
        raise CrowdgenError("the face model's head cut does not match the body model's",
                            hint="rebuild both caches with the same crowdgen version")
    if appearance is not None and albedo is not None:
        albedo = realistic_albedo(face_model, albedo, appearance)
    rng = np.random.default_rng(seed)
    body_macro = replace(macro, **{k: getattr(body_params, k) for k in ("muscle", "weight")
                                   if getattr(body_params, k) is not None})
    shaped = model.shape(body_macro, body_params.height, body_params.proportions)
    verts = model.fit_head(shaped, head_vertices)
    clothing = body_params.clothing or clothing_mod.default_clothing(macro.gender, rng)
    colour = body_colour(macro, albedo, face_model, skin_tone)

    pieces = _pieces(model, face_model, verts, head_vertices, clothing, albedo, colour, appearance)
    ground = min(p[2][:, 1].min() for p in pieces)
    offset_dm = np.array([0.0, -ground, 0.0])
    hair = None
    if appearance is not None:
        hair = hair_piece(face_model, model, head_vertices, appearance)
    if hair is not None:  # last, so the other parts keep their indices
        pieces.append(("hair", hair, hair.positions_dm, hair.normals, hair.uv, hair.triangles, hair.texture,
                       (1.0, 1.0, 1.0)))
    parts, sources, joints, weights = _skinned_parts(a, pieces, offset_dm)
    parts = _with_material_maps(parts, hair)
    skeleton = _rest_skeleton(model, face_model, verts, head_vertices, offset_dm)
    joints, weights = _with_face_weights(model, face_model, head_vertices, parts, sources, joints, weights,
                                         skeleton.joints)
    skeleton, posed_y, low = _posed_skeleton(skeleton, parts, joints, weights, body_params)
    metrics = _metrics(parts, joints, skeleton, posed_y, low, body_params, appearance)
    body = Body(parts=tuple(parts), sources=tuple(sources), joints=tuple(joints), weights=tuple(weights),
                skeleton=skeleton, vertices_dm=frozen_array(verts), head_index=model.head_index,
                offset_dm=frozen_array(offset_dm), macro=macro, params=body_params, clothing=clothing,
                skin_colour=tuple(float(c) for c in colour), metrics=metrics)
    if hair is not None:  # long hair lies on the shoulders of the pose instead of through them
        body = drape_on_body(body)
    return body


def posed_bounds(body) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) corners of the body in its pose (the skinned parts; the rest mesh for ``rest``)."""
    parts = body.posed_parts() if body.params.pose != "rest" else body.parts
    points = np.concatenate([p.positions for p in parts])
    return points.min(axis=0), points.max(axis=0)
