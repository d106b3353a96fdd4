#!/usr/bin/env python
"""Photo textures of the OMI training faces and the region texture space fitted on them.

    python scripts/build_photo_texture_space.py [--data ../shared/data/omi] [--n-jobs 2]
        [--out crowdgen/data/photo_texture_space.npz] [--fold K/N] [--limit N]

1. **Photo textures** (cached in the crowdgen cache folder, keyed by the face model and the
   reconstruction code): each 512 px photo is reconstructed (68 dlib landmarks, the macro prior
   from its own ratings as in ``scripts/reconstruct_omi.py``) and its skin sampled onto the head
   texels with the light removed, non-skin masked, the unseen side filled by symmetry and blended
   into the tone-matched albedo of the procedural model, so that the space does not depend on
   itself (``crowdgen.reconstruct.photo_texture``). Faces that fail
   (no detection, poor landmark fit, turned head, little skin seen) are dropped; every face's
   coverage and quality are kept in the output's metadata.
2. **The texture space** (``crowdgen.face.photo_space``): per region, the PCA (m components) of
   the kept albedos, symmetrised, components in population SDs; and the demographic
   regression of the coefficients on the rated gender, age and ethnicity shares, with the
   residual SD, that random faces draw from.

``--fold K/N`` leaves out every N-th face starting at K (ids in sorted order), for the
cross-validated reconstruction check; with it or ``--limit`` nothing is written unless ``--out`` is
given.
The output derives from the OMI photos: CC BY-NC-SA 4.0.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from crowdgen.face import build as build_mod  # noqa: E402
from crowdgen.face import load_face_model  # noqa: E402
from crowdgen.face import photo_space  # noqa: E402
from crowdgen.face.regions import REGIONS  # noqa: E402
from crowdgen.face.signature import topology_digest  # noqa: E402
from crowdgen.impression.features import load_image  # noqa: E402
from crowdgen.impression.labels import read_ratings  # noqa: E402
from crowdgen.reconstruct import fit as fit_mod  # noqa: E402
from crowdgen.reconstruct import photo_texture as photo_mod  # noqa: E402
from reconstruct_omi import ethnicity_shares, rating_prior  # noqa: E402

#: A face is kept when its fit and its view of the skin are good enough (512 px photos).
KEEP = {"residual_inner_px": 9.0, "abs_yaw_deg": 25.0, "coverage_front": 0.45, "masked_share": 0.5}
_WORKER: dict = {}


def _extract_chunk(items):
    """Worker: (index, path, ratings) → (index, albedo uint8, weight uint8, record)."""
    if "rec" not in _WORKER:
        model = load_face_model(appearance="procedural")
        _WORKER["rec"] = fit_mod.Reconstructor(model, bias=fit_mod.detector_bias(model))
    rec = _WORKER["rec"]
    out = []
    for i, path, values in items:
        try:
            image = load_image(path)
            res = rec(image, macro_prior=rating_prior(values), path=path)
        except Exception as exc:  # noqa: BLE001 - record and go on with the others
            out.append((i, None, None, {"error": f"{type(exc).__name__}: {exc}"}))
            continue
        q = dict(res.texture_quality)
        q.update(residual_inner_px=res.residual_inner_px, abs_yaw_deg=abs(float(np.degrees(res.pose.yaw))),
                 gender=res.face.macro.gender, age_years=res.face.macro.age_years, skin_tone=res.face.skin_tone)
        out.append((i, np.round(np.clip(res.texture, 0, 1) * 255).astype(np.uint8),
                    np.round(res.texture_weight * 255).astype(np.uint8), q))
    return out


def _cache_path(model, n: int) -> Path:
    digest = hashlib.sha256(build_mod.build_key(build_mod.BuildConfig(appearance="procedural")).encode())
    for module in (fit_mod, photo_mod):
        digest.update(Path(module.__file__).read_bytes())
    digest.update(str(n).encode())
    return build_mod.cache_dir() / f"omi_photo_textures_{digest.hexdigest()[:16]}.npz"


def extract(ratings, model, n_jobs: int, limit: int | None):
    """(albedo (N, P, 3) uint8, weight (N, P) uint8, records) of the first ``limit`` faces, cached."""
    n = len(ratings.stimulus) if limit is None else min(limit, len(ratings.stimulus))
    path = _cache_path(model, n)
    if path.is_file():
        with np.load(path, allow_pickle=False) as z:
            return z["albedo"], z["weight"], json.loads(str(z["records"]))
    items = [(i, str(ratings.image_paths[i]).replace("/images/", "/images512/"),
              dict(zip(ratings.attributes, ratings.values[i]))) for i in range(n)]
    chunks = [items[k::n_jobs * 8] for k in range(n_jobs * 8)]
    from joblib import Parallel, delayed  # noqa: PLC0415
    from tqdm import tqdm  # noqa: PLC0415

    parts = Parallel(n_jobs=n_jobs, return_as="generator")(delayed(_extract_chunk)(c) for c in chunks)
    rows = {}
    for part in tqdm(parts, total=len(chunks), desc="photo textures", unit="chunk"):
        for i, albedo, weight, q in part:
            rows[i] = (albedo, weight, q)
    P = model.texel_map.n_texels
    albedo = np.zeros((n, P, 3), np.uint8)
    weight = np.zeros((n, P), np.uint8)
    records = []
    for i in range(n):
        a, w, q = rows[i]
        if a is not None:
            albedo[i], weight[i] = a, w
        records.append({"id": int(ratings.stimulus[i]), **q})
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, albedo=albedo, weight=weight, records=np.array(json.dumps(records)))
    os.replace(tmp, path)
    return albedo, weight, records


def omi_demographics(ratings, records: list[dict]) -> np.ndarray:
    """(N, 5) demographics of the first N = len(records) faces, as :func:`crowdgen.face.photo_space.fit_space`
    takes them: rated gender / 100, rated age, rated African and Asian shares, the skin tone fitted to the photo."""
    R = ratings.subset(np.arange(len(records)))
    shares = ethnicity_shares({k: R.column(k) for k in ("black", "asian", "white", "middle-eastern", "hispanic")})
    tone = np.array([r.get("skin_tone", 0.5) for r in records])
    return np.column_stack([R.column("gender") / 100.0, R.column("age"), shares[:, 0], shares[:, 1], tone])


def kept(record: dict) -> str | None:
    """Why a face is dropped (None when kept)."""
    if "error" in record:
        return record["error"]
    for key, limit in KEEP.items():
        value = record[key]
        bad = value < limit if key == "coverage_front" else (not np.isfinite(value) or value > limit)
        if bad:
            return f"{key} {value:.3g} (limit {limit})"
    return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "omi")
    ap.add_argument("--out", type=Path, default=None, help=f"default {photo_space.SPACE_PATH} (none with --fold)")
    ap.add_argument("--n-jobs", type=int, default=2)
    ap.add_argument("--limit", type=int, default=None, help="only the first N faces (a quick check)")
    ap.add_argument("--fold", default=None, help="K/N: leave out faces K, K+N, K+2N, … (ids in file order)")
    ap.add_argument("--components", type=int, default=40)
    args = ap.parse_args()

    t0 = time.perf_counter()
    # the procedural model: the photos are blended into its albedo, so the space does not depend on itself
    model = load_face_model(appearance="procedural")
    ratings = read_ratings(args.data)
    albedo, weight, records = extract(ratings, model, args.n_jobs, args.limit)
    n = len(records)
    reasons = [kept(r) for r in records]
    keep = np.array([r is None for r in reasons])
    if args.fold:
        k, of = (int(v) for v in args.fold.split("/"))
        held = np.zeros(n, dtype=bool)
        held[k::of] = True
        keep &= ~held
    for r, why in zip(records, reasons):
        if why is not None:
            print(f"  dropped {r['id']}: {why}")
    print(f"{n} faces: {int(keep.sum())} kept for the space, {sum(r is not None for r in reasons)} dropped "
          f"({time.perf_counter() - t0:.0f} s)")
    for key in ("residual_inner_px", "coverage_front", "masked_share", "light_residual", "abs_yaw_deg"):
        v = np.array([r.get(key, np.nan) for r in records], dtype=float)
        lo, hi = np.nanquantile(v, [0.05, 0.95])
        print(f"  {key}: median {np.nanmedian(v):.3f}, 5-95% {lo:.3f}-{hi:.3f}")
    demographics = omi_demographics(ratings, records)
    arrays, stats = photo_space.fit_space(model, albedo[keep], demographics[keep], args.components)
    print(f"texture space: {stats}")
    out = args.out if args.out is not None else (None if args.fold or args.limit else photo_space.SPACE_PATH)
    if out is None:
        return 0
    meta = {
        "format": photo_space.SPACE_FORMAT,
        "licence": photo_space.LICENSE,
        "data": "One Million Impressions (Peterson et al. 2022, PNAS): the 512 px training photos in "
                f"../shared/data/omi/images512, {int(keep.sum())} of {n} kept",
        "topology": topology_digest(model),
        "regions": list(REGIONS),
        "fold": args.fold,
        "keep_rule": KEEP,
        "faces": [{**r, "dropped": why} for r, why in zip(records, reasons)],
        "stats": stats,
        "built_by": "scripts/build_photo_texture_space.py",
    }
    photo_space.save_space(out, arrays, meta)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB) in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
