"""The validator's model: per-block PCA + RBF kernel ridge regression on the 8 type scores.

Feature blocks (:mod:`crowdgen.validation.features`) are each reduced by a PCA
fitted on the training faces and scaled to unit total variance times a block
weight; one RBF kernel over the concatenation feeds kernel ridge regression
with one γ (mean leave-one-out error over the types) and one α per type, both
chosen by closed-form leave-one-out CV on the training faces only.

:class:`Validator` reads images and answers in *validator SD units*: ``(prediction
− mean) / SD`` with the mean and SD of the validator's own out-of-fold predictions
over the 804 OMI photographs, so +1.0 is one SD of what it says about that
photographed population.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np

from crowdgen.checked_npz import load_checked_npz, save_checked_npz
from crowdgen.errors import AssetError, ValueRangeError
from crowdgen.impression.labels import IMPRESSION_TYPES
from crowdgen.validation import features as F

FORMAT = "crowdgen.impression_validator/1"
DEFAULT_PATH = Path(__file__).resolve().parents[1] / "data" / "impression_validator.npz"
LICENCE = ("CC BY-NC-SA 4.0: derived from the One Million Impressions data (Peterson et al. 2022); "
           "non-commercial, share-alike")
#: Default PCA dimensions and weights per block (chosen by 5-fold CV, see docs/validation.md).
DEFAULT_CONFIG = {"dims": {"hog": 60, "lbp": 40, "colour": 12, "shape": 40},
                  "weights": {"hog": 1.0, "lbp": 1.0, "colour": 0.5, "shape": 3.0},
                  "standardise": ["colour"]}
GAMMA_FACTORS = np.array([0.125, 0.25, 0.5, 1.0, 2.0])
ALPHAS = np.logspace(-3, 1, 17)


# --------------------------------------------------------------------------- pure maths
def kfold(n: int, k: int, seed: int) -> list[np.ndarray]:
    """K test-index folds of a fixed seeded permutation."""
    perm = np.random.default_rng(seed).permutation(n)
    return [np.sort(f) for f in np.array_split(perm, k)]


def stack_blocks(rows: Iterable[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Per-image block dicts -> block name -> (N, D) matrix."""
    rows = list(rows)
    return {b: np.stack([r[b] for r in rows]).astype(np.float64) for b in F.BLOCKS}


