"""Build the shipped default edits dataset (crowdgen/data/default_edits.jsonl).

Stand-in for artists' edits, derived from data and labelled so (source
"derived"): for each of 5 base faces (men and women, three ethnicity mixes, as synthesis
starts from them: macro plus the photographic demographic offset) every
attribute is applied at β = +0.5 (each direction of a MakeHuman slider is its
own attribute, so negative steps would only repeat the opposite attribute) and the render is scored by the shipped
classifier (fitted on OMI human ratings). For each impression type, the "edit"
of a base face applies the 6 attribute moves that raise that type's CG-relative
probability most. Region-Move's statistics are then the mean size of these edits
per region. Real artists' edits recorded with `crowdgen edits add` go into the
same format and, once present, shape the statistics too.

Usage: python scripts/build_default_edits.py   (~1 minute on 2 cores)
"""
from __future__ import annotations

import time

import numpy as np

from crowdgen.face import Face, Macro, load_face_model
from crowdgen.face.model import appearance_for
from crowdgen.face.signature import require_model_id
from crowdgen.impression import IMPRESSION_TYPES
from crowdgen.impression.ensemble import load_ensemble
from crowdgen.synthesis.api import _renderer, face_theta
from crowdgen.synthesis.edits import DEFAULT_EDITS, EditRecord, header, write_edits
from crowdgen.synthesis.evaluator import FaceEvaluator

BASES = [
    Macro(gender=1.0, age=0.6, african=0.0, asian=0.0, caucasian=1.0),
    Macro(gender=0.0, age=0.55, african=0.0, asian=1.0, caucasian=0.0),
    Macro(gender=1.0, age=0.7, african=1.0, asian=0.0, caucasian=0.0),
    Macro(gender=0.0, age=0.65, african=0.3, asian=0.0, caucasian=0.7),
    Macro(gender=1.0, age=0.5, african=0.0, asian=0.6, caucasian=0.4),
]
STEP = 0.5
TOP_K = 6


def main() -> None:
    t0 = time.perf_counter()
    model = load_face_model()
    # one front view with the projected landmarks: the reading these edits were first measured with
    evaluator = FaceEvaluator(model, load_ensemble(), _renderer(224), views=1, landmarks="mesh")
    names = model.base_attribute_names
    records = []
    for b, macro in enumerate(BASES):
        # the face synthesis starts from (macro plus the photographic demographic offset), framed
        # and dressed as synthesis frames and dresses it
        face = Face(macro)
        theta = face_theta(model, face)
        evaluator.fix_framing(theta, appearance=appearance_for(face))
        base = evaluator.evaluate_arrays(*evaluator.decode(theta)).probabilities
        gains = np.zeros((len(names), len(IMPRESSION_TYPES)))
        for a, name in enumerate(names):
            edited = theta + STEP * model.attribute_delta_theta(name)
            gains[a] = evaluator.evaluate_arrays(*evaluator.decode(edited)).probabilities - base
        for k, impression in enumerate(IMPRESSION_TYPES):
            best = np.argsort(gains[:, k])[::-1][:TOP_K]
            edited = theta.copy()
            chosen = []
            for a in best:
                edited = edited + STEP * model.attribute_delta_theta(names[a])
                chosen.append(f"{names[a]} ({gains[a, k]:+.3f})")
            records.append(EditRecord(impression, theta, edited, "crowdgen classifier sensitivity", "derived",
                                      f"base face {b}: " + ", ".join(chosen)))
        print(f"base face {b + 1}/{len(BASES)} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    head = header(model.theta_size, model.n_components,
                  "DERIVED, not artists' edits: per type, the 6 attribute moves that most raise the shipped "
                  "classifier's CG-relative probability on each of 5 base faces (scripts/build_default_edits.py). "
                  "The classifier is fitted on One Million Impressions ratings (CC BY-NC-SA 4.0).",
                  face_model=require_model_id(model))
    write_edits(DEFAULT_EDITS, head, records)
    print(f"wrote {len(records)} edits to {DEFAULT_EDITS} in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
