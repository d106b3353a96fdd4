"""Output folders crowdgen may write into, and one validation path for the CLI, recipes and the Python API."""
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from crowdgen.export.outdir import OutputDirError, claim_output_dir

ROOT = Path(__file__).resolve().parents[1]


def run_cli(args, capsys):
    from crowdgen.cli.main import main

    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:  # argparse's own usage errors
        code = exc.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def preview_build(out, capsys, *extra):
    return run_cli(["build", "office: 2 guards", "--out", out, "--job", "preview", "--no-report", "--no-glb",
                    "--quiet", "--cache", Path(out).parent / "cache", *extra], capsys)


# ---------------------------------------------------------------- output folders
@pytest.mark.parametrize("out, message", [("/", "file-system root"), ("", "--out is empty"),
                                          (str(Path.home()), "home folder"), (str(ROOT), "project folder"),
                                          (str(ROOT.parent), "home folder|contains your home or the project")])
def test_dangerous_output_folders_are_refused(out, message, capsys):
    code, _, err = run_cli(["face", "random", "--seed", "1", "--out", out], capsys)
    assert code == 2 and re.search(message, err) and "Traceback" not in err


def test_an_unrelated_folder_is_refused_and_force_replaces_only_same_names(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "report.md").write_text("my notes")
    (out / "keep.txt").write_text("keep")
    code, _, err = preview_build(out, capsys)
    assert code == 2 and "holds no crowdgen output (found keep.txt, report.md)" in err and "--force" in err
    assert (out / "report.md").read_text() == "my notes" and sorted(p.name for p in out.iterdir()) == [
        ".crowdgen.lock", "keep.txt", "report.md"]
    code, _, _ = preview_build(out, capsys, "--force")
    assert code == 0 and (out / "keep.txt").read_text() == "keep" and (out / "scene.usda").is_file()


def test_a_previous_build_is_rebuilt_and_only_its_own_files_are_removed(tmp_path, capsys):
    out = tmp_path / "b"
    assert preview_build(out, capsys)[0] == 0
    manifest = json.loads((out / "build.json").read_text())
    assert manifest["checksum"] and set(manifest["file_sha256"]) == set(manifest["files"])
    (out / "keep.txt").write_text("mine")  # a user's file beside the build: never touched
    edited = out / "characters" / sorted(os.listdir(out / "characters"))[0]
    edited.write_text(edited.read_text() + " ")  # a build file changed by the user: not crowdgen's any more
    code, _, err = preview_build(out, capsys, "--force")
    assert code == 0, err
    assert (out / "keep.txt").read_text() == "mine"
    code, _, err = run_cli(["build", "office: 1 guard", "--out", out, "--job", "preview", "--no-report", "--no-glb",
                            "--quiet", "--cache", tmp_path / "cache"], capsys)
    assert code == 0, err
    assert (out / "keep.txt").read_text() == "mine"
    # the second guard's files (record and layer) were the build's: removed
    assert sorted(p.name for p in (out / "characters").iterdir()) == ["guard_0.json", "guard_0.usdc"]


def test_a_forged_manifest_cannot_get_a_users_file_deleted(tmp_path, capsys):
    from crowdgen.export.outdir import manifest_checksum

    out = tmp_path / "b"
    assert preview_build(out, capsys)[0] == 0
    (out / "keep.txt").write_text("precious")
    manifest = json.loads((out / "build.json").read_text())
    manifest["files"].append("keep.txt")
    manifest["file_sha256"]["keep.txt"] = "0" * 64  # the forger cannot know... or gets it wrong
    manifest["checksum"] = manifest_checksum(manifest)
    (out / "build.json").write_text(json.dumps(manifest))
    assert preview_build(out, capsys, "--force")[0] == 0
    assert (out / "keep.txt").read_text() == "precious"
    manifest = json.loads((out / "build.json").read_text())
    manifest["files"].append("keep.txt")  # hand-edited, checksum not updated: the folder is not recognised
    (out / "build.json").write_text(json.dumps(manifest))
    code, _, err = preview_build(out, capsys)
    assert code == 2 and "not written by this crowdgen" in err and (out / "keep.txt").read_text() == "precious"


