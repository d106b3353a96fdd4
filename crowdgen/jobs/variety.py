"""Crowd variety: no two characters of a stage closer than a threshold in identity.

The descriptor is the result's ``descriptor`` when every result has one (synthesis
gives dlib's 128-D face descriptor of the final render), else θ (region PCA
coefficients). The recipe's ``variety`` is *relative*: a fraction of the median
distance between two random faces in that descriptor — Euclidean 0.343 for the
dlib descriptor (the shipped 200-face similarity reference set), RMS per component
0.833 for θ (100 random faces). The default 0.12 flags near-duplicates only (the
closest of ~5000 random pairs is 0.2 of the median). Characters are compared in
recipe order and the later one of a close pair is resampled, so the outcome does
not depend on the order in which jobs finished.

The whole crowd is checked: each character against every earlier one, in row blocks
of one matrix product each (:func:`nearest_earlier`), so memory stays at 64 MB and no
Python loop runs over pairs (benchmarks/bench_variety.py: 10,000 dlib descriptors in a few
seconds on a 2-core machine, about 3× faster than the all-pairs matrix and loop it replaced).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from crowdgen.jobs.spec import CharacterResult
from crowdgen.similarity import load_reference

THETA_RANDOM_MEDIAN = 0.833  # RMS θ distance, median over pairs of random_face seeds 0–99
DESCRIPTOR_RANDOM_MEDIAN = 0.343  # fallback if the reference set cannot be read
BLOCK_ELEMENTS = 1 << 22  # distances per row block of nearest_earlier (two 32 MB float64 buffers)


@functools.lru_cache(maxsize=1)
def descriptor_median() -> float:
    """Median Euclidean descriptor distance between the reference set's random faces."""
    try:
        d = load_reference().descriptors
    except Exception:  # noqa: BLE001 - the constant measured on the same set
        return DESCRIPTOR_RANDOM_MEDIAN
    sq = (d**2).sum(1)
    dist = np.sqrt(np.maximum(sq[:, None] + sq[None] - 2 * d @ d.T, 0.0))
    return float(np.median(dist[np.triu_indices(len(d), 1)]))


def _descriptors(results: Sequence[CharacterResult]) -> tuple[np.ndarray, str, float, float]:
    """(descriptors, kind, random-face median, factor on squared distances) of a crowd."""
    if all(r.descriptor is not None for r in results):
        return np.stack([r.descriptor for r in results]).astype(np.float64), "descriptor", descriptor_median(), 1.0
    d = np.stack([r.theta for r in results]).astype(np.float64)
    return d, "theta", THETA_RANDOM_MEDIAN, 1.0 / d.shape[1]  # RMS per component


def distances(results: Sequence[CharacterResult]) -> tuple[np.ndarray, str]:
    """All pairwise distances relative to the random-face median, and which descriptor gave them
    (an n × n matrix: for small crowds; :func:`nearest_earlier` checks large ones)."""
    d, kind, scale, rms = _descriptors(results)
    sq = (d**2).sum(1)
    dist = np.sqrt(np.maximum(sq[:, None] + sq[None] - 2 * d @ d.T, 0.0) * rms)
    return dist / scale, kind


def all_pairs_too_close(names: Sequence[str], results: Sequence[CharacterResult], threshold: float
                        ) -> list[tuple[str, str, float]]:
    """The floor checked on the full :func:`distances` matrix, character by character: what
    :func:`too_close` returns, by the slow road (n² memory): the reference its tests and
    ``benchmarks/bench_variety.py`` compare against."""
    dist, _ = distances(results)
    out = []
    for i in range(1, len(names)):
        j = int(np.argmin(dist[i, :i]))
        if dist[i, j] < threshold:
            out.append((names[i], names[j], float(dist[i, j])))
    return out


