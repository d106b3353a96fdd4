import numpy as np
import pytest

from crowdgen.errors import AssetError, UnknownNameError, ValueRangeError
from crowdgen.face import REGIONS, Face, Macro
from crowdgen.face.sampling import random_face


def test_catalogue_has_160_plus_named_attributes_in_every_region(model):
    names = model.attribute_names
    assert len(names) >= 160 and len(set(names)) == len(names)
    kinds = {s.kind for s in model.attributes}
    assert kinds == {"geometry", "texture"}
    assert {s.region for s in model.attributes} == set(REGIONS)
    assert model.attribute("mouth-scale-horiz-incr").label == "mouth wider"
    assert model.attribute("nose-point-up").label == "nose tip up"
    assert model.attribute("eyebrows-angle-down").label == "brows angled down"


def test_every_attribute_is_confined_to_its_region(model):
    base = set(model.base_attribute_names)  # the named photo directions act on the whole face (their own test)
    for spec in model.attributes:
        if spec.name not in base:
            continue
        dv, dt = model.attribute_delta(spec.name)
        if dv is not None:
            outside = model.region != spec.region_index
            assert np.abs(dv[outside]).max() < 1e-6, spec.name
            assert np.abs(dv).max() > 1e-4, f"{spec.name} does nothing"
        else:
            outside = model.texel_map.region != spec.region_index
            assert np.abs(dt[outside]).max() < 1e-6, spec.name
            assert np.abs(dt).max() > 1e-3, f"{spec.name} does nothing"


def test_attributes_are_linear_in_beta(model):
    base = Face(Macro(gender=0.8, age=0.6))
    v0, t0 = model.geometry(base), model.texture(base)
    for name in ("mouth-angles-up", "chin-width-incr", "tex-lip-tint-more"):
        half = Face(base.macro, attributes={name: 0.5})
        full = Face(base.macro, attributes={name: 1.0})
        neg = Face(base.macro, attributes={name: -1.0})
        np.testing.assert_allclose(model.geometry(half) - v0, 0.5 * (model.geometry(full) - v0), atol=1e-9)
        np.testing.assert_allclose(model.texture(half) - t0, 0.5 * (model.texture(full) - t0), atol=1e-5)
        np.testing.assert_allclose(model.geometry(neg) - v0, -(model.geometry(full) - v0), atol=1e-9)


def test_attribute_edits_do_not_move_the_neck_seam(model):
    # the ring where the head meets the body is outside every region's falloff
    ring = model.arrays["falloff"][model.part == 0].sum(axis=1) == 0
    assert ring.sum() > 20
    deltas = np.abs(model.attr_geom[:, model.part == 0][:, ring]).max()
    assert deltas == 0.0


def test_macro_identity_changes_the_head(model):
    female = model.macro_geometry(Macro(gender=0.0))
    male = model.macro_geometry(Macro(gender=1.0))
    young = model.macro_geometry(Macro(age=0.5))
    old = model.macro_geometry(Macro(age=1.0))
    mm = lambda a, b: np.linalg.norm(a - b, axis=1).max() * 100  # noqa: E731
    assert mm(female, male) > 5 and mm(young, old) > 5
    assert Macro(age=0.5).age_years == pytest.approx(25.0)


def test_region_pca_round_trip_on_unseen_faces(model):
    for seed in range(5):
        face = random_face(model, seed)
        v, t = model.geometry(face), model.texture(face)
        theta = model.encode(v, t)
        assert theta.shape == (2 * len(REGIONS) * model.n_components,)
        v2, t2 = model.decode(theta)
        err_mm = np.linalg.norm(v2 - v, axis=1) * 100
        assert np.sqrt((err_mm**2).mean()) < 0.5 and err_mm.max() < 5.0
        assert np.abs(t2 - t).max() < 1.0 / 255


def test_attribute_delta_in_theta_matches_the_mesh_edit(model):
    face = Face(Macro(gender=0.3))
    theta = model.encode_face(face)
    edited = model.encode_face(Face(face.macro, attributes={"nose-scale-horiz-incr": 0.7}))
    predicted = theta + 0.7 * model.attribute_delta_theta("nose-scale-horiz-incr")
    np.testing.assert_allclose(model.decode_geometry(predicted), model.decode_geometry(edited), atol=1e-4)


def test_unknown_attribute_lists_closest_names(model):
    with pytest.raises(UnknownNameError) as exc:
        model.geometry(Face(attributes={"mouth-angels-up": 0.3}))
    assert "mouth-angles-up" in str(exc.value)


@pytest.mark.parametrize("beta", [1.5, -2.0, float("nan"), "big"])
def test_beta_outside_range_is_refused(model, beta):
    with pytest.raises(ValueRangeError):
        model.geometry(Face(attributes={"nose-point-up": beta}))


def test_macro_values_are_checked():
    with pytest.raises(ValueRangeError):
        Macro(gender=1.2)
    with pytest.raises(ValueRangeError):
        Macro(african=0, asian=0, caucasian=0)


def test_random_faces_are_deterministic(model):
    a, b = random_face(model, 11), random_face(model, 11)
    assert a == b and random_face(model, 12) != a
    np.testing.assert_array_equal(model.encode_face(a), model.encode_face(b))


def test_corrupt_model_file_is_refused(model, tmp_path):
    from crowdgen.face.model import load_model_file, save_model

    path = tmp_path / "m.npz"
    save_model({"x": np.arange(10)}, {"format": 1}, path)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(AssetError, match="checksum"):
        load_model_file(path)
    path.write_bytes(bytes(data[:100]))
    with pytest.raises(AssetError):
        load_model_file(path)


def test_missing_asset_is_named(monkeypatch, tmp_path):
    from crowdgen.face import assets

    assets.asset_root.cache_clear()
    monkeypatch.setenv(assets.ASSET_DIR_ENV, str(tmp_path))
    try:
        with pytest.raises(AssetError, match="base.obj"):
            assets.asset_root()
    finally:
        monkeypatch.delenv(assets.ASSET_DIR_ENV)
        assets.asset_root.cache_clear()


def test_landmark_vertices_are_on_the_face(model):
    lm = model.landmarks
    assert lm is not None and lm.ibug68.shape == (68,)
    assert np.all(model.part[lm.ibug68] == 0)
    # iBUG order: the jaw runs right-to-left of the image, 30 is the nose tip (most forward)
    v = model.v0
    assert v[lm.ibug68[30], 2] > v[lm.ibug68[[36, 45, 48, 54]], 2].max()
    assert v[lm.ibug68[8], 1] < v[lm.ibug68[57], 1] < v[lm.ibug68[33], 1] < v[lm.ibug68[27], 1]
