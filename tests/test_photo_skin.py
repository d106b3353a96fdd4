"""Photographic skin: photo albedo extraction, the region texture space, the photo appearance."""
from dataclasses import replace

import numpy as np
import pytest

from crowdgen.errors import AssetError, UnknownNameError, ValueRangeError
from crowdgen.face import Face, Macro, load_face_model
from crowdgen.face import photo_space
from crowdgen.face.sampling import random_face
from crowdgen.reconstruct import photo_texture as pt
from crowdgen.render.sh import DEFAULT_SH, shade


def test_default_model_has_the_photo_skin(model):
    assert model.appearance == "photo"
    assert model.live_components()[8:].min() == model.n_components  # 40 live texture components per region


def test_light_fit_recovers_a_side_light_and_a_constant_albedo():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(3000, 3))
    n[:, 2] = np.abs(n[:, 2]) + 0.3                      # front-facing normals
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    side = DEFAULT_SH + np.array([0, 0.05, 0, 0.35, 0, 0, 0, 0, 0])  # a strong light from the right
    albedo = np.array([0.55, 0.35, 0.25])
    linear = albedo * shade(n, side)
    view = pt.TexelView(colour=linear ** (1 / 2.2), normal=n, pixel=np.zeros((3000, 2)), weight=np.ones(3000))
    out, gamma = pt.light_removed(view, np.zeros(3000))
    # the side light is gone: the photo's shading spans 0.3 of its mean, the albedo's 1 %
    photo = view.colour.mean(axis=1)
    assert np.ptp(photo) > 0.3 * photo.mean()
    assert np.ptp(out, axis=0).max() < 0.01 * out.mean()
    assert gamma[:, 3].mean() > 0.3 * gamma[:, 0].mean()  # the fitted light points right
    # the albedo keeps the skin's colour (ratios of the channels)
    np.testing.assert_allclose(out.mean(0) / out.mean(0)[1], (albedo / albedo[1]) ** (1 / 2.2), rtol=0.02)


def test_masks_eyes_open_mouth_and_background_but_keep_the_cheeks(renderer, model):
    face = Face(Macro(gender=1.0, age=0.6))
    res = renderer.render(model.geometry(face), model.texture(face))
    lm = res.landmarks.copy()
    mask = pt.not_skin(res.image, lm)
    at = lambda p: mask[int(round(p[1])), int(round(p[0]))]  # noqa: E731
    assert at(lm[36:42].mean(0)) == 1.0 and at(lm[42:48].mean(0)) == 1.0   # eye openings
    assert at((5, 5)) > 0.9                                                 # background
    assert at(0.45 * lm[41] + 0.25 * lm[2] + 0.30 * lm[31]) == 0.0           # upper cheek
    assert at(lm[19]) == 0.0                                                # the brow is the person's
    opened = lm.copy()
    opened[[65, 66, 67]] += (0, 12)                                         # open the mouth by 12 px
    assert pt.not_skin(res.image, opened)[int(lm[66][1] + 6), int(lm[66][0])] == 1.0


def test_symmetry_fills_the_unseen_side_and_the_blend_has_no_step(model):
    tm = model.texel_map
    pos = model.texel_positions
    mirror = photo_space.mirror_texels(pos, tolerance=0.05)
    seen = (pos[:, 0] > 0.05).astype(float)                         # the photo sees one side only
    albedo = np.where(seen[:, None] > 0, [0.6, 0.4, 0.3], 0.0)
    filled, weight = pt.symmetric(albedo, seen, mirror)
    other = (pos[:, 0] < -0.05) & (seen[mirror] > 0)
    assert other.sum() > 1000 and np.allclose(filled[other], [0.6, 0.4, 0.3]) and weight[other].min() == 1.0
    base = np.full((tm.n_texels, 3), 0.5)
    front = pos[:, 2] > 0.9
    blended, feather = pt.blend_into_base(filled * front[:, None], weight * front, base, tm.flat_index, tm.size)
    # just outside the photo, the base takes the photo's colour, not its own grey
    near = ~front & (pos[:, 2] > 0.8)
    assert np.abs(blended[near].mean(0) - [0.6, 0.4, 0.3]).max() < 0.08
    assert feather.max() <= 1.0 and np.all(feather <= weight * front + 1e-12)


