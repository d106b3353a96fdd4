"""Which part of a render carries the gender the impression model reads (issue 22)?

Pairs of random character starts (a man and a woman of the same seed and asked age, ages 20–80
evenly) are rendered at 224 px with every mix of the two faces' parts: geometry, skin (albedo),
hair and brows. Each render is read by the in-project impression model (OMI's 0–100 gender
scale). Printed:

- the mean reading of each of the 16 mixes, and each part's effect (the man's part against the
  woman's, averaged over the mixes of the other three);
- the reader's gender split into its two linear parts, the dlib descriptor's and the landmark
  geometry's, for the renders and for OMI photographs rated clearly male (> 75) or female (< 25)
  among the first ``--photos`` faces.

Usage: .venv/bin/python benchmarks/bench_gender_cues.py [--pairs 8] [--first-seed 7101] [--photos 300]
"""
from __future__ import annotations

import argparse
import itertools
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from crowdgen.errors import ImageError  # noqa: E402
from crowdgen.face import load_face_model  # noqa: E402
from crowdgen.face.macro import years_to_age  # noqa: E402
from crowdgen.face.model import appearance_for  # noqa: E402
from crowdgen.face.sampling import random_face  # noqa: E402
from crowdgen.impression import load_default_model  # noqa: E402
from crowdgen.impression.features import DESCRIPTOR_DIM, extract_features, load_image  # noqa: E402
from crowdgen.impression.labels import read_ratings  # noqa: E402
from crowdgen.impression.model import feature_matrix  # noqa: E402
from crowdgen.render import FaceRenderer, frame_face  # noqa: E402
from crowdgen.synthesis.api import face_theta  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "omi"
PARTS = ("geometry", "skin", "hair", "brows")


def gender_parts(reader, features) -> np.ndarray:
    """(N, 2): the descriptor's and the geometry's share of the reader's gender (before its bias)."""
    gi = list(reader.attributes).index("gender")
    w = np.asarray(reader.attr_w[gi])
    idx = np.asarray(reader.feature_index)
    X, _ = feature_matrix(features)
    Xs = (X[:, idx] - reader.feature_mean) / reader.feature_std
    desc = idx < DESCRIPTOR_DIM
    return np.stack([Xs[:, desc] @ w[desc], Xs[:, ~desc] @ w[~desc]], axis=1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", type=int, default=8)
    ap.add_argument("--first-seed", type=int, default=7101)
    ap.add_argument("--photos", type=int, default=300)
    args = ap.parse_args()
    t0 = time.perf_counter()
    model = load_face_model(appearance="photo")
    reader = load_default_model()
    readings: dict[str, list[float]] = {}
    pure: dict[bool, list] = {True: [], False: []}
    with FaceRenderer(model, 224) as renderer:
        for k, years in enumerate(np.linspace(20, 80, args.pairs)):
            parts = {}
            for sex, gender in (("m", 0.95), ("w", 0.05)):
                face = random_face(model, args.first_seed + k, gender=gender, age=years_to_age(float(years)))
                vertices, albedo = model.decode(face_theta(model, face))
                parts[sex] = (vertices, albedo, appearance_for(face))
            for mix in itertools.product("mw", repeat=4):
                vertices, albedo = parts[mix[0]][0], parts[mix[1]][1]
                app = replace(parts[mix[2]][2], brows=parts[mix[3]][2].brows)
                res = renderer.render(vertices, albedo, framing=frame_face(model, vertices, texture=albedo,
                                                                             appearance=app))
                feats = extract_features(res.image, landmarks68=res.landmarks)
                readings.setdefault("".join(mix), []).append(reader.predict_attributes(feats)["gender"])
                if len(set(mix)) == 1:
                    pure[mix[0] == "m"].append(feats)
    mean = {k: float(np.mean(v)) for k, v in readings.items()}
    print(f"{args.pairs} pairs (seeds {args.first_seed}–{args.first_seed + args.pairs - 1}), "
          f"{time.perf_counter() - t0:.0f} s")
    print("mix (man's parts: g geometry, s skin, h hair, b brows) → mean read gender")
    for key in sorted(mean, key=mean.get):
        label = "".join(p[0] if c == "m" else "-" for p, c in zip(PARTS, key))
        print(f"  {label}  {mean[key]:5.1f}")
    for i, name in enumerate(PARTS):
        effect = np.mean([mean[k] - mean[k[:i] + "w" + k[i + 1:]] for k in mean if k[i] == "m"])
        print(f"effect of the man's {name:8s} {effect:+5.1f}")
    rm, rw = gender_parts(reader, pure[True]).mean(0), gender_parts(reader, pure[False]).mean(0)
    ratings = read_ratings(DATA)
    photos: dict[bool, list] = {True: [], False: []}
    for i in range(min(args.photos, len(ratings.stimulus))):
        g, age = ratings.column("gender")[i], ratings.column("age")[i]
        if age > 15 and (g > 75 or g < 25):
            try:
                photos[bool(g > 50)].append(extract_features(load_image(ratings.image_paths[i])))
            except ImageError:
                continue
    pm, pw = gender_parts(reader, photos[True]).mean(0), gender_parts(reader, photos[False]).mean(0)
    print("reader's gender, men − women: descriptor part / geometry part")
    print(f"  renders (the pure pairs)         {rm[0] - rw[0]:5.1f} / {rm[1] - rw[1]:4.1f}   "
          f"men {rm[0]:+.1f} / {rm[1]:+.1f}, women {rw[0]:+.1f} / {rw[1]:+.1f}")
    print(f"  photos ({len(photos[True])} men, {len(photos[False])} women)    {pm[0] - pw[0]:5.1f} / "
          f"{pm[1] - pw[1]:4.1f}   men {pm[0]:+.1f} / {pm[1]:+.1f}, women {pw[0]:+.1f} / {pw[1]:+.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
