"""Hair length read from a photo, and hair styles drawn by length."""
from pathlib import Path

import numpy as np
import pytest

from crowdgen.errors import AssetError, UnknownNameError
from crowdgen.face import Face, Macro
from crowdgen.face.hair import LONG_STYLES, choose_style
from crowdgen.impression.features import extract_features, load_image
from crowdgen.impression.hair_length import DEFAULT_PATH, HairLengthReader, fit_hair_length, load_hair_length_reader
from crowdgen.reconstruct import with_hair_length
from damage import damaged_copy

OMI_IMAGES = Path("/work/shared/data/omi/images")


def test_styles_drawn_by_length_keep_the_length_and_the_gender_draw():
    for seed in range(60):
        for gender in (0.05, 0.95):
            # no length: the draw by gender, as before (long styles for women only)
            assert choose_style(gender, 40.0, seed, None) == choose_style(gender, 40.0, seed)
            assert (choose_style(gender, 40.0, seed) in LONG_STYLES) == (gender < 0.5)
            assert choose_style(gender, 70.0, seed, length="long") in LONG_STYLES
            short = choose_style(gender, 70.0, seed, length="short")
            assert short not in LONG_STYLES
            assert gender >= 0.5 or short != "bald"  # a woman's short hair is never a bald head
    with pytest.raises(UnknownNameError, match="hair length"):
        choose_style(0.5, 30.0, 0, length="medium")


def test_a_reconstructed_face_gets_a_style_of_its_length():
    woman = Face(Macro(gender=0.1, age=0.5), 0.5)
    assert with_hair_length(woman, "short").hair not in LONG_STYLES
    assert with_hair_length(woman, "long").hair in LONG_STYLES
    # the same face draws the same style (seeded from the face, as its "auto" style is)
    assert with_hair_length(woman, "short").hair == with_hair_length(woman, "short").hair


def test_the_reader_round_trips_and_refuses_a_damaged_file(tmp_path):
    rng = np.random.default_rng(0)
    X = rng.normal(size=(400, len(load_hair_length_reader().w)))
    rating = np.clip(50 + 20 * X[:, 0] + rng.normal(scale=5, size=400), 0, 100)
    reader, loo = fit_hair_length(X, rating, np.logspace(-1, 4, 11))
    assert np.corrcoef(loo, rating)[0, 1] > 0.9  # a rating the features hold is read out of sample
    path = reader.save(tmp_path / "hair.npz")
    again = HairLengthReader.load(path)
    np.testing.assert_array_equal(again.rating(X), reader.rating(X))
    with pytest.raises(AssetError):
        HairLengthReader.load(damaged_copy(path, tmp_path / "bad.npz", at=1 / 2, mask=0x5A))


def test_the_shipped_reader_reads_long_and_short_hair_from_photos():
    reader = load_hair_length_reader()
    assert "CC BY-NC-SA" in reader.meta["licence"] and reader.meta["cv_r"] > 0.85
    assert DEFAULT_PATH.with_name("hair_length.LICENSE.txt").is_file()
    if not OMI_IMAGES.is_dir():
        pytest.skip("the OMI photographs are not on this machine")
    # OMI faces rated most long-haired (a woman, 83) and least (a man, 1.2)
    long_haired = reader.rating(extract_features(load_image(OMI_IMAGES / "870.jpg")))
    short_haired = reader.rating(extract_features(load_image(OMI_IMAGES / "917.jpg")))
    assert long_haired > 60 and short_haired < 20
