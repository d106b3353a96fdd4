"""Fast tests of crowdgen.validation (features, model file, shipped validator, summary, CLI)."""
from __future__ import annotations

import json
from pathlib import Path

import dlib
import numpy as np
import pytest

from crowdgen.errors import AssetError, CrowdgenError
from crowdgen.face.expressions import expression_delta
from crowdgen.face.macro import Macro
from crowdgen.impression import dlib_models
from crowdgen.impression.labels import IMPRESSION_TYPES
from crowdgen.render import FaceRenderer, frame_face
from crowdgen.validation import features as F
from crowdgen.validation import load_validator, summarise, validate_records
from crowdgen.validation.model import ValidatorModel
from crowdgen.validation.records import ranks

ROOT = Path(__file__).resolve().parents[1]
OMI = ROOT.parent / "shared" / "data" / "omi"
needs_omi = pytest.mark.skipif(not (OMI / "attribute_means.csv").is_file(), reason="OMI data not present")


def run_cli(args, capsys):
    from crowdgen.cli.main import main

    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:
        code = exc.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.fixture(scope="module")
def renders(model):
    """Neutral and smiling front renders of θ = 0 (256 px, one framing)."""
    r = FaceRenderer(model, 256)
    try:
        v, t = model.decode(np.zeros(model.theta_size))
        framing = frame_face(model, v, texture=t)
        smile = v + expression_delta(model, {"mouth-corner-puller": 0.8}, Macro())
        yield r.render(v, t, framing=framing).image, r.render(smile, t, framing=framing).image
    finally:
        r.close()


@pytest.fixture(scope="module")
def validator():
    return load_validator()


# ----------------------------------------------------------------------------- features
def ramp(angle_deg: float, n: int = 64) -> np.ndarray:
    y, x = np.mgrid[0:n, 0:n].astype(float)
    a = np.radians(angle_deg)
    return 2.0 * (x * np.cos(a) + y * np.sin(a))


def orientation_mass(h: np.ndarray) -> np.ndarray:
    return h.reshape(-1, F.HOG_BINS).sum(0)


def test_hog_of_constant_image_is_zero():
    h = F.hog(np.full((112, 112), 90.0))
    assert h.shape == (13 * 13 * 4 * F.HOG_BINS,) and np.all(h == 0)


@pytest.mark.parametrize("angle", [0, 20, 60, 100, 140])
def test_hog_of_ramp_points_at_its_gradient(angle):
    mass = orientation_mass(F.hog(ramp(angle)))
    assert int(np.argmax(mass)) == round(angle / 20) % F.HOG_BINS
    assert mass.max() > 0.9 * mass.sum()


def test_hog_of_rotated_ramp_turns_by_90_degrees():
    mass = orientation_mass(F.hog(np.rot90(ramp(0))))   # gradient now vertical: 90° = between bins 4 and 5
    assert set(np.argsort(mass)[-2:]) == {4, 5} and np.isclose(mass[4], mass[5])


def test_lbp_and_colour_shapes_and_constant_image():
    lbp = F.lbp_histograms(np.full((112, 112), 5.0))
    assert lbp.shape == (F.LBP_GRID ** 2 * F.LBP_BINS,)
    cells = lbp.reshape(-1, F.LBP_BINS)
    assert np.allclose(cells[:, F.UNIFORM[255]], 1.0) and np.allclose((cells ** 2).sum(1), 1.0)
    assert F.UNIFORM.max() == 58 and len(set(F.UNIFORM.tolist())) == 59
    assert np.allclose(F.rgb_to_lab(np.array([255.0, 255, 255])), [100, 0, 0], atol=0.05)
    assert F.patch_colours(np.full((112, 112, 3), 128.0)).shape == (12,)


def test_procrustes_removes_similarity_transforms():
    rng = np.random.default_rng(1)
    shape = rng.normal(size=(68, 2))
    a = np.radians(25)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    moved = 3.0 * shape @ rot.T + [40, -7]
    out = F.procrustes(np.stack([shape, moved]), shape)
    assert np.allclose(out[0], out[1], atol=1e-9)


