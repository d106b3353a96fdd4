"""Build crowdgen/data/impression_sensitivity.npz: each edit's measured effect on the scores.

For random faces (``random_face`` seeds 1000..1000+N-1: not the calibration / similarity
population 0..199, not the tuning faces 201..203, not the benchmark faces 301..306), every
attribute at β = ±0.6 and every resting-expression channel at 80 % of its bound, read as the
optimizer reads a face (3 views, detected landmarks, ensemble agreement). Derived from the
impression models: CC BY-NC-SA 4.0.

Usage: python scripts/build_impression_sensitivity.py [--faces 4] [--jobs 2]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from joblib import Parallel, delayed

from crowdgen.checked_npz import save_checked_npz
from crowdgen.face import load_face_model
from crowdgen.face.expressions import RESTING_CHANNELS, resting_bounds, resting_deltas
from crowdgen.face.model import appearance_for
from crowdgen.face.sampling import random_face
from crowdgen.face.signature import require_model_id
from crowdgen.impression import IMPRESSION_TYPES
from crowdgen.impression.ensemble import DEFAULT_SPREAD, agreed_change, load_ensemble
from crowdgen.render import FaceRenderer
from crowdgen.synthesis.api import face_theta
from crowdgen.synthesis.evaluator import FaceEvaluator
from crowdgen.synthesis.optimizer import SynthesisConfig
from crowdgen.synthesis.sensitivity import FORMAT, PROBE_BETA, PROBE_CHANNEL_SHARE, SENSITIVITY_PATH

FIRST_SEED = 1000


def probe_face(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(A, 2, 8) attribute and (C, 8) channel agreed changes on one face."""
    import torch  # noqa: PLC0415 - one thread per worker

    torch.set_num_threads(1)
    model = load_face_model()
    face = random_face(model, seed)
    theta = face_theta(model, face)
    cfg = SynthesisConfig()
    ev = FaceEvaluator(model, load_ensemble(), FaceRenderer(model, cfg.render_resolution), views=cfg.views,
                       landmarks=cfg.landmarks)
    ev.fix_framing(theta, appearance=appearance_for(face))
    v0, t0 = ev.decode(theta)
    z0 = ev.evaluate_arrays(v0, t0).z
    table = model.delta_theta_table
    att = np.zeros((len(table), 2, len(IMPRESSION_TYPES)))
    for a in range(len(table)):
        for s, beta in enumerate((PROBE_BETA, -PROBE_BETA)):
            v, t = model.decode(theta + beta * table[a])
            att[a, s] = agreed_change(ev.evaluate_arrays(v, t).z, z0, DEFAULT_SPREAD)
    deltas = resting_deltas(model, face.macro)
    chan = np.array([agreed_change(ev.evaluate_arrays(v0 + PROBE_CHANNEL_SHARE * b * d, t0).z, z0, DEFAULT_SPREAD)
                     for d, b in zip(deltas, resting_bounds())])
    return att, chan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, default=4)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    t0 = time.perf_counter()
    model = load_face_model()
    seeds = list(range(FIRST_SEED, FIRST_SEED + args.faces))
    parts = Parallel(n_jobs=args.jobs, verbose=5)(delayed(probe_face)(s) for s in seeds)
    att = np.mean([p[0] for p in parts], axis=0)
    chan = np.mean([p[1] for p in parts], axis=0)
    spread = np.std([p[0] for p in parts], axis=0).mean()
    meta = {"format": FORMAT, "face_model": require_model_id(model), "types": list(IMPRESSION_TYPES),
            "attributes": list(model.attribute_names), "channels": list(RESTING_CHANNELS),
            "faces": f"random_face seeds {seeds[0]}..{seeds[-1]}", "probe_beta": PROBE_BETA,
            "probe_channel_share": PROBE_CHANNEL_SHARE, "seconds": round(time.perf_counter() - t0, 1),
            "face_to_face_sd": round(float(spread), 4),
            "licence": "CC BY-NC-SA 4.0: derived from the impression models fitted on One Million Impressions"}
    save_checked_npz(SENSITIVITY_PATH, {"attribute_gain": att, "channel_gain": chan}, meta)
    best = np.argsort(-att.max(axis=1), axis=0)[:3]
    for k, t in enumerate(IMPRESSION_TYPES):
        print(f"{t:12s} best attributes: " + ", ".join(
            f"{model.attribute_names[a]} {att[a].max(axis=0)[k]:+.2f}" for a in best[:, k])
              + f"; best channel: {list(RESTING_CHANNELS)[int(np.argmax(chan[:, k]))]} {chan[:, k].max():+.2f}")
    print(f"wrote {SENSITIVITY_PATH} in {meta['seconds']} s (face-to-face SD of a probe {spread:.3f})")


if __name__ == "__main__":
    main()
