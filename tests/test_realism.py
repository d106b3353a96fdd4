"""Fast tests of render realism: hair, brow strips, appearance, multi-view averaging, export."""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from crowdgen.errors import CrowdgenError
from crowdgen.face import Face, Macro
from crowdgen.face.brows import PHOTO_SKIN_STRIP_SHARE, drawn_over
from crowdgen.face.model import Appearance, appearance_for
from crowdgen.render import frame_face

WOMAN = Face(Macro(gender=0.0, age=0.6, african=0.15, asian=0.15, caucasian=0.7), hair="long")
MAN = Face(Macro(gender=1.0, age=0.6, african=0.15, asian=0.7, caucasian=0.15), hair="crop")


def _render(renderer, model, face, attributes=None, layers=None, framing=None):
    f = dataclasses.replace(face, attributes=attributes or {})
    v, t = model.geometry(f), model.texture(f)
    saved = set(renderer.layers)
    if layers is not None:
        renderer.layers = set(layers)
    try:
        return renderer.render(v, t, framing=framing or frame_face(model, model.geometry(face), face=face))
    finally:
        renderer.layers = saved


def test_face_hair_field_round_trips_and_is_checked():
    assert Face().hair == "auto" and "hair" not in Face().to_dict()  # old face files and hashes unchanged
    assert Face.from_dict(WOMAN.to_dict()) == WOMAN
    with pytest.raises(CrowdgenError, match="hair style"):
        Face(hair="mohawk")


def test_appearance_is_deterministic_and_follows_gender(model):
    assert appearance_for(WOMAN) == appearance_for(WOMAN)
    auto_w = appearance_for(dataclasses.replace(WOMAN, hair="auto"))
    auto_m = appearance_for(dataclasses.replace(MAN, hair="auto"))
    assert auto_w.hair in ("long", "bob") and auto_m.hair in ("crop", "side_part", "buzz", "bald")
    assert auto_w.brows.thickness < auto_m.brows.thickness
    # θ-only faces get an appearance from the head shape
    est_w = model.estimate_appearance(model.geometry(WOMAN), model.texture(WOMAN))
    est_m = model.estimate_appearance(model.geometry(MAN), model.texture(MAN))
    assert isinstance(est_w, Appearance) and est_w.gender < 0.5 < est_m.gender


def test_hair_is_in_the_render_and_the_export(model, renderer, tmp_path):
    with_hair = _render(renderer, model, WOMAN)
    without = _render(renderer, model, WOMAN, layers=set(renderer.layers) - {"hair"})
    changed = np.abs(with_hair.image.astype(int) - without.image.astype(int)).sum(axis=2) > 30
    assert changed.mean() > 0.08  # the hair frames the face
    assert with_hair.mask.sum() > without.mask.sum()
    # the face itself is not covered: landmarks stay on unchanged pixels
    lm = np.round(with_hair.landmarks[17:68]).astype(int)
    assert changed[lm[:, 1], lm[:, 0]].mean() < 0.1

    from crowdgen.export import export_glb, face_parts, validate_glb
    from crowdgen.export.validate import validator_available

    v, t = model.geometry(WOMAN), model.texture(WOMAN)
    parts = face_parts(model, v, t, appearance=appearance_for(WOMAN))
    names = [p.name for p in parts]
    assert names == ["skin", "eyes", "teeth", "hair"]
    hair = parts[-1]
    assert hair.positions[:, 1].max() > parts[0].positions[:, 1].max()  # above the scalp
    np.testing.assert_allclose(np.linalg.norm(hair.normals, axis=1), 1.0, atol=1e-6)
    assert [p.name for p in face_parts(model, v, t)] == ["skin", "eyes", "teeth"]  # bare export unchanged
    if validator_available():
        report = validate_glb(export_glb(parts, tmp_path / "hair.glb"))
        assert report["numErrors"] == 0, report["messages"]


def _brow_centroids(renderer, model, face, attributes, framing):
    """Image-space centroid (x, y) of each brow's hair pixels (render minus render without brows)."""
    on = _render(renderer, model, face, attributes, framing=framing)
    off = _render(renderer, model, face, attributes, layers=set(renderer.layers) - {"brows"}, framing=framing)
    dark = (off.image.astype(int) - on.image.astype(int)).sum(axis=2) > 40
    ys, xs = np.nonzero(dark)
    mid = renderer.resolution / 2
    inner = np.abs(xs - mid) < np.percentile(np.abs(xs - mid), 30)
    return np.array([ys.mean(), ys[inner].mean()]), on.landmarks


def test_brow_attributes_move_brow_pixels_and_brow_landmarks(model, renderer):
    framing = frame_face(model, model.geometry(MAN), face=MAN)
    base, lm0 = _brow_centroids(renderer, model, MAN, {}, framing)
    down, lm_down = _brow_centroids(renderer, model, MAN, {"eyebrows-trans-down": 1.0}, framing)
    assert down[0] > base[0] + 1.0  # image y grows downward: the drawn brows moved down
    assert lm_down[17:27, 1].mean() > lm0[17:27, 1].mean() + 0.5  # and so did landmarks 17-26
    vee, lm_vee = _brow_centroids(renderer, model, MAN, {"eyebrows-angle-down": 1.0}, framing)
    assert vee[1] > base[1] + 0.5  # inner ends lowered in the render …
    assert lm_vee[[21, 22], 1].mean() > lm0[[21, 22], 1].mean()  # … and in the landmarks
    assert lm_vee[[17, 26], 1].mean() < lm0[[17, 26], 1].mean()  # the tails rise (MakeHuman's target)


