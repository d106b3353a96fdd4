"""The numerical identity of a face model: a version id plus probe values checked within a tolerance.

The face model is rebuilt on every machine (``crowdgen model build``). Its PCA bases come out
of BLAS and LAPACK, so another CPU, BLAS or thread count changes their last bits (measured:
one float32 ulp, ≤ 2·10⁻⁸, between 1 and 2 OpenBLAS threads), and a hash of the bytes differs
although the model is, for every use, the same. The data files built on a model (priors,
similarity reference, CG calibration, default edits) hold θ coordinates or statistics of renders,
which such noise does not change.

So a model is identified by what it computes, not by its bytes: the shipped signature
(``crowdgen/data/face_model_signature.json``, written by ``scripts/build_model_signature.py``)
holds a version id, an exact digest of the integer topology (triangles, regions, texel layout)
and the values of fixed probes:

* θ of four fixed probe faces (macro identities with geometry and texture attributes), which
  runs the whole encode path (macro targets, attribute targets, texture layers, PCA mean,
  basis and standard deviations);
* the decode of two fixed θ at fixed vertices and texels (the other direction).

A model *matches* the signature when the topology digest is equal and every probe agrees
within :data:`THETA_ATOL` (θ is in population standard deviations) and :data:`DECODE_ATOL`.
Data files record the id they were built on (``face_model`` in their metadata); a file is
usable when its id is the shipped one and this machine's model matches the signature.
``docs/architecture.md`` says why this, and not shipping the 29 MB basis, was chosen.
"""
from __future__ import annotations

import hashlib
import json
import weakref
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from crowdgen.datacheck import DataCheck
from crowdgen.errors import AssetError, CrowdgenError
from crowdgen.face.landmarks import LANDMARK_FILE
from crowdgen.face.macro import Macro
from crowdgen.face.model import Face, FaceModel

SIGNATURE_PATH = Path(__file__).resolve().parents[1] / "data" / "face_model_signature.json"
SIGNATURE_FORMAT = "crowdgen-face-model-signature/1"
#: Largest |Δθ| (population SDs) between a model and the signature. Builds on different BLAS and
#: thread counts agree to 7·10⁻⁵ (the largest differences sit on components whose SD is 10⁻⁴ of
#: the region's first); a real change of the model moves θ by O(1).
THETA_ATOL = 2e-3
#: Largest difference of decoded vertices (dm) and albedo (0…1) at the probe points.
DECODE_ATOL = 1e-4
REBUILD_HINT = "crowdgen model build --force"

_PROBE_MACROS = (
    Macro(gender=1.0, age=0.6, african=0.0, asian=0.0, caucasian=1.0),
    Macro(gender=0.0, age=0.45, african=0.0, asian=1.0, caucasian=0.0),
    Macro(gender=0.8, age=0.85, african=1.0, asian=0.0, caucasian=0.0, muscle=0.6, weight=0.4),
    Macro(gender=0.2, age=0.7, african=0.3, asian=0.2, caucasian=0.5, muscle=0.4, weight=0.6),
)
_PROBE_POINTS = 256


@dataclass(frozen=True)
class ModelSignature:
    id: str
    topology: str               # SHA-256 (16 hex) of the integer layout
    probe_theta: np.ndarray     # (4, D)
    probe_vertices: np.ndarray  # (2, K, 3) decoded at the probe vertices
    probe_texels: np.ndarray    # (2, K, 3)
    appearance: str = "procedural"  # the skin of the model (files before the photo skin: procedural)

    def to_json(self) -> dict:
        return {"format": SIGNATURE_FORMAT, "id": self.id, "topology": self.topology, "appearance": self.appearance,
                "theta_atol": THETA_ATOL, "decode_atol": DECODE_ATOL,
                "probe_theta": np.round(self.probe_theta, 7).tolist(),
                "probe_vertices": np.round(self.probe_vertices, 8).tolist(),
                "probe_texels": np.round(self.probe_texels, 8).tolist()}


def topology_digest(model: FaceModel) -> str:
    """SHA-256 (16 hex) of the model's integer layout: exact on every machine."""
    h = hashlib.sha256()
    for name in ("base_index", "triangles", "triangle_uv", "part", "region", "texel_flat", "texel_region"):
        a = np.ascontiguousarray(model.arrays[name], dtype=np.int64)
        h.update(f"{name}{a.shape}".encode() + a.tobytes())
    h.update(repr((model.theta_size, model.texture_size, model.base_attribute_names)).encode())
    return h.hexdigest()[:16]


