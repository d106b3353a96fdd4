import json

import numpy as np
import pytest

from crowdgen.face import Face, Macro
from crowdgen.impression.labels import IMPRESSION_TYPES
from crowdgen.impression.render_scoring import RenderScorer


@pytest.fixture(scope="module")
def scorer(model, renderer):
    from crowdgen.similarity.metric import load_reference

    return RenderScorer(model, renderer=renderer, landmark_offset=load_reference().offset_for(model))


@pytest.fixture(scope="module")
def face():
    return Face(Macro(gender=0.0, age=0.55, african=0.0, asian=0.0, caucasian=1.0))


def test_scores_are_probabilities_and_deterministic(scorer, model, face):
    a = scorer.score(face)
    b = scorer.score((model.geometry(face), model.texture(face)))
    assert set(a["probability"]) == set(IMPRESSION_TYPES)
    p = np.array(list(a["probability"].values()))
    assert np.all((p > 0) & (p < 1))
    assert a["probability"] == b["probability"]
    assert np.array_equal(a["descriptor"], b["descriptor"]) and a["descriptor"].shape == (128,)
    assert a["landmark_source"] == "mesh"
    assert 0 <= a["gender"] <= 100 and 0 <= a["age"] <= 100


def test_theta_input_and_batch_match_single(scorer, model, face):
    theta = model.encode_face(face)
    single = scorer.score(theta)
    batch = scorer.score_batch([theta, face])
    np.testing.assert_allclose(list(batch[0]["probability"].values()), list(single["probability"].values()),
                               rtol=0, atol=1e-6)
    np.testing.assert_allclose(list(batch[1]["probability"].values()),
                               list(scorer.score(face)["probability"].values()), rtol=0, atol=1e-6)
    assert scorer.probabilities([theta]).shape == (1, 8)


def test_detector_agrees_with_mesh_landmarks(scorer, face):
    agree = scorer.compare_landmarks(face)
    assert agree["detected"]
    assert agree["mean_px"] < 8.0
    assert agree["max_abs_dp"] < 0.5
    assert np.isfinite(agree["cal_mean_px"]) and agree["cal_mean_px"] < 8.0
    assert scorer.score(face, landmarks="detector")["landmark_source"] == "detector"
    cal = scorer.score_batch([face], landmarks="calibrated")[0]
    assert cal["landmark_source"] == "calibrated"
    np.testing.assert_allclose(list(cal["probability"].values()),
                               list(scorer.score(face, landmarks="calibrated")["probability"].values()), atol=1e-6)


def test_cli_scores_a_random_face_render(tmp_path, capsys):
    from crowdgen.cli.main import main

    assert main(["face", "random", "--seed", "3", "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    assert main(["impressions", "score", str(tmp_path / "front.png"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out) == 1 and set(out[0]["probability"]) == set(IMPRESSION_TYPES)
    assert main(["impressions", "score", str(tmp_path / "front.png"), str(tmp_path / "nope.png")]) == 2
    assert "nope.png" in capsys.readouterr().err
