#!/usr/bin/env python
"""Named texture directions of the shipped photo texture space (issue 22, "texture attributes from data").

    python scripts/build_photo_texture_directions.py [--data ../shared/data/omi] [--n-jobs 2]

The photo albedos of the OMI training faces (the cached ones of
``scripts/build_photo_texture_space.py``; its keep rule) are symmetrised and coded in the shipped
space; each named direction of :data:`crowdgen.face.catalogue.PHOTO_DIRECTIONS` is the coefficient
change that comes with two population SDs of its property, the other demographics held fixed
(:func:`crowdgen.face.photo_space.fit_direction`):

* ``age``: the rated age; held fixed: rated gender, African and Asian shares (macro units), skin tone;
* ``tone``: the skin tone fitted to the photo; held fixed: gender, age, the shares;
* ``beard``: how much darker the jaw and chin are than the cheeks (:func:`~crowdgen.face.photo_space.beard_shadow`,
  on the coded albedo), over the faces rated male (gender > 60); held fixed: age, the shares, tone.

Writes ``crowdgen/data/photo_texture_directions.npz`` (checked npz, tied to the space's digest) and
its licence: it derives from the OMI photos and ratings, CC BY-NC-SA 4.0. Deterministic.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from build_photo_texture_space import extract, kept, omi_demographics  # noqa: E402

from crowdgen.checked_npz import save_checked_npz  # noqa: E402
from crowdgen.face import load_face_model, photo_space  # noqa: E402
from crowdgen.face.catalogue import PHOTO_DIRECTIONS  # noqa: E402
from crowdgen.impression.labels import read_ratings  # noqa: E402

#: Faces rated above this (0–100) count as men for the beard direction.
MEN_ABOVE = 60.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "omi")
    ap.add_argument("--n-jobs", type=int, default=2, help="for the photo textures when they are not cached")
    ap.add_argument("--out", type=Path, default=photo_space.DIRECTIONS_PATH)
    args = ap.parse_args()
    t0 = time.perf_counter()
    model = load_face_model(appearance="procedural")  # the layout the photo textures are sampled in
    tm = model.texel_map
    ratings = read_ratings(args.data)
    albedo, _, records = extract(ratings, model, args.n_jobs, None)
    keep = np.array([kept(r) is None for r in records])
    space = photo_space.load_photo_space_for(tm.flat_index, tm.region)
    mirror = photo_space.mirror_texels(model.texel_positions)
    x = albedo[keep].astype(np.float64) / 255.0
    x = 0.5 * (x + x[:, mirror])  # as the space was fitted
    codes = np.stack([space.encode(a) for a in x])
    coded = np.stack([space.texture(c) for c in codes])
    # the predictors as the space was fitted on them: age in decades, the shares in its macro units
    d, _, _ = photo_space.predictor_matrix(omi_demographics(ratings, records)[keep])
    gender, age, shares, tone = d[:, 0], d[:, 1], d[:, 2:4], d[:, 4]
    men = gender * 100.0 > MEN_ABOVE
    plans = {  # name → (property, covariates held fixed, faces)
        "age": (age, np.column_stack([gender, shares, tone]), np.ones(len(age), bool)),
        "tone": (tone, np.column_stack([gender, age, shares]), np.ones(len(age), bool)),
        "beard": (photo_space.beard_shadow(coded, tm.region), np.column_stack([age, shares, tone]), men),
    }
    names, rows, stats = [], [], {}
    for name in PHOTO_DIRECTIONS:
        prop, cov, sel = plans[name]
        d, s = photo_space.fit_direction(codes[sel], prop[sel], cov[sel])
        names.append(name)
        rows.append(d)
        stats[name] = {**s, "norm": round(float(np.linalg.norm(d)), 4)}
        print(f"  {name}: {s['n_faces']} faces, property SD {s['property_sd']:.4g}, "
              f"explains {100 * s['explained_share']:.1f} % of the codes' variance, |Δc| {np.linalg.norm(d):.2f}")
    meta = {
        "format": photo_space.DIRECTIONS_FORMAT,
        "licence": photo_space.DIRECTIONS_LICENSE,
        "names": names,
        "space_digest": space.digest,
        "unit": f"{photo_space.DIRECTION_SDS:g} population SDs of the property",
        "faces": int(keep.sum()),
        "properties": {"age": "rated age (decades)", "tone": "skin tone fitted to the photo (0-1)",
                       "beard": f"cheek minus jaw-and-chin luma of the coded albedo, faces rated male > {MEN_ABOVE:g}"},
        "stats": stats,
        "built_by": "scripts/build_photo_texture_directions.py",
    }
    save_checked_npz(args.out, {"codes": np.array(rows, dtype=np.float32)}, meta)
    print(f"wrote {args.out} in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
