import json

import numpy as np
import pytest

from crowdgen.errors import CrowdgenError, UnknownNameError, ValueRangeError
from crowdgen.face import REGIONS, Face, Macro
from crowdgen.face.expressions import RESTING_CHANNELS
from crowdgen.impression.ensemble import agreed_change
from crowdgen.impression.strength import Strength, parse_strength
from crowdgen.synthesis import SynthesisConfig, parse_impressions, synthesize
from crowdgen.synthesis.edits import EditRecord, edit_statistics, header, read_edits, write_edits
from crowdgen.synthesis.optimizer import (FACIAL_HAIR_ATTRIBUTES, MoveSampler, plausibility_penalty,
                                          searched_attributes, sex_bound_directions, sex_bound_penalty,
                                          should_stop, temperature)
from crowdgen.synthesis.targets import type_needs

FACE = Face(Macro(gender=1.0, age=0.6, african=0.0, asian=0.0, caucasian=1.0))


def test_impressions_parse_and_normalise():
    assert parse_impressions("hostile+smart") == {"hostile": 0.5, "smart": 0.5}
    w = parse_impressions("hostile+smart", "hostile=1,smart=0.5")
    assert w["hostile"] == pytest.approx(2 / 3) and sum(w.values()) == pytest.approx(1.0)
    assert parse_impressions("Hostile-looking") == {"hostile": 1.0}
    with pytest.raises(UnknownNameError, match="hostile"):
        parse_impressions("hostle")
    with pytest.raises(ValueRangeError):
        parse_impressions("hostile", "hostile=0")
    with pytest.raises(ValueRangeError):
        parse_impressions("hostile", "hostile=abc")
    with pytest.raises(CrowdgenError, match="not a target"):
        parse_impressions("hostile", "smart=1")


def test_strength_names_numbers_and_percentiles():
    assert parse_strength(None) == parse_strength("clear") == Strength(sd=1.5)
    assert parse_strength("Subtle").sd == 0.75 and parse_strength("strong").sd == 2.5
    assert parse_strength(1.2).sd == 1.2 and parse_strength("1.2").label == "1.2 SD"
    p90 = parse_strength("p90")
    assert p90.percentile == 90 and parse_strength("90%") == p90
    assert p90.needed(0.0) == pytest.approx(1.2816, abs=1e-4) and p90.needed(2.0) < 0
    for bad in ("huge", 0, -1, 5, float("nan"), "p0", "p100", True, [1]):
        with pytest.raises(CrowdgenError):
            parse_strength(bad)


def test_each_type_needs_its_share_of_the_strength():
    # equal weights: every type must rise by the full strength; a lighter one by its share
    clear = Strength(sd=1.5)
    assert type_needs(clear, {"hostile": 0.5, "smart": 0.5}, {"hostile": 0.3, "smart": -1.0}) == {
        "hostile": 1.5, "smart": 1.5}
    assert type_needs(clear, {"hostile": 0.75, "smart": 0.25}, {"hostile": 0, "smart": 0})["smart"] == 0.5
    # an absolute level counts from where the face is, and one already above it needs nothing
    assert type_needs(Strength(percentile=50), {"hostile": 1.0}, {"hostile": -0.4}) == {"hostile": 0.4}
    assert type_needs(Strength(percentile=50), {"hostile": 1.0}, {"hostile": 0.4}) == {"hostile": 0.0}


def test_agreed_change_discounts_what_the_members_disagree_on():
    before = np.zeros((3, 8))
    same = np.tile(np.arange(8.0), (3, 1))
    np.testing.assert_allclose(agreed_change(same, before), np.arange(8.0))
    one_only = np.zeros((3, 8))
    one_only[0, 2] = 1.5  # one member sees a change the others do not
    assert agreed_change(one_only, before, 0.5)[2] < 0.5 * agreed_change(same, before)[1]
    assert agreed_change(one_only, before, 0.0)[2] == pytest.approx(0.5)


