"""The 8 facial regions of the paper as a partition of the head vertices.

Regions are derived from the data, not drawn by hand: each skin vertex goes to
the region whose MakeHuman targets move it most (relative to each target's own
peak), vertices no local target claims go to the face contour, and a few rounds
of majority voting over mesh neighbours make the regions contiguous.

Attributes are confined to their region with a *falloff* weight that is 1 in the
region's interior and drops smoothly to 0 at its border, so an edit never moves
a vertex of another region and never tears a crease along the border.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from crowdgen.errors import unknown_name

#: Region order is fixed: it is the order of (v_1 … v_8) and (t_1 … t_8) in θ.
REGIONS = ("eyes", "jaw", "nose", "chin", "cheeks", "mouth", "eyebrows", "face_contour")

#: MakeHuman target sources that claim vertices for each local region. Folder
#: names, or ``folder/prefix`` to select targets inside a folder.
REGION_SOURCES: dict[str, tuple[str, ...]] = {
    "eyes": ("eyes",),
    "jaw": ("chin/chin-bones", "chin/chin-jaw-drop", "chin/chin-prognathism"),
    "nose": ("nose",),
    "chin": ("chin/chin-cleft", "chin/chin-height", "chin/chin-prominent", "chin/chin-width", "chin/chin-triangle"),
    "cheeks": ("cheek",),
    "mouth": ("mouth",),
    "eyebrows": ("eyebrows",),
}

#: A vertex is claimed by a local region when one of its targets moves it by at
#: least this fraction of that target's peak displacement.
CLAIM_THRESHOLD = 0.25
SMOOTHING_ROUNDS = 3
#: Width, in edge rings, of the band in which an attribute fades out at its border.
FALLOFF_RINGS = 3


def assign_regions(influence: np.ndarray, adjacency: sp.csr_matrix, fixed: dict[int, np.ndarray]) -> np.ndarray:
    """Partition vertices from per-region relative influence.

    ``influence`` is (n, 7) for the local regions (``REGIONS[:-1]``): a claim
    score, 0 where none of that region's targets moves the vertex by at least
    :data:`CLAIM_THRESHOLD` of its peak. ``fixed`` maps a region index to vertices that must belong to it
    (eyeballs, teeth). Returns (n,) region indices into :data:`REGIONS`.
    """
    n = influence.shape[0]
    contour = len(REGIONS) - 1
    label = np.where(influence.max(axis=1) > 0, influence.argmax(axis=1), contour)
    one_hot = np.zeros((n, len(REGIONS)))
    for _ in range(SMOOTHING_ROUNDS):
        one_hot[:] = 0
        one_hot[np.arange(n), label] = 1
        votes = adjacency @ one_hot + one_hot
        # a vertex only switches to a region that claims it or to the contour
        allowed = np.zeros_like(votes, dtype=bool)
        allowed[:, :contour] = influence > 0
        allowed[:, contour] = True
        label = np.where(allowed, votes, -1).argmax(axis=1)
    for region, vertices in fixed.items():
        label[vertices] = region
    return label


def ring_distance(mask: np.ndarray, adjacency: sp.csr_matrix, max_rings: int) -> np.ndarray:
    """Edge-ring distance of each ``mask`` vertex to the nearest vertex outside it."""
    dist = np.full(mask.shape[0], float(max_rings), dtype=np.float64)
    frontier = ~mask
    dist[frontier] = 0.0
    reached = frontier.copy()
    for ring in range(1, max_rings):
        frontier = (adjacency @ frontier.astype(np.float64) > 0) & ~reached
        dist[frontier] = ring
        reached |= frontier
    return dist


def falloff_weights(labels: np.ndarray, adjacency: sp.csr_matrix, isolated: np.ndarray | None = None) -> np.ndarray:
    """(n, 8) weights in [0, 1]: smooth fade of each region toward its border.

    Vertices in ``isolated`` (helper meshes with no skin neighbours) keep weight 1
    in their own region.
    """
    n = labels.shape[0]
    weights = np.zeros((n, len(REGIONS)))
    for r in range(len(REGIONS)):
        inside = labels == r
        d = ring_distance(inside, adjacency, FALLOFF_RINGS + 1)
        w = np.clip(d / FALLOFF_RINGS, 0.0, 1.0)
        weights[:, r] = np.where(inside, 0.5 - 0.5 * np.cos(np.pi * w), 0.0)  # smoothstep
    if isolated is not None:
        weights[isolated] = 0.0
        weights[isolated, labels[isolated]] = 1.0
    return weights


def region_index(name: str) -> int:
    if name not in REGIONS:
        raise unknown_name("region", name, REGIONS)
    return REGIONS.index(name)
