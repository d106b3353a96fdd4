"""MakeHuman outfits fitted by their .mhclo rule: data, fit, skin hiding, colours, roles and recipes."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from crowdgen.body import BodyParams, body_preset, build_body, load_body_model
from crowdgen.body import outfits
from crowdgen.body.clothing import make_clothing
from crowdgen.face import Face, Macro
from crowdgen.face.macro import years_to_age
from crowdgen.recipe import expand, load_recipe, load_scene
from crowdgen.recipe.schema import RecipeError


@pytest.fixture(scope="module")
def body_model():
    return load_body_model()


def _body(model, body_model, outfit: str, macro: Macro, seed: int = 0, pose: str = "rest"):
    face = Face(macro, 0.5, {})
    params = BodyParams(clothing=make_clothing(outfit, np.random.default_rng(seed)), pose=pose)
    return build_body(macro, params, model.geometry(face), seed, face_model=model, model=body_model)


def test_every_outfit_has_its_pieces_sorted():
    kinds = {name: np.bincount(outfits.garment_asset(name).piece_kind, minlength=4) for name in
             outfits.OUTFIT_NAMES + outfits.SHOE_NAMES}
    outer, inner, lower, shoes = range(4)
    for name in outfits.SHOE_NAMES:
        assert kinds[name][shoes] == kinds[name].sum()
    for name in outfits.OUTFIT_NAMES:
        assert kinds[name][shoes] == 0 and kinds[name][outer] > 0, name
    # a suit: jacket, the shirt and tie under it, trousers; overalls over a shirt
    assert (kinds["male_elegantsuit01"][[outer, inner, lower]] > 500).all()
    assert kinds["male_worksuit01"][inner] > 500
    assert kinds["female_casualsuit01"][lower] > 500  # trousers


@pytest.mark.parametrize("macro", [Macro(gender=1.0, weight=0.5), Macro(gender=0.0, weight=1.0, muscle=0.2),
                                   Macro(gender=1.0, weight=0.0, muscle=1.0), Macro(gender=0.3, age=years_to_age(9))])
def test_outfit_follows_any_body(model, body_model, macro):
    """The fitted outfit lies on the body it was fitted to, whatever its shape: every garment
    vertex within a few centimetres of the body, and the garment as wide as the body it covers."""
    body = _body(model, body_model, "male_casualsuit05", macro)
    verts_m = (body.vertices_dm[:13380] + body.offset_dm) * 0.1  # the hm08 body group, grounded
    for part in ("outfit", "shoes"):
        p = body.parts[body.part_index(part)].positions
        d, _ = cKDTree(verts_m).query(p)
        assert np.median(d) < 0.035 and np.quantile(d, 0.99) < 0.10, (part, np.median(d), d.max())
    cloth = body.parts[body.part_index("outfit")].positions
    waist = np.abs(cloth[:, 1] - np.median(cloth[:, 1])) < 0.02
    skin_waist = np.abs(verts_m[:, 1] - np.median(cloth[:, 1])) < 0.02
    ratio = np.ptp(cloth[waist, 0]) / np.ptp(verts_m[skin_waist, 0])
    assert 0.95 < ratio < 1.4, ratio


def test_outfit_hides_the_skin_it_covers_and_is_skinned(model, body_model):
    body = _body(model, body_model, "male_worksuit01", Macro(gender=1.0), pose="sit")
    names = [p.name for p in body.parts]
    assert names[:5] == ["skin", "eyes", "teeth", "outfit", "shoes"]
    hidden = set(outfits.garment_asset("male_worksuit01").hidden.tolist()) | set(
        outfits.garment_asset(outfits.OUTFITS["male_worksuit01"][1]).hidden.tolist())
    hidden -= set(body.head_index.tolist())
    skin_src = body.sources[0]
    skin = body.parts[0]
    kept = skin_src[np.unique(skin.triangles)]
    assert not (set(kept.tolist()) & hidden)  # no triangle of covered skin is kept
    for k in (3, 4):
        part, j, w = body.parts[k], body.joints[k], body.weights[k]
        assert part.texture is not None and part.texture.shape[2] == 3
        np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-6)
        assert j.shape == (part.n_vertices, 4)
    # skinned with the body: seated, the trouser legs bend with the thighs
    posed = body.posed_parts()[3].positions
    assert np.ptp(posed[:, 2]) > np.ptp(body.parts[3].positions[:, 2]) + 0.2


def test_outfit_colours_come_from_the_seed():
    a = make_clothing("male_elegantsuit01", np.random.default_rng(1))
    b = make_clothing("male_elegantsuit01", np.random.default_rng(1))
    assert a == b and a.outfit.colours[2] == a.outfit.colours[0]  # a suit's trousers match its jacket
    colours = {make_clothing("male_casualsuit02", np.random.default_rng(s)).outfit.colours for s in range(12)}
    assert len(colours) >= 6
    tex = outfits.garment_texture(outfits.garment_asset("male_elegantsuit01"), a.outfit)
    assert tex.shape == (outfits.OUTFIT_TEXTURE, outfits.OUTFIT_TEXTURE, 3)
    with pytest.raises(Exception, match="did you mean 'male_worksuit01'"):
        make_clothing("male_worksuit1", np.random.default_rng(0))


def test_roles_dress_for_their_part():
    assert body_preset("boss", 3, gender=1.0).body_params.clothing.style == "male_elegantsuit01"
    assert body_preset("boss", 3, gender=0.0).body_params.clothing.style == "female_elegantsuit01"
    assert body_preset("guard", 5, gender=1.0).body_params.clothing.style == "male_worksuit01"
    enemy = body_preset("enemy", 2, gender=1.0).body_params.clothing.outfit
    assert max(max(c) for c in enemy.colours) < 0.35  # dark clothes
    styles = {body_preset("man", s).body_params.clothing.style for s in range(20)}
    assert len(styles) >= 4 and all(s.startswith("male_casualsuit") for s in styles)
    assert body_preset("man", 1, outfit="male_worksuit01").body_params.clothing.style == "male_worksuit01"


def test_recipe_outfit_key(tmp_path):
    good = tmp_path / "r.toml"
    good.write_text('scene = "office"\n[[group]]\nname = "crew"\ncount = 2\nrole = "man"\noutfit = "male_worksuit01"\n')
    recipe = load_recipe(str(good))
    jobs = expand(recipe, load_scene(recipe.scene))
    assert [j.outfit for j in jobs] == ["male_worksuit01"] * 2
    good.write_text('scene = "office"\n[[group]]\nname = "crew"\nrole = "man"\noutfit = "male_worksuit"\n')
    with pytest.raises(RecipeError) as info:
        load_recipe(str(good))
    e = info.value
    assert e.line == 5 and e.field == "group[0].outfit" and "did you mean 'male_worksuit01'" in str(e)
