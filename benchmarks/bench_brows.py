"""Are the rendered brows as dark and as wide as photographed ones (issue 22)?

In dlib's aligned 150 px face chip (the descriptor's input), a vertical luma profile is taken
through the middle three points of each brow (iBUG 18–20 and 23–25, found by the 68-point
predictor on the chip itself; the brows lie 18–37 px from the chip's top), from 8 px above to 8 px
below the point. Its darkness is ``1 − luma / forehead`` (the forehead: the median luma 8–13 px
above the point, below any fringe). Per face, the
mean over the six profiles of: the summed darkness, the width at half the peak (px) and the peak.

Photographs: OMI faces rated clearly female (< 30) or male (> 70), every 5th from face 2.
Renders: character starts (``face_theta``) of random faces with seeds ``--first-seed`` … (men
and women alternating, asked ages 20–80 evenly) at 224 px, with the brow strips as shipped
(``crowdgen.face.brows.drawn_over``), full strips, and none.

Usage: .venv/bin/python benchmarks/bench_brows.py [--faces 40] [--first-seed 7301]
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from crowdgen.errors import ImageError  # noqa: E402
from crowdgen.face import brows as brows_mod  # noqa: E402
from crowdgen.face import load_face_model  # noqa: E402
from crowdgen.face.macro import years_to_age  # noqa: E402
from crowdgen.face.model import appearance_for  # noqa: E402
from crowdgen.face.sampling import random_face  # noqa: E402
from crowdgen.impression import dlib_models  # noqa: E402
from crowdgen.impression.features import FIVE_FROM_68, face_chip, load_image  # noqa: E402
from crowdgen.impression.labels import read_ratings  # noqa: E402
from crowdgen.reconstruct.fit import detect_landmarks  # noqa: E402
from crowdgen.render import FaceRenderer, frame_face  # noqa: E402
from crowdgen.synthesis.api import face_theta  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "omi"
BROW_POINTS = (18, 19, 20, 23, 24, 25)


def brow_profile(image: np.ndarray, landmarks68: np.ndarray) -> np.ndarray:
    """(summed darkness, width at half peak in px, peak darkness) of the brows in the aligned chip."""
    import dlib  # noqa: PLC0415

    chip = face_chip(np.ascontiguousarray(image), np.asarray(landmarks68)[list(FIVE_FROM_68)])
    parts = dlib_models.shape_predictor_68()(chip, dlib.rectangle(15, 15, 135, 135)).parts()
    points = np.array([[p.x, p.y] for p in parts], dtype=np.float64)
    luma = chip.astype(np.float64) @ np.array([0.299, 0.587, 0.114])
    out = []
    for k in BROW_POINTS:
        x, y = (int(round(v)) for v in points[k])
        if y < 13 or not 2 <= x < luma.shape[1] - 3:
            continue
        profile = luma[y - 8:y + 9, x - 1:x + 2].mean(axis=1)
        forehead = max(float(np.median(luma[y - 13:y - 8, x - 2:x + 3])), 1.0)
        dark = np.clip(1.0 - profile / forehead, 0.0, 1.0)
        out.append((dark.sum(), float((dark > 0.5 * dark.max()).sum()) if dark.max() > 0 else 0.0, dark.max()))
    return np.mean(out, axis=0) if out else np.full(3, np.nan)


def summary(label: str, values) -> None:
    v = np.asarray(values)
    mean, sd = np.nanmean(v, axis=0), np.nanstd(v, axis=0)
    print(f"{label:38s} {len(v):4d}   " + "   ".join(f"{m:5.2f} ± {s:4.2f}" for m, s in zip(mean, sd)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--faces", type=int, default=40, help="random faces (half men, half women)")
    ap.add_argument("--first-seed", type=int, default=7301)
    args = ap.parse_args()
    t0 = time.perf_counter()
    print(f"{'brows of':38s} {'n':>4s}   {'summed darkness':>12s}   {'width (px)':>12s}   {'peak':>12s}")
    ratings = read_ratings(DATA)
    rated = ratings.column("gender")
    photos = {"women": [], "men": []}
    for i in range(2, len(rated), 5):
        if 30 <= rated[i] <= 70:
            continue
        image = load_image(str(ratings.image_paths[i]).replace("/images/", "/images512/"))
        try:
            photos["men" if rated[i] > 50 else "women"].append(brow_profile(image, detect_landmarks(image)))
        except ImageError:
            continue
    for sex, values in photos.items():
        summary(f"OMI photographs, {sex}", values)
    model = load_face_model(appearance="photo")
    strips = {"as shipped": None, "full strips": 1.0, "no strips": 0.0}
    renders = {(s, sex): [] for s in strips for sex in ("women", "men")}
    with FaceRenderer(model, 224) as renderer:
        for k in range(args.faces):
            man = k % 2 == 0
            years = 20.0 + 60.0 * (k // 2) / max(args.faces // 2 - 1, 1)
            face = random_face(model, args.first_seed + k, gender=0.95 if man else 0.05, age=years_to_age(years))
            vertices, albedo = model.decode(face_theta(model, face))
            base = appearance_for(face)
            for name, share in strips.items():
                app = base
                if share is not None:  # drawn_over scales the density; undo it to draw this share
                    want = base.brows.density * share
                    drawn = brows_mod.drawn_over(model, base.brows, base.gender).density
                    scale = want / drawn if drawn > 0 else 0.0
                    app = replace(base, brows=brows_mod.with_changes(base.brows, density=base.brows.density * scale))
                framing = frame_face(model, vertices, texture=albedo, appearance=app)
                res = renderer.render(vertices, albedo, framing=framing, appearance=app)
                renders[(name, "men" if man else "women")].append(brow_profile(res.image, res.landmarks))
    for (name, sex), values in renders.items():
        summary(f"character starts, {sex}, {name}", values)
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