def shape_block(raw_shape: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(N, 136) raw landmarks -> Procrustes-aligned (N, 136) coordinates."""
    return F.procrustes(raw_shape.reshape(-1, 68, 2), reference).reshape(len(raw_shape), -1)


def sq_dists(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """(len A, len B) squared Euclidean distances."""
    d = (A ** 2).sum(1)[:, None] + (B ** 2).sum(1)[None, :] - 2 * A @ B.T
    return np.maximum(d, 0.0)


def krr_loo(K: np.ndarray, Yc: np.ndarray, alphas: np.ndarray) -> np.ndarray:
    """(len alphas, T) leave-one-out MSE of kernel ridge on centred targets ``Yc`` (N, T)."""
    s, U = np.linalg.eigh(K)
    s = np.maximum(s, 0.0)
    UtY = U.T @ Yc
    out = np.empty((len(alphas), Yc.shape[1]))
    for i, a in enumerate(alphas):
        f = s / (s + a)
        fit = U @ (f[:, None] * UtY)
        lev = (U ** 2) @ f
        out[i] = (((Yc - fit) / (1.0 - lev)[:, None]) ** 2).mean(0)
    return out


@dataclass
class ValidatorModel:
    """Everything needed to turn raw feature blocks into the 8 raw type predictions."""

    arrays: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)

    # ---------------------------------------------------------------- fitting
    @classmethod
    def fit(cls, blocks: dict[str, np.ndarray], Y: np.ndarray, config: dict | None = None) -> "ValidatorModel":
        """Fit on raw blocks (:func:`stack_blocks`) and (N, 8) target scores."""
        cfg = config or DEFAULT_CONFIG
        Y = np.asarray(Y, dtype=np.float64)
        ref = F.mean_shape(blocks["shape"].reshape(-1, 68, 2))
        arrays: dict[str, np.ndarray] = {"reference_shape": ref}
        for b in F.BLOCKS:
            w = float(cfg["weights"].get(b, 0.0))
            if w <= 0:
                continue
            X = shape_block(blocks[b], ref) if b == "shape" else blocks[b]
            mean = X.mean(0)
            sd = X.std(0) + 1e-9 if b in cfg["standardise"] else np.ones(X.shape[1])
            Xs = (X - mean) / sd
            k = min(int(cfg["dims"][b]), *Xs.shape)
            _, sv, vt = np.linalg.svd(Xs, full_matrices=False)
            comps = vt[:k] * np.sign(vt[np.arange(k), np.abs(vt[:k]).argmax(1)])[:, None]  # largest entry > 0
            total = np.sqrt((sv[:k] ** 2).sum() / len(Xs))
            arrays[f"{b}_mean"] = mean.astype(np.float32)
            arrays[f"{b}_sd"] = sd.astype(np.float32)
            arrays[f"{b}_components"] = (comps * (w / total)).astype(np.float32)
        model = cls(arrays, {"format": FORMAT, "feature_version": F.FEATURE_VERSION, "config": cfg,
                             "types": list(IMPRESSION_TYPES)})
        Z = model.embed(blocks)
        D = sq_dists(Z, Z)
        med = float(np.median(D[np.triu_indices(len(Z), 1)]))
        yc_mean = Y.mean(0)
        Yc = Y - yc_mean
        best = None
        for g in GAMMA_FACTORS:
            loo = krr_loo(np.exp(-(g / med) * D), Yc, ALPHAS) / Yc.var(0)
            score = loo.min(0).mean()
            if best is None or score < best[0]:
                best = (score, g / med, ALPHAS[np.argmin(loo, 0)], loo.min(0))
        _, gamma, alpha, loo_nmse = best
        s, U = np.linalg.eigh(np.exp(-gamma * D))
        s = np.maximum(s, 0.0)
        dual = np.stack([U @ ((U.T @ Yc[:, t]) / (s + alpha[t])) for t in range(Y.shape[1])], 1)
        arrays.update(train_z=Z.astype(np.float32), dual=dual, y_mean=yc_mean, gamma=np.array(gamma),
                      alpha=np.asarray(alpha, dtype=np.float64))
        model.meta["hyperparameters"] = {"gamma": gamma, "gamma_factor_of_median": float(gamma * med),
                                         "alpha": [float(a) for a in alpha],
                                         "loo_normalised_mse": [float(x) for x in loo_nmse]}
        return model

    # ---------------------------------------------------------------- applying
    def embed(self, blocks: dict[str, np.ndarray]) -> np.ndarray:
        """Raw blocks -> (N, d) kernel coordinates (float32-rounded, so saved models agree exactly)."""
        a = self.arrays
        parts = []
        for b in F.BLOCKS:
            if f"{b}_components" not in a:
                continue
            X = shape_block(blocks[b], a["reference_shape"]) if b == "shape" else np.asarray(blocks[b], np.float64)
            Xs = (X - a[f"{b}_mean"].astype(np.float64)) / a[f"{b}_sd"].astype(np.float64)
            parts.append(Xs @ a[f"{b}_components"].astype(np.float64).T)
        return np.hstack(parts).astype(np.float32).astype(np.float64)

    def predict(self, blocks: dict[str, np.ndarray]) -> np.ndarray:
        """(N, 8) raw type-score predictions (human combined-score units)."""
        a = self.arrays
        K = np.exp(-float(a["gamma"]) * sq_dists(self.embed(blocks), a["train_z"].astype(np.float64)))
        return a["y_mean"] + K @ a["dual"]

    # ---------------------------------------------------------------- files
    def save(self, path: str | os.PathLike) -> Path:
        return save_checked_npz(path, self.arrays, self.meta)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ValidatorModel":
        arrays, meta = load_checked_npz(path, FORMAT, what="impression validator")
        if meta.get("feature_version") != F.FEATURE_VERSION:
            raise AssetError(f"validator built for features {meta.get('feature_version')!r}, this crowdgen "
                             f"extracts {F.FEATURE_VERSION!r}", where=str(path),
                             hint="rebuild it: python scripts/build_validator.py")
        missing = {"train_z", "dual", "y_mean", "gamma", "oof_mean", "oof_sd", "reference_shape"} - set(arrays)
        if missing:
            raise AssetError(f"impression validator lacks arrays {sorted(missing)}", where=str(path))
        return cls(arrays, meta)


def cross_validate(blocks: dict[str, np.ndarray], Y: np.ndarray, k: int = 5, seed: int = 0,
                   config: dict | None = None) -> np.ndarray:
    """(N, 8) pooled out-of-fold predictions of K-fold CV (everything refitted per fold)."""
    n = len(Y)
    oof = np.zeros_like(np.asarray(Y, dtype=np.float64))
    for test in kfold(n, k, seed):
        train = np.setdiff1d(np.arange(n), test)
        m = ValidatorModel.fit({b: v[train] for b, v in blocks.items()}, Y[train], config)
        oof[test] = m.predict({b: v[test] for b, v in blocks.items()})
    return oof


# --------------------------------------------------------------------------- images
class Validator:
    """Independent impression reader of face images (never used by the synthesis search)."""

    def __init__(self, model: ValidatorModel):
        self.model = model
        self.types: tuple[str, ...] = tuple(model.meta.get("types", IMPRESSION_TYPES))
        self.mean = model.arrays["oof_mean"]
        self.sd = model.arrays["oof_sd"]

    def read(self, images: Iterable[np.ndarray]) -> tuple[np.ndarray, list[str]]:
        """((N, 8) scores in validator SD units, landmark source per image)."""
        rows, sources = [], []
        for img in images:
            blocks, src = F.image_blocks(img)
            rows.append(blocks)
            sources.append(src)
        if not rows:
            return np.zeros((0, len(self.types))), []
        return (self.model.predict(stack_blocks(rows)) - self.mean) / self.sd, sources

    def scores(self, images: Iterable[np.ndarray]) -> np.ndarray:
        """(N, 8) type scores in validator SD units (types in :data:`IMPRESSION_TYPES` order)."""
        return self.read(images)[0]

    def change(self, before_images, after_images) -> np.ndarray:
        """(N, 8) after − before, in validator SD units."""
        before, after = self.scores(before_images), self.scores(after_images)
        if before.shape != after.shape:
            raise ValueRangeError(f"{len(before)} before images but {len(after)} after images")
        return after - before


def load_validator(path: str | os.PathLike | None = None) -> Validator:
    """The shipped validator (``crowdgen/data/impression_validator.npz``) or one at ``path``."""
    return Validator(ValidatorModel.load(DEFAULT_PATH if path is None else path))
