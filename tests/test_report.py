"""report.md at crowd scale: histograms of time and strength, the variety line, bounded images."""
from __future__ import annotations

import io
import time

import numpy as np
import pytest
from PIL import Image

from crowdgen.report import MAX_COST_CURVES, MAX_SHEET_FACES, MAX_TABLE_ROWS, histograms, sample, write_report


def entries_of(n: int, seed: int = 0) -> list[dict]:
    """Report entries as a build gives them: a third with a target (levels asked 1.5 or 2.5 SD),
    a tenth from the cache."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        levels = {}
        if i % 3 == 0:
            needed = 1.5 if i % 2 else 2.5
            change = float(rng.normal(needed, 0.6))
            levels = {"hostile": {"needed": needed, "change": round(change, 4), "reached": change >= needed - 0.05}}
        out.append({"name": f"c-{i}", "group": "c", "role": "person", "impressions": {"hostile": 1.0} if levels else {},
                    "scores_before": {}, "scores_after": {}, "identity_distance": 0.1, "iterations": 30,
                    "seconds": float(rng.gamma(4, 2)), "cost_trace": list(rng.random(20)), "cached": i % 10 == 0,
                    "worker": {}, "levels": levels, "reached": all(v["reached"] for v in levels.values()),
                    "strength": "clear", "front": None})
    return out


def summary_of(n: int, notes: list[str]) -> dict:
    return {"recipe": "plaza-10k", "scene": "plaza", "n_ok": n, "n_characters": n, "n_computed": n, "n_cached": 0,
            "backend": "loky", "seconds": 1.0, "run_seconds": 0.5, "export_seconds": 0.5, "stage": "scene.usdc",
            "usd_mode": "mesh", "variety": notes,
            "crowd_variety": {"characters": n, "descriptor": "descriptor", "threshold": 0.12, "resampled": 3,
                              "resampled_names": ["c-5", "c-7", "c-9"], "still_close": 0,
                              "closest_pair": {"a": "c-12", "b": "c-4077", "distance": 0.1834}}}


def test_histograms_count_every_character_and_target():
    entries = entries_of(300)
    png = histograms(entries)
    image = Image.open(io.BytesIO(png))
    assert image.format == "PNG" and image.size == (1000, 360)
    # the strength panel's title counts the targets at their level; an all-passers-by crowd says so
    assert histograms([dict(e, levels={}) for e in entries]) != png


def test_sample_is_evenly_spaced_and_whole_for_small_crowds():
    entries = entries_of(10)
    assert sample(entries, 60) == entries
    picked = [e["name"] for e in sample(entries_of(1000), 5)]
    assert picked == ["c-0", "c-250", "c-500", "c-749", "c-999"]


def test_report_of_10000_is_fast_small_and_says_time_strength_and_variety(tmp_path):
    n = 10_000
    entries = entries_of(n)
    notes = [f"c-{i} was 0.050 from c-1: resampled with a derived seed (round 1)" for i in range(80)]
    renders = [np.full((32, 32, 3), 128, np.uint8)] * MAX_SHEET_FACES
    t0 = time.perf_counter()
    written = write_report(tmp_path, None, entries, summary_of(n, notes), renders=renders)
    seconds = time.perf_counter() - t0
    assert seconds < 60, seconds  # ~5 s here: the sheet and curves are samples, the table is capped
    assert sorted(p.name for p in written) == ["contact_sheet.png", "cost_curves.png", "histograms.png", "report.md"]
    text = (tmp_path / "report.md").read_text()
    assert "![histograms](histograms.png)" in text
    reached = sum(all(v["reached"] for v in e["levels"].values()) for e in entries if e["levels"])
    assert f"strength reached: {reached} of {sum(bool(e['levels']) for e in entries)} targets" in text
    computed = [e["seconds"] for e in entries if not e["cached"]]
    assert f"seconds per computed character ({len(computed)}): median {np.median(computed):.1f}" in text
    assert "closest pair of the 10000 characters: c-12 and c-4077, 0.183 of the random-face median" in text
    assert "resampled for being too close to an earlier character: 3" in text
    assert "… and 30 more notes" in text and text.count("resampled with a derived seed") == 50
    assert f"a sample: {MAX_SHEET_FACES} of the {n} characters" in text
    assert f"({MAX_COST_CURVES} of the {n} characters, evenly spaced)" in text
    assert text.count("\n| c-") == MAX_TABLE_ROWS and f"The first {MAX_TABLE_ROWS} of {n} characters" in text
    assert sum(p.stat().st_size for p in written) < 2_000_000


def test_small_crowd_report_has_no_sampling_notes(tmp_path):
    entries = entries_of(5)
    write_report(tmp_path, None, entries, summary_of(5, []), renders=[np.zeros((8, 8, 3), np.uint8)] * 5)
    text = (tmp_path / "report.md").read_text()
    assert "a sample" not in text and "evenly spaced" not in text and text.count("\n| c-") == 5
    assert "closest pair" in text and "more notes" not in text


@pytest.mark.parametrize("cached", [True, False])
def test_histograms_of_an_all_cached_or_all_computed_crowd(cached):
    entries = [dict(e, cached=cached) for e in entries_of(20)]
    assert histograms(entries)[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_build_reports_the_closest_pair_and_the_histograms(tmp_path):
    """A small preview build: the variety figures reach build.json and report.md."""
    import json

    from crowdgen.jobs import BuildOptions, build
    from crowdgen.jobs.preview import make_preview_job
    from crowdgen.recipe import parse_text

    summary = build(parse_text("office: 3 people"), tmp_path / "out",
                    BuildOptions(job_fn=make_preview_job(), cache_dir=tmp_path / "cache", glb=False))
    manifest = json.loads((tmp_path / "out" / "build.json").read_text())
    figures = manifest["crowd_variety"]
    assert figures["characters"] == 3 and figures["resampled"] == 0 and figures["threshold"] == 0.12
    pair = figures["closest_pair"]
    assert {pair["a"], pair["b"]} <= {"person-0", "person-1", "person-2"} and pair["distance"] > 0.12
    assert manifest["variety"] == summary.variety == []
    text = (tmp_path / "out" / "report.md").read_text()
    assert f"closest pair of the 3 characters: {pair['a']} and {pair['b']}, {pair['distance']:.3f}" in text
    assert (tmp_path / "out" / "histograms.png").is_file() and "![histograms](histograms.png)" in text
