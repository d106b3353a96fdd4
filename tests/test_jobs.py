"""Jobs: cache, failures, retries, loky and Dask backends, variety, whole builds."""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from crowdgen.jobs import BuildOptions, ResultCache, build
from crowdgen.jobs.preview import make_preview_job
from crowdgen.recipe import parse_text

PHRASE = "office: 1 silly man, 1 smart woman, 1 confident boss, 2 passers-by"


def options(tmp_path, **kw):
    kw.setdefault("job_fn", make_preview_job())
    return BuildOptions(cache_dir=tmp_path / "cache", glb=False, report=False, **kw)


def stage_digests(out):
    files = sorted(p for p in out.rglob("*") if p.is_file() and (p.suffix in (".usda", ".usdc", ".png")
                                                                   or p.parent.name == "characters"))
    files = [p for p in files if p.name not in ("contact_sheet.png", "cost_curves.png")]
    return {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}


def test_rerun_hits_the_cache_and_gives_the_same_stage(tmp_path):
    recipe = parse_text(PHRASE)
    first = build(recipe, tmp_path / "a", options(tmp_path))
    assert first.exit_code == 0 and len(first.computed) == 5 and first.cached == []
    again = build(recipe, tmp_path / "b", options(tmp_path))
    assert again.computed == [] and len(again.cached) == 5
    assert stage_digests(tmp_path / "a") == stage_digests(tmp_path / "b")
    manifest = json.loads((tmp_path / "b" / "build.json").read_text())
    assert manifest["n_computed"] == 0 and "scene.usda" in manifest["files"]


def test_rebuilding_the_same_build_into_its_folder_writes_nothing(tmp_path):
    recipe = parse_text(PHRASE)
    out = tmp_path / "out"
    build(recipe, out, options(tmp_path))
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    again = build(recipe, out, options(tmp_path))
    assert again.up_to_date and again.computed == [] and again.exit_code == 0
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()} == stamps
    # anything that changes the output rebuilds: an option, the recipe, a missing file, --force
    assert not build(recipe, out, options(tmp_path, fmt="usdc")).up_to_date
    assert (out / "scene.usdc").is_file() and not (out / "scene.usda").exists()
    assert build(recipe, out, options(tmp_path, fmt="usdc")).up_to_date
    edited = parse_text(PHRASE.replace("1 silly man", "2 silly men"))
    assert not build(edited, out, options(tmp_path, fmt="usdc")).up_to_date
    (out / "characters" / "silly_man_1.json").unlink()
    rebuilt = build(edited, out, options(tmp_path, fmt="usdc"))
    assert not rebuilt.up_to_date and (out / "characters" / "silly_man_1.json").is_file()
    assert len(rebuilt.cached) == 6
    assert not build(edited, out, options(tmp_path, fmt="usdc", force=True)).up_to_date


def test_corrupt_cache_entry_is_recomputed_and_reported(tmp_path):
    recipe = parse_text("office: 2 guards")
    build(recipe, tmp_path / "a", options(tmp_path))
    entry = sorted((tmp_path / "cache").rglob("*.npz.ck"))[0]
    entry.write_bytes(entry.read_bytes()[:-100])  # truncated
    again = build(recipe, tmp_path / "b", options(tmp_path))
    assert len(again.corrupt) == 1 and again.computed == again.corrupt and len(again.cached) == 1
    assert stage_digests(tmp_path / "a") == stage_digests(tmp_path / "b")
    assert ResultCache(tmp_path / "cache").get("0" * 64) is None


def test_a_failing_job_does_not_stop_the_others(tmp_path):
    from pxr import Usd

    recipe = parse_text(PHRASE)
    summary = build(recipe, tmp_path / "out", options(tmp_path, job_fn=make_preview_job(fail=["smart-woman-0"]),
                                                        n_jobs=2))
    assert summary.exit_code == 1 and list(summary.failures) == ["smart-woman-0"]
    assert "injected failure" in summary.failures["smart-woman-0"]
    stage = Usd.Stage.Open(str(summary.stage))
    built = [p.GetName() for p in stage.GetPrimAtPath("/World/Characters").GetChildren()]
    assert built == ["silly_man_0", "confident_boss_0", "passer_by_0", "passer_by_1"]
    # the failure is not cached: a rerun without the fault computes only that character
    rerun = build(recipe, tmp_path / "out", options(tmp_path, n_jobs=2))
    assert rerun.exit_code == 0 and rerun.computed == ["smart-woman-0"]


