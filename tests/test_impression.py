"""Fast tests of crowdgen.impression (features, labels, model, training, CLI)."""
from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from crowdgen.errors import AssetError, ImageError, UnknownNameError
from crowdgen.impression import (IMPRESSION_TYPES, OPPOSITE, DEFAULT_MODEL_PATH, ImpressionModel,
                                 extract_features, load_default_model)
from crowdgen.impression.geometry import GEOMETRY_FEATURE_NAMES, geometry_features
from crowdgen.impression.labels import (PAIRS, PREDICTED_ATTRIBUTES, TYPE_MAPPING, Ratings,
                                        check_type, combined_scores, fit_scale, read_ratings,
                                        tercile_labels)
from crowdgen.impression.model import N_FEATURES, cost_from_logits, softmax

ROOT = Path(__file__).resolve().parents[1]
OMI = ROOT.parent / "shared" / "data" / "omi"
needs_omi = pytest.mark.skipif(not (OMI / "attribute_means.csv").is_file(), reason="OMI data not present")

RNG = np.random.default_rng(0)
LANDMARKS = RNG.normal(size=(6, 68, 2)) * 0.3 + np.linspace([0, 0], [3, 4], 68)  # arbitrary point sets


def _face_like() -> np.ndarray:
    """A rough frontal 68-point layout (pixels, y down)."""
    t = np.linspace(-1.2, 1.2, 17)
    jaw = np.stack([100 + 60 * np.sin(t), 120 + 60 * np.cos(t) * 0.9 - 10], 1)
    brows = np.stack([np.r_[np.linspace(55, 90, 5), np.linspace(110, 145, 5)],
                      np.r_[[88, 84, 82, 83, 86], [86, 83, 82, 84, 88]]], 1)
    bridge = np.stack([np.full(4, 100.0), np.linspace(95, 125, 4)], 1)
    nostrils = np.stack([np.linspace(88, 112, 5), [131, 133, 134, 133, 131]], 1)
    eye = lambda cx: np.stack([cx + np.array([-12, -6, 6, 12, 6, -6]), 100 + np.array([0, -4, -4, 0, 4, 4])], 1)  # noqa: E731
    outer = np.stack([100 + 25 * np.cos(np.linspace(np.pi, -np.pi, 13)[:-1]),
                      155 + 8 * np.sin(np.linspace(np.pi, -np.pi, 13)[:-1])], 1)
    inner = np.stack([100 + 18 * np.cos(np.linspace(np.pi, -np.pi, 9)[:-1]),
                      155 + 2 * np.sin(np.linspace(np.pi, -np.pi, 9)[:-1])], 1)
    return np.vstack([jaw, brows, bridge, nostrils, eye(72), eye(128), outer, inner])


# --------------------------------------------------------------------------- geometry
def test_geometry_shape_and_names():
    feats = geometry_features(LANDMARKS)
    assert feats.shape == (6, len(GEOMETRY_FEATURE_NAMES)) and len(GEOMETRY_FEATURE_NAMES) >= 24
    assert np.allclose(feats[2], geometry_features(LANDMARKS[2]))  # batch == single
    assert np.isfinite(geometry_features(_face_like())).all()


@settings(max_examples=40, deadline=None)
@given(angle=st.floats(-np.pi, np.pi), scale=st.floats(0.05, 50), tx=st.floats(-500, 500), ty=st.floats(-500, 500))
def test_geometry_invariant_to_similarity(angle, scale, tx, ty):
    c, s = np.cos(angle), np.sin(angle)
    moved = scale * LANDMARKS @ np.array([[c, s], [-s, c]]) + [tx, ty]
    np.testing.assert_allclose(geometry_features(moved), geometry_features(LANDMARKS), rtol=1e-6, atol=1e-7)


def test_mouth_corner_lift_increases():
    face = _face_like()
    idx = GEOMETRY_FEATURE_NAMES.index("mouth_corner_lift")
    lifted = face.copy()
    lifted[[48, 54], 1] -= 4.0  # corners up (y grows downwards)
    assert geometry_features(lifted)[idx] > geometry_features(face)[idx] + 0.05


