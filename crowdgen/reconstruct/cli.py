"""``crowdgen reconstruct PHOTO --out DIR``: a 3-D face fitted to a photo."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "reconstruct", help="fit a 3-D face (macro, attributes, pose, texture) to a photo",
        description="Fit macro identity, geometry attributes and a weak-perspective pose to the photo's "
                    "68 landmarks, sample its texture, and write the face like 'crowdgen face random' "
                    "plus compare.png (photo | textured reconstruction | parametric face).")
    p.add_argument("photo", type=Path, metavar="PHOTO")
    p.add_argument("--out", required=True, type=Path, help="output directory")
    p.add_argument("--resolution", type=int, default=224, help="render size in pixels (default 224)")
    p.add_argument("--no-yaw", action="store_true", help="fit a frontal pose only")
    p.add_argument("--no-photo-prior", dest="photo_prior", action="store_false",
                   help="fit gender and age to the landmarks alone (default: the impression model's "
                        "predicted gender and age of the photo are a prior; landmarks barely tell them)")
    p.add_argument("--hair", default="photo", metavar="STYLE",
                   help="hair of the parametric face: 'photo' (default: a style of the photo's hair length, "
                        "read by a model fitted on OMI's long-haired ratings), 'auto' (from gender and age) "
                        "or a style: bald, buzz, crop, side_part, bob, long")
    p.add_argument("--json", action="store_true", help="print the fit summary as JSON")
    p.add_argument("--force", action="store_true", help="write into a folder that holds no crowdgen output")
    p.set_defaults(func=_reconstruct)


def _photo_crop(image: np.ndarray, lm: np.ndarray, size: int) -> np.ndarray:
    """FFHQ-style square crop of the photo around its landmarks (as the renders are framed)."""
    from PIL import Image  # noqa: PLC0415

    eye_r, eye_l = lm[36:42].mean(0), lm[42:48].mean(0)
    eye_avg, mouth_avg = (eye_r + eye_l) / 2, (lm[48] + lm[54]) / 2
    e2m = mouth_avg - eye_avg
    half = max(2.0 * np.linalg.norm(eye_l - eye_r), 1.8 * np.linalg.norm(e2m))
    cx, cy = eye_avg + 0.1 * e2m
    box = tuple(int(round(v)) for v in (cx - half, cy - half, cx + half, cy + half))
    return np.asarray(Image.fromarray(image).crop(box).resize((size, size), Image.LANCZOS))


def _renderer(model, resolution: int, realism: bool):
    """A FaceRenderer with or without the realism layer (hair, brows, skin detail) where offered:
    the photo texture already holds hair and brows, the parametric face does not."""
    import inspect  # noqa: PLC0415

    from crowdgen.render import FaceRenderer  # noqa: PLC0415

    if "realism" in inspect.signature(FaceRenderer).parameters:
        return FaceRenderer(model, resolution, realism=realism)
    return FaceRenderer(model, resolution)


def _photo_prior(features) -> dict:
    from crowdgen.face.macro import years_to_age  # noqa: PLC0415
    from crowdgen.impression import load_default_model  # noqa: PLC0415

    attrs = load_default_model().predict_attributes(features)
    return {"gender": (attrs["gender"] / 100.0, 0.03), "age": (years_to_age(attrs["age"]), 0.03)}


def _with_hair(face, hair: str, features) -> tuple[object, dict | None]:
    """(the parametric face with the hair ``--hair`` asks for, what was read of the photo's hair)."""
    from dataclasses import replace  # noqa: PLC0415

    from crowdgen.impression.hair_length import length_of, load_hair_length_reader  # noqa: PLC0415
    from crowdgen.reconstruct.fit import with_hair_length  # noqa: PLC0415

    if hair != "photo":
        return replace(face, hair=hair), None
    rating = load_hair_length_reader().rating(features)
    length = length_of(rating)
    face = with_hair_length(face, length)
    return face, {"long_haired_rating": round(rating, 2), "length": length, "style": face.hair}


def _reconstruct(args) -> int:
    from crowdgen.errors import ValueRangeError, unknown_name  # noqa: PLC0415
    from crowdgen.export.outdir import claim_output_dir  # noqa: PLC0415
    from crowdgen.face.hair import HAIR_STYLES  # noqa: PLC0415
    from crowdgen.impression.features import load_image  # noqa: PLC0415
    from crowdgen.reconstruct.fit import detect_landmarks  # noqa: PLC0415

    if not 16 <= args.resolution <= 2048:
        raise ValueRangeError(f"--resolution must be in [16, 2048], got {args.resolution}")
    if args.hair not in ("photo", "auto", *HAIR_STYLES):
        raise unknown_name("hair style", args.hair, ("photo", "auto", *HAIR_STYLES), where="--hair")
    path = str(args.photo)
    image = load_image(args.photo)                     # ImageError naming the file
    lm = detect_landmarks(image, path)                 # ImageError "no face detected"
    with claim_output_dir(args.out, force=args.force) as folder:  # refused folders fail before the fit
        return _fit_and_write(args, image, lm, path, folder)


def _fit_and_write(args, image, lm, path, folder) -> int:
    from PIL import Image  # noqa: PLC0415

    from crowdgen.export.bundle import write_face_outputs  # noqa: PLC0415
    from crowdgen.face import load_face_model  # noqa: PLC0415
    from crowdgen.face.model import appearance_for  # noqa: PLC0415
    from crowdgen.impression import extract_features  # noqa: PLC0415
    from crowdgen.reconstruct.fit import Reconstructor  # noqa: PLC0415
    from crowdgen.render import frame_face  # noqa: PLC0415

    model = load_face_model()
    rec = Reconstructor(model, fit_yaw=not args.no_yaw)
    features = extract_features(image, landmarks68=lm, path=path)
    prior = _photo_prior(features) if args.photo_prior else None
    result = rec(image, lm, macro_prior=prior, path=path)
    face, hair_read = _with_hair(result.face, args.hair, features)
    framing = frame_face(model, result.vertices)
    with _renderer(model, args.resolution, realism=False) as renderer:
        textured = renderer.render(result.vertices, result.texture, framing=framing).image
    with _renderer(model, args.resolution, realism=True) as renderer:
        parametric = renderer.render(result.vertices, model.texture(face), framing=framing,
                                     appearance=appearance_for(face)).image
    crop = _photo_crop(image, result.landmarks_photo, args.resolution)
    extra = {"reconstruction.png": textured, "compare.png": np.concatenate([crop, textured, parametric], axis=1),
             "reconstruction_skin.png": model.texture_image(result.texture)}
    summary = result.summary()

    def add_reconstruction(staging, record):
        for name, arr in extra.items():
            Image.fromarray(arr).save(staging / name)
        record["reconstruction"] = {
            "source": str(args.photo), "image_size": list(image.shape[:2]), **summary,
            "theta": np.round(result.theta, 6).tolist(),
            "theta_note": "θ of the fitted mesh with the photo texture (the top-level theta is the parametric face)",
            "landmarks_photo": np.round(result.landmarks_photo, 2).tolist(),
            "macro_prior": None if prior is None else {k: list(v) for k, v in prior.items()},
            "hair": {"asked": args.hair, "style": face.hair, **(hair_read or {})},
        }

    written = write_face_outputs(model, face, folder, resolution=args.resolution, extra=add_reconstruction)
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        mac = face.macro
        print(f"{path}: gender {mac.gender:.2f}, age {mac.age_years:.0f} y, ethnicity "
              f"{'/'.join(f'{e:.2f}' for e in mac.ethnicity)} (african/asian/caucasian), hair {face.hair}, "
              f"{len(face.attributes)} attributes, yaw {np.degrees(result.pose.yaw):.1f}°, "
              f"landmark residual {result.residual_px:.2f} px, texture coverage {result.texture_coverage:.2f}",
              file=sys.stderr)
        for p in sorted(set(written)):
            print(p)
    return 0
