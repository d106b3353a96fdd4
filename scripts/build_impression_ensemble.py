"""Fit the descriptor-only and geometry-only impression members and the population statistics.

Writes crowdgen/data/impression_model_descriptor.npz, impression_model_geometry.npz (ridge heads
fitted like the shipped model, 5-fold CV in their metadata) and impression_population.json (each
member's mean and SD of its type scores over the OMI photographs). CC BY-NC-SA 4.0, like the data.

Usage: python scripts/build_impression_ensemble.py [--data ../shared/data/omi]
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from crowdgen.impression import load_default_model
from crowdgen.impression.ensemble import DATA, MEMBER_FILES, POPULATION_PATH, population_stats
from crowdgen.impression.train import load_dataset, train

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "omi")
    args = ap.parse_args()
    ds = load_dataset(args.data, progress=True)
    models = {"both": load_default_model()}
    for name in ("descriptor", "geometry"):
        model = train(ds, feature_set=name, cv=5)
        model.save(DATA / MEMBER_FILES[name])
        models[name] = model
        cv = model.meta["cv"]
        print(f"{name:10s} CV mean accuracy {cv['mean_accuracy']:.3f}, mean r {cv['mean_r']:.3f}")
    stats = population_stats(models, ds.X)
    stats["meta"] = {"data": f"{ds.name}: {len(ds.hashes)} photographs",
                     "licence": "CC BY-NC-SA 4.0: derived from the One Million Impressions data (Peterson et al. 2022)"}
    POPULATION_PATH.write_text(json.dumps(stats, indent=1) + "\n")
    print(f"wrote {POPULATION_PATH}")


if __name__ == "__main__":
    main()
