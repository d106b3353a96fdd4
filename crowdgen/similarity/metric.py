"""Face similarity: the paper's ``Cs(I_θ, I_i) = ‖G(I_θ) − G(I_i)‖ / G_max``.

G is dlib's 128-D ResNet face descriptor (the one the impression model uses),
computed on renders with their projected landmarks.  G_max is the largest
distance from the input's descriptor to a *reference set*: the descriptors of
CG renders of 200 random faces (``random_face(model, seed)``, seeds 0–199),
shipped as ``crowdgen/data/similarity_reference.npz`` and rebuilt by
``scripts/build_similarity_reference.py``.  With it, Cs is 0 for the input
itself and about 1 for a face as far from it as the farthest random face.

Also here: a checked ``.npz`` format (plain arrays, a JSON metadata string and a
SHA-256 over both, read with ``allow_pickle=False``) and a fingerprint of a face
model's arrays, used by the shipped data files that depend on one model build.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crowdgen.checked_npz import load_checked_npz, save_checked_npz  # noqa: F401 (re-exported)
from crowdgen.datacheck import DataCheck
from crowdgen.errors import AssetError, ValueRangeError
from crowdgen.face.signature import check_data_file
from crowdgen.impression.features import extract_features

DATA_DIR = Path(__file__).resolve().parents[1] / "data"
REFERENCE_PATH = DATA_DIR / "similarity_reference.npz"
REFERENCE_FORMAT = "crowdgen-similarity-reference/1"


def model_fingerprint(model, theta_only: bool = False) -> str:
    """SHA-256 (16 hex) of a face model's arrays; ``theta_only``: just the θ (PCA) basis
    (:meth:`crowdgen.face.model.FaceModel.fingerprint`)."""
    return model.fingerprint(theta_only)


# --------------------------------------------------------------------------- metric
def identity_distance(desc_a, desc_b) -> np.ndarray | float:
    """Euclidean distance between descriptors (broadcast over leading axes).

    dlib's convention: < 0.6 is usually the same person.
    """
    a = np.asarray(desc_a, dtype=np.float64)
    b = np.asarray(desc_b, dtype=np.float64)
    if a.shape[-1] != b.shape[-1]:
        raise ValueRangeError(f"descriptor lengths differ: {a.shape[-1]} vs {b.shape[-1]}")
    d = np.linalg.norm(a - b, axis=-1)
    return float(d) if d.ndim == 0 else d


@dataclass(frozen=True)
class ReferenceSet:
    """Descriptors of the reference population, with their provenance."""

    descriptors: np.ndarray   # (N, 128)
    seeds: np.ndarray         # (N,)
    meta: dict
    #: mean offset (68, 2) of dlib's detections from the projected mesh landmarks on these
    #: renders, in the eye frame (IOD units; see crowdgen.reconstruct.fit.eye_frame), or None
    landmark_offset: np.ndarray | None = None

    def compatible_with(self, model) -> bool:
        """True if built on a face model numerically the same as ``model``."""
        return check_reference(model, self).ok

    def offset_for(self, model) -> np.ndarray | None:
        """The landmark offset if it was measured with this model's landmark vertices, else None."""
        if self.landmark_offset is None or model.landmarks is None:
            return None
        return self.landmark_offset if self.meta.get("landmarks_digest") == landmarks_digest(model) else None


def landmarks_digest(model) -> str:
    """SHA-256 (16 hex) of the model's 68 + 5 landmark vertex indices."""
    lm = model.landmarks
    return hashlib.sha256(np.concatenate([lm.ibug68, lm.five]).astype(np.int64).tobytes()).hexdigest()[:16]


REFERENCE_FIX = "python scripts/build_similarity_reference.py"
REFERENCE_EFFECT = "identity distances are scaled by a reference set of another face model"


def check_reference(model, reference: ReferenceSet | None = None, path=None) -> DataCheck:
    """Whether the similarity reference set (shipped, or ``reference``) can be used with ``model``."""
    path = path or REFERENCE_PATH
    return check_data_file(model, "similarity reference", path, lambda: (reference or load_reference(path)).meta,
                           REFERENCE_FIX, REFERENCE_EFFECT)


def load_reference(path: str | os.PathLike | None = None) -> ReferenceSet:
    """The shipped reference set (or one at ``path``); :class:`AssetError` if missing or corrupt."""
    arrs, meta = load_checked_npz(path or REFERENCE_PATH, REFERENCE_FORMAT, "similarity reference set")
    desc = np.asarray(arrs.get("descriptors"), dtype=np.float64)
    if desc.ndim != 2 or desc.shape[1] != 128 or len(desc) < 2:
        raise AssetError(f"similarity reference set needs (N≥2, 128) descriptors, got {desc.shape}",
                         where=str(path or REFERENCE_PATH))
    off = arrs.get("landmark_offset")
    if off is not None and off.shape != (68, 2):
        raise AssetError(f"landmark_offset must be (68, 2), got {off.shape}", where=str(path or REFERENCE_PATH))
    return ReferenceSet(desc, np.asarray(arrs.get("seeds", np.arange(len(desc)))), meta,
                        None if off is None else np.asarray(off, dtype=np.float64))


class SimilarityCost:
    """``Cs(x) = ‖G(x) − G(I_i)‖ / G_max`` for one input face I_i.

    ``input_descriptor`` is G(I_i); ``reference`` a :class:`ReferenceSet`, an (N, 128)
    array, or None for the shipped set.  ``g_max`` is the largest distance from the
    input to the reference descriptors.
    """

    def __init__(self, input_descriptor, reference: ReferenceSet | np.ndarray | None = None):
        self.target = np.asarray(input_descriptor, dtype=np.float64)
        if self.target.shape != (128,) or not np.isfinite(self.target).all():
            raise ValueRangeError(f"input descriptor must be 128 finite values, got shape {self.target.shape}")
        ref = load_reference() if reference is None else reference
        ref_desc = ref.descriptors if isinstance(ref, ReferenceSet) else np.asarray(ref, dtype=np.float64)
        d = identity_distance(ref_desc, self.target)
        self.g_max = float(np.max(d))
        if not self.g_max > 0:
            raise ValueRangeError("G_max is 0: the reference set holds only the input's descriptor")

    def distance(self, descriptor) -> np.ndarray | float:
        """Raw ‖G(x) − G(I_i)‖."""
        return identity_distance(descriptor, self.target)

    def __call__(self, descriptor) -> np.ndarray | float:
        """Cs of one descriptor (float) or of an (N, 128) stack ((N,) array)."""
        return self.distance(descriptor) / self.g_max

    @classmethod
    def for_image(cls, image: np.ndarray, landmarks68=None, reference=None, path: str | None = None
                  ) -> "SimilarityCost":
        """Cs towards a photo or render (detection unless ``landmarks68`` are given)."""

        return cls(extract_features(image, landmarks68=landmarks68, path=path).descriptor, reference)
