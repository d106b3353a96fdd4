"""How much of a photo's gender survives on the head, and where it is lost (issue 22).

OMI faces rated clearly male (> 70) or female (< 30), every ``--step``-th face from ``--first``,
``--per-sex`` of each, are reconstructed as ``crowdgen reconstruct`` does (512 px photo, dlib
landmarks, the reader's gender and age of the photo as the macro prior). Each is read by the
in-project impression model (OMI's 0–100 gender scale) as:

- ``photo``: the photograph itself;
- ``photo pixels, flat light``: the photo's own colours (light not removed) on the fitted head,
  under a uniform white light, without the realism layers (bald, no brow strips): the best any
  skin learnt from this photo could give on this head;
- ``photo albedo, photo light`` / ``default light``: the light-removed albedo, relit by the
  photo's fitted SH light or by the renderer's default light;
- ``photo albedo, layers and hair``: as the middle column of ``compare.png``, with the realism
  layers (brow strips, lash lines, skin detail) and a hair style of the rated length;
- ``parametric``: the face's code in the shipped texture space with the same layers and hair,
  as the right column of ``compare.png``.

Then, in the descriptor's aligned 150 px chips of the photo and of the ``layers and hair``
render, parts of one are pasted into the other (masks from each image's 68 landmarks, the union
of the two): the face's interior (jaw line and brows raised by a third of the brow-to-chin
height), and inside it the eyes, the brows, the mouth, the nose and the rest of the skin. The
landmark-geometry half of the reader keeps the render's landmarks throughout, so only the
descriptor's reading changes. Prints the mean reading of the men and of the women and their gap.

Usage: .venv/bin/python benchmarks/bench_gender_ceiling.py [--per-sex 12] [--first 1] [--step 7]
       [--sheet FILE]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw
from scipy import ndimage

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from crowdgen.face import load_face_model  # noqa: E402
from crowdgen.face.macro import years_to_age  # noqa: E402
from crowdgen.face.model import appearance_for  # noqa: E402
from crowdgen.impression import load_default_model  # noqa: E402
from crowdgen.impression.dlib_torch import descriptors  # noqa: E402
from crowdgen.impression.features import FIVE_FROM_68, FaceFeatures, extract_features, face_chip, load_image  # noqa: E402
from crowdgen.impression.geometry import geometry_features  # noqa: E402
from crowdgen.impression.labels import read_ratings  # noqa: E402
from crowdgen.reconstruct.fit import Reconstructor, detect_landmarks, with_hair_length  # noqa: E402
from crowdgen.render import FaceRenderer, frame_face  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "omi"
WHITE_LIGHT = np.r_[1.0, np.zeros(8)]
PARTS = ("eyes", "brows", "mouth", "nose")


def polygon_mask(shape, points: np.ndarray, grow: int = 0) -> np.ndarray:
    """(H, W) bool: the polygon through ``points`` (x, y), dilated by ``grow`` pixels."""
    im = Image.new("L", (shape[1], shape[0]), 0)
    ImageDraw.Draw(im).polygon([tuple(p) for p in np.asarray(points, dtype=float)], fill=255)
    mask = np.asarray(im) > 0
    return ndimage.binary_dilation(mask, iterations=grow) if grow else mask


def region_masks(shape, lm: np.ndarray) -> dict[str, np.ndarray]:
    """Masks of the face's interior and its parts from 68 landmarks (dlib order)."""
    height = lm[8, 1] - lm[17:27, 1].mean()
    grow = max(1, int(round((lm[16, 0] - lm[0, 0]) / 40)))
    raised = lm[17:27][::-1].copy()
    raised[:, 1] -= 0.35 * height
    brows = []
    for b in (lm[17:22], lm[22:27]):
        up, down = b.copy(), b.copy()
        up[:, 1] -= 0.06 * height
        down[:, 1] += 0.05 * height
        brows.append(polygon_mask(shape, np.concatenate([up, down[::-1]]), grow))
    return {
        "interior": polygon_mask(shape, np.concatenate([lm[0:17], raised])),
        "eyes": polygon_mask(shape, lm[36:42], 2 * grow) | polygon_mask(shape, lm[42:48], 2 * grow),
        "brows": brows[0] | brows[1],
        "mouth": polygon_mask(shape, lm[48:60], 2 * grow),
        "nose": polygon_mask(shape, np.concatenate([lm[27:28], lm[31:36]]), 2 * grow),
    }


def chip(image: np.ndarray, lm: np.ndarray) -> np.ndarray:
    return face_chip(np.ascontiguousarray(image), lm[list(FIVE_FROM_68)])


