"""Recipes: TOML and phrase forms, errors with positions, stable seeds, placement, CLI."""
from __future__ import annotations

import json

import pytest

from crowdgen.cli.main import main
from crowdgen.recipe import expand, load_recipe, load_scene, parse_text
from crowdgen.recipe.schema import MAX_CHARACTERS, MAX_GROUP_COUNT, RecipeError

OFFICE_PHRASE = "office: 1 silly man, 1 smart woman, 1 confident boss"
OFFICE_TOML = """
name = "office"
scene = "office"

[[group]]
name = "silly-man"
role = "man"
impressions = { silly = 1.0 }

[[group]]
name = "smart-woman"
role = "woman"
impressions = ["smart"]

[[group]]
name = "confident-boss"
count = 1
role = "boss"
impressions = { confident = 1 }
"""


def jobs_of(text):
    recipe = parse_text(text)
    return expand(recipe, load_scene(recipe.scene))


def test_phrase_and_toml_give_the_same_jobs():
    from_phrase, from_toml = jobs_of(OFFICE_PHRASE), jobs_of(OFFICE_TOML)
    assert [j.name for j in from_phrase] == ["silly-man-0", "smart-woman-0", "confident-boss-0"]
    assert from_phrase == from_toml
    assert jobs_of('name = "office"\nphrase = "%s"\n' % OFFICE_PHRASE) == from_phrase
    assert load_recipe("recipes/office.toml").groups == parse_text(OFFICE_PHRASE).groups


def test_phrase_words_plurals_looking_and_multi_impressions():
    r = parse_text("street: a boring-looking man, 2 smart hostile guards and 3 slightly funny old women, "
                   "plus 4 passers-by")
    got = [(g.name, g.count, g.role, g.impressions) for g in r.groups]
    assert got == [("boring-man", 1, "man", {"boring": 1.0}),
                   ("smart-hostile-guard", 2, "guard", {"smart": 1.0, "hostile": 1.0}),
                   ("humorous-old-woman", 3, "old woman", {"humorous": 1.0}),
                   ("passer-by", 4, "passer-by", {})]
    assert parse_text("office: 1 man, 1 man").groups[1].name == "man-2"


def test_modifiers_set_the_strength_and_toml_takes_strength_and_expression(tmp_path):
    # "slightly" and "very" used to scale a weight that normalisation then undid
    groups = parse_text("office: 1 slightly funny man, 1 very hostile guard, 1 very hostile slightly smart boss, "
                        "1 silly woman").groups
    assert [(g.strength, g.impressions) for g in groups] == [
        ("subtle", {"humorous": 1.0}), ("strong", {"hostile": 1.0}),
        (None, {"hostile": 1.5, "smart": 0.5}), (None, {"silly": 1.0})]
    jobs = expand(parse_text("office: 1 very hostile guard, 1 silly woman"))
    assert [(j.strength, j.expression) for j in jobs] == [("strong", "resting"), ("clear", "resting")]
    ok = 'name = "t"\nscene = "office"\n[[group]]\nname = "g"\nimpressions = ["hostile"]\n'
    r = parse_text(ok + 'strength = 2.0\nexpression = "none"\n')
    assert (r.groups[0].strength, r.groups[0].expression) == (2.0, "none")
    assert parse_text(ok + 'strength = "p90"\n').groups[0].strength == "p90"
    for bad, words in (('strength = "huge"', ["strength", "unknown strength", "subtle"]),
                       ("strength = 9.0", ["strength", "4"]),
                       ('expression = "grin"', ["expression", "'resting'"])):
        with pytest.raises(RecipeError) as exc:
            parse_text(ok + bad + "\n", "t.toml")
        text = str(exc.value)
        assert text.startswith("t.toml:6:") and all(w in text for w in words), text


@pytest.mark.parametrize("phrase, column, words", [
    ("office: 1 sily man", 11, ["unknown impression word 'sily'", "'silly'"]),
    ("office: 2 hostile gaurds", 19, ["unknown role word 'gaurds'", "'guards'"]),
    ("office: 0 men", 9, ["at least 1"]),
    (f"office: {MAX_GROUP_COUNT + 1} men", 9, ["cap"]),
    ("office: 1 smart silly man", 9, ["opposites"]),
    ("office: 1 man; rm -rf /", 23, ["unexpected character '/'"]),
])
def test_phrase_errors_carry_the_column(phrase, column, words):
    with pytest.raises(RecipeError) as info:
        parse_text(phrase)
    assert (info.value.line, info.value.column) == (1, column), str(info.value)
    for w in words:
        assert w in str(info.value)
    assert info.value.exit_code == 2