def test_image_blocks_deterministic_with_right_shapes(renders):
    a, src = F.image_blocks(renders[0])
    b, _ = F.image_blocks(renders[0])
    assert src == "detector"
    assert {k: v.shape for k, v in a.items()} == {"hog": (6084,), "lbp": (2891,), "colour": (12,), "shape": (136,)}
    assert all(np.array_equal(a[k], b[k]) and np.isfinite(a[k]).all() for k in a)


def test_landmark_fallback_on_a_render_is_close_to_the_detector(renders):
    img = renders[0]
    detected, _ = F.detect_landmarks(img)
    shape = dlib_models.shape_predictor_68()(img, dlib.rectangle(*F.background_box(img)))
    fallback = np.array([[p.x, p.y] for p in shape.parts()], float)
    assert np.linalg.norm(fallback - detected, axis=1).mean() < 8.0


def test_landmark_fallback_when_the_detector_misses():
    img = np.full((256, 256, 3), 150, np.uint8)
    y, x = np.mgrid[0:256, 0:256]
    img[((x - 128) / 70.0) ** 2 + ((y - 130) / 95.0) ** 2 < 1] = (200, 160, 130)   # a blank skin oval
    lm, source = F.detect_landmarks(img)
    assert source == "background-box" and lm.shape == (68, 2) and np.isfinite(lm).all()
    with pytest.raises(CrowdgenError):
        F.background_box(np.full((64, 64, 3), 7, np.uint8))


# ----------------------------------------------------------------------------- model file
def tiny_blocks(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(68, 2)) * 20 + 100
    return {"hog": rng.random((n, 6084)), "lbp": rng.random((n, 2891)), "colour": rng.normal(size=(n, 12)),
            "shape": (base + rng.normal(size=(n, 68, 2))).reshape(n, -1)}


def test_model_round_trip_and_corruption(tmp_path):
    blocks, Y = tiny_blocks(30, 0), np.random.default_rng(2).normal(size=(30, 8))
    m = ValidatorModel.fit(blocks, Y)
    m.arrays["oof_mean"], m.arrays["oof_sd"] = np.zeros(8), np.ones(8)
    path = m.save(tmp_path / "v.npz")
    test = tiny_blocks(5, 3)
    assert np.array_equal(m.predict(test), ValidatorModel.load(path).predict(test))
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    (tmp_path / "bad.npz").write_bytes(bytes(data))
    with pytest.raises(AssetError):
        ValidatorModel.load(tmp_path / "bad.npz")


def test_shipped_validator_scores_renders_and_sees_the_smile(validator, renders):
    meta = validator.model.meta
    assert "CC BY-NC-SA 4.0" in meta["licence"] and meta["cv"]["k"] == 5
    scores = validator.scores(list(renders))
    assert scores.shape == (2, 8) and np.isfinite(scores).all()
    assert np.array_equal(scores, validator.scores(list(renders)))       # deterministic
    change = validator.change([renders[0]], [renders[1]])[0]
    up = dict(zip(IMPRESSION_TYPES, change))
    assert np.abs(change).max() > 0.05
    assert up["friendly"] > 0 and up["humorous"] > 0


@needs_omi
def test_shipped_validator_on_an_omi_photo(validator):
    from crowdgen.impression.features import load_image

    s = validator.scores([load_image(OMI / "images" / "1.jpg")])
    assert s.shape == (1, 8) and np.all(np.abs(s) < 6)