def test_killed_worker_is_retried(tmp_path):
    recipe = parse_text("office: 4 guards")
    fn = make_preview_job(crash_once=["guard-1"], marker_dir=str(tmp_path))
    summary = build(recipe, tmp_path / "out", options(tmp_path, job_fn=fn, n_jobs=2))
    assert summary.exit_code == 0 and summary.reports[0].retries == 1
    assert (tmp_path / "guard-1.crashed").exists() and len(summary.computed) == 4


def test_loky_and_dask_give_identical_stages(tmp_path):
    distributed = pytest.importorskip("distributed")
    recipe = parse_text(PHRASE)
    build(recipe, tmp_path / "seq", options(tmp_path / "1", fmt="usdc"))
    # a slow first job: the parallel runs finish in another order than the recipe's
    slow = make_preview_job(delay=0.6, slow=["silly-man-0"])
    loky = build(recipe, tmp_path / "loky", options(tmp_path / "2", job_fn=slow, n_jobs=2, fmt="usdc"))
    assert loky.reports[0].computed[0] != "silly-man-0"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        dask = build(recipe, tmp_path / "dask", options(tmp_path / "3", job_fn=slow,
                                                       scheduler=cluster.scheduler_address, fmt="usdc"))
    assert loky.reports[0].backend == "loky" and dask.reports[0].backend == "dask"
    assert len(dask.computed) == len(loky.computed) == 5
    assert stage_digests(tmp_path / "seq") == stage_digests(tmp_path / "loky") == stage_digests(tmp_path / "dask")


def test_variety_flags_identical_faces(tmp_path, model):
    from crowdgen.face.sampling import random_face
    from crowdgen.jobs.spec import CharacterResult
    from crowdgen.jobs.variety import too_close

    faces = [model.encode_face(random_face(model, s)) for s in range(3)]
    res = [CharacterResult(t, np.zeros((1, 3)), np.zeros((1, 3), np.float32), {}, {}, 0.0, [], 0, 0.0)
           for t in faces + [faces[1] + 0.01]]
    assert too_close(["a", "b", "c", "d"], res, 0.12) == [("d", "b", pytest.approx(0.012, abs=1e-3))]
    # two characters from the same input face file and no optimization cannot be told apart: reported
    face = tmp_path / "face.json"
    face.write_text(json.dumps({"face": random_face(model, 5).to_dict()}))
    (tmp_path / "r.toml").write_text('scene = "office"\nmax_iterations = 0\n[[group]]\nname = "twin"\ncount = 2\n'
                                     'face = "face.json"\n')
    from crowdgen.recipe import load_recipe

    summary = build(load_recipe(str(tmp_path / "r.toml")), tmp_path / "out", options(tmp_path))
    assert any("twin-1 is still" in note for note in summary.variety)


def test_full_build_writes_glb_and_report(tmp_path):
    from crowdgen.export import validate_glb
    from crowdgen.export.usd_check import validate_usd
    from crowdgen.export.validate import validator_available

    recipe = parse_text("street: 1 hostile man, 1 unconfident woman")
    summary = build(recipe, tmp_path / "out", BuildOptions(job_fn=make_preview_job(), cache_dir=tmp_path / "c",
                                                           fmt="usdz", usd_mode="blendshapes"))
    out = tmp_path / "out"
    assert validate_usd(summary.stage) == []
    for name in ("report.md", "contact_sheet.png", "cost_curves.png", "scene.glb", "glb/hostile_man_0.glb"):
        assert (out / name).is_file(), name
    assert "hostile-man-0" in (out / "report.md").read_text()
    assert not list(out.glob(".build-staging-*"))
    if validator_available():
        for glb in (out / "scene.glb", out / "glb" / "hostile_man_0.glb"):
            assert validate_glb(glb)["numErrors"] == 0


def _result(seed: int = 0):
    from crowdgen.jobs.spec import CharacterResult

    rng = np.random.default_rng(seed)
    return CharacterResult(rng.standard_normal(640), rng.standard_normal((20, 3)),
                           rng.random((8, 3)).astype(np.float32), {"trustworthy": 0.4}, {"trustworthy": 0.7}, 0.1,
                           [1.0, 0.5], 2, 0.25)