def test_a_second_build_into_a_locked_folder_fails_with_a_message(tmp_path, capsys):
    out = tmp_path / "b"
    with claim_output_dir(out, manifest="build.json"):  # another crowdgen process writing here
        code, _, err = preview_build(out, capsys)
        assert code == 2 and "another crowdgen command is writing into this folder" in err
    assert preview_build(out, capsys)[0] == 0  # released: the build goes ahead


def test_claim_is_released_and_a_new_folder_removed_when_the_command_fails(tmp_path):
    out = tmp_path / "new"
    with pytest.raises(RuntimeError):
        with claim_output_dir(out):
            raise RuntimeError("the command failed")
    assert not out.exists()
    with pytest.raises(OutputDirError, match="not a directory"):
        (tmp_path / "f").write_text("x")
        claim_output_dir(tmp_path / "f")


def test_scene_render_into_a_folder_names_the_folder_not_a_temporary_file(tmp_path, capsys):
    code, _, err = run_cli(["scene", "render", tmp_path, "--out", tmp_path], capsys)
    assert code == 2 and "is a folder; --out names the PNG file" in err and ".tmp" not in err


# ------------------------------------------------------------ entry points
def test_junk_face_file_is_a_clear_error_and_leaves_no_folder(tmp_path, capsys):
    junk = tmp_path / "junk.json"
    junk.write_bytes(bytes(range(256)) * 4)
    out = tmp_path / "out"
    code, _, err = run_cli(["face", "synth", "--impression", "hostile", "--input", junk, "--out", out], capsys)
    assert code == 2 and "not UTF-8 text" in err and str(junk) in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize("cmd", [["face", "random"], ["face", "synth", "--impression", "hostile"]])
def test_negative_seeds_are_refused_by_name(cmd, tmp_path, capsys):
    code, _, err = run_cli([*cmd, "--seed", "-5", "--out", tmp_path / "o"], capsys)
    assert code == 2 and "--seed: must be in [0, 2^63 - 1], got -5" in err


def test_cli_refuses_opposites_and_takes_the_recipe_synonyms(capsys):
    from crowdgen.synthesis import parse_impressions

    code, _, err = run_cli(["face", "synth", "--impression", "smart+silly", "--out", "x"], capsys)
    assert code == 2 and "--impression: contradictory impressions 'smart' and 'silly'" in err
    assert parse_impressions("evil+wise") == {"hostile": 0.5, "smart": 0.5}
    assert parse_impressions(["timid"]) == {"unconfident": 1.0}
    assert parse_impressions("dumb") == {"silly": 1.0}  # synonyms the CLI had and recipes lacked


def test_recipes_and_cli_share_one_vocabulary():
    from crowdgen.impression import labels
    from crowdgen.recipe.parse import parse_text

    recipe = parse_text("office: 1 dumb man, 1 humourous woman, 1 evil guard")
    assert [list(g.impressions) for g in recipe.groups] == [["silly"], ["humorous"], ["hostile"]]
    assert all(labels.lookup_impression(w) == t for w, t in labels.SYNONYMS.items())


def test_python_api_is_checked_like_a_recipe_file_before_any_job(tmp_path):
    from crowdgen.jobs import BuildOptions, build
    from crowdgen.recipe import Group, Placement, Recipe, RecipeError

    def refused(group, match):
        with pytest.raises(RecipeError, match=match):
            build(Recipe("r", "office", (group,)), tmp_path / "never", BuildOptions(job_fn=lambda s: 1 / 0))
        assert not (tmp_path / "never").exists()

    refused(Group("bad", impressions="smart+silly"), r"group\[0\].impressions: contradictory")
    refused(Group("bad", impressions="zzz"), "unknown impression word 'zzz'")
    refused(Group("../../pwn"), r"group\[0\].name: must be a name")
    refused(Group("bad", role="wizard"), r"group\[0\].role: unknown role word 'wizard'")
    refused(Group("bad", lam=-1), r"group\[0\].lambda: -1 is outside")
    refused(Group("bad", placement=Placement(region=(-1e9, -1e9, 1e9, 1e9))), "within ±10000 m")
    refused(Group("bad", count=10_001), r"group\[0\].count: 10001 is outside")  # above MAX_GROUP_COUNT
    assert Group("g").count == 1  # as in TOML


