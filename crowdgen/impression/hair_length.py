"""How long a photographed person's hair is: OMI's *long-haired* rating read from the face features.

A ridge regression of the mean human rating "long-haired" (0–100) on the same features as the
impression model (the dlib descriptor and the landmark geometry), fitted on the OMI training
faces by ``scripts/build_hair_length.py``. A reconstruction uses it to give the parametric face
the photo's hair length (``crowdgen.face.hair.choose_style(..., length=...)``): without it the
style follows the gender alone, and the 37 % of OMI's women rated short-haired came back with
long hair.

The file ``crowdgen/data/hair_length.npz`` is derived from One Million Impressions and is
therefore **CC BY-NC-SA 4.0** (``hair_length.LICENSE.txt``).
"""
from __future__ import annotations

import functools
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from crowdgen.checked_npz import load_checked_npz, save_checked_npz
from crowdgen.impression.model import LICENSE, feature_matrix, ridge_loo

FORMAT = "crowdgen-hair-length/1"
DEFAULT_PATH = Path(__file__).resolve().parents[1] / "data" / "hair_length.npz"
#: Ratings above this read as long hair (OMI's scale is 0–100; 63 % of its women are above it).
LONG_ABOVE = 50.0


def length_of(rating: float) -> str:
    """The hair length of a long-haired rating: ``"long"`` above :data:`LONG_ABOVE`, else ``"short"``."""
    return "long" if rating > LONG_ABOVE else "short"


@dataclass(frozen=True)
class HairLengthReader:
    """``rating = clip(((x - mean) / std) · w + b, 0, 100)`` over the impression features ``x``."""

    feature_mean: np.ndarray
    feature_std: np.ndarray
    w: np.ndarray
    b: float
    meta: dict = field(default_factory=dict)

    def rating(self, features) -> float | np.ndarray:
        """The predicted long-haired rating (0–100) of one face's features (a float) or several."""
        X, single = feature_matrix(features)
        pred = np.clip((X - self.feature_mean) / self.feature_std @ self.w + self.b, 0.0, 100.0)
        return float(pred[0]) if single else pred

    def length(self, features) -> str:
        """``"long"`` or ``"short"``, the length a hair style should have for this face."""
        return length_of(self.rating(features))

    def save(self, path: str | os.PathLike) -> Path:
        meta = dict(self.meta, format=FORMAT, licence=LICENSE)
        return save_checked_npz(path, {"feature_mean": self.feature_mean, "feature_std": self.feature_std,
                                       "w": self.w, "b": np.float64(self.b)}, meta)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "HairLengthReader":
        arrs, meta = load_checked_npz(path, FORMAT, what="hair-length reader")
        return cls(arrs["feature_mean"], arrs["feature_std"], arrs["w"], float(arrs["b"]), meta)


def fit_hair_length(X: np.ndarray, rating: np.ndarray, alphas: np.ndarray, meta: dict | None = None
                    ) -> tuple[HairLengthReader, np.ndarray]:
    """(the reader fitted on features ``X`` (N, F) and ratings (N,), its leave-one-out predictions);
    the ridge penalty is the one with the smallest leave-one-out error."""
    X = np.asarray(X, dtype=np.float64)
    mean, std = X.mean(axis=0), X.std(axis=0)
    std = np.where(std > 1e-12, std, 1.0)
    W, b, alpha, loo = ridge_loo((X - mean) / std, np.asarray(rating, dtype=np.float64)[:, None], alphas)
    info = dict(meta or {}, alpha=float(alpha[0]), n_faces=int(len(X)))
    return HairLengthReader(mean, std, W[0], float(b[0]), info), np.clip(loo[:, 0], 0.0, 100.0)


@functools.lru_cache(maxsize=2)
def load_hair_length_reader(path: str | os.PathLike | None = None) -> HairLengthReader:
    """The shipped reader (or the one at ``path``), cached; :class:`~crowdgen.errors.AssetError` if missing
    or damaged."""
    return HairLengthReader.load(DEFAULT_PATH if path is None else path)
