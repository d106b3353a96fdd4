"""Fitting, cross-validating and evaluating impression models on OMI-style data.

A data folder holds ``attribute_means.csv`` and ``images/<stimulus>.jpg``.  Face
features are extracted once and cached in ``<cache>/omi_features-<version>.npz``,
keyed by the SHA-256 of each image file's bytes (default cache:
``$CROWDGEN_CACHE_DIR`` or ``~/.cache/crowdgen``).

Metrics (:func:`evaluate`, :func:`cross_validate`) have the JSON shape
``{"types": {type: {"accuracy", "r", "n"}}, "mean_accuracy", "mean_r"}``:
accuracy is binary accuracy (p > 0.5 ⇔ top tercile) over the ``n`` faces in the
type's top or bottom tercile of the data set; r is Pearson r between the model's
continuous score and the type's combined human score over all faces.
Cross-validation pools the out-of-fold predictions of all folds; each fold's
model is fitted (scales, terciles, hyper-parameters) on its training faces only.
"""
from __future__ import annotations

import hashlib
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crowdgen.errors import AssetError, ImageError, ValueRangeError, unknown_name
from crowdgen.impression.features import EXTRACTOR_VERSION, extract_features, load_image
from crowdgen.impression.geometry import geometry_features
from crowdgen.impression.labels import (IMPRESSION_TYPES, LABELLING_RULE, PREDICTED_ATTRIBUTES, TYPE_MAPPING, Ratings,
                                        TypeScale, combined_scores, fit_scale, read_ratings, tercile_labels)
from crowdgen.impression.model import (FEATURE_NAMES, FEATURE_SETS, ImpressionModel, kfold_indices, log_loss,
                                       logistic_fit, ridge_loo, standardise_fit)

HEADS = ("ridge", "logistic")
DEFAULT_HEAD = "ridge"
RIDGE_ALPHAS = np.logspace(-1, 5, 25)
LOGISTIC_LAMBDAS = np.logspace(-1, 4, 11)
PROBIT_TO_LOGIT = 1.702  # sigmoid(1.702 z) ~ Phi(z)
TRAINING_DATA = "One Million Impressions (Peterson et al. 2022, PNAS), 804-face training subset"


# --------------------------------------------------------------------------- data
def default_cache_dir() -> Path:
    env = os.environ.get("CROWDGEN_CACHE_DIR")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "crowdgen"


def file_sha256(path: str | os.PathLike) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


class FeatureCache:
    """Extracted face features keyed by image content hash, stored in one .npz."""

    def __init__(self, cache_dir: str | os.PathLike | None = None):
        self.path = Path(cache_dir or default_cache_dir()) / f"omi_features-{EXTRACTOR_VERSION}.npz"
        self.rows: dict[str, tuple] = {}
        if self.path.is_file():
            try:
                with np.load(self.path, allow_pickle=False) as z:
                    for i, h in enumerate(z["hash"]):
                        self.rows[str(h)] = (bool(z["ok"][i]), z["descriptor"][i], z["landmarks"][i],
                                             z["bbox"][i], str(z["error"][i]))
            except Exception as exc:  # a damaged cache is rebuilt, never trusted
                print(f"crowdgen: ignoring unreadable feature cache {self.path} ({exc})", file=sys.stderr)
                self.rows = {}
        self.dirty = False

    def get(self, key: str):
        return self.rows.get(key)

    def put(self, key: str, ok: bool, desc, lm, bbox, error: str = "") -> None:
        self.rows[key] = (ok, np.asarray(desc, float), np.asarray(lm, float), np.asarray(bbox, np.int64), error)
        self.dirty = True

    def save(self) -> None:
        if not self.dirty:
            return
        keys = sorted(self.rows)
        cols = list(zip(*(self.rows[k] for k in keys)))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp.npz")
        np.savez_compressed(tmp, hash=np.array(keys), ok=np.array(cols[0], bool),
                            descriptor=np.stack(cols[1]), landmarks=np.stack(cols[2]),
                            bbox=np.stack(cols[3]), error=np.array(cols[4]))
        os.replace(tmp, self.path)
        self.dirty = False


@dataclass(frozen=True)
class Dataset:
    """Faces of a data folder that yielded features, with their ratings."""

    name: str
    ratings: Ratings
    X: np.ndarray                 # (N, 163) descriptor ⊕ geometry
    landmarks: np.ndarray         # (N, 68, 2)
    hashes: tuple[str, ...]
    failed: tuple[tuple[str, str], ...]   # (image path, reason)

    def subset(self, rows: np.ndarray) -> "Dataset":
        return Dataset(self.name, self.ratings.subset(rows), self.X[rows], self.landmarks[rows],
                       tuple(np.asarray(self.hashes)[rows]), self.failed)


