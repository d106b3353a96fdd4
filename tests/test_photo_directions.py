"""Texture attributes learned from the photographed skins (issue 22 item 3): the named photo directions."""
from dataclasses import replace

import numpy as np
import pytest

from crowdgen.checked_npz import load_checked_npz, save_checked_npz
from crowdgen.errors import AssetError, UnknownNameError
from crowdgen.face import Face, Macro, load_face_model
from crowdgen.face import photo_space
from crowdgen.face.catalogue import PHOTO_DIRECTIONS
from crowdgen.face.regions import REGIONS
from crowdgen.face.sampling import random_face
from crowdgen.face.signature import mismatch
from crowdgen.synthesis.optimizer import MoveSampler, SynthesisConfig, searched_attributes, unproposed_attributes

NAMES = [f"tex-photo-{n}-{end}" for n in PHOTO_DIRECTIONS for end in ("more", "less")]


def test_the_photo_model_offers_the_directions_and_the_procedural_one_does_not(model):
    assert [n for n in model.attribute_names if n.startswith("tex-photo-")] == NAMES
    assert not set(NAMES) & set(model.base_attribute_names)
    procedural = load_face_model(appearance="procedural")
    assert not any(n.startswith("tex-photo-") for n in procedural.attribute_names)  # the CC0-only path
    with pytest.raises(UnknownNameError, match="need the photo skin"):
        procedural.texture(Face(Macro(), 0.5, {"tex-photo-age-more": 0.5}))
    # the model's signature (and so every data file built on it) covers the base attributes only
    assert mismatch(model) == ""


def test_a_direction_changes_every_region_and_decodes_exactly(model):
    man = Face(Macro(gender=0.95, age=0.6, african=0.1, asian=0.1, caucasian=0.8), 0.4)
    half = model.theta_size // 2
    for name in PHOTO_DIRECTIONS:
        more, less = (model.attribute_delta_theta(f"tex-photo-{name}-{end}") for end in ("more", "less"))
        np.testing.assert_array_equal(more, -less)
        assert not more[:half].any()  # texture only
        blocks = np.abs(more[half:]).reshape(len(REGIONS), -1).sum(axis=1)
        assert (blocks > 0).all()  # a whole-face change: no step at the region borders
        face = replace(man, attributes={f"tex-photo-{name}-more": 0.7, "nose-point-up": 0.4})
        np.testing.assert_allclose(model.decode_texture(model.encode_face(face)), model.texture(face), atol=1e-7)


def test_the_directions_do_what_they_are_named(model):
    tm = model.texel_map
    man = Face(Macro(gender=0.95, age=0.5, african=0.1, asian=0.1, caucasian=0.8), 0.4)
    base = model.texture(man)
    bearded = model.texture(replace(man, attributes={"tex-photo-beard-more": 1.0}))
    shaved = model.texture(replace(man, attributes={"tex-photo-beard-less": 1.0}))
    shadow = photo_space.beard_shadow(np.stack([shaved, base, bearded]), tm.region)
    _, meta = load_checked_npz(photo_space.DIRECTIONS_PATH, photo_space.DIRECTIONS_FORMAT)
    sd = meta["stats"]["beard"]["property_sd"]
    assert shadow[0] < shadow[1] < shadow[2] and shadow[2] - shadow[1] > 0.5 * sd
    darker = model.texture(replace(man, attributes={"tex-photo-tone-more": 1.0}))
    assert photo_space.luminance(darker).mean() < photo_space.luminance(base).mean() - 0.03
    # older skin is what the regression on the rated age gives: the age a face's own demographics add
    older = model.texture(replace(man, attributes={"tex-photo-age-more": 1.0}))
    by_age = model.texture(replace(man, macro=replace(man.macro, age=0.9)))
    assert np.corrcoef((older - base).ravel(), (by_age - base).ravel())[0, 1] > 0.5


def test_moves_of_a_direction_decode_every_region_and_the_search_leaves_tone_and_women_beards_alone(model):
    config = SynthesisConfig()
    region_of = np.array([s.region_index for s in model.attributes])
    sampler = MoveSampler(model.delta_theta_table, region_of, np.full(len(REGIONS), 1 / len(REGIONS)), None,
                          {"hostile": 1.0}, model.n_components, config, np.ones(len(region_of), bool))
    a = model.attribute_names.index("tex-photo-age-more")
    theta = model.encode_face(Face(Macro(gender=0.9), 0.5))
    proposal = sampler._apply(theta, np.zeros(len(region_of)), a, 0.8, "region")
    assert proposal.changed_regions == tuple(range(len(REGIONS)))
    full = model.decode_texture(proposal.theta)
    partial = model.decode_texture_regions(proposal.theta, proposal.changed_regions, model.decode_texture(theta))
    np.testing.assert_array_equal(partial, full)
    # by default the search moves none of them (SynthesisConfig.photo_directions); with them, never the tone,
    # and a woman no photo beard
    assert set(NAMES) <= set(unproposed_attributes(model, 0.9))
    searched = searched_attributes(model, photo_directions=True)
    assert {"tex-photo-tone-more", "tex-photo-tone-less"} <= set(unproposed_attributes(model, 0.9, searched))
    assert "tex-photo-beard-more" in unproposed_attributes(model, 0.1, searched)
    assert not {"tex-photo-beard-more", "tex-photo-age-more"} & set(unproposed_attributes(model, 0.9, searched))


def test_random_faces_never_draw_them_and_another_space_carries_them(model, tmp_path):
    for seed in range(200):
        assert not set(random_face(model, seed).attributes) & set(NAMES)
    # a model on another texture space (a cross-validation fold) keeps each direction's albedo change,
    # projected into that space: on the shipped space itself the round trip is exact
    tm = model.texel_map
    space = photo_space.load_photo_space_for(tm.flat_index, tm.region)
    again = model.with_photo_space(space)
    np.testing.assert_allclose(again.delta_theta_table, model.delta_theta_table, atol=1e-6)
    # a directions file fitted in another space is refused, with the fix
    arrays, meta = load_checked_npz(photo_space.DIRECTIONS_PATH, photo_space.DIRECTIONS_FORMAT)
    path = tmp_path / "directions.npz"
    save_checked_npz(path, arrays, {**meta, "space_digest": "0" * 64})
    with pytest.raises(AssetError, match="another photo texture space") as err:
        photo_space.load_directions_for(space, path)
    assert "build_photo_texture_directions.py" in err.value.hint