def probe_faces(model: FaceModel) -> list[Face]:
    """Four fixed faces, each with 8 attributes (geometry and texture) drawn with a fixed seed."""
    rng = np.random.default_rng(20261216)
    names = model.base_attribute_names
    faces = []
    for i, macro in enumerate(_PROBE_MACROS):
        chosen = rng.choice(len(names), size=8, replace=False)
        attrs = {names[j]: float(np.round(rng.uniform(-0.6, 0.6), 3)) for j in sorted(chosen)}
        faces.append(Face(macro, skin_tone=0.2 + 0.2 * i, attributes=attrs))
    return faces


def compute_signature(model: FaceModel) -> ModelSignature:
    """The probe values of ``model`` (id left empty; :func:`signature_id` names them)."""
    theta = np.stack([model.encode_face(f) for f in probe_faces(model)])
    rng = np.random.default_rng(7)
    vi = np.sort(rng.choice(len(model.v0), size=min(_PROBE_POINTS, len(model.v0)), replace=False))
    ti = np.sort(rng.choice(model.texel_map.n_texels, size=_PROBE_POINTS, replace=False))
    verts, texels = [], []
    for _ in range(2):
        th = rng.standard_normal(model.theta_size)
        v, t = model.decode(th)
        verts.append(v[vi])
        texels.append(t[ti])
    return ModelSignature("", topology_digest(model), theta, np.stack(verts), np.stack(texels), model.appearance)


def signature_id(sig: ModelSignature, version: int) -> str:
    """A readable id: version, topology and a digest of the θ probes at 10⁻² (a label, never recomputed)."""
    coarse = hashlib.sha256(np.round(sig.probe_theta, 2).astype(np.float32).tobytes()).hexdigest()[:8]
    return f"hm08-v{version}-{sig.topology[:6]}-{coarse}"


@lru_cache(maxsize=4)
def load_signature(path: str | None = None) -> ModelSignature:
    """The shipped signature; :class:`AssetError` when missing or malformed."""
    p = Path(path) if path else SIGNATURE_PATH
    try:
        data = json.loads(p.read_text())
        if data.get("format") != SIGNATURE_FORMAT:
            raise ValueError(f"format {data.get('format')!r}, expected {SIGNATURE_FORMAT!r}")
        sig = ModelSignature(str(data["id"]), str(data["topology"]),
                             np.asarray(data["probe_theta"], dtype=np.float64),
                             np.asarray(data["probe_vertices"], dtype=np.float64),
                             np.asarray(data["probe_texels"], dtype=np.float64),
                             str(data.get("appearance", "procedural")))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise AssetError(f"cannot read the face-model signature: {exc}", where=str(p),
                         hint="restore it from git (git checkout -- crowdgen/data/face_model_signature.json)") from None
    if sig.probe_theta.ndim != 2 or sig.probe_vertices.shape[1:] != (_PROBE_POINTS, 3):
        raise AssetError("face-model signature has malformed probe arrays", where=str(p))
    return sig


def compare(model_sig: ModelSignature, ref: ModelSignature) -> str:
    """'' when the two agree within tolerance, else what differs."""
    if model_sig.topology != ref.topology:
        return f"its topology {model_sig.topology} differs from the signature's {ref.topology}"
    if model_sig.appearance != ref.appearance:
        return f"its skin is {model_sig.appearance!r}, the data files were built for {ref.appearance!r}"
    if model_sig.probe_theta.shape != ref.probe_theta.shape:
        return f"its θ has {model_sig.probe_theta.shape[1]} values, the signature's {ref.probe_theta.shape[1]}"
    d_theta = float(np.abs(model_sig.probe_theta - ref.probe_theta).max())
    d_v = float(np.abs(model_sig.probe_vertices - ref.probe_vertices).max())
    d_t = float(np.abs(model_sig.probe_texels - ref.probe_texels).max())
    if d_theta > THETA_ATOL or max(d_v, d_t) > DECODE_ATOL:
        return (f"its probes differ from the signature's (max |Δθ| {d_theta:.2g} > {THETA_ATOL:g} or "
                f"decode {max(d_v, d_t):.2g} > {DECODE_ATOL:g})")
    return ""