def load_dataset(data_dir: str | os.PathLike, cache_dir: str | os.PathLike | None = None,
                 progress: bool = False) -> Dataset:
    """Ratings and (cached) features of every face in an OMI-style folder."""

    ratings = read_ratings(data_dir)
    cache = FeatureCache(cache_dir)
    paths = ratings.image_paths
    it = range(len(paths))
    if progress:
        from tqdm import tqdm  # noqa: PLC0415
        it = tqdm(it, desc="face features", unit="img", file=sys.stderr)
    keep, hashes, desc, lms, failed = [], [], [], [], []
    try:
        for i in it:
            path = paths[i]
            if not path.is_file():
                failed.append((str(path), "image file not found"))
                continue
            key = file_sha256(path)
            row = cache.get(key)
            if row is None:
                try:
                    f = extract_features(load_image(path), path=str(path))
                    cache.put(key, True, f.descriptor, f.landmarks68, f.bbox)
                except ImageError as exc:
                    cache.put(key, False, np.zeros(128), np.zeros((68, 2)), np.zeros(4), exc.message)
                row = cache.get(key)
            if not row[0]:
                failed.append((str(path), row[4]))
                continue
            keep.append(i)
            hashes.append(key)
            desc.append(row[1])
            lms.append(row[2])
    finally:
        cache.save()
    if len(keep) < 10:
        raise AssetError(f"only {len(keep)} faces with usable images (need at least 10)", where=str(data_dir))
    lm = np.stack(lms)
    X = np.hstack([np.stack(desc), geometry_features(lm)])
    return Dataset(Path(data_dir).resolve().name, ratings.subset(np.array(keep)), X, lm,
                   tuple(hashes), tuple(failed))


def _as_dataset(data, cache_dir=None, progress=False) -> Dataset:
    return data if isinstance(data, Dataset) else load_dataset(data, cache_dir, progress)


def _check_choice(kind: str, value: str, valid) -> None:
    if value not in valid:
        raise unknown_name(kind, value, valid)


# --------------------------------------------------------------------------- fitting
def _logistic_head(Xs, labels, seed):
    """Per type: L2 logistic on the tercile faces, lambda by inner 5-fold log-loss."""
    W, b, lams = [], [], []
    for t in range(labels.shape[1]):
        rows = np.flatnonzero(labels[:, t] >= 0)
        X, y = Xs[rows], labels[rows, t].astype(float)
        folds = kfold_indices(len(rows), 5, seed + t)
        losses = []
        for lam in LOGISTIC_LAMBDAS:
            loss = 0.0
            for test in folds:
                train = np.setdiff1d(np.arange(len(rows)), test)
                w, c = logistic_fit(X[train], y[train], lam)
                loss += log_loss(y[test], X[test] @ w + c) * len(test)
            losses.append(loss)
        lam = float(LOGISTIC_LAMBDAS[int(np.argmin(losses))])
        w, c = logistic_fit(X, y, lam)
        W.append(w)
        b.append(c)
        lams.append(lam)
    return np.stack(W), np.array(b), {"lambda": lams}


def _ridge_head(Xs, scores):
    """Per type: ridge on the continuous combined score (alpha by leave-one-out MSE).

    The probability is that of the face's combined score lying above the training
    median given the prediction, with the leave-one-out residual spread ``sigma``
    as its uncertainty: ``p = Phi((pred - median) / sigma) ~ sigmoid(1.702 (pred -
    median) / sigma)``.  This stays smooth (useful as an optimisation cost) where a
    logistic fit on near-separable tercile faces would saturate.
    """
    W, b, alpha, loo = ridge_loo(Xs, scores, RIDGE_ALPHAS)
    median = np.median(scores, axis=0)
    sigma = np.maximum((scores - loo).std(axis=0), 1e-6)
    gain = PROBIT_TO_LOGIT / sigma
    return W * gain[:, None], (b - median) * gain, {
        "alpha": alpha.tolist(), "median": median.tolist(), "loo_sigma": sigma.tolist()}


def fit(data, feature_set: str = "both", seed: int = 0, head: str = DEFAULT_HEAD,
        cache_dir=None) -> ImpressionModel:
    """Fit a model on all faces of ``data`` (a Dataset or a data folder)."""
    _check_choice("feature set", feature_set, FEATURE_SETS)
    _check_choice("head", head, HEADS)
    ds = _as_dataset(data, cache_dir)
    cols = FEATURE_SETS[feature_set]
    mean, std = standardise_fit(ds.X[:, cols])
    Xs = (ds.X[:, cols] - mean) / std
    scale = fit_scale(ds.ratings)
    scores = combined_scores(ds.ratings, scale)
    labels = tercile_labels(scores)
    if head == "ridge":
        type_w, type_b, hyper = _ridge_head(Xs, scores)
    else:
        type_w, type_b, hyper = _logistic_head(Xs, labels, seed)
    Y = np.stack([ds.ratings.column(a) for a in PREDICTED_ATTRIBUTES], 1)
    attr_w, attr_b, attr_alpha, _ = ridge_loo(Xs, Y, RIDGE_ALPHAS)
    meta = {
        "training_data": TRAINING_DATA, "data_folder": ds.name, "n_faces": len(ds.hashes),
        "n_failed": len(ds.failed), "mapping": TYPE_MAPPING, "labelling_rule": LABELLING_RULE,
        "type_scale": scale.to_json(), "feature_set": feature_set,
        "feature_names": [FEATURE_NAMES[i] for i in cols], "head": head,
        "hyperparameters": hyper, "attributes": list(PREDICTED_ATTRIBUTES),
        "attribute_alpha": attr_alpha.tolist(), "seed": int(seed),
        "extractor": EXTRACTOR_VERSION,
    }
    return ImpressionModel(cols.astype(np.int64), mean, std, type_w, type_b, attr_w, attr_b,
                           np.array([int(h[:16], 16) for h in ds.hashes], dtype=np.uint64), meta)


