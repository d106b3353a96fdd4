import numpy as np
import pytest

from crowdgen.errors import AssetError, ValueRangeError
from crowdgen.face import Face
from crowdgen.face.sampling import random_face
from crowdgen.impression.features import extract_features
from crowdgen.render import frame_face
from crowdgen.similarity import REFERENCE_PATH, SimilarityCost, identity_distance, load_reference
from damage import damaged_copy


@pytest.fixture(scope="module")
def descriptors(model, renderer):
    """Descriptors of a face (twice), a small edit of it, and another random face."""
    face = random_face(model, 11)
    fr = frame_face(model, model.geometry(face))

    def desc(f, framing=None):
        v, t = model.geometry(f), model.texture(f)
        res = renderer.render(v, t, framing=framing or frame_face(model, v))
        return extract_features(res.image, landmarks68=res.landmarks).descriptor

    edit = Face(face.macro, face.skin_tone, {**face.attributes, "mouth-angles-up": 0.3})
    return {"base": desc(face, fr), "again": desc(face, fr), "edit": desc(edit, fr),
            "other1": desc(random_face(model, 12))}


def test_identity_distance_self_edit_other(descriptors):
    d = descriptors
    assert identity_distance(d["base"], d["again"]) == 0.0
    small = identity_distance(d["base"], d["edit"])
    assert 0.0 < small < identity_distance(d["base"], d["other1"])
    stack = identity_distance(np.stack([d["base"], d["other1"]]), d["base"])
    assert stack.shape == (2,) and stack[0] == 0.0
    with pytest.raises(ValueRangeError):
        identity_distance(np.zeros(128), np.zeros(64))


def test_similarity_cost_is_normalised(descriptors):
    d = descriptors
    cs = SimilarityCost(d["base"])
    ref = load_reference()
    assert cs.g_max == pytest.approx(identity_distance(ref.descriptors, d["base"]).max())
    assert cs(d["again"]) == 0.0
    costs = cs(np.stack([d["edit"], d["other1"]]))
    assert np.all((costs >= 0) & (costs <= 1.5))
    assert costs[0] < 0.5 * costs[1]
    # over the reference set itself Cs lies in [0, 1] by construction
    assert np.all(cs(ref.descriptors) <= 1.0 + 1e-12)


def test_reference_set_metadata(model):
    ref = load_reference()
    assert ref.descriptors.shape == (200, 128)
    assert np.array_equal(ref.seeds, np.arange(200))
    assert ref.meta["format"] == "crowdgen-similarity-reference/1"
    assert ref.compatible_with(model)


def test_corrupt_reference_is_refused(tmp_path):
    bad = damaged_copy(REFERENCE_PATH, tmp_path / "ref.npz")
    with pytest.raises(AssetError):
        load_reference(bad)
    with pytest.raises(AssetError):
        load_reference(tmp_path / "missing.npz")
    with pytest.raises(ValueRangeError):
        SimilarityCost(np.zeros(5))
