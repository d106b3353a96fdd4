"""Crowd variety at scale: the blocked whole-crowd check gives the all-pairs answers."""
from __future__ import annotations

import numpy as np
import pytest

from crowdgen.jobs import variety
from crowdgen.jobs.spec import CharacterResult
from crowdgen.jobs.variety import (VarietyNotes, all_pairs_too_close, check_crowd, closest_pair, distances, too_close,
                                   variety_figures)


def results_of(vectors: np.ndarray, kind: str) -> list[CharacterResult]:
    """Bare results: ``vectors`` as dlib descriptors (128-D) or as θ."""
    out = []
    for v in vectors:
        theta = np.zeros(640) if kind == "descriptor" else v
        out.append(CharacterResult(theta, np.zeros((1, 3)), np.zeros((1, 3), np.float32), {}, {}, 0.0, [], 0, 0.0,
                                   descriptor=v if kind == "descriptor" else None))
    return out


def crowd(n: int, kind: str, seed: int, twins: int) -> np.ndarray:
    """Random faces (descriptor-like: ~0.34 apart; θ-like: ~0.83 RMS apart) with ``twins`` later
    characters made near-copies of earlier ones."""
    rng = np.random.default_rng(seed)
    dim, sd = (128, 0.343 / np.sqrt(2 * 128)) if kind == "descriptor" else (640, 0.833 / np.sqrt(2))
    d = rng.normal(0, sd, (n, dim))
    later = rng.choice(np.arange(n // 2, n), twins, replace=False)
    for i in later:
        d[i] = d[rng.integers(0, i)] + rng.normal(0, sd * 0.02, dim)
    return d


@pytest.mark.parametrize("kind", ["descriptor", "theta"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_same_pairs_in_the_same_order_as_the_all_pairs_check(kind, seed, monkeypatch):
    vectors = crowd(60, kind, seed, twins=6)
    names = [f"c-{i}" for i in range(len(vectors))]
    res = results_of(vectors, kind)
    for threshold in (0.05, 0.12, 0.5, 1.2):
        want = all_pairs_too_close(names, res, threshold)
        for block in (variety.BLOCK_ELEMENTS, 7 * 60):  # one block, and row blocks of 7 (uneven last one)
            monkeypatch.setattr(variety, "BLOCK_ELEMENTS", block)
            got = too_close(names, res, threshold)
            assert [(a, b) for a, b, _ in got] == [(a, b) for a, b, _ in want]
            assert np.allclose([d for *_, d in got], [d for *_, d in want], rtol=1e-9, atol=1e-12)
    dist, _ = distances(res)
    i, j = np.unravel_index(np.argmin(dist + np.triu(np.full(dist.shape, np.inf))), dist.shape)  # i > j
    a, b, d = closest_pair(names, res)
    assert (a, b) == (names[j], names[i]) and d == pytest.approx(dist[i, j], rel=1e-9)
    assert len(want := all_pairs_too_close(names, res, 0.12)) >= 6 and all(d < 0.12 for *_, d in want)


def test_ties_go_to_the_first_earlier_character_and_small_crowds():
    v = np.eye(128)[:3].copy()
    res = results_of(np.vstack([v, v[0], v[0]]), "descriptor")  # 3 and 4 are copies of 0: the first is named
    assert [(a, b) for a, b, _ in too_close(list("abcde"), res, 0.1)] == [("d", "a"), ("e", "a")]
    assert closest_pair(list("abcde"), res)[:2] == ("a", "d")
    assert too_close(["a"], res[:1], 0.1) == [] and closest_pair(["a"], res[:1]) is None
    assert too_close(list("abcde"), res, 0.0) == []


def test_a_few_thousand_flags_exactly_the_planted_twins():
    n, twins = 3000, 40
    vectors = crowd(n, "descriptor", 7, twins)
    names = [f"c-{i}" for i in range(n)]
    res = results_of(vectors, "descriptor")
    check = check_crowd(names, res, 0.12)
    # the reference: every earlier pair at once (a masked n × n matrix, no loop)
    dist, _ = distances(res)
    masked = np.where(np.tri(n, k=-1, dtype=bool), dist, np.inf)
    j = np.argmin(masked, axis=1)
    flagged = np.flatnonzero(masked[np.arange(n), j] < 0.12)
    assert len(flagged) == twins and check.kind == "descriptor" and check.n == n
    assert [(a, b) for a, b, _ in check.close] == [(names[i], names[j[i]]) for i in flagged]
    i = int(np.argmin(masked.min(1)))
    assert check.closest[:2] == (names[j[i]], names[i])


def test_variety_notes_stay_a_list_and_carry_the_figures():
    names = ["a", "b", "c"]
    res = results_of(np.vstack([np.eye(128)[0], np.eye(128)[1], np.eye(128)[0] + 1e-4]), "descriptor")
    check = check_crowd(names, res, 0.12)
    notes = VarietyNotes(["c was 0.000 from a"], variety_figures(check, ["c"]))
    assert notes == ["c was 0.000 from a"] and isinstance(notes, list)
    f = notes.figures
    assert f["closest_pair"]["a"] == "a" and f["closest_pair"]["b"] == "c" and f["closest_pair"]["distance"] < 0.01
    assert (f["resampled"], f["resampled_names"], f["still_close"], f["characters"]) == (1, ["c"], 1, 3)
    assert variety_figures(None, [])["closest_pair"] is None
