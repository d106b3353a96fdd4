"""Reconstruction that keeps the person (issue 22): held-out OMI photos, cross-validated skin.

A photo texture space is fitted without every 16th OMI face (``scripts/build_photo_texture_space.py
--fold 0/16``, ~5 min on a cold cache for the photo textures); each held-out face (512 px) is then
reconstructed as ``crowdgen reconstruct`` does (dlib landmarks, the impression model's predicted
gender and age of the photo as the macro prior, a hair style of the photo's hair length, read by a
reader fitted without the held-out faces as well) with that space, and with the procedural skin;
the photo skin also with the hair drawn from the gender alone, as before the hair-length reader.
Per face and skin: the parametric face (macro identity, attributes and, for the photo skin, its
coefficients in the texture space) is rendered with the realism layers, as the right column of
``compare.png``, and read by the impression model (gender side against the photo's rated gender,
0–100 scale split at 50), and its dlib descriptor is compared with the photo-textured
reconstruction's render (``identity_distance``; < 0.6 usually the same person). That render
(the photo's own light-removed albedo on the head, no realism layers) is read too: the gender
side that the photo's skin itself keeps on the fitted head.

Usage: .venv/bin/python benchmarks/bench_reconstruction.py [--fold 0/16] [--limit 50] [--sheet FILE]
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from crowdgen.face import load_face_model  # noqa: E402
from crowdgen.face.hair import LONG_STYLES  # noqa: E402
from crowdgen.face.macro import years_to_age  # noqa: E402
from crowdgen.face.model import appearance_for  # noqa: E402
from crowdgen.face.photo_space import load_photo_space_for  # noqa: E402
from crowdgen.impression import load_default_model  # noqa: E402
from crowdgen.impression.features import extract_features, load_image  # noqa: E402
from crowdgen.impression.hair_length import fit_hair_length  # noqa: E402
from crowdgen.impression.train import RIDGE_ALPHAS, load_dataset  # noqa: E402
from crowdgen.impression.labels import read_ratings  # noqa: E402
from crowdgen.reconstruct.fit import Reconstructor, detect_landmarks, with_hair_length  # noqa: E402
from crowdgen.render import FaceRenderer, frame_face  # noqa: E402
from crowdgen.similarity import identity_distance  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "omi"


def fold_space(fold: str, out: Path):
    subprocess.run([sys.executable, str(ROOT / "scripts" / "build_photo_texture_space.py"), "--data", str(DATA),
                    "--fold", fold, "--out", str(out)], check=True, stdout=subprocess.DEVNULL)
    return out


def read_face(reader, image, landmarks=None):
    feats = extract_features(image, landmarks68=landmarks)
    return reader.predict_attributes(feats)["gender"], feats.descriptor


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fold", default="0/16")
    ap.add_argument("--limit", type=int, default=50)
    ap.add_argument("--sheet", type=Path, default=None, help="write photo | textured | photo skin | procedural")
    args = ap.parse_args()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        space_path = fold_space(args.fold, Path(tmp) / "fold.npz")
        photo = load_face_model(appearance="photo")
        tm = photo.texel_map
        models = {"photo": photo.with_photo_space(load_photo_space_for(tm.flat_index, tm.region, space_path)),
                  "procedural": load_face_model(appearance="procedural")}
    print(f"fold space fitted in {time.perf_counter() - t0:.0f} s")
    ratings = read_ratings(DATA)
    k, of = (int(v) for v in args.fold.split("/"))
    held = list(range(k, len(ratings.stimulus), of))[: args.limit]
    reader = load_default_model()
    rec = {name: Reconstructor(m) for name, m in models.items()}
    # the hair-length reader of the photos, fitted without the held-out faces too
    ds = load_dataset(DATA)
    train = ~np.isin(np.asarray(ds.ratings.stimulus), [ratings.stimulus[i] for i in held])
    hair_reader, _ = fit_hair_length(ds.X[train], ds.ratings.column("long-haired")[train], RIDGE_ALPHAS)
    rows, sheet = [], []
    renderers = {name: (FaceRenderer(m, 224, realism=False), FaceRenderer(m, 224)) for name, m in models.items()}
    for i in held:
        image = load_image(str(ratings.image_paths[i]).replace("/images/", "/images512/"))
        lm = detect_landmarks(image)
        photo_features = extract_features(image, landmarks68=lm)
        attrs = reader.predict_attributes(photo_features)
        length = hair_reader.length(photo_features)
        prior = {"gender": (attrs["gender"] / 100.0, 0.03), "age": (years_to_age(attrs["age"]), 0.03)}
        rated_man = ratings.column("gender")[i] > 50
        row = {"id": ratings.stimulus[i], "rated_man": rated_man, "rated_gender": float(ratings.column("gender")[i]),
               "rated_age": float(ratings.column("age")[i]), "rated_long": ratings.column("long-haired")[i] > 50}
        pics = [np.asarray(image[::2, ::2][16:240, 16:240])]
        for name, model in models.items():
            res = rec[name](image, lm, macro_prior=prior)
            framing = frame_face(model, res.vertices)
            bare, real = renderers[name]
            textured = bare.render(res.vertices, res.texture, framing=framing)
            g_tex, d_tex = read_face(reader, textured.image, textured.landmarks)
            if name == "photo":  # the photo's own albedo on the head, bare: what any texture space could keep
                row["photo-textured (bare)"] = {"gender": g_tex, "kept": (g_tex > 50) == rated_man}
            shown = None  # the sheet shows the parametric face as crowdgen reconstruct makes it
            for hair, face in (("", with_hair_length(res.face, length)), (" (hair by gender)", res.face)):
                app = appearance_for(face)
                parametric = real.render(res.vertices, model.texture(face), framing=framing, appearance=app)
                shown = parametric.image if shown is None else shown
                g, d_par = read_face(reader, parametric.image, parametric.landmarks)
                row[name + hair] = {"gender": g, "kept": (g > 50) == rated_man,
                                    "identity": identity_distance(d_par, d_tex), "macro_gender": face.macro.gender,
                                    "hair": app.hair, "prior_gender": attrs["gender"],
                                    "hair_as_rated": (app.hair in LONG_STYLES) == row["rated_long"]}
            pics.append(textured.image if name == "photo" else None)
            pics.append(shown)
        rows.append(row)
        sheet.append(np.concatenate([p for p in pics if p is not None], axis=1))
    for bare, real in renderers.values():
        bare.close()
        real.close()
    n = len(rows)
    print(f"{n} held-out OMI faces (fold {args.fold}), {time.perf_counter() - t0:.0f} s")
    print(f"{'skin':28s} {'gender side kept':>16s} {'identity distance to the photo-textured render':>48s}")
    for name in rows[0]:
        if not isinstance(rows[0][name], dict):
            continue
        kept = sum(r[name]["kept"] for r in rows)
        men = np.array([r[name]["gender"] for r in rows if r["rated_man"]])
        women = np.array([r[name]["gender"] for r in rows if not r["rated_man"]])
        if "identity" not in rows[0][name]:  # the reference render itself
            print(f"{name:28s} {kept:>10d} / {n:<3d} {'(the reference)':>48s}"
                  f"   read gender men {men.mean():.1f}, women {women.mean():.1f}")
            continue
        ident = np.array([r[name]["identity"] for r in rows])
        hair = sum(r[name]["hair_as_rated"] for r in rows)
        print(f"{name:28s} {kept:>10d} / {n:<3d} {'median %.3f, mean %.3f' % (np.median(ident), ident.mean()):>48s}"
              f"   read gender men {men.mean():.1f}, women {women.mean():.1f}; hair length as rated {hair} / {n}")
    for r in rows:
        if not r["photo"]["kept"]:
            print(f"  photo skin missed face {r['id']}: rated gender {r['rated_gender']:.0f}, "
                  f"age {r['rated_age']:.0f}; read {r['photo']['gender']:.0f} "
                  f"(the photo read {r['photo']['prior_gender']:.0f}, "
                  f"macro gender {r['photo']['macro_gender']:.2f}, hair {r['photo']['hair']})")
    diff = np.array([r["procedural"]["identity"] - r["photo"]["identity"] for r in rows])
    print(f"photo closer than procedural in {(diff > 0).sum()} / {n}; mean improvement {diff.mean():.3f}")
    if args.sheet is not None:
        from PIL import Image  # noqa: PLC0415

        Image.fromarray(np.concatenate(sheet[:12], axis=0)).save(args.sheet)
    return 0


if __name__ == "__main__":
    sys.exit(main())
