"""Build crowdgen/data/cg_calibration.json: type-score statistics of 200 random CG faces.

Usage: python scripts/build_cg_calibration.py
"""
from __future__ import annotations

import json
import time

import numpy as np

from crowdgen.face import load_face_model
from crowdgen.face.sampling import random_face
from crowdgen.face.signature import require_model_id
from crowdgen.impression import IMPRESSION_TYPES, extract_features, load_default_model
from crowdgen.impression.calibration import CALIBRATION_PATH
from crowdgen.render import FaceRenderer, frame_face

N_FACES = 200


def main() -> None:
    t0 = time.perf_counter()
    model, imp = load_face_model(), load_default_model()
    renderer = FaceRenderer(model, 224)
    scores, photo_p, gender, age, truth_gender = [], [], [], [], []
    for seed in range(N_FACES):
        face = random_face(model, seed)
        v, t = model.geometry(face), model.texture(face)
        # the appearance (hair, brows, …) is estimated from the arrays, as the optimiser's evaluator does
        res = renderer.render(v, t, framing=frame_face(model, v, texture=t))
        feats = extract_features(res.image, landmarks68=res.landmarks)
        scores.append(imp.type_scores(feats))
        photo_p.append(imp.probabilities(feats))
        pred = imp.predict_attributes(feats)
        gender.append(pred["gender"])
        age.append(pred["age"])
        truth_gender.append(face.macro.gender)
    scores = np.stack(scores)
    median = np.median(scores, axis=0)
    scale = 1.4826 * np.median(np.abs(scores - median), axis=0)
    photo_p = np.stack(photo_p)
    gender, truth_gender = np.array(gender), np.array(truth_gender)
    meta = {
        "face_model": require_model_id(model),
        "population": f"{N_FACES} random faces (crowdgen.face.sampling.random_face seeds 0..{N_FACES - 1}), "
                      "224 px frontal renders, projected landmarks",
        "photo_relative_mean_probability": dict(zip(IMPRESSION_TYPES, np.round(photo_p.mean(0), 3).tolist())),
        "photo_relative_fraction_saturated": dict(zip(IMPRESSION_TYPES, np.round(
            ((photo_p < 0.02) | (photo_p > 0.98)).mean(0), 3).tolist())),
        "predicted_gender_men_minus_women": float(gender[truth_gender > 0.5].mean() - gender[truth_gender < 0.5].mean()),
        "predicted_age_mean": float(np.mean(age)),
        "seconds": round(time.perf_counter() - t0, 1),
        "licence": "derived from the shipped impression model (CC BY-NC-SA 4.0, One Million Impressions)",
    }
    CALIBRATION_PATH.write_text(json.dumps({
        "types": list(IMPRESSION_TYPES), "median": median.round(6).tolist(), "scale": scale.round(6).tolist(),
        "meta": meta}, indent=1) + "\n")
    print(json.dumps(meta, indent=1))


if __name__ == "__main__":
    main()