# --------------------------------------------------------------------------- metrics
def metrics(pred: np.ndarray, human: np.ndarray, labels: np.ndarray) -> dict:
    """The evaluation JSON from (N,8) predicted scores, human scores and tercile labels."""
    types = {}
    for t, name in enumerate(IMPRESSION_TYPES):
        rows = labels[:, t] >= 0
        acc = float(np.mean((pred[rows, t] > 0) == (labels[rows, t] == 1)))
        r = float(np.corrcoef(pred[:, t], human[:, t])[0, 1])
        types[name] = {"accuracy": acc, "r": r, "n": int(rows.sum())}
    return {"types": types,
            "mean_accuracy": float(np.mean([v["accuracy"] for v in types.values()])),
            "mean_r": float(np.mean([v["r"] for v in types.values()]))}


def evaluate(model: ImpressionModel, data_dir, cache_dir=None) -> dict:
    """Apply ``model`` to a data folder (test set; terciles within that set)."""
    ds = _as_dataset(data_dir, cache_dir)
    human = combined_scores(ds.ratings, TypeScale.from_json(model.meta["type_scale"]))
    return metrics(model.type_scores(ds.X), human, tercile_labels(human))


def training_overlap(model: ImpressionModel, data) -> int:
    """How many faces of ``data`` the model was trained on (by image hash)."""
    ds = _as_dataset(data)
    mine = np.array([int(h[:16], 16) for h in ds.hashes], dtype=np.uint64)
    return int(np.isin(mine, model.train_image_hash).sum())


def _oof_predictions(ds: Dataset, k: int, feature_set: str, seed: int, head: str):
    """Out-of-fold type scores (N,8) and attribute predictions (N,A) of K-fold CV."""
    n = len(ds.hashes)
    if not 2 <= k <= n // 10:
        raise ValueRangeError(f"--cv must be between 2 and {n // 10} for {n} faces, got {k}")
    types = np.zeros((n, len(IMPRESSION_TYPES)))
    attrs = np.zeros((n, len(PREDICTED_ATTRIBUTES)))
    for test in kfold_indices(n, k, seed):
        model = fit(ds.subset(np.setdiff1d(np.arange(n), test)), feature_set, seed, head)
        types[test] = model.type_scores(ds.X[test])
        attrs[test] = np.stack(list(model.predict_attributes(ds.X[test]).values()), 1)
    return types, attrs


def cross_validate(data_dir, k: int = 5, feature_set: str = "both", seed: int = 0,
                   head: str = DEFAULT_HEAD, cache_dir=None) -> dict:
    """K-fold CV (pooled out-of-fold predictions) in the :func:`metrics` shape."""
    ds = _as_dataset(data_dir, cache_dir)
    pred, _ = _oof_predictions(ds, k, feature_set, seed, head)
    human = combined_scores(ds.ratings, fit_scale(ds.ratings))
    return metrics(pred, human, tercile_labels(human))


def cross_validate_attributes(data_dir, k: int = 5, feature_set: str = "both", seed: int = 0,
                              cache_dir=None) -> dict:
    """K-fold CV of the attribute regressors: attribute -> {"r", "mae"} (OMI 0-100 units)."""
    ds = _as_dataset(data_dir, cache_dir)
    _, pred = _oof_predictions(ds, k, feature_set, seed, DEFAULT_HEAD)
    out = {}
    for j, a in enumerate(PREDICTED_ATTRIBUTES):
        y = ds.ratings.column(a)
        out[a] = {"r": float(np.corrcoef(pred[:, j], y)[0, 1]), "mae": float(np.abs(pred[:, j] - y).mean())}
    return out


def compare(data_dir, k: int = 5, seed: int = 0, head: str = DEFAULT_HEAD, cache_dir=None) -> dict:
    """CV metrics of LM-R (geometry), CNN-R (descriptor) and both."""
    ds = _as_dataset(data_dir, cache_dir)
    return {fs: cross_validate(ds, k, fs, seed, head) for fs in ("geometry", "descriptor", "both")}


def train(data_dir, seed: int = 0, feature_set: str = "both", head: str = DEFAULT_HEAD,
          cache_dir=None, cv: int = 5, progress: bool = False) -> ImpressionModel:
    """Fit on all faces of ``data_dir``; ``cv`` > 1 also records K-fold CV metrics in the metadata."""
    ds = _as_dataset(data_dir, cache_dir, progress)
    model = fit(ds, feature_set, seed, head)
    if cv and cv > 1:
        model.meta["cv"] = {"k": int(cv), **cross_validate(ds, cv, feature_set, seed, head)}
        model.meta["cv_attributes"] = cross_validate_attributes(ds, cv, feature_set, seed)
    return model
