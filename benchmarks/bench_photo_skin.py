"""Photographic skin (issue 22): does a random face read as its gender and age?

24 random faces (12 men, 12 women, asked ages 20–80 evenly), rendered at 224 px, read by the
in-project impression model (``predict_attributes``: OMI's 0–100 gender scale and age in years),
each face twice: as ``crowdgen face random`` renders it (the parametric face), and as a character
of a recipe starts its synthesis (``crowdgen.synthesis.api.face_theta``: plus the photographic
demographic shape offset of the priors, where the priors fit the model). Prints, per appearance
and row, the mean predicted gender of the men minus the women's, the correlation of the
predicted with the asked age, the span of the predicted ages, and the time to make and render a
face; and writes a 6 × 4 contact sheet of the character starts per appearance.

Usage: .venv/bin/python benchmarks/bench_photo_skin.py [--appearance photo procedural]
       [--first-seed 7001] [--sheet-dir docs/img]
``--appearance default`` takes the model ``load_face_model()`` gives (for older trees).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from crowdgen.face import load_face_model  # noqa: E402
from crowdgen.face.macro import years_to_age  # noqa: E402
from crowdgen.face.model import appearance_for  # noqa: E402
from crowdgen.face.sampling import random_face  # noqa: E402
from crowdgen.impression import load_default_model  # noqa: E402
from crowdgen.impression.features import extract_features  # noqa: E402
from crowdgen.render import FaceRenderer, frame_face  # noqa: E402
from crowdgen.synthesis.api import face_theta  # noqa: E402


def faces_to_read(model, first_seed: int):
    """(faces, asked ages, is man): 12 men and 12 women, ages 20–80 evenly, interleaved."""
    ages = np.linspace(20, 80, 12)
    out = []
    for k in range(24):
        man = k % 2 == 0
        years = float(ages[k // 2])
        face = random_face(model, first_seed + k, gender=0.95 if man else 0.05, age=years_to_age(years))
        out.append((face, years, man))
    return out


def read(appearance: str, first_seed: int, start: bool, sheet: Path | None) -> dict:
    model = load_face_model() if appearance == "default" else load_face_model(appearance=appearance)
    reader = load_default_model()
    rows, images, times = [], [], []
    with FaceRenderer(model, 224) as renderer:
        for face, years, man in faces_to_read(model, first_seed):
            t = time.perf_counter()
            if start:
                vertices, albedo = model.decode(face_theta(model, face))
            else:
                vertices, albedo = model.geometry(face), model.texture(face)
            app = appearance_for(face)
            framing = frame_face(model, vertices, texture=albedo, appearance=app)
            res = renderer.render(vertices, albedo, framing=framing)
            times.append(time.perf_counter() - t)
            attrs = reader.predict_attributes(extract_features(res.image, landmarks68=res.landmarks))
            rows.append((years, man, attrs["gender"], attrs["age"]))
            images.append(res.image)
    asked = np.array([r[0] for r in rows])
    man = np.array([r[1] for r in rows])
    gender = np.array([r[2] for r in rows])
    age = np.array([r[3] for r in rows])
    if sheet is not None:
        from PIL import Image  # noqa: PLC0415

        grid = np.concatenate([np.concatenate(images[r * 6:(r + 1) * 6], axis=1) for r in range(4)], axis=0)
        sheet.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(grid).save(sheet)
    return {"appearance": appearance, "gender_gap": float(gender[man].mean() - gender[~man].mean()),
            "men": float(gender[man].mean()), "women": float(gender[~man].mean()),
            "age_r": float(np.corrcoef(asked, age)[0, 1]), "age_span": float(age.max() - age.min()),
            "age_min": float(age.min()), "age_max": float(age.max()),
            "render_ms": 1e3 * float(np.median(times)), "sheet": str(sheet) if sheet else None}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--appearance", nargs="+", default=["photo", "procedural"])
    ap.add_argument("--first-seed", type=int, default=7001)
    ap.add_argument("--sheet-dir", type=Path, default=None, help="write random_faces_<appearance>.png here")
    args = ap.parse_args()
    print("24 random faces (12 men, 12 women, asked 20-80 years), 224 px, read by the impression model")
    print(f"{'appearance':11s} {'face':16s} {'men-women':>9s} {'(men, women)':>14s} {'age r':>6s} {'age span':>8s} "
          f"{'read ages':>11s} {'face+render ms':>14s}")
    for appearance in args.appearance:
        for start in (False, True):
            sheet = None if args.sheet_dir is None or not start else args.sheet_dir / f"random_faces_{appearance}.png"
            r = read(appearance, args.first_seed, start, sheet)
            what = "character start" if start else "face random"
            print(f"{appearance:11s} {what:16s} {r['gender_gap']:9.1f} ({r['men']:5.1f}, {r['women']:5.1f}) "
                  f"{r['age_r']:6.2f} {r['age_span']:8.1f} {r['age_min']:5.0f}-{r['age_max']:<5.0f} "
                  f"{r['render_ms']:14.0f}")
    print("targets (issue 22): men-women >= 50, age r >= 0.85, age span >= 35 years")
    return 0


if __name__ == "__main__":
    sys.exit(main())
