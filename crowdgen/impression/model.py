"""Impression model: standardised face features → 8 impression probabilities.

Every type head is linear in the standardised features and yields a score ``s``;
its two logits are ``x = [s/2, -s/2]`` (x1 = "is the type", x2 = "is not"), so
``p = softmax(x)[0] = sigmoid(s)``, the paper's cost is ``Cp = 1 - p`` and the
continuous score used for Pearson r is ``x1 - x2 = s``.  Ridge regressors on the
same features predict the OMI attributes the types use, plus gender and age
(OMI 0-100 scales).  Inference is plain numpy, batched over faces.

Files are a single ``.npz`` (read with ``allow_pickle=False``): numeric arrays, a
JSON metadata string and a SHA-256 over both, checked on load.  Never pickle.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from crowdgen.checked_npz import load_checked_npz, save_checked_npz
from crowdgen.errors import AssetError
from crowdgen.impression.features import DESCRIPTOR_DIM, FaceFeatures
from crowdgen.impression.geometry import GEOMETRY_FEATURE_NAMES
from crowdgen.impression.labels import IMPRESSION_TYPES, PREDICTED_ATTRIBUTES

FORMAT = "crowdgen-impression-model/1"
LICENSE = ("CC BY-NC-SA 4.0: derived from the One Million Impressions data "
           "(Peterson et al. 2022); non-commercial, share-alike")
FEATURE_NAMES: tuple[str, ...] = tuple(f"desc_{i:03d}" for i in range(DESCRIPTOR_DIM)) + GEOMETRY_FEATURE_NAMES
N_FEATURES = len(FEATURE_NAMES)
#: Feature sets: LM-R (landmark geometry), CNN-R (dlib CNN descriptor), both.
FEATURE_SETS: dict[str, np.ndarray] = {
    "geometry": np.arange(DESCRIPTOR_DIM, N_FEATURES),
    "descriptor": np.arange(DESCRIPTOR_DIM),
    "both": np.arange(N_FEATURES),
}
FEATURE_SET_LABELS = {"geometry": "LM-R", "descriptor": "CNN-R", "both": "both"}
_ARRAYS = ("feature_index", "feature_mean", "feature_std", "type_w", "type_b",
           "attr_w", "attr_b", "train_image_hash")


def softmax(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Numerically stable softmax."""
    e = np.exp(x - np.max(x, axis=axis, keepdims=True))
    return e / e.sum(axis=axis, keepdims=True)


def cost_from_logits(logits: np.ndarray) -> np.ndarray:
    """The paper's impression cost ``Cp = 1 - softmax(x)[0]`` over the last axis."""
    return 1.0 - softmax(np.asarray(logits, dtype=np.float64))[..., 0]


def feature_matrix(features) -> tuple[np.ndarray, bool]:
    """(N, F_all) matrix from FaceFeatures, a sequence of them, or an array; and 'single'."""
    if isinstance(features, FaceFeatures):
        return features.vector[None], True
    if isinstance(features, np.ndarray):
        X = np.asarray(features, dtype=np.float64)
        single = X.ndim == 1
        X = X[None] if single else X
    else:
        X, single = np.stack([f.vector for f in features]).astype(np.float64), False
    if X.ndim != 2 or X.shape[1] != N_FEATURES:
        raise ValueError(f"expected feature vectors of length {N_FEATURES}, got shape {X.shape}")
    return X, single