def test_brows_pushed_back_stay_on_the_skin(model, renderer):
    """Pushing the brow ridge back used to sink the brow strip under the skin around it, and the brows
    vanished from the render (the search found it: 9 of 60 results lost > 40 % of their brow pixels)."""
    framing = frame_face(model, model.geometry(MAN), face=MAN)  # over the photo skin, women draw no strip
    on, off = set(renderer.layers), set(renderer.layers) - {"brows"}

    def brow_pixels(attributes, framing):
        a = _render(renderer, model, MAN, attributes, on, framing).image.astype(int)
        b = _render(renderer, model, MAN, attributes, off, framing).image.astype(int)
        return int((np.abs(a - b).sum(-1) > 30).sum())

    back = {"eyebrows-trans-forward": -0.6}
    start = brow_pixels({}, framing)
    assert brow_pixels(back, dataclasses.replace(framing, brow_floor=None)) < 0.5 * start  # the old placement
    assert brow_pixels(back, framing) > 0.9 * start
    # the start face itself is drawn exactly as without the floor
    plain = _render(renderer, model, MAN, {}, on, dataclasses.replace(framing, brow_floor=None)).image
    np.testing.assert_array_equal(_render(renderer, model, MAN, {}, on, framing).image, plain)


def test_photo_skin_draws_brow_strips_only_where_its_albedo_lacks_them(model, renderer):
    """The photo skin's albedo holds the photographed brows; full strips on top drew them twice
    (1.8x the photographed darkness for women, benchmarks/bench_brows.py). Over it women draw no
    strip and men a quarter of one; the procedural skin keeps the whole strip."""
    params = appearance_for(MAN).brows
    assert drawn_over(SimpleNamespace(appearance="procedural"), params, 1.0) == params
    photo = SimpleNamespace(appearance="photo")
    assert drawn_over(photo, params, 0.0).density == 0.0
    assert drawn_over(photo, params, 1.0).density == pytest.approx(PHOTO_SKIN_STRIP_SHARE * params.density)
    assert model.appearance == "photo"
    on, off = set(renderer.layers), set(renderer.layers) - {"brows"}

    def strip_pixels(face):
        a = _render(renderer, model, face, None, on).image.astype(int)
        b = _render(renderer, model, face, None, off).image.astype(int)
        return int((np.abs(a - b).sum(-1) > 30).sum())

    assert strip_pixels(WOMAN) == 0
    assert strip_pixels(MAN) > 50


def test_several_views_reduce_score_noise(model, renderer):
    # a camera shifted by a pixel or two changes what the image-detected landmarks find; averaging
    # the views (head turns of ±7°) makes the scores steadier
    from crowdgen.impression.ensemble import load_ensemble
    from crowdgen.synthesis.evaluator import FaceEvaluator

    v, t = model.geometry(MAN), model.texture(MAN)
    framing = frame_face(model, v, face=MAN)
    ensemble = load_ensemble()
    rng = np.random.default_rng(1)
    offsets = [(float(rng.uniform(-1.5, 1.5)), float(rng.uniform(-1.5, 1.5))) for _ in range(4)]
    noise = {}
    for k in (1, 3):
        zs = []
        for dx, dy in offsets:
            ev = FaceEvaluator(model, ensemble, renderer, framing.shifted(dx, dy, renderer.resolution), views=k)
            zs.append(ev.evaluate_arrays(v, t).z.mean(axis=0))
        noise[k] = float(np.std(zs, axis=0, ddof=1).mean())
    assert noise[3] < 0.25 and noise[3] < 0.85 * noise[1], noise
    with pytest.raises(ValueError):
        FaceEvaluator(model, ensemble, renderer, views=0)


def test_screening_then_completing_reads_the_face_as_one_evaluation(model, renderer):
    # delayed acceptance reads the front view first and adds the other views only when needed
    from crowdgen.impression.ensemble import load_ensemble
    from crowdgen.synthesis.evaluator import FaceEvaluator

    v, t = model.geometry(MAN), model.texture(MAN)
    ev = FaceEvaluator(model, load_ensemble(), renderer, frame_face(model, v, face=MAN), views=3)
    whole = ev.evaluate_arrays(v, t)
    screening = ev.screen(v, t)
    front_only = FaceEvaluator(model, load_ensemble(), renderer, ev.framing, views=1).evaluate_arrays(v, t)
    np.testing.assert_allclose(screening.evaluation.z, front_only.z, atol=1e-4)
    completed = ev.complete(screening, v, t)
    np.testing.assert_allclose(completed.z, whole.z, atol=1e-4)  # descriptors batched 1 + 2 instead of 3
    np.testing.assert_allclose(completed.descriptor, whole.descriptor, atol=1e-5)
    assert np.array_equal(completed.image, whole.image)
    assert (ev.timings.evaluations, ev.timings.screenings) == (2, 1)