def test_toml_errors_carry_line_column_and_field(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nscene = "office"\n[[group]]\nname = "a"\ncount = = 2\n')
    with pytest.raises(RecipeError) as info:
        load_recipe(str(bad))
    assert (info.value.line, info.value.column) == (5, 9) and "malformed TOML" in str(info.value)

    bad.write_text('scene = "office"\n[[group]]\nname = "a"\n\n[[group]]\nname = "b"\nrole = "gaurd"\n')
    with pytest.raises(RecipeError) as info:
        load_recipe(str(bad))
    e = info.value
    assert (e.line, e.column, e.field) == (7, 8, "group[1].role") and "'guard'" in str(e)

    bad.write_text(f'scene = "office"\n[[group]]\nname = "a"\ncount = {MAX_CHARACTERS}\n'
                   f'[[group]]\nname = "b"\ncount = 1\n')
    with pytest.raises(RecipeError, match="cap"):
        load_recipe(str(bad))

    bad.write_text('phrase = "office: 2 men, 1 hostil woman"\n')
    with pytest.raises(RecipeError) as info:
        load_recipe(str(bad))
    assert (info.value.line, info.value.column) == (1, 28) and "'hostile'" in str(info.value)

    bad.write_text('scene = "office"\nsceen = 1\n[[group]]\nname = "a"\n')
    with pytest.raises(RecipeError, match="unknown key 'sceen'"):
        load_recipe(str(bad))


def test_unknown_template_and_spawn_point(tmp_path):
    from crowdgen.recipe.scenes import recipe_scene

    f = tmp_path / "r.toml"
    f.write_text('name = "r"\n\nscene = "ofice"\n[[group]]\nname = "a"\n')
    with pytest.raises(RecipeError) as info:
        recipe_scene(load_recipe(str(f)))
    assert info.value.line == 3 and "'office'" in str(info.value)
    f.write_text('scene = "office"\n[[group]]\nname = "a"\nspawn = ["desk-9"]\n')
    recipe = load_recipe(str(f))
    with pytest.raises(RecipeError, match="desk-9"):
        expand(recipe, load_scene("office"))


def test_editing_one_group_keeps_the_other_seeds():
    before = {j.name: j.seed for j in jobs_of("office: 2 silly men, 1 smart woman, 3 guards")}
    after = {j.name: j.seed for j in jobs_of("office: 2 silly men, 1 hostile smart woman, 5 guards, 1 boy")}
    assert after["silly-man-0"] == before["silly-man-0"] and after["silly-man-1"] == before["silly-man-1"]
    assert all(after[f"guard-{i}"] == before[f"guard-{i}"] for i in range(3))
    assert len(set(after.values())) == len(after)  # every character its own seed


def test_a_group_seed_draws_other_characters_and_leaves_the_other_groups_alone():
    plain = 'name = "r"\nscene = "office"\n[[group]]\nname = "a"\ncount = 2\n[[group]]\nname = "b"\n'
    salted = plain.replace('name = "a"\n', 'name = "a"\nseed = 7\n')
    before = {j.name: j.seed for j in jobs_of(plain)}
    after = {j.name: j.seed for j in jobs_of(salted)}
    assert after["b-0"] == before["b-0"]
    assert after["a-0"] != before["a-0"] and after["a-1"] != before["a-1"] and after["a-0"] != after["a-1"]
    assert {j.name: j.seed for j in jobs_of(salted.replace("seed = 7", "seed = 0"))} == before
    with pytest.raises(RecipeError) as info:
        parse_text(salted.replace("seed = 7", "seed = -1"), file="r.toml")
    assert info.value.line == 5 and "seed" in str(info.value)


def test_placement_uses_spawns_then_region_with_spacing():
    jobs = jobs_of("office: 10 people")
    assert [j.spawn for j in jobs[:8]] == ["desk-1", "desk-2", "desk-3", "desk-4", "meeting-1", "meeting-2",
                                           "door", "window"]
    import numpy as np

    xz = np.array([(j.position[0], j.position[2]) for j in jobs])
    d = np.linalg.norm(xz[:, None] - xz[None], axis=-1) + np.eye(len(xz)) * 99
    assert d.min() >= 0.8 - 1e-9


def test_paths_cannot_leave_the_recipe_folder(tmp_path):
    f = tmp_path / "r.toml"
    f.write_text('scene = "office"\n[[group]]\nname = "a"\nface = "../../../etc/passwd"\n')
    with pytest.raises(RecipeError, match="outside"):
        load_recipe(str(f))
    (tmp_path / "link.json").symlink_to("/etc/hostname")
    f.write_text('scene = "office"\n[[group]]\nname = "a"\nface = "link.json"\n')
    with pytest.raises(RecipeError, match="outside"):
        load_recipe(str(f))


@pytest.mark.parametrize("name", ["office", "street", "enemies", "plaza", "plaza-10k"])
def test_shipped_recipes_check(name, capsys):
    assert main(["recipe", "check", f"recipes/{name}.toml", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["characters"] and all(c["seed"] > 0 for c in data["characters"])


def test_cli_errors_exit_2(tmp_path, capsys):
    assert main(["recipe", "check", "office: 1 sily man"]) == 2
    assert "did you mean 'silly'" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["build", OFFICE_PHRASE, "--out", str(blocker), "--quiet"]) == 2
    assert "not a directory" in capsys.readouterr().err
    assert blocker.read_text() == "x"


def test_parser_fuzz_raises_only_recipe_errors():
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    from crowdgen.errors import CrowdgenError

    words = st.sampled_from(["office:", "street:", "1", "2", "a", "and", "plus", "very", "smart", "silly",
                             "hostile-looking", "men", "old", "women", "passers-by", ",", ":", "=", "[", "]", '"',
                             "0", "201", "-", "pair", "of", "few", "scene", "[[group]]", "count", "\n"])

    @settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
    @given(st.one_of(st.lists(words, max_size=12).map(" ".join), st.text(max_size=60)))
    def check(text):
        try:
            recipe = parse_text(text)
            expand(recipe, load_scene(recipe.scene))
        except CrowdgenError as exc:
            assert exc.exit_code == 2 and exc.message

    check()