# --------------------------------------------------------------------------- fitting
def standardise_fit(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Column means and (floored) standard deviations."""
    mean = X.mean(0)
    return mean, np.maximum(X.std(0), 1e-8)


def ridge_loo(Xs: np.ndarray, Y: np.ndarray, alphas: np.ndarray):
    """Ridge on centred features with intercept; alpha per target by leave-one-out MSE.

    Returns (W (T,F), b (T,), alpha (T,), loo predictions (n,T)).
    """
    n = Xs.shape[0]
    Xc = Xs - Xs.mean(0)
    y_mean = Y.mean(0)
    U, s, Vt = np.linalg.svd(Xc, full_matrices=False)
    f = s**2 / (s**2 + alphas[:, None])                      # (G, k)
    uty = U.T @ (Y - y_mean)                                 # (k, T)
    fitted = np.einsum("nk,gk,kt->gnt", U, f, uty) + y_mean  # (G, n, T)
    h = 1.0 / n + np.einsum("nk,gk->gn", U**2, f)            # (G, n)
    loo = Y - (Y - fitted) / (1.0 - h)[:, :, None]
    best = np.argmin(((Y - loo) ** 2).mean(1), axis=0)       # (T,)
    coef = Vt.T @ ((s / (s**2 + alphas[best][:, None])).T * uty)  # (F, T)
    b = y_mean - Xs.mean(0) @ coef
    return coef.T, b, alphas[best], loo[best, :, np.arange(Y.shape[1])].T


def logistic_fit(X: np.ndarray, y: np.ndarray, lam: float, iters: int = 50) -> tuple[np.ndarray, float]:
    """L2-penalised logistic regression (unpenalised intercept) by damped Newton."""
    n, F = X.shape
    A = np.hstack([X, np.ones((n, 1))])
    w = np.zeros(F + 1)
    pen = np.full(F + 1, lam)
    pen[-1] = 0.0

    def objective(v):
        z = A @ v
        return np.logaddexp(0, z).sum() - y @ z + 0.5 * (pen * v * v).sum()

    obj = objective(w)
    for _ in range(iters):
        p = 1.0 / (1.0 + np.exp(-(A @ w)))
        grad = A.T @ (p - y) + pen * w
        H = (A * (p * (1 - p))[:, None]).T @ A + np.diag(pen + 1e-9)
        step = np.linalg.solve(H, grad)
        t = 1.0
        while t > 1e-4 and (c_obj := objective(w - t * step)) > obj:
            t *= 0.5
        if c_obj > obj:
            break
        w, done, obj = w - t * step, obj - c_obj < 1e-10 * max(1.0, abs(obj)), c_obj
        if done:
            break
    return w[:-1], float(w[-1])


def log_loss(y: np.ndarray, z: np.ndarray) -> float:
    """Mean binary cross-entropy of logits ``z``."""
    return float(np.mean(np.logaddexp(0, z) - y * z))


def kfold_indices(n: int, k: int, seed: int) -> list[np.ndarray]:
    """k disjoint test index sets from a seeded permutation."""
    return np.array_split(np.random.default_rng(seed).permutation(n), k)


# --------------------------------------------------------------------------- model
@dataclass
class ImpressionModel:
    """Fitted impression model (see module docstring)."""

    feature_index: np.ndarray
    feature_mean: np.ndarray
    feature_std: np.ndarray
    type_w: np.ndarray            # (8, F)
    type_b: np.ndarray            # (8,)
    attr_w: np.ndarray            # (A, F)
    attr_b: np.ndarray            # (A,)
    train_image_hash: np.ndarray = field(default_factory=lambda: np.zeros(0, np.uint64))
    meta: dict = field(default_factory=dict)

    types: tuple[str, ...] = IMPRESSION_TYPES

    @property
    def attributes(self) -> tuple[str, ...]:
        return tuple(self.meta.get("attributes", PREDICTED_ATTRIBUTES))

    # ----------------------------------------------------------- inference
    def _standardised(self, features) -> tuple[np.ndarray, bool]:
        X, single = feature_matrix(features)
        return (X[:, self.feature_index] - self.feature_mean) / self.feature_std, single

    def type_scores(self, features) -> np.ndarray:
        """(N, 8) continuous scores ``s = x1 - x2`` (or (8,) for one face)."""
        Xs, single = self._standardised(features)
        s = Xs @ self.type_w.T + self.type_b
        return s[0] if single else s

    def logits(self, features) -> np.ndarray:
        """(N, 8, 2) logits [x1 "is type", x2 "is not"]."""
        s = np.asarray(self.type_scores(features))
        return np.stack([0.5 * s, -0.5 * s], axis=-1)

    def probabilities(self, features) -> np.ndarray:
        """(N, 8) probability of each type, ``softmax(x)[0]``."""
        return softmax(self.logits(features))[..., 0]

    def _as_dict(self, arr: np.ndarray, names: Sequence[str]) -> dict:
        arr = np.asarray(arr)
        return {n: (float(arr[..., i]) if arr.ndim == 1 else arr[:, i].copy()) for i, n in enumerate(names)}

    def probability(self, features) -> dict:
        """type → probability (float for one face, (N,) array for several)."""
        return self._as_dict(self.probabilities(features), self.types)

    def cost(self, features) -> dict:
        """type → paper cost ``Cp = 1 - p``."""
        return self._as_dict(1.0 - self.probabilities(features), self.types)

    def score(self, features) -> dict:
        """type → continuous score ``x1 - x2``."""
        return self._as_dict(self.type_scores(features), self.types)

    def predict_attributes(self, features) -> dict:
        """OMI attribute → predicted mean rating (0-100), incl. ``gender`` and ``age``."""
        Xs, single = self._standardised(features)
        pred = np.clip(Xs @ self.attr_w.T + self.attr_b, 0.0, 100.0)
        return self._as_dict(pred[0] if single else pred, self.attributes)

    # ----------------------------------------------------------- IO
    def _arrays(self) -> dict[str, np.ndarray]:
        arrs = {
            "feature_index": np.asarray(self.feature_index, dtype=np.int64),
            "feature_mean": np.asarray(self.feature_mean, dtype=np.float64),
            "feature_std": np.asarray(self.feature_std, dtype=np.float64),
            "type_w": np.asarray(self.type_w, dtype=np.float64),
            "type_b": np.asarray(self.type_b, dtype=np.float64),
            "attr_w": np.asarray(self.attr_w, dtype=np.float64),
            "attr_b": np.asarray(self.attr_b, dtype=np.float64),
            "train_image_hash": np.asarray(self.train_image_hash, dtype=np.uint64),
        }
        meta = dict(self.meta, format=FORMAT, types=list(self.types), licence=LICENSE)
        arrs["meta"] = np.array(json.dumps(meta, sort_keys=True))
        return arrs

    def save(self, path: str | os.PathLike) -> Path:
        """Write the model as a deterministic checked ``.npz`` (same model → same bytes)."""
        arrs = self._arrays()
        meta = json.loads(str(arrs.pop("meta")))
        return save_checked_npz(path, arrs, meta)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ImpressionModel":
        """Read a model written by :meth:`save`; :class:`AssetError` if missing or corrupt."""
        arrs, meta = load_checked_npz(path, what="impression model")
        missing = [k for k in _ARRAYS if k not in arrs]
        if meta.get("format") != FORMAT or missing:
            raise AssetError(f"not a {FORMAT} file", where=str(path))
        types = tuple(meta.get("types", IMPRESSION_TYPES))
        return cls(**{k: arrs[k] for k in _ARRAYS}, meta=meta, types=types)