def test_the_api_document_example_runs(tmp_path, monkeypatch):
    """docs/api.md's procedural-enemies example, as written, with the preview job for speed."""
    text = (ROOT / "docs" / "api.md").read_text()
    code = re.search(r"```python\n(# procedural enemies.*?)```", text, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("CROWDGEN_EXAMPLE_PREVIEW", "1")
    namespace = {}
    exec(compile(code, "docs/api.md", "exec"), namespace)  # noqa: S102 - our own document
    summary = namespace["summary"]
    assert summary.exit_code == 0 and len(summary.names) == 4 and (tmp_path / "out" / "enemies" / "scene.usdc").is_file()


def test_tiny_and_junk_images_get_messages_that_say_what_is_wrong(tmp_path, capsys):
    from PIL import Image

    Image.fromarray(np.zeros((1, 1, 3), np.uint8)).save(tmp_path / "tiny.png")
    code, _, err = run_cli(["impressions", "score", tmp_path / "tiny.png"], capsys)
    assert code == 2 and "1×1 pixels; at least 16×16" in err
    (tmp_path / "junk.jpg").write_bytes(b"\x00junk" * 100)
    code, _, err = run_cli(["reconstruct", tmp_path / "junk.jpg", "--out", tmp_path / "o"], capsys)
    assert code == 2 and "not an image file" in err and "UnidentifiedImageError" not in err


# -------------------------------------------------------------------- fuzz
#: One valid invocation per command; the fuzz replaces or adds options of it with generated values.
_TEMPLATES = {
    "face random": (["face", "random"], {"--seed": "1", "--out": "OUT"}),
    "face synth": (["face", "synth"], {"--impression": "hostile", "--seed": "1", "--out": "OUT",
                                       "--max-iterations": "5"}),
    "reconstruct": (["reconstruct", "junk.png"], {"--out": "OUT"}),
    "build": (["build", "office: 1 guard"], {"--out": "OUT", "--job": "preview", "--jobs": "1"}),
    "recipe check": (["recipe", "check", "office: 1 evil guard"], {}),
    "scene render": (["scene", "render", "OUT"], {"--out": "OUT/x.png"}),
    "impressions score": (["impressions", "score", "junk.png"], {}),
    "edits add": (["edits", "add"], {"--impression": "hostile", "--base": "face.json", "--edited": "face.json",
                                     "--author": "me"}),
    "attributes list": (["attributes", "list"], {}),
}
_WITH_POSITIONAL = {"reconstruct", "build", "recipe check", "scene render", "impressions score"}
_OPTIONS = ["--seed", "--out", "--impression", "--weights", "--input", "--lambda", "--lock", "--macro",
            "--max-iterations", "--resolution", "--jobs", "--format", "--size", "--camera", "--region",
            "--base", "--edited", "--author", "--usd-mode", "--job", "--force", "--json"]
_NUMBERS = st.sampled_from(["-5", "0", "1", "7", "1e309", "nan", "-1e9", "99999999999999999999", "0.5", "abc", ""])
_WORDS = st.sampled_from(["hostile", "smart+silly", "evil", "zz", "hostile=2", "x=", "mouth-angles-up=9",
                          "gender=2", "office: 2 guards", "office: 99999 guards", "../../pwn", "a,b,,c", "\x00",
                          "usdz", "blendshapes", "stage", "99999x1"])
_FILES = st.sampled_from(["junk.json", "empty.json", "list.json", "theta.json", "face.json", "huge.json", "junk.png",
                          "junk.toml", "r.toml", "/", "", "OUT", "OUT/x.png"])
FUZZ_COUNT = {"n": 0, "passed": 0, "refused": 0}


@pytest.fixture(scope="module")
def fuzz_files(tmp_path_factory):
    base = tmp_path_factory.mktemp("fuzz")
    rng = np.random.default_rng(0)
    files = {"junk.json": rng.bytes(300), "empty.json": b"", "list.json": b"[1, 2]",
             "theta.json": json.dumps({"theta": ["x"] * 3}).encode(), "face.json": b'{"face": {"macro": 5}}',
             "huge.json": b'{"theta": [' + b"1e999," * 10 + b"1]}", "junk.png": rng.bytes(500),
             "junk.toml": b"[[group]]\nname = 5\n", "r.toml": b'scene = "office"\n[[group]]\nname = "a"\ncount = -1\n'}
    for name, data in files.items():
        (base / name).write_bytes(data)
    return base


@settings(max_examples=2100, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(command=st.sampled_from(sorted(_TEMPLATES)),
       changes=st.lists(st.tuples(st.sampled_from(_OPTIONS), st.one_of(_NUMBERS, _WORDS, _FILES)), max_size=3),
       positional=st.one_of(st.none(), _FILES, _WORDS))
def test_fuzz_every_command_gives_only_clear_errors(command, changes, positional, fuzz_files, tmp_path_factory,
                                                    monkeypatch, capsys):
    """Parser + validation of every command over generated arguments and files: exit 0 or 2, never a traceback,
    nothing written outside --out. The heavy work behind validation is replaced by a stand-in that records it."""
    from crowdgen import jobs, synthesis
    from crowdgen.export import bundle, scene_render
    from crowdgen.reconstruct import fit
    from crowdgen.synthesis import edits

    FUZZ_COUNT["n"] += 1
    calls = []
    monkeypatch.setattr(synthesis, "synthesize", lambda *a, **k: calls.append("synthesize") or _Stop())
    monkeypatch.setattr(jobs, "build", lambda *a, **k: calls.append("build") or _Stop())
    monkeypatch.setattr(bundle, "write_face_outputs", lambda *a, **k: calls.append("write") or [])
    monkeypatch.setattr(scene_render, "render_scene", lambda *a, **k: calls.append("render") or Path("x.png"))
    monkeypatch.setattr(fit, "detect_landmarks", lambda *a, **k: calls.append("landmarks") or _Stop())
    monkeypatch.setattr(edits, "append_edits", lambda *a, **k: calls.append("append") or 1)  # never the shipped file
    out = tmp_path_factory.mktemp("out")
    monkeypatch.chdir(out)  # relative --out values land in here
    before = sorted(p.name for p in fuzz_files.iterdir())
    words, options = _TEMPLATES[command]
    options = dict(options)
    words = list(words)
    if positional is not None and command in _WITH_POSITIONAL:
        words[-1] = positional  # a generated value in place of the positional argument
    for option, value in changes:
        options[option] = value

    def resolve(value):
        if value in ("OUT", "OUT/x.png"):
            return str(out / value[4:]) if value != "OUT" else str(out / "o")
        return str(fuzz_files / value) if value.endswith((".json", ".png", ".toml")) else value

    args = [resolve(w) for w in words]
    for option, value in options.items():
        args += [option] if option in ("--force", "--json") else [option, resolve(value)]
    try:
        code, _, err = run_cli(args, capsys)
    except _StopSignal:
        FUZZ_COUNT["passed"] += 1
        return  # validation passed and the stand-in was reached
    FUZZ_COUNT["refused" if code == 2 else "passed"] += 1
    assert code in (0, 1, 2), (args, code, err)
    assert "Traceback" not in err, (args, err)
    if code == 2:
        assert err.startswith(("crowdgen: error:", "usage:")), (args, err)
    assert sorted(p.name for p in fuzz_files.iterdir()) == before


class _StopSignal(Exception):
    pass


class _Stop:
    """What a stand-in returns: touching it stops the command (validation has passed by then)."""

    def __getattr__(self, name):
        raise _StopSignal(name)

    def __iter__(self):
        raise _StopSignal("iter")


def test_fuzz_tried_at_least_2000_inputs():
    if FUZZ_COUNT["n"] == 0:
        pytest.skip("the fuzz test was deselected")
    assert FUZZ_COUNT["n"] >= 2000
    assert FUZZ_COUNT["refused"] >= 500 and FUZZ_COUNT["passed"] >= 50, FUZZ_COUNT  # both sides exercised


def test_a_forged_face_manifest_cannot_reach_outside_the_folder(tmp_path, capsys):
    """A sealed .crowdgen.json naming a file outside (with its real hash) gets nothing outside deleted."""
    from crowdgen.export.outdir import file_sha256, manifest_checksum

    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    out = tmp_path / "face"
    assert run_cli(["face", "random", "--seed", "2", "--out", out], capsys)[0] == 0
    manifest = json.loads((out / ".crowdgen.json").read_text())
    for rel in ("../victim.txt", str(victim)):
        manifest["files"].append(rel)
        manifest["file_sha256"][rel] = file_sha256(victim)
    manifest["checksum"] = manifest_checksum(manifest)
    (out / ".crowdgen.json").write_text(json.dumps(manifest))
    assert run_cli(["face", "random", "--seed", "3", "--out", out], capsys)[0] == 0
    assert victim.read_text() == "keep me"
