"""The eight impression types and how they are scored from OMI ratings.

The paper (Lang et al. 2019) uses four opposite pairs of personality
impressions.  One Million Impressions (OMI, Peterson et al. 2022) rates 34
attributes per face (mean of ~30 raters, 0-100), none of which is exactly one of
our types, so each type is a fixed linear combination of z-scored attributes,
rescaled to unit variance on the training faces (:data:`TYPE_MAPPING`):

========== =========================================  ===============================
type        combination                                  why
========== =========================================  ===============================
smart       +smart                                       rated directly
silly       +dorky -0.5 smart                            dorky is the closest rating;
                                                         in OMI dorky correlates +0.19
                                                         with smart, so "silly" also
                                                         asks for low smart
friendly    +trustworthy +happy                          warmth = trust + positive affect
hostile     +dominant -trustworthy                       threat = dominance without trust
humorous    +outgoing +happy                             playful, sociable, smiling
boring      -outgoing -memorable                         withdrawn and forgettable
confident   +dominant +alert                             assertive and attentive
unconfident -dominant -outgoing                          submissive and shy/withdrawn
========== =========================================  ===============================

No opposite is the mirror image of its partner: on the 804 training faces the
pair correlations are smart/silly -0.30, friendly/hostile -0.86,
humorous/boring -0.71, confident/unconfident -0.76 (not -1), so e.g. a face can
be neither smart nor silly.

Labelling rule (per type, per data set): positives are the top tercile of the
type's combined score, negatives the bottom tercile; the middle tercile is left
out of classifier training and accuracy, but kept for Pearson r.  Terciles keep
the classes balanced and drop the ambiguous faces whose mean ratings are within
rater noise of the median.
"""
from __future__ import annotations

import csv
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crowdgen.errors import AssetError, UnknownNameError, closest_names, unknown_name

IMPRESSION_TYPES: tuple[str, ...] = (
    "smart", "silly", "friendly", "hostile", "humorous", "boring", "confident", "unconfident",
)
PAIRS: tuple[tuple[str, str], ...] = (
    ("smart", "silly"), ("friendly", "hostile"), ("humorous", "boring"), ("confident", "unconfident"),
)
OPPOSITE: dict[str, str] = {a: b for a, b in PAIRS} | {b: a for a, b in PAIRS}

#: type -> {OMI attribute: weight on its z-score}
TYPE_MAPPING: dict[str, dict[str, float]] = {
    "smart": {"smart": 1.0},
    "silly": {"dorky": 1.0, "smart": -0.5},
    "friendly": {"trustworthy": 1.0, "happy": 1.0},
    "hostile": {"dominant": 1.0, "trustworthy": -1.0},
    "humorous": {"outgoing": 1.0, "happy": 1.0},
    "boring": {"outgoing": -1.0, "memorable": -1.0},
    "confident": {"dominant": 1.0, "alert": 1.0},
    "unconfident": {"dominant": -1.0, "outgoing": -1.0},
}
#: OMI attributes the types use, plus gender (0 female..100 male) and age, all predicted.
TYPE_ATTRIBUTES: tuple[str, ...] = tuple(sorted({a for m in TYPE_MAPPING.values() for a in m}))
PREDICTED_ATTRIBUTES: tuple[str, ...] = TYPE_ATTRIBUTES + ("gender", "age")

LABELLING_RULE = ("per type: positive = top tercile of the combined score, negative = bottom "
                  "tercile (within the data set); middle tercile excluded from training and "
                  "accuracy, included in Pearson r")


#: Words read as impression types besides the type names (recipes, CLI and API alike; docs/recipes.md).
SYNONYMS: dict[str, str] = {
    "clever": "smart", "intelligent": "smart", "wise": "smart", "brainy": "smart",
    "goofy": "silly", "foolish": "silly", "dorky": "silly", "dumb": "silly",
    "kind": "friendly", "nice": "friendly", "warm": "friendly", "trustworthy": "friendly",
    "mean": "hostile", "angry": "hostile", "aggressive": "hostile", "menacing": "hostile", "evil": "hostile",
    "funny": "humorous", "humourous": "humorous", "witty": "humorous", "cheerful": "humorous",
    "dull": "boring", "bland": "boring", "plain": "boring",
    "assertive": "confident", "bold": "confident", "dominant": "confident",
    "shy": "unconfident", "timid": "unconfident", "insecure": "unconfident",
}
IMPRESSION_WORDS: dict[str, str] = {t: t for t in IMPRESSION_TYPES} | SYNONYMS


def lookup_impression(word: str) -> str | None:
    """The impression type a word names (any case, ``-looking`` suffix accepted), or None."""
    w = str(word).strip().lower()
    if w.endswith("-looking"):
        w = w[: -len("-looking")]
    return IMPRESSION_WORDS.get(w)


def impression_word(word: str, where: str | None = None) -> str:
    """The impression type a word names; :class:`UnknownNameError` with the closest words if none."""
    t = lookup_impression(word)
    if t is None:
        near = closest_names(str(word).strip().lower(), IMPRESSION_WORDS)
        hint = (f"did you mean {', '.join(repr(n) for n in near)}? " if near else "") + \
            f"impression types: {', '.join(IMPRESSION_TYPES)}"
        raise UnknownNameError(f"unknown impression {str(word).strip()!r}", where=where, hint=hint)
    return t


