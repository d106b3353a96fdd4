"""Build crowdgen/data/impression_validator.npz: the independent impression validator.

Extracts the validator's features of the OMI faces (cached under the crowdgen
cache folder, keyed by image SHA-256), runs 5-fold CV (pooled out-of-fold
predictions), fits on all faces, stores the OOF mean/SD (the validator's SD
units) and prints the CV table and the correlation of the OOF predictions with
the optimiser's shipped model.

    .venv/bin/python scripts/build_validator.py [--data ../shared/data/omi] [--out PATH]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from crowdgen.impression import load_default_model
from crowdgen.impression.features import load_image
from crowdgen.impression.train import (combined_scores, default_cache_dir, file_sha256, fit_scale, load_dataset,
                                       metrics, read_ratings, tercile_labels)
from crowdgen.impression.labels import IMPRESSION_TYPES
from crowdgen.validation import features as F
from crowdgen.validation.model import DEFAULT_CONFIG, DEFAULT_PATH, LICENCE, ValidatorModel, cross_validate

ROOT = Path(__file__).resolve().parents[1]
SEED = 0
K = 5
TIMED = 40  # images re-extracted to time the features when all are cached


def cached_blocks(paths, cache_dir: Path) -> tuple[dict[str, np.ndarray], list[str], float]:
    """Raw blocks (N, D) of every image, the landmark source per image and seconds per extracted image."""
    cache_path = cache_dir / f"validator_features-{F.FEATURE_VERSION}.npz"
    rows: dict[str, tuple] = {}
    if cache_path.is_file():
        with np.load(cache_path, allow_pickle=False) as z:
            cols = {b: z[b] for b in F.BLOCKS}       # read each array once (z[b] decompresses on every access)
            for i, (h, src) in enumerate(zip(z["hash"], z["source"])):
                rows[str(h)] = ({b: cols[b][i].copy() for b in F.BLOCKS}, str(src))
    keys, fresh, t0 = [], 0, time.perf_counter()
    for i, path in enumerate(paths):
        key = file_sha256(path)
        keys.append(key)
        if key not in rows:
            rows[key] = F.image_blocks(load_image(path))
            fresh += 1
        if (i + 1) % 100 == 0:
            print(f"  features {i + 1}/{len(paths)}", file=sys.stderr)
    per_image = (time.perf_counter() - t0) / fresh if fresh else timed_extraction(paths[:TIMED])
    if fresh:
        cache_path.parent.mkdir(parents=True, exist_ok=True)
        ks = sorted(rows)
        tmp = cache_path.with_name(cache_path.name + ".tmp.npz")
        np.savez_compressed(tmp, hash=np.array(ks), source=np.array([rows[k][1] for k in ks]),
                            **{b: np.stack([rows[k][0][b] for k in ks]) for b in F.BLOCKS})
        os.replace(tmp, cache_path)
    blocks = {b: np.stack([rows[k][0][b] for k in keys]).astype(np.float64) for b in F.BLOCKS}
    return blocks, [rows[k][1] for k in keys], per_image


def timed_extraction(paths) -> float:
    """Seconds per image of reading + extracting (cache bypassed), for the record."""
    t0 = time.perf_counter()
    for path in paths:
        F.image_blocks(load_image(path))
    return (time.perf_counter() - t0) / len(paths)


def table(m: dict) -> str:
    lines = [f"{'type':<12}{'r':>8}{'acc':>8}{'n':>6}"]
    lines += [f"{t:<12}{m['types'][t]['r']:>8.3f}{m['types'][t]['accuracy']:>8.3f}{m['types'][t]['n']:>6}"
              for t in IMPRESSION_TYPES]
    lines.append(f"{'mean':<12}{m['mean_r']:>8.3f}{m['mean_accuracy']:>8.3f}")
    return "\n".join(lines)


def optimiser_correlation(data: Path, ratings, oof: np.ndarray) -> dict:
    """Per-type Pearson r between the validator's OOF predictions and the optimiser model's scores."""
    ds = load_dataset(data)
    opt = load_default_model().type_scores(ds.X)
    index = {s: i for i, s in enumerate(ratings.stimulus)}
    rows = np.array([index[s] for s in ds.ratings.stimulus])
    human = combined_scores(ds.ratings, fit_scale(ds.ratings))
    out = {}
    for t, name in enumerate(IMPRESSION_TYPES):
        out[name] = {"r_validator_optimiser": float(np.corrcoef(oof[rows, t], opt[:, t])[0, 1]),
                     "r_residuals": float(np.corrcoef(oof[rows, t] - human[:, t], opt[:, t] - human[:, t])[0, 1]),
                     "r_optimiser_human_in_sample": float(np.corrcoef(opt[:, t], human[:, t])[0, 1])}
    out["mean_r_validator_optimiser"] = float(np.mean([v["r_validator_optimiser"] for v in out.values()]))
    out["mean_r_residuals"] = float(np.mean([v["r_residuals"] for k, v in out.items() if k in IMPRESSION_TYPES]))
    out["n"] = int(len(rows))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "omi")
    ap.add_argument("--out", type=Path, default=DEFAULT_PATH)
    ap.add_argument("--config", type=str, default=None, help="JSON config overriding DEFAULT_CONFIG (experiments)")
    ap.add_argument("--cv-only", action="store_true", help="print the CV table, write nothing")
    args = ap.parse_args(argv)
    cfg = json.loads(args.config) if args.config else DEFAULT_CONFIG
    ratings = read_ratings(args.data)
    blocks, sources, per_image = cached_blocks(ratings.image_paths, default_cache_dir())
    Y = combined_scores(ratings, fit_scale(ratings))
    t0 = time.perf_counter()
    oof = cross_validate(blocks, Y, K, SEED, cfg)
    cv = metrics(oof, Y, tercile_labels(Y))
    print(f"{K}-fold CV on {len(Y)} faces (seed {SEED}, {time.perf_counter() - t0:.1f} s), config {json.dumps(cfg)}")
    print(table(cv))
    if args.cv_only:
        return 0
    corr = optimiser_correlation(args.data, ratings, oof)
    print("OOF correlation with the optimiser's model: " + ", ".join(
        f"{t} {corr[t]['r_validator_optimiser']:.2f}" for t in IMPRESSION_TYPES)
        + f"; mean {corr['mean_r_validator_optimiser']:.3f}")
    print("  of their errors (prediction - human): " + ", ".join(
        f"{t} {corr[t]['r_residuals']:.2f}" for t in IMPRESSION_TYPES) + f"; mean {corr['mean_r_residuals']:.3f}")
    print("  optimiser vs human, in sample (it was fitted on these faces): " + ", ".join(
        f"{t} {corr[t]['r_optimiser_human_in_sample']:.2f}" for t in IMPRESSION_TYPES))
    model = ValidatorModel.fit(blocks, Y, cfg)
    model.arrays["oof_mean"] = oof.mean(0)
    model.arrays["oof_sd"] = oof.std(0)
    counts = {s: sources.count(s) for s in F.SOURCES}
    model.meta.update({
        "licence": LICENCE, "training_data": "One Million Impressions (Peterson et al. 2022, PNAS), 804 faces, "
        "images/ at 256 px", "n_faces": int(len(Y)), "targets": "combined type scores "
        "(crowdgen.impression.labels.combined_scores with fit_scale on all faces)",
        "landmark_sources": counts, "seed": SEED,
        "cv": {"k": K, **cv}, "optimiser_correlation": corr,
        "sd_units": "score = (prediction - oof_mean) / oof_sd, over the 5-fold OOF predictions of the OMI faces",
    })
    model.save(args.out)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB); landmark sources {counts}; "
          f"features {per_image * 1000:.1f} ms/image")
    return 0


if __name__ == "__main__":
    sys.exit(main())
