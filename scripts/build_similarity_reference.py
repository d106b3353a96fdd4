#!/usr/bin/env python
"""Build ``crowdgen/data/similarity_reference.npz``: descriptors of 200 random-face renders.

    python scripts/build_similarity_reference.py [--out FILE] [--n 200]
    python scripts/build_similarity_reference.py --report [--faces 20]   # docs/similarity.md table

Each face is ``random_face(model, seed)`` for seed 0..n-1, rendered frontally at
224 px with its own FFHQ framing and the default light, and described by dlib's
ResNet on the chip aligned with the projected 5 landmark points.  ``--report``
measures descriptor distances of the same face under small changes against
distances between different faces (faces with seeds 10000+, not in the set).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from crowdgen.face import Face, load_face_model  # noqa: E402
from crowdgen.face.sampling import random_face  # noqa: E402
from crowdgen.face.landmarks import FIVE_FROM_68  # noqa: E402
from crowdgen.face.signature import require_model_id  # noqa: E402
from crowdgen.impression.features import EXTRACTOR_VERSION, descriptor_from_five, extract_features  # noqa: E402
from crowdgen.impression.render_scoring import RenderScorer  # noqa: E402
from crowdgen.render import DEFAULT_SH, frame_face  # noqa: E402
from crowdgen.similarity.metric import (REFERENCE_FORMAT, REFERENCE_PATH, identity_distance,  # noqa: E402
                                        landmarks_digest, load_reference,
                                        save_checked_npz)


def describe(scorer: RenderScorer, face, framing=None, sh=None) -> np.ndarray:
    res = scorer.render(face, framing, sh=sh)
    return extract_features(res.image, landmarks68=res.landmarks).descriptor


def build(out: Path, n: int) -> None:
    model = load_face_model()
    t0 = time.perf_counter()
    from crowdgen.reconstruct.fit import detection_offset

    descs, offsets = [], []
    with RenderScorer(model) as scorer:
        for s in range(n):
            res = scorer.render(random_face(model, s))
            descs.append(extract_features(res.image, landmarks68=res.landmarks).descriptor)
            offset = detection_offset(res.image, res.landmarks)
            if offset is not None:
                offsets.append(offset)
    desc = np.stack(descs)
    offset = np.mean(offsets, axis=0)
    pair = identity_distance(desc[:, None], desc[None])[np.triu_indices(n, 1)]
    meta = {
        "format": REFERENCE_FORMAT,
        "what": "dlib ResNet descriptors of CG renders of random faces (reference set for G_max)",
        "faces": f"crowdgen.face.sampling.random_face(model, seed), seeds 0..{n - 1}",
        "render": {"resolution": scorer.renderer.resolution if scorer.renderer else 224,
                   "view": "front", "framing": "frame_face per face", "sh": list(map(float, DEFAULT_SH))},
        "landmarks": "projected mesh landmarks (5 points align the 150 px chip)",
        "extractor": EXTRACTOR_VERSION,
        "face_model": require_model_id(model),
        "landmarks_digest": landmarks_digest(model),
        "model_config": model.meta.get("config"),
        "pair_distance": {"min": float(pair.min()), "median": float(np.median(pair)),
                          "max": float(pair.max())},
        "landmark_offset": f"mean (dlib detection − projected mesh landmark) on {len(offsets)}/{n} renders, "
                           "eye frame (x along the eye line, y perpendicular), IOD units",
        "licence": "CC0 (derived from the CC0 MakeHuman assets by crowdgen code)",
        "built_by": "scripts/build_similarity_reference.py",
    }
    save_checked_npz(out, {"descriptors": desc.astype(np.float64), "seeds": np.arange(n, dtype=np.int64),
                           "landmark_offset": offset}, meta)
    print(f"wrote {out}: {n} descriptors in {time.perf_counter() - t0:.1f} s; pair distances "
          f"min {pair.min():.3f} median {np.median(pair):.3f} max {pair.max():.3f}; detector found "
          f"{len(offsets)}/{n}, mean |landmark offset| {np.linalg.norm(offset, axis=1).mean():.3f} IOD")


def report(n_faces: int) -> None:
    """Markdown table: distances under small changes vs between different faces."""
    model = load_face_model()
    ref = load_reference()
    rng = np.random.default_rng(0)
    names = model.base_attribute_names
    rows: dict[str, list[float]] = {}
    cs_rows: dict[str, list[float]] = {}
    lights = {
        "light: ambient −10%": DEFAULT_SH * np.r_[0.9, np.ones(8)],
        "light: key from the left": DEFAULT_SH + np.r_[0, 0, 0, -0.15, 0, 0, 0, 0, 0],
        "light: brighter +15%": DEFAULT_SH * 1.15,
    }
    t0 = time.perf_counter()
    descs = []
    with RenderScorer(model) as scorer:
        for k in range(n_faces):
            face = random_face(model, 10000 + k)
            v = model.geometry(face)
            fr = frame_face(model, v)
            base = describe(scorer, face, fr)
            descs.append(base)
            cost = (identity_distance(ref.descriptors, base)).max()
            px = 2 * fr.half_size / scorer.renderer.resolution

            def add(label, d):
                rows.setdefault(label, []).append(float(identity_distance(base, d)))
                cs_rows.setdefault(label, []).append(float(identity_distance(base, d) / cost))

            for shift in (0.5, 1, 2):
                moved = dataclasses.replace(fr, centre=fr.centre + np.array([shift * px, shift * px]))
                add(f"image shifted {shift} px (x and y)", describe(scorer, face, moved))
            res = scorer.render(face, fr)
            five = res.landmarks[list(FIVE_FROM_68)]
            for sigma in (1, 2):
                jitter = five + rng.normal(0.0, sigma, five.shape)
                add(f"5 alignment points jittered, σ = {sigma} px", descriptor_from_five(res.image, jitter))
            for label, sh in lights.items():
                add(label, describe(scorer, face, fr, sh=sh))
            for name in rng.choice(names, 3, replace=False):
                attrs = dict(face.attributes)
                attrs[str(name)] = float(np.clip(attrs.get(str(name), 0.0) + 0.3, -1, 1))
                edited = Face(face.macro, face.skin_tone, attrs)
                add("one attribute +0.3 (random)", describe(scorer, edited, fr))
    descs = np.stack(descs)
    pair = identity_distance(descs[:, None], descs[None])[np.triu_indices(n_faces, 1)]
    gmax = np.array([identity_distance(ref.descriptors, d).max() for d in descs])
    cs_pair = (identity_distance(descs[:, None], descs[None]) / gmax[:, None])[~np.eye(n_faces, dtype=bool)]
    rows["different random faces"] = list(pair)
    cs_rows["different random faces"] = list(cs_pair)
    print(f"<!-- scripts/build_similarity_reference.py --report --faces {n_faces}: "
          f"{time.perf_counter() - t0:.0f} s -->")
    print("| change | n | median ‖ΔG‖ | 95th pct | max | median Cs |")
    print("|---|---|---|---|---|---|")
    for label, vals in rows.items():
        v = np.asarray(vals)
        print(f"| {label} | {len(v)} | {np.median(v):.3f} | {np.quantile(v, 0.95):.3f} | {v.max():.3f} "
              f"| {np.median(cs_rows[label]):.3f} |")
    print(f"\nmin distance between different faces: {pair.min():.3f}; "
          f"G_max over these faces: {gmax.min():.3f}–{gmax.max():.3f}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=REFERENCE_PATH)
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--report", action="store_true", help="print the distance table instead of building")
    ap.add_argument("--faces", type=int, default=20, help="faces measured by --report")
    args = ap.parse_args()
    if args.report:
        report(args.faces)
    else:
        build(args.out, args.n)
    return 0


if __name__ == "__main__":
    sys.exit(main())
