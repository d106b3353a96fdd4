#!/usr/bin/env python
"""Reconstruct every OMI training face and write the impression priors.

    python scripts/reconstruct_omi.py [--data ../shared/data/omi] [--out crowdgen/data/impression_priors.npz]
                                      [--n-jobs 1] [--limit N] [--no-rating-prior]

Each photo's 68 landmarks come from the impression feature cache (dlib, the same
detections the classifiers were trained on) or are detected.  The macro identity gets
a Gaussian prior from the photo's own human ratings (OMI gender, age, black/asian/white),
because the 68 landmarks barely tell gender and age apart (see docs/reconstruction
numbers printed at the end; ``--no-rating-prior`` fits them to landmarks alone).  The
priors are computed over the photo-textured θ of the top tercile of each type
(``crowdgen.impression.labels``).  The output is CC BY-NC-SA 4.0 (derived from OMI).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from crowdgen.impression.labels import (IMPRESSION_TYPES, LABELLING_RULE, OPPOSITE, TYPE_MAPPING,  # noqa: E402
                                        combined_scores, fit_scale, read_ratings, tercile_labels)
from crowdgen.reconstruct.priors import LICENSE, PRIORS_FORMAT, PRIORS_PATH  # noqa: E402

_WORKER = {}


def ethnicity_shares(values) -> np.ndarray:
    """(African, Asian, European) shares from OMI's ratings: black, asian, white + ½(middle-eastern +
    hispanic), each at least 1, normalised (``values``: a dict of scalars or of columns)."""
    white = np.asarray(values["white"]) + 0.5 * (np.asarray(values["middle-eastern"]) + np.asarray(values["hispanic"]))
    shares = np.maximum(np.stack([np.asarray(values["black"]), np.asarray(values["asian"]), white], axis=-1), 1.0)
    return shares / shares.sum(axis=-1, keepdims=True)


def rating_prior(values: dict[str, float]) -> dict:
    """Macro prior from one face's mean ratings (OMI 0-100 scales; age read as years)."""
    from crowdgen.face.macro import years_to_age

    return {"gender": (values["gender"] / 100.0, 0.03), "age": (years_to_age(values["age"]), 0.03),
            "ethnicity": (tuple(ethnicity_shares(values)), 0.7)}