# ----------------------------------------------------------------------------- summary
def test_ranks_and_summarise_by_hand():
    changes = np.array([[3.0, 1, 1, 0, 0, 0, 0, -1],      # smart first
                        [0.5, 2, 2, 0, 0, 0, 0, 0],       # friendly ties silly for first
                        [0.0, 0, -1, 0, 0, 0, 0, 0.2]])   # friendly last; unconfident first
    assert ranks(changes)[0].tolist() == [1, 3, 3, 7, 7, 7, 7, 8]   # ties take the worst rank
    assert ranks(changes)[1].tolist() == [3, 2, 2, 8, 8, 8, 8, 8]
    assert ranks(np.zeros((1, 8))).tolist() == [[8] * 8]              # unchanged: nothing ranks first
    s = summarise(changes, [["smart"], ["friendly"], ["friendly", "unconfident"]])
    assert s["runs"] == 3 and s["pairs"] == 4
    # first: smart rank 1 (yes), friendly rank 2 tied (no), friendly rank 8 > 2 (no), unconfident 1 <= 2 (yes)
    assert s["share_target_first"] == 0.5
    assert s["share_target_rose"] == 0.75
    assert np.isclose(s["mean_target_change"], (3 + 2 - 1 + 0.2) / 4)
    assert s["per_type"]["friendly"] == {"runs": 2, "mean_change": 0.5, "share_first": 0.0}
    assert s["per_type"]["unconfident"]["share_first"] == 1.0
    assert set(s["per_type"]) == {"smart", "friendly", "unconfident"}
    assert summarise(np.zeros((1, 8)), [[]])["share_target_first"] is None


# ----------------------------------------------------------------------------- records and CLI
def test_cli_empty_folder_is_a_clean_error(tmp_path, capsys):
    code, _, err = run_cli(["impressions", "validate", tmp_path], capsys)
    assert code != 0 and str(tmp_path) in err and "Traceback" not in err


def test_cli_old_record_names_file(tmp_path, capsys):
    (tmp_path / "face.json").write_text(json.dumps({"format": "crowdgen.synthesis/1", "theta": [0.0] * 640}))
    code, _, err = run_cli(["impressions", "validate", tmp_path], capsys)
    assert code != 0 and "face.json" in err and "older crowdgen" in err and "Traceback" not in err


def test_validate_hand_made_record(tmp_path, model, capsys):
    theta = np.zeros(model.theta_size)
    theta[::7] = 0.4
    rec = {"format": "crowdgen.synthesis/1", "theta_input": [0.0] * model.theta_size, "theta": theta.tolist(),
           "expression": {"mouth-corner-puller": 0.8}, "input_face": None, "impressions": {"friendly": 1.0},
           "strength": 1.0}
    (tmp_path / "face.json").write_text(json.dumps(rec))
    res = validate_records([tmp_path], face_model=model)
    assert len(res) == 1 and res[0]["name"] == tmp_path.name and res[0]["strength"] == 1.0
    assert set(res[0]["change"]) == set(IMPRESSION_TYPES) and list(res[0]["target_rank"]) == ["friendly"]
    assert 1 <= res[0]["target_rank"]["friendly"] <= 8
    code, out, err = run_cli(["impressions", "validate", tmp_path, "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["summary"]["runs"] == 1


def test_records_are_graded_a_chunk_at_a_time_with_the_same_numbers(tmp_path, model, monkeypatch):
    # a crowd's records are rendered and read in chunks (bounded memory); results keep their order
    from crowdgen.validation import records as records_mod

    for k, amount in enumerate((0.1, 0.3, 0.5)):
        theta = np.zeros(model.theta_size)
        theta[k::5] = amount
        rec = {"format": "crowdgen.synthesis/1", "theta_input": [0.0] * model.theta_size, "theta": theta.tolist(),
               "expression": {}, "input_face": None, "impressions": {"smart": 1.0}}
        (tmp_path / f"r{k}").mkdir()
        (tmp_path / f"r{k}" / "face.json").write_text(json.dumps(rec))
    folders = [tmp_path / f"r{k}" for k in range(3)]
    whole = validate_records(folders, face_model=model)
    monkeypatch.setattr(records_mod, "RECORDS_PER_CHUNK", 2)
    chunked = validate_records(folders, face_model=model)
    assert [r["name"] for r in chunked] == ["r0", "r1", "r2"] == [r["name"] for r in whole]
    for a, b in zip(whole, chunked):
        assert all(abs(a["change"][t] - b["change"][t]) < 1e-9 for t in IMPRESSION_TYPES)