# --------------------------------------------------------------------------- labels
def test_opposites_are_pairs_but_not_mirrors():
    assert set(OPPOSITE) == set(IMPRESSION_TYPES) and all(OPPOSITE[OPPOSITE[t]] == t for t in OPPOSITE)
    for a, b in PAIRS:
        mirror = {k: -v for k, v in TYPE_MAPPING[a].items()}
        assert TYPE_MAPPING[b] != mirror, (a, b)
    with pytest.raises(UnknownNameError, match="did you mean 'smart'"):
        check_type("smrt")


def _synthetic_ratings(n: int, seed: int = 0) -> Ratings:
    rng = np.random.default_rng(seed)
    attrs = tuple(PREDICTED_ATTRIBUTES) + ("weight",)
    return Ratings(tuple(map(str, range(n))), attrs, rng.uniform(0, 100, (n, len(attrs))),
                   tuple(Path(f"{i}.jpg") for i in range(n)))


def test_terciles_and_combined_scores():
    ratings = _synthetic_ratings(804)
    scores = combined_scores(ratings, fit_scale(ratings))
    assert scores.shape == (804, 8)
    np.testing.assert_allclose(scores.std(0), 1.0, atol=1e-9)  # unit variance on the fitting set
    labels = tercile_labels(scores)
    for col in labels.T:
        assert (col == 1).sum() == 268 and (col == 0).sum() == 268 and (col == -1).sum() == 268


@needs_omi
def test_omi_pairs_not_mirrored_in_data():
    ratings = read_ratings(OMI)
    assert len(ratings.attributes) == 34 and len(ratings.stimulus) == 804
    scores = combined_scores(ratings, fit_scale(ratings))
    for a, b in PAIRS:
        r = np.corrcoef(scores[:, IMPRESSION_TYPES.index(a)], scores[:, IMPRESSION_TYPES.index(b)])[0, 1]
        assert -0.95 < r < 0, (a, b, r)


# --------------------------------------------------------------------------- model
def test_softmax_and_cost():
    x = np.array([[2.0, -1.0], [0.0, 0.0], [-30.0, 30.0]])
    p = softmax(x)
    np.testing.assert_allclose(p.sum(1), 1.0)
    np.testing.assert_allclose(cost_from_logits(x), 1 - np.exp(x[:, 0]) / np.exp(x).sum(1))
    assert cost_from_logits(np.array([0.0, 0.0])) == pytest.approx(0.5)


def _small_dataset(n: int = 90, seed: int = 0):
    from crowdgen.impression.train import Dataset
    rng = np.random.default_rng(seed)
    ratings = _synthetic_ratings(n, seed)
    X = rng.normal(size=(n, N_FEATURES))
    X[:, 128:139] += 0.02 * ratings.values[:, :11]  # some signal
    return Dataset("synthetic", ratings, X, np.zeros((n, 68, 2)), tuple(f"{i:064x}" for i in range(n)), ())


@pytest.fixture(scope="module")
def small_model():
    from crowdgen.impression.train import fit
    return fit(_small_dataset(), seed=0)


def test_model_outputs_consistent(small_model):
    X = _small_dataset(5, seed=3).X
    p, s = small_model.probabilities(X), small_model.type_scores(X)
    assert p.shape == (5, 8) and ((p > 0) & (p < 1)).all()
    np.testing.assert_allclose(p, 1 / (1 + np.exp(-s)))
    np.testing.assert_allclose(cost_from_logits(small_model.logits(X)), 1 - p)
    single = small_model.probability(X[0])
    assert set(single) == set(IMPRESSION_TYPES) and isinstance(single["smart"], float)
    attrs = small_model.predict_attributes(X)
    assert {"gender", "age"} <= set(attrs) and all(((v >= 0) & (v <= 100)).all() for v in attrs.values())


def test_save_load_round_trip_and_determinism(small_model, tmp_path):
    from crowdgen.impression.train import fit
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    small_model.save(a)
    fit(_small_dataset(), seed=0).save(b)
    assert a.read_bytes() == b.read_bytes()  # same seed -> same bytes
    loaded = ImpressionModel.load(a)
    X = _small_dataset(7, seed=4).X
    np.testing.assert_array_equal(loaded.probabilities(X), small_model.probabilities(X))
    assert loaded.meta["licence"].startswith("CC BY-NC-SA 4.0") and loaded.meta["seed"] == 0
    with np.load(a, allow_pickle=False) as z:  # the file is plain arrays
        assert "meta" in z.files and "sha256" in z.files