def test_skin_texture_reuse_never_serves_a_stale_skin(model):
    # the renderer keeps the uploaded skin while the albedo stays the same; a changed albedo is drawn anew
    from crowdgen.render import FaceRenderer

    v, t = model.geometry(WOMAN), model.texture(WOMAN)
    darker = t * 0.8
    with FaceRenderer(model, 224) as warm, FaceRenderer(model, 224) as cold:
        framing = frame_face(model, v, face=WOMAN)
        first = warm.render(v, t, framing=framing).image
        again = warm.render(v, darker, framing=framing).image
        assert np.array_equal(again, cold.render(v, darker, framing=framing).image)
        assert not np.array_equal(first, again)
        assert np.array_equal(warm.render(v, t, framing=framing).image, first)


def test_realistic_render_is_deterministic(model, renderer):
    a = _render(renderer, model, WOMAN).image
    b = _render(renderer, model, WOMAN).image
    assert np.array_equal(a, b)
    from crowdgen.face.hair import build_hair

    app = appearance_for(MAN)
    h1 = build_hair(model, app.hair, app.seed, app.hair_colour)
    assert h1 is build_hair(model, app.hair, app.seed, app.hair_colour)
    np.testing.assert_allclose(h1.place(model.v0), h1.positions, atol=1e-9)  # anchors reproduce the mesh


def test_age_folds_darken_the_lower_face_of_old_faces_only(model):
    from crowdgen.render import realism

    def overlay(age_years):
        m = dataclasses.replace(WOMAN.macro, age=0.9 if age_years > 60 else 0.47)
        face = dataclasses.replace(WOMAN, macro=m)
        app = appearance_for(face, seed=7)
        return realism.skin_overlay(model, app).multiply[:, 0], app

    young, app_young = overlay(30)
    old, app_old = overlay(77)
    # the same person: only what follows the age differs
    assert (app_young.hair, app_young.iris_colour) == (app_old.hair, app_old.iris_colour)
    pos = realism.texel_geometry(model).pos
    lm = model.v0[model.landmarks.ibug68]
    ala, corner = lm[35], lm[54]
    u = 0.1 * (lm[45, 0] - lm[36, 0])
    # the band between the nose wing and the mouth corner, lateral to both, where the nasolabial
    # fold runs (both sides), and the cheek well away from any fold
    ax = np.abs(pos[:, 0])
    fold = (ax > corner[0] + 0.2 * u) & (ax < corner[0] + 1.3 * u) & (pos[:, 1] > corner[1] + 0.2 * u)
    fold &= (pos[:, 1] < ala[1]) & (pos[:, 2] > ala[2] - 3 * u)
    cheek = (np.abs(ax - (corner[0] + 3.5 * u)) < 0.5 * u) & (np.abs(pos[:, 1] - lm[30, 1]) < 0.5 * u)
    assert fold.sum() > 20 and cheek.sum() > 4
    darker = young / np.maximum(old, 1e-6)
    assert abs(np.median(darker[cheek]) - 1.0) < 0.05  # not a darker face
    # a visible crease at 77, on both sides
    left, right = fold & (pos[:, 0] > 0), fold & (pos[:, 0] < 0)
    assert min(np.percentile(darker[left], 95), np.percentile(darker[right], 95)) > 1.12


def test_fine_lines_roughen_the_skin_of_old_faces_only(model, monkeypatch):
    from crowdgen.render import realism

    def multiply(age, depth):
        monkeypatch.setattr(realism, "FINE_LINE_DEPTH", depth)
        realism._overlay_cached.cache_clear()
        face = dataclasses.replace(WOMAN, macro=dataclasses.replace(WOMAN.macro, age=age))
        return realism.skin_overlay(model, appearance_for(face, seed=7)).multiply[:, 0]

    depth = realism.FINE_LINE_DEPTH
    try:
        young_age, old_age = 0.6, 0.9  # 38 years (before the onset at 40) and 77
        assert np.array_equal(multiply(young_age, depth), multiply(young_age, 0.0))
        with_lines, without = multiply(old_age, depth), multiply(old_age, 0.0)
    finally:
        realism._overlay_cached.cache_clear()
    pos = realism.texel_geometry(model).pos
    lm = model.v0[model.landmarks.ibug68]
    u = 0.1 * (lm[45, 0] - lm[36, 0])
    cheek = (np.abs(np.abs(pos[:, 0]) - (lm[54, 0] + 2.5 * u)) < 0.8 * u) & (np.abs(pos[:, 1] - lm[30, 1]) < 0.8 * u)
    ratio = with_lines[cheek] / without[cheek]
    assert cheek.sum() > 20
    assert ratio.max() <= 1.0 + 1e-6  # the lines only darken
    # a network of thin lines: a share of the cheek darkened, most of it untouched
    lined = (ratio < 0.97).mean()
    assert 0.05 < lined < 0.5
    assert np.median(ratio) > 0.97
