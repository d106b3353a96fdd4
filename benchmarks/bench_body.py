"""Body build speed (issue 7 target: ≤ 1 s per character after the one-time cache; issue 19: body,
clothes, LODs and facial rig ≤ 1.5 s per character).

Usage: .venv/bin/python benchmarks/bench_body.py [n_characters] [n_crowd]

Part 1 times the body stage alone (``build_body``, glTF, UsdSkel) over the roles, bare
and dressed as ``crowdgen build`` dresses it (the face's appearance: hair mesh skinned to
the head and draped on the pose, brows/lashes/scalp painted on the skin texture);
part 2 times bodies inside a whole ``crowdgen build`` of ``n_crowd`` passers-by on the
street (preview job, so the faces cost milliseconds; the second of two builds, so the
faces come from the job cache; the per-appearance hair, overlay and eye caches cleared, so
each character is dressed anew): the build's ``body_seconds`` (body model load + one
body per character) and its export time (USD stage with UsdSkel bodies, textures,
per-character and scene .glb) per character.
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main(n: int = 20) -> None:
    from crowdgen.body import ROLES, body_preset, build_body, load_body_model
    from crowdgen.body.crowd import with_face_rig
    from crowdgen.body.lod import LOD_BUDGETS, lod_body
    from crowdgen.body.model import default_model_path, load_model_file
    from crowdgen.export.gltf_skin import body_gltf, glb_bytes
    from crowdgen.export.usd_skel import write_body_usd
    from crowdgen.face import Face, Macro, load_face_model
    from crowdgen.face.model import appearance_for

    face_model = load_face_model()
    path = default_model_path()
    t = time.perf_counter()
    fresh = not path.exists()
    load_body_model()
    first_s = time.perf_counter() - t
    t = time.perf_counter()
    body_model = load_model_file(path)
    load_s = time.perf_counter() - t

    roles = list(ROLES)
    inputs = []
    for i in range(n):
        preset = body_preset(roles[i % len(roles)], i, pose=("rest", "idle", "sit")[i % 3])
        face = Face(preset.macro(Macro(african=0.3, asian=0.3, caucasian=0.4)), skin_tone=0.5)
        inputs.append((face.macro, preset.body_params, face_model.geometry(face), i, face_model.texture(face),
                       appearance_for(face)))
    t = time.perf_counter()
    build_body(*inputs[0][:4], albedo=inputs[0][4], face_model=face_model, model=body_model,
               appearance=inputs[0][5])  # warm-up: hair rig and skin-overlay fields, once per process
    warm_s = time.perf_counter() - t
    bare, times, bodies, styles = [], [], [], []
    for macro, params, head, seed, albedo, appearance in inputs:
        t = time.perf_counter()
        build_body(macro, params, head, seed, albedo=albedo, face_model=face_model, model=body_model)
        bare.append(time.perf_counter() - t)
        t = time.perf_counter()
        bodies.append(build_body(macro, params, head, seed, albedo=albedo, face_model=face_model, model=body_model,
                                 appearance=appearance))
        times.append(time.perf_counter() - t)
        styles.append(appearance.hair)
    lod_times, rig_times, lod_tris = [], [], []
    for (macro, _, head, *_), b in zip(inputs, bodies):
        t = time.perf_counter()
        levels = [lod_body(b, level) for level in LOD_BUDGETS]
        lod_times.append(time.perf_counter() - t)
        lod_tris.append([lv.metrics["triangles"] for lv in levels])
        t = time.perf_counter()
        with_face_rig(b, face_model, macro, head)
        rig_times.append(time.perf_counter() - t)
    total = np.array(times) + np.array(lod_times) + np.array(rig_times)
    t = time.perf_counter()
    sizes = [len(glb_bytes(*body_gltf(b))) for b in bodies]
    glb_s = (time.perf_counter() - t) / n
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    t = time.perf_counter()
    for i, b in enumerate(bodies):
        write_body_usd(stage, f"/Crowd/char_{i:03d}", b)
    usd_s = (time.perf_counter() - t) / n
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        stage.GetRootLayer().Export(str(Path(tmp) / "crowd.usdc"))
        usdc_s = (time.perf_counter() - t) / n
        usdc_mb = (Path(tmp) / "crowd.usdc").stat().st_size / 1e6
    verts = np.mean([sum(p.n_vertices for p in b.parts) for b in bodies])
    tris = np.mean([sum(len(p.triangles) for p in b.parts) for b in bodies])
    rows = [
        ("body model " + ("build + save (first use)" if fresh else "first load (cache present)"), first_s, "s", ""),
        ("body model load from cache (checksum verified)", load_s, "s", ""),
        ("dressing warm-up (hair rig, skin overlay; once)", warm_s, "s", ""),
        ("build_body per character, bare (mean)", float(np.mean(bare)), "s", ""),
        ("build_body per character, dressed (mean)", float(np.mean(times)), "s", "≤ 1"),
        ("build_body per character, dressed (max)", float(np.max(times)), "s", "≤ 1"),
        ("… dressing added per character (mean)", float(np.mean(times) - np.mean(bare)), "s", ""),
        ("LOD1 + LOD2 per character (mean)", float(np.mean(lod_times)), "s", ""),
        ("facial rig, 52 ARKit shapes per character (mean)", float(np.mean(rig_times)), "s", ""),
        ("body + clothes + LODs + rig per character (mean)", float(np.mean(total)), "s", "≤ 1.5"),
        ("body + clothes + LODs + rig per character (max)", float(np.max(total)), "s", "≤ 1.5"),
        ("glTF bytes per character (skin + PNG textures)", glb_s, "s", ""),
        ("UsdSkel authoring per character (in memory)", usd_s, "s", ""),
        ("usdc export per character", usdc_s, "s", ""),
    ]
    print(f"{'measure':50s} {'value':>9s}  target")
    for name, value, unit, target in rows:
        print(f"{name:50s} {value:9.4f} {unit}  {target}")
    print(f"{n} characters ({len(roles)} roles; rest/idle/sit): {verts:.0f} vertices, {tris:.0f} triangles, "
          f"{len(bodies[0].joint_names)} joints each; .glb {np.mean(sizes) / 1e6:.2f} MB each; "
          f"usdc {usdc_mb / n:.2f} MB each; hair styles {dict(zip(*np.unique(styles, return_counts=True)))}")
    lod_tris = np.array(lod_tris)
    outfits = dict(zip(*np.unique([b.clothing.style for b in bodies], return_counts=True)))
    print(f"LOD triangles: LOD1 max {lod_tris[:, 0].max()} (budget {LOD_BUDGETS[1]}), LOD2 max {lod_tris[:, 1].max()} "
          f"(budget {LOD_BUDGETS[2]}); outfits {outfits}")


def _forget_dressing() -> None:
    """Drop the per-appearance caches (hair meshes, skin overlays, eye textures) but keep the
    once-per-process ones (the head's hair rig, the overlay's static fields)."""
    from crowdgen.face import hair
    from crowdgen.render import realism

    for cached in (hair._build_cached, realism._overlay_cached, realism._eye_texture_cached):
        cached.cache_clear()


def crowd(n: int = 20) -> None:
    """Bodies inside ``crowdgen build`` (see the module docstring)."""
    import json

    from crowdgen.jobs import BuildOptions, build
    from crowdgen.jobs.preview import make_preview_job
    from crowdgen.recipe import parse_text

    recipe = parse_text(f"street: {n} passers-by")
    with tempfile.TemporaryDirectory() as tmp:
        opts = dict(job_fn=make_preview_job(), cache_dir=Path(tmp) / "cache", report=False)
        build(recipe, Path(tmp) / "warm", BuildOptions(**opts))  # fills the job cache (and loads the models)
        rows = []
        for mode in ("mesh", "blendshapes"):
            _forget_dressing()  # each character's hair, skin overlay and eyes are made again, as in a fresh build
            t = time.perf_counter()
            summary = build(recipe, Path(tmp) / mode, BuildOptions(**opts, usd_mode=mode))
            total = time.perf_counter() - t
            info = json.loads((summary.out / "build.json").read_text())
            rows.append((mode, info["body_seconds"] / n, info["export_seconds"] / n, total / n,
                         (summary.out / "scene.usda").stat().st_size / 1e6))
    print(f"\ncrowd build, street with {n} passers-by (faces cached; per character):")
    print(f"{'usd mode':12s} {'bodies s':>9s} {'export s':>9s} {'build s':>9s} {'scene.usda MB':>14s}  target")
    for mode, body_s, export_s, total_s, mb in rows:
        print(f"{mode:12s} {body_s:9.4f} {export_s:9.4f} {total_s:9.4f} {mb:14.1f}  bodies ≤ 1 s")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20)
    if (int(sys.argv[2]) if len(sys.argv) > 2 else 20) > 0:
        crowd(int(sys.argv[2]) if len(sys.argv) > 2 else 20)
