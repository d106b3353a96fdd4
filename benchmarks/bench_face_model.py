"""Face model and renderer speed (issue 2 targets: load < 1 s, decode ≤ 2 ms, render ≤ 30 ms at 224²).

Usage: .venv/bin/python benchmarks/bench_face_model.py
"""
from __future__ import annotations

import os
import time

import numpy as np


def timed(fn, repeat: int) -> float:
    fn()  # warm-up
    t = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - t) / repeat * 1000.0


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def main() -> None:
    from crowdgen.face import load_face_model
    from crowdgen.face.model import default_model_path, load_model_file
    from crowdgen.face.sampling import random_face
    from crowdgen.render import FaceRenderer, frame_face

    load_face_model()  # make sure the cache exists
    t = time.perf_counter()
    model = load_model_file(default_model_path())
    load_s = time.perf_counter() - t
    face = random_face(model, 1)
    v, tex = model.geometry(face), model.texture(face)
    theta = model.encode(v, tex)
    rows = [
        ("model load from cache (checksum verified)", load_s * 1000, "ms", "< 1000"),
        ("decode θ → mesh", timed(lambda: model.decode_geometry(theta), 500), "ms", "≤ 2"),
        ("decode θ → texture", timed(lambda: model.decode_texture(theta), 20), "ms", ""),
        ("parametric face → mesh (macro + β)", timed(lambda: model.geometry(face), 200), "ms", ""),
        ("encode mesh + texture → θ", timed(lambda: model.encode(v, tex), 20), "ms", ""),
    ]
    t = time.perf_counter()
    renderer = FaceRenderer(model, 224)
    rows.append(("renderer creation", (time.perf_counter() - t) * 1000, "ms", ""))
    framing = frame_face(model, v)
    rows.append(("render 224² front, realism layers (reused renderer)",
                 timed(lambda: renderer.render(v, tex, framing=framing), 30), "ms", ""))
    bare = FaceRenderer(model, 224, realism=False)
    rows.append(("render 224² front, bare head", timed(lambda: bare.render(v, tex, framing=framing), 30), "ms", "≤ 30"))
    # resident memory per render of changing faces (pyrender leaked ~5 MB here before
    # crowdgen.render.gl_fixes); long-lived crowd workers render thousands of times
    renderer.render(v, tex, framing=framing)
    before = _rss_mb()
    for k in range(100):
        renderer.render(v + 1e-4 * k, tex, framing=framing)
    rows.append(("resident memory growth per render (100 renders)", (_rss_mb() - before) / 100, "MB", "≈ 0"))
    big = FaceRenderer(model, 512)
    rows.append(("render 512² front", timed(lambda: big.render(v, tex, framing=framing), 10), "ms", ""))
    a = renderer.render(v, tex, framing=framing).image
    b = renderer.render(v, tex, framing=framing).image
    print(f"{'measure':52s} {'value':>9s}  target")
    for name, value, unit, target in rows:
        print(f"{name:52s} {value:8.2f} {unit}  {target}")
    print(f"deterministic renders: {np.array_equal(a, b)}; θ size {model.theta_size}; "
          f"{model.meta['n_vertices']} vertices ({model.meta['n_skin_vertices']} skin), {model.meta['n_texels']} texels")


if __name__ == "__main__":
    main()