def nearest_earlier(results: Sequence[CharacterResult]) -> tuple[np.ndarray, np.ndarray, str]:
    """For each character the index of the closest earlier one (ties: the first) and their relative
    distance (−1 and inf for the first character), and the descriptor kind. The same distances as
    :func:`distances`, computed a block of rows at a time over the lower triangle only."""
    d, kind, scale, rms = _descriptors(results)
    n = len(d)
    sq = (d**2).sum(1)
    nearest, dist = np.full(n, -1, dtype=np.int64), np.full(n, np.inf)
    rows = max(1, min(n, BLOCK_ELEMENTS // max(n, 1)))
    products, squares = np.empty(rows * n), np.empty(rows * n)  # reused: no fresh pages per block
    for a in range(1, n, rows):  # rows a … b-1 against columns 0 … b-1
        b = min(n, a + rows)
        g, s = products[: (b - a) * b].reshape(b - a, b), squares[: (b - a) * b].reshape(b - a, b)
        np.matmul(d[a:b], d[:b].T, out=g)
        np.add(sq[a:b, None], sq[None, :b], out=s)  # |x|² + |y|² − 2 x·y, as distances() computes it
        g *= 2
        s -= g
        np.maximum(s, 0.0, out=s)
        s[:, a:b][np.triu_indices(b - a)] = np.inf  # only earlier characters: j < i
        j = np.argmin(s, axis=1)
        nearest[a:b] = j
        dist[a:b] = np.sqrt(s[np.arange(b - a), j] * rms) / scale
    return nearest, dist, kind


@dataclass(frozen=True)
class CrowdVariety:
    """A crowd's variety check: every character closer than ``threshold`` to an earlier one
    (``(later, earlier, distance)``, in order) and the closest pair (``(earlier, later, distance)``)."""

    n: int
    kind: str  # "descriptor" or "theta"
    threshold: float
    close: list[tuple[str, str, float]] = field(default_factory=list)
    closest: tuple[str, str, float] | None = None


def check_crowd(names: Sequence[str], results: Sequence[CharacterResult], threshold: float) -> CrowdVariety:
    """The variety check of a whole crowd, in the order given (one pass for both answers)."""
    if len(results) < 2:
        return CrowdVariety(len(results), "descriptor" if results and results[0].descriptor is not None else "theta",
                            threshold)
    nearest, dist, kind = nearest_earlier(results)
    flagged = np.flatnonzero(dist < threshold) if threshold > 0 else np.zeros(0, dtype=np.int64)
    close = [(names[i], names[nearest[i]], float(dist[i])) for i in flagged]
    i = int(np.argmin(dist))
    return CrowdVariety(len(results), kind, threshold, close, (names[nearest[i]], names[i], float(dist[i])))


def too_close(names: Sequence[str], results: Sequence[CharacterResult], threshold: float
              ) -> list[tuple[str, str, float]]:
    """``(later, earlier, relative distance)`` for every character closer than ``threshold``
    to an earlier one (in the order given); each later character listed once."""
    if threshold <= 0 or len(results) < 2:
        return []
    return check_crowd(names, results, threshold).close


def closest_pair(names: Sequence[str], results: Sequence[CharacterResult]) -> tuple[str, str, float] | None:
    """``(earlier, later, relative distance)`` of the crowd's two closest characters; None below two."""
    return check_crowd(names, results, 0.0).closest


class VarietyNotes(list):
    """A build's variety notes (strings, as before: one per resample or pair still too close), with
    the final crowd's figures in ``figures``: closest pair, characters resampled, descriptor."""

    def __init__(self, notes=(), figures: dict | None = None):
        super().__init__(notes)
        self.figures = figures or {}


def variety_figures(check: CrowdVariety | None, resampled: Sequence[str]) -> dict:
    """The summary's ``crowd_variety``: what report.md and build.json say about the crowd's variety."""
    closest = None if check is None or check.closest is None else dict(
        zip(("a", "b", "distance"), (check.closest[0], check.closest[1], round(check.closest[2], 4))))
    return {"characters": 0 if check is None else check.n, "descriptor": None if check is None else check.kind,
            "threshold": None if check is None else check.threshold, "closest_pair": closest,
            "resampled": len(resampled), "resampled_names": sorted(resampled),
            "still_close": 0 if check is None else len(check.close)}