def chip_masks(image: np.ndarray, lm: np.ndarray) -> dict[str, np.ndarray]:
    """The region masks carried into the aligned chip, (150, 150, 1) in [0, 1]."""
    out = {}
    for name, mask in region_masks(image.shape, lm).items():
        rgb = np.repeat((mask * 255).astype(np.uint8)[..., None], 3, axis=2)
        out[name] = chip(rgb, lm)[..., :1] / 255.0
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--per-sex", type=int, default=12)
    ap.add_argument("--first", type=int, default=1)
    ap.add_argument("--step", type=int, default=7)
    ap.add_argument("--sheet", type=Path, default=None,
                    help="write photo | pixels, flat light | albedo, default light | layers and hair | parametric")
    args = ap.parse_args()
    t0 = time.perf_counter()
    ratings = read_ratings(DATA)
    rated = ratings.column("gender")
    ids = range(args.first, len(rated), args.step)
    men = [i for i in ids if rated[i] > 70][: args.per_sex]
    women = [i for i in ids if rated[i] < 30][: args.per_sex]
    model = load_face_model(appearance="photo")
    reader = load_default_model()
    rec = Reconstructor(model)

    def gender(image, lm=None, descriptor_chip=None, geometry_lm=None) -> float:
        if descriptor_chip is None:
            return reader.predict_attributes(extract_features(image, landmarks68=lm))["gender"]
        feats = FaceFeatures(descriptors(descriptor_chip)[0], geometry_lm, geometry_features(geometry_lm), (0, 0, 1, 1))
        return reader.predict_attributes(feats)["gender"]

    rows, sheet = {}, []
    bare = FaceRenderer(model, 224, realism=False)
    flat = FaceRenderer(model, 224, realism=False, sh=WHITE_LIGHT)
    real = FaceRenderer(model, 224)
    for i in men + women:
        image = load_image(str(ratings.image_paths[i]).replace("/images/", "/images512/"))
        lm = detect_landmarks(image)
        attrs = reader.predict_attributes(extract_features(image, landmarks68=lm))
        read = {"photo": attrs["gender"]}
        prior = {"gender": (attrs["gender"] / 100.0, 0.03), "age": (years_to_age(attrs["age"]), 0.03)}
        res = rec(image, lm, macro_prior=prior)
        framing = frame_face(model, res.vertices)
        view = rec.texel_view(image, res.vertices, res.pose)
        w = np.minimum(view.weight, res.texture_weight)[:, None]
        pixels = w * view.colour + (1.0 - w) * res.texture
        face = with_hair_length(res.face, "short" if rated[i] > 50 else "long")
        app = appearance_for(face)
        shots = {}
        shots["photo pixels, flat light"] = flat.render(res.vertices, pixels, framing=framing)
        with FaceRenderer(model, 224, realism=False, sh=res.light) as own:
            shots["photo albedo, photo light"] = own.render(res.vertices, res.texture, framing=framing)
        shots["photo albedo, default light"] = bare.render(res.vertices, res.texture, framing=framing)
        shots["photo albedo, layers and hair"] = real.render(res.vertices, res.texture, framing=framing, appearance=app)
        shots["parametric"] = real.render(res.vertices, model.texture(face), framing=framing, appearance=app)
        for name, shot in shots.items():
            read[name] = gender(shot.image, shot.landmarks)
        # chip swaps between the photo and the layered render
        shot = shots["photo albedo, layers and hair"]
        pc, rc = chip(image, lm), chip(shot.image, shot.landmarks)
        pm, rm = chip_masks(image, lm), chip_masks(shot.image, shot.landmarks)
        inside = np.minimum(pm["interior"], rm["interior"])
        part = {p: np.maximum(pm[p], rm[p]) * inside for p in PARTS}
        part["rest of the skin"] = inside * (1.0 - np.max([part[p] for p in PARTS], axis=0))

        def mix(a, b, m):
            return (a * m + b * (1.0 - m)).astype(np.uint8)

        geo = shot.landmarks
        photo_inside = mix(pc, rc, inside)
        read["chip: render"] = gender(None, descriptor_chip=rc, geometry_lm=geo)
        read["chip: photo interior in render"] = gender(None, descriptor_chip=photo_inside, geometry_lm=geo)
        read["chip: render interior in photo"] = gender(None, descriptor_chip=mix(rc, pc, inside), geometry_lm=geo)
        for p, m in part.items():
            read[f"chip: photo {p} in render"] = gender(None, descriptor_chip=mix(pc, rc, m), geometry_lm=geo)
            read[f"chip: render {p} in photo interior"] = gender(None, descriptor_chip=mix(rc, photo_inside, m),
                                                                 geometry_lm=geo)
        rows[i] = read
        if args.sheet is not None and (len(sheet) < 3 or i in women[:3]):
            crop = np.asarray(image[::2, ::2][16:240, 16:240])
            sheet.append(np.concatenate([crop] + [shots[k].image for k in ("photo pixels, flat light",
                                                                            "photo albedo, default light",
                                                                            "photo albedo, layers and hair",
                                                                            "parametric")], axis=1))
    for r in (bare, flat, real):
        r.close()
    print(f"{len(men)} men (rated > 70) and {len(women)} women (rated < 30): OMI faces {args.first}, "
          f"{args.first + args.step}, … ({time.perf_counter() - t0:.0f} s)")
    print(f"{'read as':46s} {'men':>6s} {'women':>6s} {'gap':>6s}")
    for name in rows[men[0]]:
        m = float(np.mean([rows[i][name] for i in men]))
        f = float(np.mean([rows[i][name] for i in women]))
        print(f"{name:46s} {m:6.1f} {f:6.1f} {m - f:6.1f}")
    if args.sheet is not None:
        args.sheet.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(np.concatenate(sheet, axis=0)).save(args.sheet)
        print(f"sheet: {args.sheet}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