def test_corrupt_model_detected(small_model, tmp_path):
    good = small_model.save(tmp_path / "m.npz").read_bytes()
    (tmp_path / "trunc.npz").write_bytes(good[: len(good) // 2])
    flipped = bytearray(good)
    flipped[len(good) // 3] ^= 0xFF
    (tmp_path / "flip.npz").write_bytes(bytes(flipped))
    for name in ("trunc.npz", "flip.npz", "missing.npz"):
        with pytest.raises(AssetError, match=name):
            ImpressionModel.load(tmp_path / name)
    # valid zip, edited array, stale hash
    with np.load(tmp_path / "m.npz", allow_pickle=False) as z:
        arrs = {k: z[k] for k in z.files}
    arrs["type_b"] = arrs["type_b"] + 1.0
    np.savez(tmp_path / "tampered.npz", **arrs)
    with pytest.raises(AssetError, match="SHA-256"):
        ImpressionModel.load(tmp_path / "tampered.npz")


# --------------------------------------------------------------------------- dlib features
def test_missing_dlib_file_named():
    from crowdgen.impression.dlib_models import model_path
    with pytest.raises(AssetError, match="no_such_model.dat"):
        model_path("no_such_model.dat")


def test_no_face_raises_image_error():
    with pytest.raises(ImageError, match="no face detected") as info:
        extract_features(np.full((120, 120, 3), 128, np.uint8), path="grey.png")
    assert info.value.where == "grey.png"


@needs_omi
def test_shipped_model_on_omi_images():
    from crowdgen.impression.features import load_image
    model = load_default_model()
    assert DEFAULT_MODEL_PATH.stat().st_size < 2_000_000
    feats = [extract_features(load_image(OMI / "images" / f"{i}.jpg")) for i in (1, 2, 3)]
    p = model.probabilities(feats)
    assert p.shape == (3, 8) and ((p > 0) & (p < 1)).all()
    # the landmark path (used by renders) reproduces the detection path
    again = extract_features(load_image(OMI / "images" / "1.jpg"), landmarks68=feats[0].landmarks68)
    np.testing.assert_allclose(again.descriptor, feats[0].descriptor)
    assert model.meta["cv"]["mean_accuracy"] > 0.869  # above the paper's CNN-R


@needs_omi
def test_evaluate_json_shape(tmp_path):
    from crowdgen.impression.train import evaluate
    data = tmp_path / "mini"
    (data / "images").mkdir(parents=True)
    with open(OMI / "attribute_means.csv", newline="") as fh:
        rows = list(csv.reader(fh))[:13]
    with open(data / "attribute_means.csv", "w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    for r in rows[1:]:
        (data / "images" / f"{r[0]}.jpg").symlink_to(OMI / "images" / f"{r[0]}.jpg")
    result = json.loads(json.dumps(evaluate(load_default_model(), data, cache_dir=tmp_path / "cache")))
    assert set(result) == {"types", "mean_accuracy", "mean_r"} and list(result["types"]) == list(IMPRESSION_TYPES)
    for v in result["types"].values():
        assert set(v) == {"accuracy", "r", "n"} and isinstance(v["n"], int) and 0 <= v["accuracy"] <= 1
    assert (tmp_path / "cache").is_dir()


# --------------------------------------------------------------------------- CLI
def test_cli_score_bad_file(tmp_path, capsys):
    from crowdgen.cli.main import main
    bad = tmp_path / "notes.jpg"
    bad.write_text("not an image")
    assert main(["impressions", "score", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "Traceback" not in err and "1 of 1" in err


def test_cli_subprocess_no_traceback(tmp_path):
    bad = tmp_path / "empty.png"
    bad.write_bytes(b"")
    proc = subprocess.run([sys.executable, "-m", "crowdgen.cli.main", "impressions", "score", str(bad)],
                          capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert proc.returncode == 2 and "empty.png" in proc.stderr and "Traceback" not in proc.stderr
