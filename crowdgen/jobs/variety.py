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
"""
from __future__ import annotations

import functools
from typing import Sequence

import numpy as np

from crowdgen.jobs.spec import CharacterResult
from crowdgen.similarity import load_reference

THETA_RANDOM_MEDIAN = 0.833  # RMS θ distance, median over pairs of random_face seeds 0–99
DESCRIPTOR_RANDOM_MEDIAN = 0.343  # fallback if the reference set cannot be read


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


def distances(results: Sequence[CharacterResult]) -> tuple[np.ndarray, str]:
    """Pairwise distances relative to the random-face median, and which descriptor gave them."""
    if all(r.descriptor is not None for r in results):
        d, kind, scale = np.stack([r.descriptor for r in results]), "descriptor", descriptor_median()
        rms = 1.0
    else:
        d, kind, scale = np.stack([r.theta for r in results]), "theta", THETA_RANDOM_MEDIAN
        rms = 1.0 / d.shape[1]
    sq = (d**2).sum(1)
    dist = np.sqrt(np.maximum(sq[:, None] + sq[None] - 2 * d @ d.T, 0.0) * rms)
    return dist / scale, kind


def too_close(names: Sequence[str], results: Sequence[CharacterResult], threshold: float
              ) -> list[tuple[str, str, float]]:
    """``(later, earlier, relative distance)`` for every character closer than ``threshold``
    to an earlier one (in the order given); each later character listed once."""
    if threshold <= 0 or len(results) < 2:
        return []
    dist, _ = distances(results)
    out = []
    for i in range(1, len(names)):
        j = int(np.argmin(dist[i, :i]))
        if dist[i, j] < threshold:
            out.append((names[i], names[j], float(dist[i, j])))
    return out