_MATCH: "weakref.WeakKeyDictionary[FaceModel, str]" = weakref.WeakKeyDictionary()


def mismatch(model: FaceModel) -> str:
    """'' when ``model`` matches the shipped signature, else why not (computed once per model, ~0.1 s)."""
    if model not in _MATCH:
        try:
            _MATCH[model] = compare(compute_signature(model), load_signature())
        except AssetError as exc:
            _MATCH[model] = exc.message
    return _MATCH[model]


def model_id(model: FaceModel) -> str | None:
    """The shipped signature's id when ``model`` matches it, else None."""
    return None if mismatch(model) else load_signature().id


def require_model_id(model: FaceModel) -> str:
    """The id a data-building script records; refuses a model that does not match the signature."""
    why = mismatch(model)
    if why:
        raise AssetError(f"the face model does not match the shipped signature: {why}",
                         where=str(SIGNATURE_PATH),
                         hint="after a deliberate change of the face model, run scripts/build_model_signature.py "
                              "and then rebuild every derived data file (docs/architecture.md gives the order)")
    return load_signature().id


def check_built_on(model: FaceModel, recorded: str | None, name: str, path, fix: str, effect: str = ""
                   ) -> DataCheck:
    """Whether a data file that records face-model id ``recorded`` can be used with ``model``."""
    why = mismatch(model)
    if why and model.appearance != load_signature().appearance:
        return DataCheck(name, str(path), False, f"this face model's skin is {model.appearance!r}, the shipped data "
                         f"files were built for {load_signature().appearance!r}",
                         f"use the {load_signature().appearance!r} skin (crowdgen --appearance), or rebuild the "
                         "data files on this one (docs/architecture.md gives the order)", effect)
    if why:
        return DataCheck(name, str(path), False, f"this machine's face model does not match the shipped one ({why})",
                         f"{REBUILD_HINT}; if that does not help, run `crowdgen doctor` and report it", effect)
    expected = load_signature().id
    if not recorded:
        return DataCheck(name, str(path), False, "it records no face-model id", fix, effect)
    if recorded != expected:
        return DataCheck(name, str(path), False, f"built on face model {recorded}, this build is {expected}",
                         fix, effect)
    return DataCheck(name, str(path), True)


def check_data_file(model: FaceModel, name: str, path, read_meta, fix: str, effect: str = "") -> DataCheck:
    """:func:`check_built_on` for a file whose metadata ``read_meta()`` returns; a file that cannot be
    read (any :class:`CrowdgenError`) is unusable for that reason."""
    try:
        meta = read_meta()
    except CrowdgenError as exc:
        return DataCheck(name, str(path), False, exc.message, fix, effect)
    return check_built_on(model, meta.get("face_model"), name, path, fix, effect)


LANDMARKS_FIX = "python scripts/fit_landmarks.py"


def check_landmarks(model: FaceModel) -> DataCheck:
    """Whether the landmark vertices were fitted on this model's topology (an exact check: indices)."""
    path = SIGNATURE_PATH.with_name(LANDMARK_FILE)
    effect = "renders have no landmarks: impression and identity scores cannot be computed"
    try:
        landmarks = model.landmarks
    except AssetError as exc:
        return DataCheck("landmarks", str(path), False, exc.message, LANDMARKS_FIX, effect)
    if landmarks is None:
        return DataCheck("landmarks", str(path), False, "the file is missing", LANDMARKS_FIX, effect)
    recorded = landmarks.meta.get("topology")
    if recorded != topology_digest(model):
        problem = (f"fitted on topology {recorded}, this model's is {topology_digest(model)}" if recorded
                   else "it records no topology digest")
        return DataCheck("landmarks", str(path), False, problem, LANDMARKS_FIX, effect)
    if int(np.max(landmarks.ibug68)) >= len(model.v0):
        return DataCheck("landmarks", str(path), False, "vertex indices beyond the mesh", LANDMARKS_FIX, effect)
    return DataCheck("landmarks", str(path), True)


__all__ = ["DECODE_ATOL", "SIGNATURE_PATH", "THETA_ATOL", "ModelSignature", "check_built_on", "check_data_file",
           "check_landmarks",
           "compare", "compute_signature", "load_signature", "mismatch", "model_id", "probe_faces", "require_model_id",
           "topology_digest"]
