#!/usr/bin/env python
"""Benchmark: scoring a 224² render for all 8 impression types plus the 128-D descriptor.

    python benchmarks/bench_scoring.py [--repeats 10] [--batch 16]

Prints the median ms for one face from θ (decode + render + features + heads), the
split into its stages, and the per-face ms of ``RenderScorer.score_batch`` on a batch.
Target (issue 3): ≤ 150 ms for one face on the 2-core CPU machine.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--batch", type=int, default=16)
    args = ap.parse_args()

    from crowdgen.face import load_face_model
    from crowdgen.face.sampling import random_face
    from crowdgen.impression.features import extract_features
    from crowdgen.impression.render_scoring import RenderScorer
    from crowdgen.render import frame_face

    model = load_face_model()
    scorer = RenderScorer(model)
    thetas = [model.encode_face(random_face(model, s)) for s in range(max(args.batch, 1))]
    theta = thetas[0]
    v, t = model.decode(theta)
    fr = frame_face(model, v)
    scorer.score(theta, fr)  # warm up (lazy dlib models, GL context)
    res = scorer.renderer.render(v, t, framing=fr)
    feats = extract_features(res.image, landmarks68=res.landmarks)

    total = _median_ms(lambda: scorer.score(theta, fr), args.repeats)
    decode = _median_ms(lambda: scorer.arrays(theta), args.repeats)
    render = _median_ms(lambda: scorer.renderer.render(v, t, framing=fr), args.repeats)
    features = _median_ms(lambda: extract_features(res.image, landmarks68=res.landmarks), args.repeats)
    heads = _median_ms(lambda: (scorer.impression.probabilities(feats),
                                scorer.impression.predict_attributes(feats)), args.repeats)
    batch_thetas = thetas[:args.batch]
    t0 = time.perf_counter()
    framings = [frame_face(model, model.decode_geometry(th)) for th in batch_thetas]
    framing_ms = 1e3 * (time.perf_counter() - t0) / args.batch
    t0 = time.perf_counter()
    first = [scorer.renderer.render(*model.decode(th), framing=f) for th, f in zip(batch_thetas, framings)]
    first_ms = 1e3 * (time.perf_counter() - t0) / args.batch
    t0 = time.perf_counter()
    scorer.score_batch(batch_thetas, framings)
    batch = 1e3 * (time.perf_counter() - t0) / args.batch
    renders = first
    t0 = time.perf_counter()
    scorer.mesh_features_batch(renders)
    batch_feats = 1e3 * (time.perf_counter() - t0) / args.batch

    print(f"one 224² render from θ, 8 types + descriptor: {total:.1f} ms (median of {args.repeats}; target ≤ 150)")
    print(f"  decode θ {decode:.1f} ms | render {render:.1f} ms | chip + descriptor + geometry "
          f"{features:.1f} ms | 8 heads + attributes {heads:.2f} ms")
    print(f"batch of {args.batch} (framings fixed, as during an optimisation): {batch:.1f} ms per face in all; "
          f"chips + batched descriptor + geometry {batch_feats:.1f} ms per face (rendering stays one at a time)")
    print(f"first render of a new face (framing {framing_ms:.1f} ms + render {first_ms:.1f} ms per face; "
          f"appearance set-up is cached with the framing)")
    scorer.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