def test_expression_moves_stay_within_the_bounds_of_a_resting_face(model):
    from crowdgen.face.expressions import resting_bounds

    bounds = resting_bounds()
    region_of = np.array([s.region_index for s in model.attributes])
    cfg = SynthesisConfig(expression_rate=0.9, expression_total=1.0)
    sampler = MoveSampler.from_model(model, np.full(8, 1 / 8), None, {"friendly": 1.0}, cfg, expression_bounds=bounds)
    rng = np.random.default_rng(3)
    theta, betas, e = np.zeros(model.theta_size), np.zeros(len(region_of)), np.zeros(len(bounds))
    kinds = set()
    for _ in range(400):
        p = sampler.propose(theta, betas, e, rng)
        kinds.add(p.move)
        theta, betas, e = p.theta, p.betas, p.expression
        assert (e >= 0).all() and (e <= bounds + 1e-12).all() and e.sum() <= 1.0 + 1e-9
    assert kinds == {"expression", "region"} and e.any()
    # without channels (expression = "none") no move touches the expression
    off = MoveSampler(model.delta_theta_table, region_of, np.full(8, 1 / 8), None, {"friendly": 1.0},
                      model.n_components, cfg, np.ones(len(region_of), dtype=bool))
    assert {off.propose(theta, betas, np.zeros(0), rng).move for _ in range(50)} == {"region"}


def test_annealing_schedule_and_stop_rule_follow_the_paper():
    cfg = SynthesisConfig(t_scale=1.0, min_iterations=20)
    assert temperature(0, cfg) == 1.0 and temperature(9, cfg) == 1.0
    assert temperature(10, cfg) == pytest.approx(0.95)
    assert temperature(1000, cfg) == cfg.t_min
    flat = [1.0] * 30
    assert should_stop(flat, 29, cfg)
    falling = list(np.linspace(1.0, 0.2, 30))
    assert not should_stop(falling, 29, cfg)
    assert should_stop(falling[:5], cfg.max_iterations - 1, cfg)


def test_plausibility_penalty_is_zero_inside_the_bound():
    assert plausibility_penalty(np.full(10, 2.0), 2.5) == 0.0
    assert plausibility_penalty(np.full(10, 4.0), 2.5) > plausibility_penalty(np.full(10, 3.0), 2.5) > 0


def test_caricature_inside_every_coordinate_bound_is_penalised(model):
    from crowdgen.synthesis.optimizer import block_norm_bounds

    start = np.zeros(model.theta_size)
    bounds = block_norm_bounds(model, start)
    m = model.n_components
    caricature = start.copy()
    caricature[5 * m:6 * m] = 2.0  # every mouth component at 2 SD: no coordinate beyond 2.5
    typical = start.copy()
    typical[5 * m:6 * m] = 1.0 * np.sign(np.arange(m) % 2 - 0.5)  # norm √40 ≈ 6.3, inside χ²₄₀'s 99 %
    assert plausibility_penalty(caricature, 2.5) == 0.0
    assert plausibility_penalty(caricature, 2.5, bounds, m) > 1.0
    assert plausibility_penalty(typical, 2.5, bounds, m) == 0.0
    # a face that starts outside is not punished for where it starts
    assert plausibility_penalty(caricature, 2.5, block_norm_bounds(model, caricature), m) == 0.0


def test_edit_statistics_favour_the_edited_region(tmp_path):
    m, size = 4, 2 * len(REGIONS) * 4
    base = np.zeros(size)
    nose = REGIONS.index("nose")
    edited = base.copy()
    edited[nose * m:(nose + 1) * m] = 1.0  # geometry of the nose
    edited[len(REGIONS) * m + nose * m] = 0.5  # and its texture
    recs = [EditRecord("smart", base, edited, "tester", "artist")]
    path = tmp_path / "edits.jsonl"
    write_edits(path, header(size, m, "test"), recs)
    _, back = read_edits(path)
    stats = edit_statistics(back, m, ("smart", "silly"))
    assert stats.region_probabilities["smart"].argmax() == nose
    assert stats.region_probabilities["smart"].sum() == pytest.approx(1.0)
    np.testing.assert_allclose(stats.region_probabilities["silly"], 1 / len(REGIONS))  # no edits: uniform


def test_malformed_edits_file_names_the_line(tmp_path):
    path = tmp_path / "bad.jsonl"
    path.write_text(json.dumps(header(4, 1, "x")) + "\n" + '{"impression": "smart"}\n')
    with pytest.raises(CrowdgenError, match=r"bad.jsonl:2.*missing"):
        read_edits(path)
    path.write_text(json.dumps(header(4, 1, "x")) + "\n{oops\n")
    with pytest.raises(CrowdgenError, match=r"bad.jsonl:2"):
        read_edits(path)