def test_texture_space_round_trip_regression_and_layout_check(model, tmp_path):
    rng = np.random.default_rng(1)
    n, P = 14, model.texel_map.n_texels
    base = model.texture(Face(Macro(gender=0.5)))
    demog = np.column_stack([rng.uniform(0, 1, n), rng.uniform(20, 70, n), rng.uniform(0, 0.5, n),
                             rng.uniform(0, 0.5, n), rng.uniform(0, 1, n)])
    # albedos that darken with the tone (a demographic signal) plus noise
    albedo = np.clip(base[None] * (1.0 - 0.4 * demog[:, 4, None, None]) + rng.normal(0, 0.02, (n, P, 3)), 0, 1)
    arrays, stats = photo_space.fit_space(model, np.round(albedo * 255).astype(np.uint8), demog, m=40)
    path = photo_space.save_space(tmp_path / "space.npz", arrays, {"format": photo_space.SPACE_FORMAT})
    space = photo_space.load_photo_space_for(model.texel_map.flat_index, model.texel_map.region, path)
    code = space.encode(albedo[0])
    again = space.encode(space.texture(code))
    np.testing.assert_allclose(again, code, atol=1e-6)               # orthonormal after the int8 rounding
    dark, light = (space.texture(space.demographic_code(0.5, 40, (0.2, 0.2, 0.6), t)) for t in (1.0, 0.0))
    assert dark.mean() < light.mean() - 0.1
    a = space.sample_code(0.5, 40, (0.2, 0.2, 0.6), 0.5, seed=3)
    assert np.array_equal(a, space.sample_code(0.5, 40, (0.2, 0.2, 0.6), 0.5, seed=3))
    assert not np.array_equal(a, space.sample_code(0.5, 40, (0.2, 0.2, 0.6), 0.5, seed=4))
    with pytest.raises(AssetError, match="another head texel layout"):
        photo_space.load_photo_space_for(model.texel_map.flat_index[::-1], model.texel_map.region, path)


def test_photo_faces_follow_their_demographics_and_seed(model):
    man, woman = (Face(Macro(gender=g, age=0.6, african=0, asian=0, caucasian=1), 0.3) for g in (1.0, 0.0))
    old = replace(man, macro=replace(man.macro, age=1.0))
    t_man, t_woman, t_old = model.texture(man), model.texture(woman), model.texture(old)
    assert np.abs(t_man - t_woman).mean() > 0.01 and np.abs(t_man - t_old).mean() > 0.01
    seeded = replace(man, skin_seed=5)
    assert np.abs(model.texture(seeded) - t_man).mean() > 0.005
    np.testing.assert_array_equal(model.texture(seeded), model.texture(replace(man, skin_seed=5)))
    # a face carries its photo skin through JSON
    code = tuple(np.round(model.split_theta(model.encode_face(seeded))[1].ravel(), 4))
    carried = Face.from_dict(replace(man, skin_code=code).to_dict())
    assert np.abs(model.texture(carried) - model.texture(seeded)).max() < 2e-3
    with pytest.raises(ValueRangeError, match="skin_code must have"):
        model.texture(replace(man, skin_code=(0.0, 1.0)))
    # random faces draw their own skin
    assert random_face(model, 3).skin_seed is not None


def test_procedural_appearance_stays_available(monkeypatch):
    procedural = load_face_model(appearance="procedural")
    assert procedural.appearance == "procedural"
    face = Face(Macro(gender=1.0))
    np.testing.assert_array_equal(procedural.texture(face), procedural.texture(replace(face, skin_seed=9)))
    assert random_face(procedural, 3).skin_seed is None
    with pytest.raises(UnknownNameError):
        load_face_model(appearance="photographic")
    monkeypatch.setenv("CROWDGEN_APPEARANCE", "cartoon")
    from crowdgen.face.build import default_appearance

    with pytest.raises(UnknownNameError, match="CROWDGEN_APPEARANCE"):
        default_appearance()


def test_ethnicity_shares_are_regressed_in_macro_units(model):
    # raters split their votes: the faces an ethnicity leads have a mean share well below 1
    rng = np.random.default_rng(2)
    african = np.concatenate([rng.uniform(0.5, 0.62, 30), rng.uniform(0.0, 0.1, 300)])
    asian = np.concatenate([rng.uniform(0.0, 0.1, 30), rng.uniform(0.0, 0.15, 300)])
    shares = np.column_stack([african, asian])
    none, clear = photo_space.share_calibration(shares)
    assert 0.5 < clear[0] < 0.6 and none[0] < 0.1
    macro = photo_space.macro_shares(shares, none, clear)
    assert abs(macro[:30, 0].mean() - 1.0) < 1e-9 and abs(macro[30:, 0].mean()) < 1e-9
    # the shipped space: a macro-African face's code lies among the photographed faces' (the
    # regression on raw rated shares put it 3.5 SD out on some components: orange skin)
    a = model.arrays
    for gender in (0.05, 0.95):
        code = photo_space.demographic_code(a["photo_centre"], a["photo_intercept"], a["photo_slopes"], gender, 40,
                                            (1.0, 0.0, 0.0), 0.5)
        assert np.abs(code).max() < 2.5