def test_cache_at_a_file_or_memory_url_holds_the_same_checked_entries(tmp_path):
    import uuid

    from crowdgen.errors import CrowdgenError

    fsspec = pytest.importorskip("fsspec")  # installed with dask (setup.sh); a cache URL needs it

    key, result = "ab" * 32, _result()
    by_path = ResultCache(tmp_path / "plain")
    by_url = ResultCache((tmp_path / "viaurl").as_uri())  # file:///… through fsspec's local filesystem
    assert by_url.folder.startswith("file://")
    by_path.put(key, result)
    written = by_url.put(key, result)
    # byte-identical entries, each readable as the other kind of cache; no temporary file left
    assert (tmp_path / "viaurl" / key[:2] / f"{key}.npz.ck").read_bytes() == by_path.path(key).read_bytes()
    assert sorted(p.name for p in (tmp_path / "viaurl").rglob("*")) == [key[:2], Path(written).name]
    assert (ResultCache(tmp_path / "viaurl").get(key).theta == result.theta).all()
    assert (ResultCache((tmp_path / "plain").as_uri()).get(key).vertices == result.vertices).all()
    assert by_url.get("cd" * 32) is None and by_url.corrupt == []
    # a corrupt entry at a URL is reported, removed and reads as absent
    url = f"memory://crowdgen-{uuid.uuid4().hex[:8]}/characters"
    mem = ResultCache(url)
    path = mem.put(key, result)
    fs = fsspec.filesystem("memory")
    fs.pipe_file(path, fs.cat_file(path)[:-50])
    assert mem.get(key) is None and mem.corrupt == [key] and not fs.exists(path)
    mem.put(key, result)
    assert mem.get(key).scores_after == result.scores_after
    with pytest.raises(CrowdgenError, match="nosuch://x/c.*Protocol not known") as err:
        ResultCache("nosuch://x/c")
    assert "file:///abs/path" in str(err.value)


def test_progress_postfix_gives_failures_and_characters_per_minute_per_worker():
    from crowdgen.jobs.runner import progress_postfix, worker_key

    assert progress_postfix(0, {}, 0.5) == "failed=0"
    assert progress_postfix(2, {"tcp://a:1": 3}, 0.0) == "failed=2"
    assert progress_postfix(0, {"tcp://a:1": 3}, 0.5) == "failed=0, 1 worker: 6.0 char/min"
    # mean per worker, and the slowest (a worker that joined late or was replaced)
    assert (progress_postfix(1, {"tcp://a:1": 6, "tcp://b:2": 4, "tcp://c:3": 2}, 2.0)
            == "failed=1, 3 workers: 2.0 char/min each (slowest 1.0)")
    assert progress_postfix(0, {"1": 500, "2": 700}, 1.0) == "failed=0, 2 workers: 600 char/min each (slowest 500)"
    assert worker_key({"pid": 12, "address": "tcp://h:9"}) == "tcp://h:9" and worker_key({"pid": 12}) == "12"


def test_progress_bar_shows_eta_and_throughput_and_nothing_when_off(model, capsys):
    from crowdgen.face.sampling import random_face
    from crowdgen.jobs import JobSpec, run_jobs

    specs = [JobSpec(f"c{i}", random_face(model, i), {"trustworthy": 1.0}, 0.1, i, 2) for i in range(3)]
    quiet = run_jobs(specs, make_preview_job())
    assert quiet.ok and capsys.readouterr() == ("", "")
    run_jobs(specs, make_preview_job(), progress=True)
    err = capsys.readouterr().err
    assert "characters: 100%" in err and "3/3" in err and "ETA 00:00" in err
    assert "failed=0, 1 worker:" in err and "char/min" in err


def test_a_dask_worker_with_other_code_or_data_fails_its_jobs(model):
    from crowdgen.face.sampling import random_face
    from crowdgen.jobs import JobSpec
    from crowdgen.jobs.runner import _dask_execute
    from crowdgen.jobs.spec import CharacterResult, Failure, model_versions

    spec = JobSpec("c0", random_face(model, 0), {"trustworthy": 1.0}, 0.1, 0, 2)
    name, ok = _dask_execute(make_preview_job(), spec, dict(model_versions()))
    assert name == "c0" and isinstance(ok, CharacterResult) and ok.worker["address"].endswith(f":{ok.worker['pid']}")
    _, bad = _dask_execute(make_preview_job(), spec, {**model_versions(), "data": "0" * 16})
    assert isinstance(bad, Failure) and "(data differ)" in bad.message and "same crowdgen version" in bad.message


def test_cli_names_a_bad_cache_url_and_writes_nothing(tmp_path, capsys):
    from crowdgen.cli.main import main

    out = tmp_path / "out"
    code = main(["build", "office: 2 guards", "--job", "preview", "--out", str(out), "--cache", "nosuch://x/c",
                 "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "nosuch://x/c: cannot open the character cache" in err and "Traceback" not in err
    assert not out.exists()