def opposites_in(types) -> tuple[str, str] | None:
    """The first pair of opposite types among ``types`` (they cannot be optimised together), or None."""
    seen = list(types)
    for t in seen:
        if OPPOSITE[t] in seen:
            return t, OPPOSITE[t]
    return None


def check_type(name: str) -> str:
    """Return ``name`` if it is an impression type, else raise UnknownNameError."""
    if name not in IMPRESSION_TYPES:
        raise unknown_name("impression type", name, IMPRESSION_TYPES)
    return name


@dataclass(frozen=True)
class Ratings:
    """Mean human ratings of a face set (one row per face)."""

    stimulus: tuple[str, ...]
    attributes: tuple[str, ...]
    values: np.ndarray          # (N, A) float64, OMI 0-100 scale
    image_paths: tuple[Path, ...]

    def column(self, name: str) -> np.ndarray:
        if name not in self.attributes:
            raise unknown_name("OMI attribute", name, self.attributes)
        return self.values[:, self.attributes.index(name)]

    def subset(self, rows: np.ndarray) -> "Ratings":
        rows = np.asarray(rows)
        idx = np.flatnonzero(rows) if rows.dtype == bool else rows
        return Ratings(tuple(self.stimulus[i] for i in idx), self.attributes, self.values[idx],
                       tuple(self.image_paths[i] for i in idx))


def read_ratings(data_dir: str | os.PathLike) -> Ratings:
    """Read ``attribute_means.csv`` and locate ``images/<stimulus>.jpg`` in an OMI-style folder."""
    root = Path(data_dir)
    csv_path = root / "attribute_means.csv"
    if not root.is_dir():
        raise AssetError("data folder not found", where=str(root))
    if not csv_path.is_file():
        raise AssetError("no attribute_means.csv in the data folder", where=str(root))
    try:
        with open(csv_path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
        header, body = rows[0], [r for r in rows[1:] if r]
        values = np.array([[float(v) for v in r[1:]] for r in body], dtype=np.float64)
    except (IndexError, ValueError, UnicodeDecodeError) as exc:
        raise AssetError(f"malformed ratings file ({exc})", where=str(csv_path)) from exc
    if header[0] != "stimulus" or values.ndim != 2 or values.shape[1] != len(header) - 1:
        raise AssetError("expected a 'stimulus' column followed by numeric attribute columns",
                         where=str(csv_path))
    missing = [a for a in PREDICTED_ATTRIBUTES if a not in header]
    if missing:
        raise AssetError(f"ratings lack the attributes {', '.join(missing)}", where=str(csv_path))
    stim = tuple(r[0] for r in body)
    return Ratings(stim, tuple(header[1:]), values,
                   tuple(root / "images" / f"{s}.jpg" for s in stim))


@dataclass(frozen=True)
class TypeScale:
    """Fitted normalisation that turns raw ratings into per-type combined scores."""

    attr_mean: dict[str, float]
    attr_std: dict[str, float]
    type_std: dict[str, float]

    def to_json(self) -> dict:
        return {"attr_mean": self.attr_mean, "attr_std": self.attr_std, "type_std": self.type_std}

    @classmethod
    def from_json(cls, d: dict) -> "TypeScale":
        return cls(dict(d["attr_mean"]), dict(d["attr_std"]), dict(d["type_std"]))


def _raw_combined(ratings: Ratings, mean: dict, std: dict) -> np.ndarray:
    cols = {a: (ratings.column(a) - mean[a]) / std[a] for a in TYPE_ATTRIBUTES}
    return np.stack([sum(w * cols[a] for a, w in TYPE_MAPPING[t].items()) for t in IMPRESSION_TYPES], 1)


def fit_scale(ratings: Ratings) -> TypeScale:
    """z-score statistics of the attributes and the std of each combination."""
    mean = {a: float(ratings.column(a).mean()) for a in TYPE_ATTRIBUTES}
    std = {a: float(max(ratings.column(a).std(), 1e-9)) for a in TYPE_ATTRIBUTES}
    raw = _raw_combined(ratings, mean, std)
    return TypeScale(mean, std, {t: float(max(s, 1e-9)) for t, s in zip(IMPRESSION_TYPES, raw.std(0))})


def combined_scores(ratings: Ratings, scale: TypeScale) -> np.ndarray:
    """(N, 8) combined human score per type, in training-set standard deviations."""
    raw = _raw_combined(ratings, scale.attr_mean, scale.attr_std)
    return raw / np.array([scale.type_std[t] for t in IMPRESSION_TYPES])


def tercile_labels(scores: np.ndarray) -> np.ndarray:
    """Per column: 1 = top tercile, 0 = bottom tercile, -1 = middle (dropped)."""
    s = np.asarray(scores, dtype=np.float64)
    lo, hi = np.quantile(s, [1 / 3, 2 / 3], axis=0)
    return np.where(s >= hi, 1, np.where(s <= lo, 0, -1)).astype(np.int8)
