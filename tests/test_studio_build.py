"""What the studio saves, ``crowdgen build`` reproduces: the edited character's .glb and record byte for
byte (a real synthesis, a budget of 3, no cache), and a phrase recipe written out as [[group]] tables
rebuilds the characters nobody edited exactly as the phrase did."""
import json
import shutil
import tomllib
from pathlib import Path

import pytest

from studio_recipes import one_character_recipe

from crowdgen.errors import CrowdgenError
from crowdgen.export.outdir import seal_manifest
from crowdgen.jobs import BuildOptions, build
from crowdgen.jobs.build import built_recipe
from crowdgen.jobs.preview import preview_job
from crowdgen.recipe import load_recipe
from crowdgen.studio.engine import Engine
from crowdgen.studio.project import Project

ROOT = Path(__file__).resolve().parents[1]
TINY = one_character_recipe("tiny")


def test_build_reproduces_the_studio_edit_byte_for_byte(tmp_path):
    recipe = tmp_path / "tiny.toml"
    recipe.write_text(TINY)
    p = Project(str(recipe), use_cache=False)
    engine = Engine(p)
    ch = p.characters["hero-0"]
    p.set_attribute(ch, "nose-base-down", 0.6, commit=True)  # a slider
    p.set_lock(ch, "mouth-angles-up", True)  # a lock, at a value the slider sets
    p.set_attribute(ch, "mouth-angles-up", 0.3, commit=True)
    p.set_settings(ch, {"impressions": {"smart": 1.5}, "strength": "strong", "seed": 7})  # stronger; another chain
    assert p.spec(ch).seed != ch.job.seed
    run = engine.start("hero-0")
    assert run.finished.wait(120) and run.phase == "done", run.events[-1]
    assert [e for e in run.events if e["type"] == "progress"]
    assert ch.current.betas["mouth-angles-up"] == 0.3  # the lock held through the search
    shown_glb, shown_json = p.character_glb(ch), p.character_json(ch)
    saved = p.save()
    assert saved["saved"] == ["hero-0"]
    assert tomllib.loads(recipe.read_text())["group"][0]["seed"] == 7

    summary = build(load_recipe(str(recipe)), tmp_path / "out", BuildOptions(use_cache=False, report=False))
    assert summary.exit_code == 0
    assert (tmp_path / "out" / "glb" / "hero_0.glb").read_bytes() == shown_glb
    assert (tmp_path / "out" / "characters" / "hero_0.json").read_bytes() == shown_json


def test_a_saved_phrase_recipe_rebuilds_the_unedited_characters_identically(tmp_path):
    shutil.copy(ROOT / "recipes" / "office.toml", tmp_path / "office.toml")
    options = dict(use_cache=False, report=False, job_fn=preview_job)
    build(load_recipe(str(tmp_path / "office.toml")), tmp_path / "before", BuildOptions(**options))

    p = Project(str(tmp_path / "before"), use_cache=False)  # the build folder opens its recipe
    assert p.path == (tmp_path / "office.toml").resolve() and not p.recipe_changed_since_build
    p.set_attribute(p.characters["silly-man-0"], "nose-base-down", 0.5, commit=True)
    p.save()
    assert "phrase" not in tomllib.loads((tmp_path / "office.toml").read_text())
    assert "phrase" in tomllib.loads((tmp_path / "office.toml.studio-bak").read_text())
    build(load_recipe(str(tmp_path / "office.toml")), tmp_path / "after", BuildOptions(**options))
    for name in ("smart_woman_0", "confident_boss_0"):
        for kind in (f"glb/{name}.glb", f"characters/{name}.json"):
            assert (tmp_path / "before" / kind).read_bytes() == (tmp_path / "after" / kind).read_bytes(), kind
    edited = "glb/silly_man_0.glb"
    assert (tmp_path / "before" / edited).read_bytes() != (tmp_path / "after" / edited).read_bytes()
    _, changed = built_recipe(tmp_path / "before")  # the recipe was saved over since that build
    assert changed


def test_a_folder_that_is_not_a_build_of_a_recipe_file_is_a_clear_error(tmp_path):
    with pytest.raises(CrowdgenError, match="not a finished build"):
        Project(str(tmp_path))
    def write_manifest(record: dict) -> None:  # as a build seals it
        (tmp_path / "build.json").write_text(json.dumps(seal_manifest(record, tmp_path, [])))

    write_manifest({"format": "crowdgen.build/1", "recipe": "office", "recipe_file": None})
    with pytest.raises(CrowdgenError, match="made from a phrase") as err:
        Project(str(tmp_path))
    assert "recipe_file" in str(err.value)
    (tmp_path / "build.json").write_text(json.dumps({"format": "crowdgen.build/1", "recipe_file": None}))
    with pytest.raises(CrowdgenError, match="not a crowdgen build manifest"):  # not sealed by a build
        Project(str(tmp_path))
    write_manifest({"format": "crowdgen.build/1", "recipe_file": "../gone.toml"})
    with pytest.raises(CrowdgenError, match="not there any more"):
        Project(str(tmp_path))