def test_sampler_keeps_locked_attributes_and_bounds_beta(model):
    table = model.delta_theta_table
    region_of = np.array([s.region_index for s in model.attributes])
    movable = np.ones(len(region_of), dtype=bool)
    locked = model.attribute_names.index("mouth-angles-up")
    movable[locked] = False
    cfg = SynthesisConfig()
    sampler = MoveSampler(table, region_of, np.full(8, 1 / 8), None, {"hostile": 1.0}, model.n_components, cfg, movable)
    rng = np.random.default_rng(0)
    theta, betas = np.zeros(model.theta_size), np.zeros(len(region_of))
    for _ in range(300):
        p = sampler.propose(theta, betas, np.zeros(0), rng)
        theta, betas = p.theta, p.betas
    assert betas[locked] == 0.0
    assert np.abs(betas).max() <= 1.0
    np.testing.assert_allclose(theta, betas @ table, atol=1e-9)


def test_women_do_not_gain_facial_hair_but_keep_what_they_have(model):
    woman, man = sex_bound_directions(model, 0.0), sex_bound_directions(model, 1.0)
    # the photo beard counts where the search moves the photo directions (SynthesisConfig.photo_directions)
    assert woman.shape == (len(FACIAL_HAIR_ATTRIBUTES) - 1, model.theta_size) and len(man) == 0
    with_photo = sex_bound_directions(model, 0.0, searched_attributes(model, photo_directions=True))
    assert with_photo.shape == (len(FACIAL_HAIR_ATTRIBUTES), model.theta_size)
    start = np.zeros(model.theta_size)
    moustache = model.attribute_delta_theta("tex-moustache-shadow-more")
    assert sex_bound_penalty(start, start, woman) == 0.0
    assert sex_bound_penalty(start + 0.09 * moustache, start, woman) == 0.0  # within the tolerance
    assert sex_bound_penalty(start + 0.5 * moustache, start, woman) == pytest.approx(16.0, rel=1e-6)
    assert sex_bound_penalty(start - 0.5 * moustache, start, woman) == 0.0  # removing is allowed
    assert sex_bound_penalty(start + 0.5 * moustache, start, man) == 0.0
    # what the start face has (a user's lock) is the reference, not zero
    assert sex_bound_penalty(start + 0.59 * moustache, start + 0.5 * moustache, woman) == 0.0
    # and Region-Move does not propose them for her
    table = model.delta_theta_table
    region_of = np.array([s.region_index for s in model.attributes])
    movable = np.ones(len(region_of), dtype=bool)
    proposable = np.array([n not in FACIAL_HAIR_ATTRIBUTES for n in model.attribute_names])
    sampler = MoveSampler(table, region_of, np.full(8, 1 / 8), None, {"hostile": 1.0}, model.n_components,
                          SynthesisConfig(), movable, proposable=proposable)
    rng = np.random.default_rng(0)
    theta, betas = np.zeros(model.theta_size), np.zeros(len(region_of))
    for _ in range(300):
        p = sampler.propose(theta, betas, np.zeros(0), rng)
        theta, betas = p.theta, p.betas
    assert not betas[~proposable].any() and betas[proposable].any()


def test_hostile_woman_is_not_given_a_moustache(model):
    woman = Face(Macro(gender=0.0, age=0.55, african=0.0, asian=1.0, caucasian=0.0))
    r = synthesize(woman, "hostile", seed=103, config=SynthesisConfig(max_iterations=40))
    assert not set(r.details["attribute_betas"]) & set(FACIAL_HAIR_ATTRIBUTES)
    from crowdgen.synthesis.api import face_theta
    added = sex_bound_directions(model, 0.0) @ (r.theta - face_theta(model, woman))
    assert added.max() <= 0.2


def test_prior_move_keeps_the_characters_identity_and_head_position(model):
    # drawn absolute blocks carried another face's sex, age and head height: a woman's mouth
    # region jumped 1.7 dm and tore the face; offsets from her own macro θ keep it in place
    from crowdgen.reconstruct import load_priors
    from crowdgen.synthesis.api import face_theta, prior_base

    priors = load_priors()
    woman = Face(Macro(gender=0.0, age=0.55, african=0.0, asian=1.0, caucasian=0.0))
    theta = face_theta(model, woman)
    region_of = np.array([s.region_index for s in model.attributes])
    movable = np.ones(len(region_of), dtype=bool)
    sampler = MoveSampler(model.delta_theta_table, region_of, np.full(8, 1 / 8), priors, {"hostile": 1.0},
                          model.n_components, SynthesisConfig(alpha=0.0), movable,
                          prior_base=prior_base(model, theta, woman, priors))
    rng = np.random.default_rng(1)
    start = model.decode_geometry(theta)
    for _ in range(20):
        p = sampler.propose(theta, np.zeros(len(region_of)), np.zeros(0), rng)
        assert p.move == "prior"
        moved = np.linalg.norm(model.decode_geometry(p.theta) - start, axis=1)
        assert moved.max() < 0.3  # decimetres: a feature's shape changes, the head does not jump
        assert np.median(moved) < 0.02