def _reconstruct_chunk(items, bias, use_prior):
    """Worker: reconstruct (index, path, landmarks, ratings) items; returns per-face records."""
    from crowdgen.face import load_face_model
    from crowdgen.impression.features import load_image
    from crowdgen.reconstruct.fit import Reconstructor

    if "rec" not in _WORKER:
        _WORKER["rec"] = Reconstructor(load_face_model(), bias=bias)
    rec = _WORKER["rec"]
    out = []
    for i, path, lm, values in items:
        try:
            res = rec(load_image(path), lm, macro_prior=rating_prior(values) if use_prior else None, path=path)
        except Exception as exc:  # noqa: BLE001 - report and go on with the others
            out.append((i, None, f"{type(exc).__name__}: {exc}"))
            continue
        mac = res.face.macro
        beta = np.array([res.face.attributes.get(a, 0.0) for a in rec.attributes])
        # θ of the same macro identity with no attributes: the prior's offsets are taken from it
        base = rec.model.encode_face(replace(res.face, attributes={}))
        out.append((i, {"theta": res.theta.astype(np.float32), "theta_macro": base.astype(np.float32),
                        "gender": mac.gender, "age": mac.age,
                        "age_years": mac.age_years, "ethnicity": mac.ethnicity, "skin_tone": res.face.skin_tone,
                        "beta": beta, "residual_px": res.residual_px, "coverage": res.texture_coverage,
                        "yaw_deg": float(np.degrees(res.pose.yaw))}, None))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "omi")
    ap.add_argument("--out", type=Path, default=PRIORS_PATH)
    ap.add_argument("--n-jobs", type=int, default=1)
    ap.add_argument("--limit", type=int, default=None, help="only the first N faces (a quick check; no file)")
    ap.add_argument("--no-rating-prior", dest="rating_prior", action="store_false")
    ap.add_argument("--dump", type=Path, default=None,
                    help="also write every face's θ, macro θ and ratings here (.npz; CC BY-NC-SA, not shipped)")
    args = ap.parse_args()

    from crowdgen.face import load_face_model
    from crowdgen.impression.features import load_image
    from crowdgen.impression.train import FeatureCache, file_sha256
    from crowdgen.reconstruct.fit import DEFAULT_ATTRIBUTES, detect_landmarks, detector_bias
    from crowdgen.face.signature import require_model_id
    from crowdgen.similarity.metric import save_checked_npz

    t0 = time.perf_counter()
    ratings = read_ratings(args.data)
    model = load_face_model()
    bias = detector_bias(model)
    cache = FeatureCache()
    items, failed = [], []
    n = len(ratings.stimulus) if args.limit is None else min(args.limit, len(ratings.stimulus))
    for i in range(n):
        path = ratings.image_paths[i]
        row = cache.get(file_sha256(path)) if path.is_file() else None
        if row is not None and row[0]:
            lm = np.asarray(row[2], dtype=np.float64)
        else:
            try:
                lm = detect_landmarks(load_image(path), str(path))
            except Exception as exc:  # noqa: BLE001
                failed.append((str(path), str(exc)))
                continue
        values = dict(zip(ratings.attributes, ratings.values[i]))
        items.append((i, str(path), lm, values))
    t_prep = time.perf_counter() - t0

    chunks = [items[k::max(1, args.n_jobs * 4)] for k in range(max(1, args.n_jobs * 4))]
    if args.n_jobs > 1:
        from joblib import Parallel, delayed
        parts = Parallel(n_jobs=args.n_jobs)(delayed(_reconstruct_chunk)(c, bias, args.rating_prior) for c in chunks)
    else:
        parts = [_reconstruct_chunk(c, bias, args.rating_prior) for c in chunks]
    records = {}
    for part in parts:
        for i, rec, err in part:
            if rec is None:
                failed.append((str(ratings.image_paths[i]), err))
            else:
                records[i] = rec
    t_fit = time.perf_counter() - t0 - t_prep
    keep = np.array(sorted(records))
    if len(keep) == 0:
        print("no face reconstructed", file=sys.stderr)
        return 2
    R = ratings.subset(keep)
    theta = np.stack([records[i]["theta"] for i in keep]).astype(np.float64)
    gender = np.array([records[i]["gender"] for i in keep])
    age_years = np.array([records[i]["age_years"] for i in keep])
    resid = np.array([records[i]["residual_px"] for i in keep])
    cover = np.array([records[i]["coverage"] for i in keep])
    yaw = np.array([records[i]["yaw_deg"] for i in keep])
    r_gender = float(np.corrcoef(gender, R.column("gender"))[0, 1])
    r_age = float(np.corrcoef(age_years, R.column("age"))[0, 1])
    print(f"{len(keep)} faces reconstructed, {len(failed)} failed; prep {t_prep:.1f} s, fit {t_fit:.1f} s "
          f"({1e3 * t_fit / len(keep) * max(1, args.n_jobs):.0f} ms per face per worker, n_jobs {args.n_jobs})")
    print(f"landmark residual px: median {np.median(resid):.2f}, 95th pct {np.quantile(resid, 0.95):.2f}; "
          f"texture coverage median {np.median(cover):.3f}; |yaw| median {np.median(np.abs(yaw)):.1f}°")
    print(f"fitted vs rated: gender r = {r_gender:.3f}, age r = {r_age:.3f} "
          f"({'with' if args.rating_prior else 'without'} the rating prior)")
    for path, err in failed[:10]:
        print(f"  failed: {path}: {err}", file=sys.stderr)
    if args.dump is not None:
        np.savez(args.dump, theta=theta, theta_macro=np.stack([records[i]["theta_macro"] for i in keep]),
                 index=keep, rating_names=np.array(R.attributes), ratings=R.values)
        print(f"per-face dump: {args.dump}")
    if args.limit is not None:
        print("--limit given: no priors file written")
        return 0

    labels = tercile_labels(combined_scores(R, fit_scale(R)))            # (N, 8): 1 = top tercile
    T = len(IMPRESSION_TYPES)
    type_mean = np.stack([theta[labels[:, k] == 1].mean(0) for k in range(T)])
    # Offsets from each face's own macro identity (sex, age, ethnicity, height): what Prior-Move
    # draws, so that a draw keeps the character's identity and head position (docs/optimizer.md)
    offset = theta - np.stack([records[i]["theta_macro"] for i in keep]).astype(np.float64)
    offset_mean = np.stack([offset[labels[:, k] == 1].mean(0) for k in range(T)])
    offset_sd = np.stack([offset[labels[:, k] == 1].std(0, ddof=1) for k in range(T)])
    type_sd = np.stack([theta[labels[:, k] == 1].std(0, ddof=1) for k in range(T)])
    count = (labels == 1).sum(0).astype(np.int64)
    directions = np.stack([type_mean[k] - type_mean[IMPRESSION_TYPES.index(OPPOSITE[t])]
                           for k, t in enumerate(IMPRESSION_TYPES)])
    # Photographic demographics: the offsets regressed on rated gender (0-1), age (decades) and
    # ethnicity shares (African, Asian; European the reference) over the adults (children's faces
    # would bend the age slope). Only the geometry is kept: a photo colours just the 17% of texels
    # it covers, under its camera's white balance, so the texture terms paint masks with edges on
    # the front of the face (red cheek patches at old age, an orange face for African shares,
    # pale patches on women and a darker mid-face on men; docs/impressions.md).
    rated_gender, rated_age = R.column("gender") / 100.0, R.column("age")
    shares = ethnicity_shares({k: R.column(k) for k in ("black", "asian", "white", "middle-eastern", "hispanic")})
    adult = rated_age >= 18.0
    predictors = np.column_stack([rated_gender, rated_age / 10.0, shares[:, 0], shares[:, 1]])[adult]
    centre = predictors.mean(axis=0)
    coef, *_ = np.linalg.lstsq(np.column_stack([np.ones(adult.sum()), predictors - centre]), offset[adult], rcond=None)
    centre[1] *= 10.0  # years
    coef[:, model.n_components * 8:] = 0.0
    demographic_age, demographic_ethnicity = coef[2], coef[3:5]
    print(f"demographic offsets (geometry) from {int(adult.sum())} adults: |gender| {np.linalg.norm(coef[1]):.2f}, "
          f"|age per decade| {np.linalg.norm(demographic_age):.2f}, |African| {np.linalg.norm(demographic_ethnicity[0]):.2f}, "
          f"|Asian| {np.linalg.norm(demographic_ethnicity[1]):.2f}, centre {centre.round(2).tolist()}")
    macro_cols = np.column_stack([gender, [records[i]["age"] for i in keep],
                                  np.stack([records[i]["ethnicity"] for i in keep])])
    beta = np.stack([records[i]["beta"] for i in keep])
    arrays = {
        "type_mean": type_mean, "type_sd": np.maximum(type_sd, 1e-6), "type_count": count,
        "overall_mean": theta.mean(0), "overall_sd": np.maximum(theta.std(0, ddof=1), 1e-6),
        "directions": directions,
        "offset_type_mean": offset_mean, "offset_type_sd": np.maximum(offset_sd, 1e-6),
        "offset_overall_mean": offset.mean(0), "offset_overall_sd": np.maximum(offset.std(0, ddof=1), 1e-6),
        "type_macro_mean": np.stack([macro_cols[labels[:, k] == 1].mean(0) for k in range(T)]),
        "type_attribute_mean": np.stack([beta[labels[:, k] == 1].mean(0) for k in range(T)]),
        "attribute_names": np.array(DEFAULT_ATTRIBUTES),
        "demographic_gender": coef[1], "demographic_age": demographic_age, "demographic_ethnicity": demographic_ethnicity,
        "demographic_centre": centre,
        "demographic_age_range": np.array([18.0, float(rated_age[adult].max())]),
    }
    meta = {
        "format": PRIORS_FORMAT,
        "licence": LICENSE,
        "data": "One Million Impressions (Peterson et al. 2022, PNAS), jcpeterson/omi: "
                f"{len(keep)} of the 804 training faces in ../shared/data/omi",
        "types": list(IMPRESSION_TYPES), "type_mapping": TYPE_MAPPING, "labelling": LABELLING_RULE,
        "members": "top tercile of each type's combined score over the reconstructed faces",
        "direction": "type_mean[type] - type_mean[opposite type]",
        "offset": "θ of the reconstruction minus θ of its macro identity with no attributes",
        "demographics": "least-squares fit over adult faces (rated age >= 18): offset = c + demographic_gender * "
                        "(rated gender/100 - centre[0]) + demographic_age * (rated age - centre[1]) / 10 + "
                        "demographic_ethnicity @ (African, Asian share - centre[2:4]); shares as for the macro "
                        "prior; geometry only (texture halves zeroed)",
        "theta": "photo-textured θ of each reconstruction (v_1..v_8 then t_1..t_8, whitened)",
        "n_components": model.n_components, "regions": list(model.meta.get("regions", [])) or None,
        "type_macro_mean_columns": ["gender", "age", "african", "asian", "caucasian"],
        "face_model": require_model_id(model),
        "reconstruction": {"attributes": list(DEFAULT_ATTRIBUTES), "macro_prior":
                           "ratings (gender/100 sd 0.03, age from years sd 0.03 of the age slider, "
                           "black/asian/white+½(middle-eastern+hispanic) shares, logit sd 0.7)"
                           if args.rating_prior else None,
                           "landmarks": "dlib 68 (impression feature cache), corrected by detector_bias"},
        "stats": {"n_faces": int(len(keep)), "n_failed": len(failed),
                  "residual_px_median": float(np.median(resid)), "coverage_median": float(np.median(cover)),
                  "r_gender": r_gender, "r_age": r_age, "seconds": round(time.perf_counter() - t0, 1),
                  "n_jobs": args.n_jobs},
        "built_by": "scripts/reconstruct_omi.py",
    }
    from crowdgen.face.regions import REGIONS
    meta["regions"] = list(REGIONS)
    save_checked_npz(args.out, arrays, meta)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e3:.0f} KB) in {time.perf_counter() - t0:.0f} s; "
          f"members per type: {dict(zip(IMPRESSION_TYPES, count.tolist()))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
