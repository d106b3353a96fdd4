"""Build crowdgen/data/hair_length.npz: OMI's long-haired rating read from the face features.

Uses the impression model's cached features of the OMI faces (dlib descriptor and landmark
geometry; extracted on first use), prints 5-fold cross-validated figures (pooled out-of-fold
predictions: Pearson r with the ratings, and how often long (> 50) against short is right, for
women and men), then fits on all faces and writes the file with its licence.

    .venv/bin/python scripts/build_hair_length.py [--data ../shared/data/omi] [--out PATH]
"""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from crowdgen.impression.hair_length import DEFAULT_PATH, LONG_ABOVE, fit_hair_length  # noqa: E402
from crowdgen.impression.train import RIDGE_ALPHAS, load_dataset  # noqa: E402

K = 5
SEED = 0
ATTRIBUTE = "long-haired"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "omi")
    ap.add_argument("--out", type=Path, default=DEFAULT_PATH)
    args = ap.parse_args()
    ds = load_dataset(args.data, progress=True)
    rating = ds.ratings.column(ATTRIBUTE)
    woman = ds.ratings.column("gender") < 50
    fold = np.random.default_rng(SEED).permutation(len(rating)) % K
    oof = np.empty(len(rating))
    for k in range(K):
        reader, _ = fit_hair_length(ds.X[fold != k], rating[fold != k], RIDGE_ALPHAS)
        oof[fold == k] = reader.rating(ds.X[fold == k])
    r = float(np.corrcoef(oof, rating)[0, 1])
    right = (oof > LONG_ABOVE) == (rating > LONG_ABOVE)
    figures = {"cv_folds": K, "cv_r": round(r, 4), "cv_right_women": round(float(right[woman].mean()), 4),
               "cv_right_men": round(float(right[~woman].mean()), 4),
               "long_share_women": round(float((rating[woman] > LONG_ABOVE).mean()), 4)}
    print(f"{len(rating)} faces, {K}-fold CV: r {r:.3f}; long/short right for women "
          f"{figures['cv_right_women']:.0%} (long-haired: {figures['long_share_women']:.0%}), "
          f"men {figures['cv_right_men']:.0%}")
    reader, _ = fit_hair_length(ds.X, rating, RIDGE_ALPHAS, meta={"attribute": ATTRIBUTE, "data": ds.name,
                                                                  **figures})
    path = reader.save(args.out)
    licence = Path(str(path).removesuffix(".npz") + ".LICENSE.txt")
    source = ROOT / "crowdgen" / "data" / "hair_length.LICENSE.txt"
    if licence.resolve() != source.resolve() and source.is_file():
        shutil.copyfile(source, licence)
    print(f"wrote {path} (alpha {reader.meta['alpha']:.3g})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