def test_demographic_offset_is_a_centred_geometry_only_linear_fit_with_clamped_age():
    from crowdgen.reconstruct import load_priors

    pri = load_priors()
    g0, a0, af0, as0 = pri.demographic_centre
    centre_mix = (af0, as0, 1.0 - af0 - as0)
    np.testing.assert_allclose(pri.demographic_offset(g0, a0, centre_mix), 0.0, atol=1e-12)
    man, woman = pri.demographic_offset(g0 + 0.5, a0, centre_mix), pri.demographic_offset(g0 - 0.5, a0, centre_mix)
    np.testing.assert_allclose(man, -woman, atol=1e-12)
    half = pri.n_components * len(REGIONS)
    old = pri.demographic_offset(g0, 60.0, centre_mix) - pri.demographic_offset(g0, 40.0, centre_mix)
    assert np.abs(old[:half]).sum() > 0 and not old[half:].any()  # geometry only
    assert not man[half:].any() and not pri.demographic_offset(g0, a0, (1, 0, 0))[half:].any()
    lo, hi = pri.demographic_age_range
    mix = (0.2, 0.3, 0.5)
    np.testing.assert_array_equal(pri.demographic_offset(0.3, hi + 30, mix), pri.demographic_offset(0.3, hi, mix))
    np.testing.assert_array_equal(pri.demographic_offset(0.3, 5.0, mix), pri.demographic_offset(0.3, lo, mix))
    # shares are normalised: only the mix matters
    np.testing.assert_allclose(pri.demographic_offset(0.3, 40, (2, 3, 5)), pri.demographic_offset(0.3, 40, mix))


def test_parametric_inputs_start_from_macro_plus_photographic_demographics(model, tmp_path):
    from crowdgen.synthesis.api import demographic_offset, face_theta, resolve_input

    woman = Face(Macro(gender=0.0, age=0.6, african=1.0, asian=0.0, caucasian=0.0))
    theta, face = resolve_input(model, woman)
    np.testing.assert_allclose(theta, model.encode_face(woman) + demographic_offset(model, woman))
    plain, _ = resolve_input(model, woman, photo_demographics=False)
    np.testing.assert_array_equal(plain, model.encode_face(woman))
    # a face file without θ is parametric; a given θ is used as it is
    (tmp_path / "face.json").write_text(json.dumps({"face": woman.to_dict()}))
    np.testing.assert_allclose(resolve_input(model, tmp_path / "face.json")[0], theta)
    np.testing.assert_array_equal(resolve_input(model, theta)[0], theta)
    # the offset reshapes features without moving the head: nothing jumps
    moved = np.linalg.norm(model.decode_geometry(face_theta(model, woman)) - model.decode_geometry(plain), axis=1)
    assert np.median(moved) < 0.03 and moved.max() < 0.15  # decimetres: 1.8 mm median, 10.2 mm at most here


@pytest.fixture(scope="module")
def short_run():
    return synthesize(FACE, "hostile", seed=3, config=SynthesisConfig(max_iterations=4))


def test_synthesis_is_deterministic(short_run):
    again = synthesize(FACE, "hostile", seed=3, config=SynthesisConfig(max_iterations=4))
    np.testing.assert_array_equal(again.theta, short_run.theta)
    assert again.cost_trace == short_run.cost_trace


def test_synthesis_result_has_the_documented_fields(short_run):
    record = short_run.to_json()
    for key in ("theta", "impressions", "lambda", "seed", "cost_trace", "scores_before", "scores_after",
                "identity_distance", "iterations", "seconds"):
        assert key in record
    # 4 iterations, then 2 retries of 2 (half the budget) from the best state: the level was not reached
    assert len(record["cost_trace"]) == record["iterations"] == 8
    assert [r["iterations"] for r in record["rounds"]] == [4, 2, 2]
    level = record["levels"]["hostile"]
    assert record["reached"] is False and level["needed"] == 1.5 and not level["reached"]
    assert record["shortfall"]["hostile"] == pytest.approx(1.5 - level["change"], abs=1e-4)
    assert record["strength"] == {"label": "clear", "sd": 1.5, "percentile": None}
    assert len(record["theta_input"]) == len(record["theta"]) and record["expression_mode"] == "resting"
    assert set(record["expression"]) <= set(RESTING_CHANNELS)
    assert set(record["scores_after"]) == {"smart", "silly", "friendly", "hostile", "humorous", "boring",
                                           "confident", "unconfident"}
    assert all(0.0 <= p <= 1.0 for p in record["scores_after"].values())
    assert short_run.renders["front"].shape == (224, 224, 3)
    # the best state is returned: its cost is the lowest seen
    assert record["best_cost"] <= min(record["cost_trace"]) + 1e-6  # the trace is rounded to 6 decimals


def test_bad_synthesis_arguments_are_refused():
    with pytest.raises(ValueRangeError):
        synthesize(FACE, "hostile", lam=-1)
    with pytest.raises(UnknownNameError):
        synthesize(FACE, "hostile", locked={"no-such-attribute": 0.2})
    with pytest.raises(UnknownNameError):
        synthesize(FACE, "sneaky")
    with pytest.raises(ValueRangeError):
        SynthesisConfig(max_iterations=0)


def test_a_result_equal_to_its_input_says_so(model, tmp_path, capsys):
    """``unchanged`` is true exactly when no move lowered the cost, and the CLI then warns."""
    from crowdgen.cli.main import main
    from crowdgen.face.sampling import random_face
    from crowdgen.synthesis import SynthesisConfig, synthesize
    from crowdgen.synthesis.api import face_theta

    face = random_face(model, 5)
    start = face_theta(model, face)
    for lam, iters in ((0.0, 6), (10.0, 1)):
        result = synthesize(face, "hostile", lam=lam, seed=3, config=SynthesisConfig(max_iterations=iters))
        assert result.details["unchanged"] == bool(np.array_equal(result.theta, start))
    code = main(["face", "synth", "--impression", "hostile", "--seed", "3", "--lambda", "10", "--max-iterations", "1",
                 "--quiet", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    record = json.loads((tmp_path / "o" / "face.json").read_text())
    assert code == 0 and ("the result is the input face, unchanged" in err) == record["unchanged"]


def test_resting_expression_is_exported_as_named_morph_targets(model, tmp_path):
    # the expression is not baked into the identity: the GLB carries it as morph targets at their
    # weights, and neutral positions + Σ weight × target give the face the renders show
    from types import SimpleNamespace

    from crowdgen.export.validate import validate_glb, validator_available
    from crowdgen.synthesis.cli import write_synthesis_outputs
    from tests.gltf_reading import read_glb

    r = synthesize(FACE, "friendly", seed=2, config=SynthesisConfig(max_iterations=3, retries=0))
    weights = {"smile": 0.6, "brows-up": 0.3}
    result = SimpleNamespace(**{k: getattr(r, k) for k in ("theta", "vertices", "texture", "renders", "impressions",
                                                            "lam", "seed", "identity_distance", "appearance",
                                                            "input_face", "details", "reached", "scores_after")},
                             expression=weights, to_json=r.to_json)
    written = write_synthesis_outputs(result, tmp_path / "out")
    glb = next(p for p in written if p.suffix == ".glb")
    doc, accessor = read_glb(glb.read_bytes())
    skin = next(m for m in doc["meshes"] if m["name"] == "face_skin")
    assert skin["extras"]["targetNames"] == ["smile", "brows-up"] and skin["weights"] == [0.6, 0.3]
    prim = skin["primitives"][0]
    shown = accessor(prim["attributes"]["POSITION"]) + sum(
        w * accessor(t["POSITION"]) for w, t in zip(skin["weights"], prim["targets"]))
    r.expression = weights
    from crowdgen.mesh.face import part_sources
    expected = r.shown_vertices[part_sources(model)["skin"]] * 0.1
    np.testing.assert_allclose(shown, expected, atol=1e-5)
    assert np.abs(accessor(prim["targets"][0]["POSITION"])).max() > 1e-4  # the smile moves the skin
    if validator_available():
        report = validate_glb(glb)
        assert report["numErrors"] == 0, report["messages"][:5]


def test_guided_moves_follow_the_measured_gains(model):
    # a guide that says only "nose-scale-vert-incr, upwards" helps: most Region-Moves take it, that way
    region_of = np.array([s.region_index for s in model.attributes])
    names = model.attribute_names
    a = names.index("nose-scale-vert-incr")
    gains = np.full((len(names), 2), -0.1)
    gains[a] = (0.5, -0.2)
    sampler = MoveSampler(model.delta_theta_table, region_of, np.full(8, 1 / 8), None, {"smart": 1.0},
                          model.n_components, SynthesisConfig(guided=0.7), np.ones(len(names), dtype=bool),
                          guide=(gains, np.zeros(0)))
    rng = np.random.default_rng(0)
    picked = []
    for _ in range(300):
        p = sampler.propose(np.zeros(model.theta_size), np.zeros(len(names)), np.zeros(0), rng)
        picked.append(np.flatnonzero(p.betas)[0] if p.betas.any() else -1)
        if picked[-1] == a:
            assert p.betas[a] > 0
    share = np.mean(np.array(picked) == a)
    assert 0.6 < share < 0.8  # the guided share, plus the unguided chance of the same attribute


def test_the_skin_under_the_hair_may_not_move_far(model):
    """The scorers cannot see the scalp; the penalty keeps the skull where the hair was fitted to it."""
    from crowdgen.synthesis.optimizer import scalp_penalty, scalp_rows

    start = model.decode_geometry(np.zeros(model.theta_size))
    rows = scalp_rows(model, start)
    eyes = np.concatenate([model.arrays["eye_left_vertices"], model.arrays["eye_right_vertices"]])
    assert len(rows) > 100 and (model.part[rows] == 0).all() and start[rows, 1].min() > start[eyes, 1].mean()
    sunk = start.copy()
    sunk[rows[:5], 1] -= 0.05  # 5 mm (vertices are in decimetres): inside the 10 mm limit
    assert scalp_penalty(sunk, start, rows, 10.0) == 0.0
    sunk[rows[:5], 1] -= 0.25  # 30 mm: the crown sinks under the hair
    assert scalp_penalty(sunk, start, rows, 10.0) == pytest.approx(100.0 * (30 / 10 - 1) ** 2)
    assert scalp_penalty(sunk, start, rows, None) == 0.0
    face = start.copy()
    face[eyes, 2] += 0.3  # the eyes are not scalp
    assert scalp_penalty(face, start, rows, 10.0) == 0.0


def test_identity_bound_keeps_the_result_the_same_person(model):
    """λ·Cs alone lets a strong pull carry the face past the same-person line; the bound does not."""
    from crowdgen.face.sampling import random_face
    from crowdgen.synthesis.optimizer import limit_penalty

    assert limit_penalty(0.5, 0.55) == 0.0 and limit_penalty(0.9, None) == 0.0
    assert limit_penalty(0.66, 0.55) == pytest.approx(100.0 * 0.2 ** 2)
    face = random_face(model, 5)
    limit = 0.04
    free, bound = (synthesize(face, "hostile", lam=0.0, seed=3,
                              config=SynthesisConfig(max_iterations=8, retries=0, identity_limit=lim))
                   for lim in (None, limit))
    assert free.identity_distance > 1.2 * limit  # nothing else held this face near its input
    # the best state costs at most the start's ≤ 3 (impression term), so its bound term is < 3:
    # d < limit · (1 + √0.03)
    assert bound.identity_distance < 1.2 * limit
    assert bound.details["cost_parts"]["identity_bound"] < 3.0


def test_seam_penalty_reads_colour_steps_across_region_borders(model):
    """A texture edit confined to one region's block draws that region's border; the penalty
    reads the step, not the edit itself."""
    from crowdgen.synthesis.optimizer import seam_operator, seam_penalty

    op = seam_operator(model)
    half = model.theta_size // 2
    theta0 = np.zeros(model.theta_size)
    assert op.shape[1] == half and len(op) > 300
    cheeks = REGIONS.index("cheeks") * model.n_components
    edited = theta0.copy()
    edited[half + cheeks] = 2.0                           # 2 SD of the cheeks' first component
    step = np.abs(op @ (edited - theta0)[half:])
    decoded = model.decode_texture(edited) - model.decode_texture(theta0)
    # the step is the change on the region's side of the border: within the edit's own largest change
    assert 1.0 < step.max() <= np.abs(decoded).max() * 255 * (1 + 1e-9)
    assert seam_penalty(edited, theta0, op, 3.0) > 0.0
    assert seam_penalty(edited, theta0, op, 1e3) == 0.0
    assert seam_penalty(edited, theta0, op, None) == 0.0
    assert seam_penalty(edited, edited, op, 3.0) == 0.0   # what the start face has stays allowed
    geometry_only = theta0.copy()
    geometry_only[:half] = 1.0
    assert seam_penalty(geometry_only, theta0, op, 3.0) == 0.0
