"""Reliability under faults and bad input (issue 6; the table is docs/reliability.md).

Every test uses the fast preview job (``crowdgen.jobs.preview``) or the job functions
below, never the optimizer: faults are about the machinery, not about faces.

* Faults: workers SIGKILLed mid-job (loky, Dask ``LocalCluster``), ``crowdgen build``
  interrupted by SIGINT / SIGTERM / SIGKILL, corrupt cache entries and data files, disk
  full and unwritable output (monkeypatched, and for real in a private mount namespace
  when ``unshare -m`` works here).
* Bad input: hypothesis fuzzing of the phrase, recipe TOML, scene template and input-face
  parsers; paths and symlinks that try to leave the recipe folder or the output folder;
  every documented cap; a scan of the package for unsafe loading.
* Determinism: parallel builds finishing in different orders give byte-identical files.
"""
from __future__ import annotations

import ast
import errno
import functools
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from crowdgen.errors import AssetError, CrowdgenError
from crowdgen.jobs import BuildOptions, ResultCache, build
from crowdgen.jobs.preview import make_preview_job, preview_job
from crowdgen.recipe import expand, load_recipe, load_scene, parse_text
from crowdgen.recipe.schema import RecipeError

ROOT = Path(__file__).resolve().parents[1]
CROWDGEN = str(ROOT / ".venv" / "bin" / "crowdgen") if (ROOT / ".venv" / "bin" / "crowdgen").exists() else "crowdgen"
PHRASE = "office: 1 silly man, 1 smart woman, 1 confident boss, 2 passers-by"
NAMES = ["silly-man-0", "smart-woman-0", "confident-boss-0", "passer-by-0", "passer-by-1"]


# ------------------------------------------------------------------ helpers
def dying_job(spec, *, victims=(), marker_dir=None, always=False, delay=0.0):
    """The preview job, except that a victim does its work and then SIGKILLs its own worker
    process before returning it: a worker lost in the middle of a job. Once per victim (a
    marker file records the first death) unless ``always``."""
    result = preview_job(spec)
    if delay:
        time.sleep(delay)
    if spec.name in victims:
        marker = Path(marker_dir) / f"{spec.name}.killed"
        if always or not marker.exists():
            with open(marker, "a") as fh:
                fh.write(f"{os.getpid()}\n")
            os.kill(os.getpid(), signal.SIGKILL)
    return result


def options(tmp_path, **kw):
    kw.setdefault("job_fn", make_preview_job())
    kw.setdefault("cache_dir", tmp_path / "cache")
    return BuildOptions(glb=kw.pop("glb", False), report=False, **kw)


def tree_digests(out: Path, skip=("build.json",)) -> dict[str, str]:
    """sha256 of every file under ``out`` (relative names), except ``skip``."""
    return {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(out.rglob("*")) if p.is_file() and p.name not in skip}


def stage_characters(stage_path: Path) -> list[str]:
    from pxr import Usd

    stage = Usd.Stage.Open(str(stage_path))
    return [p.GetName() for p in stage.GetPrimAtPath("/World/Characters").GetChildren()]


def cache_entries(folder: Path) -> int:
    return len(list(Path(folder).rglob("*.npz.ck")))


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    """An uninterrupted sequential build of PHRASE (usda, glb): the reference every fault is compared with."""
    tmp = tmp_path_factory.mktemp("baseline")
    summary = build(parse_text(PHRASE), tmp / "out", options(tmp, glb=True))
    assert summary.exit_code == 0
    return tmp / "out"


# ====================================================== faults: worker deaths
def test_loky_worker_killed_mid_job_is_retried_and_nothing_is_lost(tmp_path, baseline):
    fn = functools.partial(dying_job, victims=("smart-woman-0",), marker_dir=str(tmp_path))
    summary = build(parse_text(PHRASE), tmp_path / "out", options(tmp_path, job_fn=fn, n_jobs=2, glb=True))
    assert summary.exit_code == 0 and summary.failures == {}
    assert summary.reports[0].retries >= 1 and (tmp_path / "smart-woman-0.killed").exists()
    assert sorted(summary.computed) == sorted(NAMES)
    assert stage_characters(summary.stage) == [n.replace("-", "_") for n in NAMES]
    assert tree_digests(tmp_path / "out") == tree_digests(baseline)


def test_a_job_that_always_kills_its_worker_fails_alone_after_bounded_retries(tmp_path):
    fn = functools.partial(dying_job, victims=("passer-by-1",), marker_dir=str(tmp_path), always=True)
    summary = build(parse_text(PHRASE), tmp_path / "out", options(tmp_path, job_fn=fn, n_jobs=2, max_retries=1))
    assert summary.exit_code == 1 and list(summary.failures) == ["passer-by-1"]  # the others are innocent
    assert "died 3 times running it (2 with other jobs, then alone)" in summary.failures["passer-by-1"]
    assert len((tmp_path / "passer-by-1.killed").read_text().split()) == 3  # 1 try + 1 retry + 1 alone
    assert stage_characters(summary.stage) == [n.replace("-", "_") for n in NAMES[:-1]]


def test_dask_worker_lost_mid_job_build_finishes_with_every_character(tmp_path, baseline):
    distributed = pytest.importorskip("distributed")
    fn = functools.partial(dying_job, victims=("confident-boss-0",), marker_dir=str(tmp_path), delay=0.2)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        before = {w.pid for w in cluster.workers.values() if getattr(w, "pid", None)}
        summary = build(parse_text(PHRASE), tmp_path / "out",
                        options(tmp_path, job_fn=fn, scheduler=cluster.scheduler_address, glb=True))
    killed = int((tmp_path / "confident-boss-0.killed").read_text().split()[0])
    assert not before or killed in before  # a worker of the cluster died, not some other process
    assert summary.exit_code == 0 and summary.failures == {} and summary.reports[0].backend == "dask"
    assert sorted(summary.computed) == sorted(NAMES)
    assert tree_digests(tmp_path / "out") == tree_digests(baseline)


# ================================================= faults: interrupted builds
def _build_cmd(out, cache, *extra):
    return [CROWDGEN, "build", "office: 6 guards", "--out", str(out), "--cache", str(cache), "--job", "preview",
            "--no-report", "--quiet", *extra]


def _terminal_sigint() -> None:
    """Ctrl-C as a terminal delivers it: a test run started in the background (``cmd &``, a CI runner)
    inherits SIGINT ignored, and the build under test would inherit that and never see the signal."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _wait_for(predicate, timeout=90.0, what="condition"):
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)


@pytest.fixture(scope="module")
def cli_reference(tmp_path_factory):
    """An uninterrupted `crowdgen build` of the recipe the interrupt tests use (in-process)."""
    from crowdgen.cli.main import main

    tmp = tmp_path_factory.mktemp("cli-reference")
    assert main(_build_cmd(tmp / "out", tmp / "cache")[1:]) == 0
    return tmp / "out"


@pytest.mark.parametrize("sig, jobs, to_group", [
    (signal.SIGINT, 1, True),    # Ctrl-C in a terminal: the whole process group
    (signal.SIGTERM, 2, False),  # `kill PID` of the main process, loky workers running
    (signal.SIGINT, 2, True),    # Ctrl-C with loky workers (they get SIGINT too)
], ids=["sigint-sequential", "sigterm-loky", "sigint-loky"])
def test_interrupted_build_exits_cleanly_and_resumes_to_the_same_stage(tmp_path, capsys, cli_reference, sig, jobs,
                                                                        to_group):
    psutil = pytest.importorskip("psutil")
    out, cache = tmp_path / "out", tmp_path / "cache"
    proc = subprocess.Popen(_build_cmd(out, cache, "--jobs", str(jobs), "--preview-delay", "1.0"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=_terminal_sigint)
    try:
        _wait_for(lambda: cache_entries(cache) >= 2 or proc.poll() is not None, what="two finished characters")
        children = psutil.Process(proc.pid).children(recursive=True) if proc.poll() is None else []
        (os.killpg(proc.pid, sig) if to_group else proc.send_signal(sig))
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "interrupted" in stderr and "Traceback" not in stderr and "finished characters are cached" in stderr
    assert not out.exists() or not [p for p in out.rglob("*") if p.is_file()]  # no partial stage
    assert not list(out.glob(".build-staging-*")) if out.exists() else True
    gone, alive = psutil.wait_procs(children, timeout=20)
    assert not alive, f"worker processes left running: {alive}"
    finished = cache_entries(cache)
    assert 2 <= finished < 6, finished  # interrupted halfway

    from crowdgen.cli.main import main  # the rerun: the same command, in this process (saves a start-up)

    capsys.readouterr()
    assert main(_build_cmd(out, cache)[1:]) == 0
    printed = capsys.readouterr().out
    m = re.search(r"6 of 6 characters \((\d+) computed, (\d+) cached\)", printed)
    assert m and (int(m.group(1)), int(m.group(2))) == (6 - finished, finished), printed
    manifest = json.loads((out / "build.json").read_text())
    assert manifest["n_cached"] == finished and len(manifest["computed"]) == 6 - finished

    assert tree_digests(out) == tree_digests(cli_reference)


def test_hard_killed_build_resumes_and_leaves_no_staging(tmp_path):
    """SIGKILL of the main process itself (no handler can run): finished characters survive in the
    cache; a staging folder left by a killed build is removed by the next build."""
    out, cache = tmp_path / "out", tmp_path / "cache"
    proc = subprocess.Popen(_build_cmd(out, cache, "--preview-delay", "0.5"), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    _wait_for(lambda: cache_entries(cache) >= 2 or proc.poll() is not None, what="two finished characters")
    proc.kill()
    proc.wait(timeout=30)
    finished = cache_entries(cache)
    assert finished >= 2 and not list(cache.rglob("*.tmp"))  # only whole entries
    stale = out / ".build-staging-999999999-deadbeef"  # what a build killed mid-export leaves
    (stale / "characters").mkdir(parents=True)
    (stale / "characters" / "half.json").write_text("{")
    summary = build(parse_text("office: 6 guards"), out, options(tmp_path, glb=True))
    assert len(summary.cached) == finished and not stale.exists()


# ================================================ faults: corrupt cache / data
def _forged_entry(raw: bytes) -> bytes:
    """A cache entry with a valid checksum whose arrays are wrong (texture of the wrong shape)."""
    import io

    payload = raw[65:]
    with np.load(io.BytesIO(payload), allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["texture"] = arrays["texture"][:, :2]
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return hashlib.sha256(buf.getvalue()).hexdigest().encode() + b"\n" + buf.getvalue()


CORRUPTIONS = {
    "truncated": lambda raw: raw[: len(raw) // 2],
    "bit-flip": lambda raw: raw[:4000] + bytes([raw[4000] ^ 0x10]) + raw[4001:],
    "empty": lambda raw: b"",
    "garbage": lambda raw: os.urandom(2048),
    "checksum-edited": lambda raw: (b"0" * 64) + raw[64:],
    "valid-checksum-wrong-arrays": _forged_entry,
    "nan-in-theta": None,  # built below: valid checksum, θ holds NaN
}


def _nan_entry(raw: bytes) -> bytes:
    import io

    with np.load(io.BytesIO(raw[65:]), allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["theta"] = arrays["theta"].copy()
    arrays["theta"][3] = np.nan
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return hashlib.sha256(buf.getvalue()).hexdigest().encode() + b"\n" + buf.getvalue()


CORRUPTIONS["nan-in-theta"] = _nan_entry


def test_corrupt_cache_entries_are_detected_reported_and_recomputed(tmp_path):
    """One character per kind of damage (7), all in one rebuild."""
    from crowdgen.jobs.build import recipe_specs
    from crowdgen.jobs.spec import job_key

    recipe = parse_text(f"office: {len(CORRUPTIONS) + 1} guards")
    assert build(recipe, tmp_path / "a", options(tmp_path)).exit_code == 0
    fn = make_preview_job()
    keys = [job_key(spec, fn) for spec in recipe_specs(recipe)]
    cache = ResultCache(tmp_path / "cache")
    damaged = {}
    for i, (kind, damage) in enumerate(CORRUPTIONS.items()):
        entry = cache.path(keys[i])
        entry.write_bytes(damage(entry.read_bytes()))
        damaged[f"guard-{i}"] = kind
    messages = []
    again = build(recipe, tmp_path / "b", options(tmp_path), log=messages.append)
    missed = {name: kind for name, kind in damaged.items() if name not in again.corrupt}
    assert not missed, f"damage not detected: {missed}"
    assert sorted(again.computed) == sorted(damaged) and again.cached == [f"guard-{len(CORRUPTIONS)}"]
    for name in damaged:
        assert any(name in m and "corrupt" in m for m in messages), (name, messages)
    manifest = json.loads((tmp_path / "b" / "build.json").read_text())
    assert sorted(manifest["corrupt_cache_entries"]) == sorted(damaged)
    assert tree_digests(tmp_path / "a") == tree_digests(tmp_path / "b")
    assert all(ResultCache(tmp_path / "cache").get(k) is not None for k in keys)  # rewritten whole


def _flip(path: Path, at: float = 0.5) -> None:
    data = bytearray(path.read_bytes())
    data[int(len(data) * at)] ^= 0x01
    path.write_bytes(bytes(data))


def _edit_array(src: Path, dst: Path) -> None:
    """Rewrite a checked npz with one array changed but the stored sha256 kept: a well-formed zip
    that only the checksum can catch."""
    import zipfile

    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename not in ("meta.npy", "sha256.npy") and len(data) > 200:
                data = data[:-8] + bytes(8)  # last 8 bytes of the array payload zeroed
            zout.writestr(info, data)


def _loaders():
    from crowdgen.impression import DEFAULT_MODEL_PATH, ImpressionModel
    from crowdgen.reconstruct.priors import PRIORS_PATH, load_priors
    from crowdgen.similarity.metric import REFERENCE_PATH, load_reference

    return {"impression model": (DEFAULT_MODEL_PATH, ImpressionModel.load),
            "impression priors": (PRIORS_PATH, load_priors),
            "similarity reference": (REFERENCE_PATH, load_reference)}


@pytest.mark.parametrize("what", ["impression model", "impression priors", "similarity reference"])
@pytest.mark.parametrize("damage", ["truncated", "bit-flip", "array-edited", "missing"])
def test_corrupt_shipped_data_file_is_refused(tmp_path, what, damage):
    src, load = _loaders()[what]
    bad = tmp_path / src.name
    if damage == "truncated":
        bad.write_bytes(src.read_bytes()[: src.stat().st_size // 3])
    elif damage == "bit-flip":
        shutil.copy(src, bad)
        _flip(bad)
    elif damage == "array-edited":
        _edit_array(src, bad)
    load(src)  # the shipped file itself is fine
    with pytest.raises(AssetError) as info:
        load(bad)
    text = str(info.value)
    assert str(bad) in text and re.search(r"corrupt|truncated|SHA-256|not found", text), text


@pytest.mark.parametrize("damage", ["truncated", "bit-flip", "sidecar-missing"])
def test_corrupt_face_model_cache_is_refused_by_path_and_rebuilt_as_default(tmp_path, monkeypatch, damage):
    from crowdgen.face import build as build_mod
    from crowdgen.face import model as model_mod

    src = model_mod.default_model_path()
    real = model_mod.load_model_file(src)
    monkeypatch.setenv("CROWDGEN_CACHE_DIR", str(tmp_path))
    target = model_mod.default_model_path()
    shutil.copy(src, target)
    shutil.copy(src.with_name(src.name + ".sha256"), target.with_name(target.name + ".sha256"))
    if damage == "truncated":
        target.write_bytes(target.read_bytes()[:100_000])
    elif damage == "bit-flip":
        _flip(target)
    else:
        target.with_name(target.name + ".sha256").unlink()
    with pytest.raises(AssetError, match="face model"):
        model_mod.load_face_model(target)  # an explicit path: refused
    builds = []

    def rebuild(config, progress=None):  # the real rebuild takes ~10 s: hand back the real arrays
        builds.append(config)
        return dict(real.arrays), dict(real.meta)

    monkeypatch.setattr(build_mod, "build_arrays", rebuild)
    monkeypatch.setattr(model_mod, "_DEFAULT", {})
    rebuilt = model_mod.load_face_model()  # the default cache: rebuilt once, then checked again
    assert len(builds) == 1 and rebuilt.arrays.keys() == real.arrays.keys()
    assert model_mod.load_model_file(target).meta == real.meta


def test_cli_refuses_a_corrupt_model_file_with_exit_2(tmp_path, capsys):
    from crowdgen.cli.main import main
    from crowdgen.impression import DEFAULT_MODEL_PATH

    bad = tmp_path / "model.npz"
    bad.write_bytes(DEFAULT_MODEL_PATH.read_bytes()[:5000])
    image = ROOT / "docs" / "img"
    pngs = sorted(image.glob("*.png"))
    if not pngs:
        pytest.skip("no image to score")
    assert main(["impressions", "score", str(pngs[0]), "--model", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "corrupt or truncated impression model" in err and "Traceback" not in err


# ============================================== faults: disk full, unwritable
def _good_build(out: Path, tmp_path: Path):
    summary = build(parse_text("office: 2 guards"), out, options(tmp_path, glb=True))
    assert summary.exit_code == 0
    return tree_digests(out, skip=())


@pytest.mark.parametrize("where", ["staging", "publish"])
def test_disk_full_is_a_clear_error_and_keeps_the_previous_build(tmp_path, monkeypatch, capsys, where):
    from crowdgen.cli.main import main

    out = tmp_path / "out"
    before = _good_build(out, tmp_path)
    full = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    if where == "staging":  # the first file of the new build cannot be written
        real_write = Path.write_text

        def write_text(self, *a, **k):
            if ".build-staging-" in str(self):
                raise full
            return real_write(self, *a, **k)

        monkeypatch.setattr(Path, "write_text", write_text)
    else:  # half of the new files are in place when the disk fills (the rename of a directory entry fails)
        real_replace, calls = os.replace, []

        def replace(src, dst, *a, **k):
            if ".build-staging-" in str(src) and ".previous" not in str(src) and ".build-staging-" not in str(dst):
                calls.append(dst)
                if len(calls) == 4:
                    raise full
            return real_replace(src, dst, *a, **k)

        monkeypatch.setattr(os, "replace", replace)
    code = main(["build", "office: 3 hostile guards", "--out", str(out), "--cache", str(tmp_path / "cache"),
                 "--job", "preview", "--no-report", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "No space left on device" in err and "Traceback" not in err and "previous build" in err
    assert tree_digests(out, skip=()) == before  # nothing of the new build, the old one whole
    assert not list(out.glob(".build-staging-*"))
    # the characters were cached before the export failed: the rerun computes nothing
    monkeypatch.undo()
    rerun = build(parse_text("office: 3 hostile guards"), out, options(tmp_path))
    assert rerun.exit_code == 0 and rerun.computed == []


def test_full_cache_disk_warns_and_the_build_still_succeeds(tmp_path, monkeypatch):
    def put(self, key, result):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(ResultCache, "put", put)
    messages = []
    summary = build(parse_text("office: 3 guards"), tmp_path / "out", options(tmp_path), log=messages.append)
    assert summary.exit_code == 0 and len(summary.computed) == 3
    assert summary.reports[0].cache_write_error and sum("cannot write to the character cache" in m
                                                        for m in messages) == 1


def test_unwritable_output_directory_is_a_clear_error(tmp_path, monkeypatch, capsys):
    import tempfile

    from crowdgen.cli.main import main

    out = tmp_path / "out"
    before = _good_build(out, tmp_path)

    def mkdtemp(*a, **k):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(out))

    monkeypatch.setattr(tempfile, "mkdtemp", mkdtemp)
    code = main(["build", "office: 3 guards", "--out", str(out), "--cache", str(tmp_path / "cache"), "--job",
                 "preview", "--no-report", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "Permission denied" in err and "Traceback" not in err, err
    assert tree_digests(out, skip=()) == before
    monkeypatch.undo()
    # an output path that cannot be created at all (root may write almost anywhere; /proc it may not)
    assert main(["build", "office: 1 guard", "--out", "/proc/crowdgen-no-such-dir/out", "--job", "preview",
                 "--quiet", "--cache", str(tmp_path / "cache")]) == 2
    assert "cannot create output directory" in capsys.readouterr().err


def test_output_symlinked_outside_is_refused_and_old_manifest_cannot_delete_outside(tmp_path):
    out, elsewhere = tmp_path / "out", tmp_path / "elsewhere"
    elsewhere.mkdir()
    victim = elsewhere / "victim.txt"
    victim.write_text("keep me")
    _good_build(out, tmp_path)
    # a previous build.json that lists files outside (.., absolute, through a symlinked folder)
    (out / "link").symlink_to(elsewhere)
    manifest = json.loads((out / "build.json").read_text())
    outside = ["../elsewhere/victim.txt", str(victim), "link/victim.txt"]
    manifest["files"] += outside
    (out / "build.json").write_text(json.dumps(manifest))
    with pytest.raises(CrowdgenError, match="not written by this crowdgen"):  # edited: its checksum fails
        build(parse_text("office: 2 guards"), out, options(tmp_path))
    # forged with a valid checksum and the victim's real hash: still never deleted (outside the folder)
    from crowdgen.export.outdir import file_sha256, manifest_checksum

    manifest["file_sha256"].update({rel: file_sha256(victim) for rel in outside})
    manifest["checksum"] = manifest_checksum(manifest)
    (out / "build.json").write_text(json.dumps(manifest))
    assert build(parse_text("office: 2 guards"), out, options(tmp_path)).exit_code == 0
    assert victim.read_text() == "keep me"
    # an output sub-folder that is a symlink to elsewhere: refused, nothing written there
    shutil.rmtree(out / "textures")
    (out / "textures").symlink_to(elsewhere)
    with pytest.raises(CrowdgenError, match="outside the output directory"):
        build(parse_text("office: 2 guards"), out, options(tmp_path))
    assert sorted(p.name for p in elsewhere.iterdir()) == ["victim.txt"]
    assert not list(out.glob(".build-staging-*"))


def _namespace_works() -> bool:
    if sys.platform != "linux" or shutil.which("unshare") is None:
        return False
    try:
        return subprocess.run(["unshare", "-m", "sh", "-c", "mount -t tmpfs -o size=1m tmpfs /mnt 2>/dev/null || "
                               "mount -t tmpfs -o size=1m tmpfs /tmp"], capture_output=True, timeout=20).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


NAMESPACE_SCRIPT = r"""
import hashlib, json, os, shutil, subprocess, sys
from pathlib import Path
mode, good, work, cache, crowdgen = sys.argv[1:6]
work = Path(work)
def run(*cmd):
    subprocess.run(cmd, check=True, capture_output=True)
def digests(d):
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(Path(d).rglob("*"))
            if p.is_file()}
if mode == "full":  # a tmpfs just big enough for the previous build and 1 MiB more
    size_kib = sum(p.stat().st_size for p in Path(good).rglob("*") if p.is_file()) // 1024 + 1024
    run("mount", "-t", "tmpfs", "-o", f"size={size_kib}k", "tmpfs", str(work))
    shutil.copytree(good, work / "out")
    st = os.statvfs(work)
    with open(work / "filler", "wb") as fh:  # leave 48 KiB: the staging folder starts, then the disk is full
        fh.write(bytes(max(0, st.f_bavail * st.f_frsize - 48 * 1024)))
else:
    shutil.copytree(good, work / "out")
    run("mount", "--bind", str(work / "out"), str(work / "out"))
    run("mount", "-o", "remount,ro,bind", str(work / "out"))
before = digests(work / "out")
done = subprocess.run([crowdgen, "build", "office: 3 hostile guards", "--out", str(work / "out"), "--cache", cache,
                       "--job", "preview", "--no-report", "--quiet"], capture_output=True, text=True)
print(json.dumps({"rc": done.returncode, "stderr": done.stderr, "intact": digests(work / "out") == before,
                  "staging": [p.name for p in (work / "out").glob(".build-staging-*")]}))
"""


@pytest.mark.skipif(not _namespace_works(), reason="needs `unshare -m` and mount (root in a Linux sandbox)")
@pytest.mark.parametrize("mode, message", [("full", "No space left on device"), ("readonly", "not writable")])
def test_real_full_disk_and_read_only_output(tmp_path, mode, message):
    """For real, in a private mount namespace: a small tmpfs filled to the last 48 KiB, and a
    read-only bind mount of the output folder; each holds a previous good build."""
    good = tmp_path / "good"
    _good_build(good, tmp_path)
    (tmp_path / "work").mkdir()
    script = tmp_path / "ns.py"
    script.write_text(NAMESPACE_SCRIPT)
    done = subprocess.run(["unshare", "-m", sys.executable, str(script), mode, str(good), str(tmp_path / "work"),
                           str(tmp_path / "cache"), CROWDGEN], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["rc"] == 2, result["stderr"]
    assert message in result["stderr"] and "Traceback" not in result["stderr"], result["stderr"]
    assert result["intact"] and result["staging"] == []


# ========================================================= bad input: fuzzing
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

FUZZ = settings(deadline=None, suppress_health_check=list(HealthCheck), derandomize=bool(os.environ.get("CI")),
                database=None)
#: Examples per fuzz test; their sum is the "bad inputs tried" figure of docs/reliability.md.
N_PHRASE, N_TEXT, N_TOML, N_MUTATED, N_SCENE, N_FACE = 1500, 500, 1200, 400, 300, 300
COUNTS: dict[str, int] = {}
SLOWEST: dict[str, float] = {}


def _expect_own_errors(kind: str, fn, *args):
    """Run ``fn``; only a CrowdgenError (exit code 2, with a message) may come out, quickly."""
    COUNTS[kind] = COUNTS.get(kind, 0) + 1
    t0 = time.perf_counter()
    try:
        fn(*args)
    except CrowdgenError as exc:
        assert exc.exit_code == 2 and exc.message.strip(), repr(exc)
        assert exc.format().strip()
    finally:
        SLOWEST[kind] = max(SLOWEST.get(kind, 0.0), time.perf_counter() - t0)
    assert SLOWEST[kind] < 2.0, f"{kind}: one input took {SLOWEST[kind]:.2f} s (a hang?)"


def _parse_and_expand(text, base=None):
    recipe = parse_text(text, base=base) if base is not None and not _is_phrase(text) else parse_text(text)
    from crowdgen.recipe.scenes import recipe_scene

    expand(recipe, recipe_scene(recipe))


def _is_phrase(text: str) -> bool:
    return not re.search(r"^\s*(\[|[A-Za-z0-9_\-\"]+\s*=)", text, re.M)


_WORDS = (["office:", "street:", "park:", "a", "an", "one", "two", "twenty", "zero", "1", "2", "3", "0", "200",
           "201", "999999999999999999999", "-1", "1.5", "a pair of", "a couple of", "a few", "and", "plus", "also",
           "with", "of", "looking", "very", "really", "slightly", "mildly", "-looking", ",", ";", ":", "'", ".", "-",
           "smart", "silly", "friendly", "hostile", "humorous", "boring", "confident", "unconfident", "clever",
           "goofy", "kind", "mean", "funny", "dull", "bold", "shy", "hostile-looking", "smart-looking", "man", "men",
           "woman", "women", "old", "young", "old man", "young women", "boy", "girls", "child", "children", "guard",
           "guards", "passer-by", "passers-by", "passerby", "bystanders", "boss", "villain", "enemies", "person",
           "people", "gaurds", "sily", "xyzzy", "\t", "  "])
phrases = st.builds(lambda prefix, items: prefix + ", ".join(items),
                    st.sampled_from(["office: ", "street: ", "", "Office:", "nope: ", ":", "office: :"]),
                    st.lists(st.lists(st.sampled_from(_WORDS), max_size=7).map(" ".join), max_size=6))


def test_fuzz_phrase_parser():
    @settings(FUZZ, max_examples=N_PHRASE)
    @given(phrases)
    def check(text):
        _expect_own_errors("phrase", _parse_and_expand, text)

    check()
    assert COUNTS["phrase"] >= N_PHRASE


def test_fuzz_any_text():
    @settings(FUZZ, max_examples=N_TEXT)
    @given(st.one_of(st.text(max_size=120), st.binary(max_size=80).map(lambda b: b.decode("latin-1")),
                     st.text(alphabet="office:1smart man,=[]\"'\n#{}.", max_size=80)))
    def check(text):
        _expect_own_errors("text", _parse_and_expand, text)

    check()
    assert COUNTS["text"] >= N_TEXT


# --- structured TOML: real keys with values of every TOML type, and some junk keys
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v == float("inf") else "-inf" if v == float("-inf") else repr(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items()) + "}"


#: Cheap junk of every TOML type (a wrong type for any key).
_junk = st.sampled_from([True, False, 0, -1, 1, 2**63 - 1, -2**63, 0.5, -0.0, float("nan"), float("inf"), "", "x",
                         "office", "../x", [], [1, "a"], [[1, 2], [3]], {}, {"a": 1}, {"min": [0, 0]}, "\u00e9\u4e2d"])
_floats = st.one_of(st.floats(-12, 12), st.sampled_from([0.0, 10.0, 10.000001, -360.0, 360.0, 1e4, -1e4, 9999.9,
                                                           1e300, float("nan"), float("inf"), -float("inf")]))
_ints = st.one_of(st.integers(-3, 205), st.sampled_from([2000, 2001, 2**62, 2**62 + 1, 2**63 - 1, -2**63]))
_names = st.one_of(st.sampled_from(["a", "b", "guards", "g-1", "g_1", "A" * 48]),
                   st.sampled_from(["A" * 49, "9x", "-a", "a b", "", "a/b", "a.b"]))
_paths = st.sampled_from(["x.toml", "../x.toml", "/etc/hostname", "../../../../etc/passwd", "scenes/office.toml",
                          "face.json", "missing.json", "link.json", "dir/face.json", "~/x", "", ".", "..", "a\x00b"])
_impression_words = st.sampled_from(["smart", "silly", "hostile", "friendly", "boring", "confident", "clever",
                                     "hostile-looking", "smrt", "", "SMART", "man"])
_roles = st.sampled_from(["person", "man", "woman", "old man", "Old Woman", " guard ", "passers-by", "guards", "gaurd",
                          "", "villain", "child"])
_spawns = st.sampled_from(["desk-1", "desk-2", "door", "window", "meeting-1", "bench-1", "desk-9", ""])
_pair = st.lists(_floats, min_size=0, max_size=3)
_values_by_key = {
    "name": _names, "scene": st.one_of(st.sampled_from(["office", "street"]), st.sampled_from(["ofice", "Office"]),
                                       _paths),
    "phrase": st.one_of(phrases, st.sampled_from(["office: 2 guards", "street: a boring man, plus 3 passers-by"])),
    "lambda": _floats, "variety": _floats, "spacing": _floats, "facing": _floats,
    "seed": _ints, "max_iterations": _ints, "count": st.one_of(_ints, st.sampled_from([2.0, "2", True])),
    "role": _roles, "face": _paths,
    "impressions": st.one_of(st.dictionaries(_impression_words, st.one_of(_floats, _ints), max_size=3),
                             st.lists(_impression_words, max_size=3)),
    "locked": st.dictionaries(st.sampled_from(["mouth-angles-up", "nose-base-up", "nose-scale-vert-incr", "nose",
                                               "x"]), st.one_of(_floats, _junk), max_size=2),
    "spawn": st.one_of(_spawns, st.lists(_spawns, max_size=4)),
    "region": st.one_of(st.fixed_dictionaries({"min": _pair, "max": _pair}), st.dictionaries(
        st.sampled_from(["min", "max", "x"]), st.one_of(_pair, _junk), max_size=3)),
}
_TOP = ["name", "scene", "phrase", "lambda", "seed", "max_iterations", "variety", "sceen"]
_GROUP = ["name", "count", "role", "impressions", "lambda", "max_iterations", "face", "locked", "spawn", "region",
          "spacing", "facing", "cuont"]


def _table(draw, keys, size):
    """Some of ``keys`` (the last one is a misspelling, drawn rarely) with values mostly of their
    own kind (valid, boundary, out of range) and 1 in 12 of a wrong type."""
    chosen = draw(st.lists(st.sampled_from(keys[:-1]), max_size=size, unique=True))
    if draw(st.integers(0, 11)) == 0:
        chosen.append(keys[-1])
    return {k: draw(_junk if k not in _values_by_key or draw(st.integers(0, 11)) == 0 else _values_by_key[k])
            for k in chosen}


@st.composite
def toml_documents(draw):
    careful = draw(st.booleans())  # half the documents: right keys and types, unique names, so expansion runs
    top = _table(draw, _TOP, 3)
    if careful:
        top = {k: v for k, v in top.items() if k in ("lambda", "seed", "max_iterations", "variety")}
    if careful or draw(st.integers(0, 3)):
        top["scene"] = draw(st.sampled_from(["office", "street", "x.toml"]))
    lines = [f"{k} = {_toml_value(v)}" for k, v in top.items()]
    for g in range(draw(st.integers(0, 4))):
        group = _table(draw, _GROUP, 7)
        if careful:
            group = {k: v for k, v in group.items() if k not in ("cuont", "count", "impressions", "locked")
                     or not isinstance(v, (bool, str))}
            group["name"] = f"g{g}"
        elif draw(st.integers(0, 3)):
            group.setdefault("name", draw(_names))
        lines += ["[[group]]"] + [f"{k} = {_toml_value(v)}" for k, v in group.items()]
    if draw(st.integers(0, 9)) == 0:  # a syntax error somewhere
        lines.insert(draw(st.integers(0, len(lines))), draw(st.sampled_from(["[group]", "[[group]", "= 1", "a.b = 1",
                                                                            "[x]", '"k" = 1', "count = = 2", "[[box]]",
                                                                            "name = 'a' # c", "'''"])))
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def fuzz_base(tmp_path_factory):
    """A recipe folder with a face file and a scene template, and a symlink that leads outside it."""
    base = tmp_path_factory.mktemp("fuzzbase")
    (base / "x.toml").write_text((ROOT / "scenes" / "office.toml").read_text())
    return base


def test_fuzz_recipe_toml(fuzz_base):
    @settings(FUZZ, max_examples=N_TOML)
    @given(toml_documents())
    def check(text):
        _expect_own_errors("toml", _parse_and_expand, text, fuzz_base)

    check()
    assert COUNTS["toml"] >= N_TOML


def test_fuzz_mutated_shipped_recipes():
    sources = [p.read_text() for p in sorted((ROOT / "recipes").glob("*.toml"))]

    @settings(FUZZ, max_examples=N_MUTATED)
    @given(st.sampled_from(sources), st.lists(st.tuples(st.sampled_from(["delete", "insert", "replace"]),
                                                        st.floats(0, 1), st.characters()), min_size=1, max_size=6))
    def check(source, edits):
        text = source
        for op, at, char in edits:
            i = int(at * max(len(text) - 1, 0))
            text = text[:i] + (char if op != "delete" else "") + text[i + (op != "insert"):]
        _expect_own_errors("mutated", _parse_and_expand, text, ROOT / "recipes")

    check()
    assert COUNTS["mutated"] >= N_MUTATED


def test_fuzz_scene_templates():
    from crowdgen.recipe.scenes import parse_scene

    vec = st.one_of(st.lists(_floats, min_size=2, max_size=4), _junk)
    table = st.dictionaries(st.sampled_from(["name", "center", "size", "colour", "yaw", "position", "facing", "min",
                                             "max", "zz"]), st.one_of(vec, _names, _floats), max_size=5)
    scene = st.fixed_dictionaries({}, optional={"name": st.one_of(_names, _junk), "description": _junk, "box": st.one_of(
        st.lists(table, max_size=4), _junk), "spawn": st.one_of(st.lists(table, max_size=4), _junk),
        "region": st.one_of(table, _junk), "extra": _junk})

    @settings(FUZZ, max_examples=N_SCENE)
    @given(scene)
    def check(data):
        _expect_own_errors("scene", parse_scene, data, "fuzz", "fuzz.toml")

    check()
    assert COUNTS["scene"] >= N_SCENE


def test_fuzz_input_face_files(tmp_path, model):
    from crowdgen.recipe.expand import CharacterJob, input_face

    face_keys = st.sampled_from(["face", "macro", "skin_tone", "attributes", "hair", "gender", "age", "muscle",
                                 "weight", "african", "asian", "caucasian", "nose-scale-vert-incr", "x"])
    leaf = st.one_of(_floats, _junk, st.floats(0, 1), st.sampled_from(["auto", "short", "bald", "x"]))
    doc = st.recursive(leaf, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                      st.dictionaries(face_keys, inner, max_size=5)), max_leaves=10)
    path = tmp_path / "face.json"

    @settings(FUZZ, max_examples=N_FACE)
    @given(st.one_of(doc.map(lambda d: json.dumps(d, allow_nan=True)), st.text(max_size=60)))
    def check(text):
        path.write_text(text)
        job = CharacterJob(name="a-0", group="a", index=0, seed=1, role="person", face_file=str(path))
        _expect_own_errors("face", input_face, job, model)

    check()
    assert COUNTS["face"] >= N_FACE


# ==================================================== bad input: paths, caps
def test_recipe_paths_cannot_escape_the_recipe_folder_or_the_project(tmp_path, model):
    from crowdgen.face import Face
    from crowdgen.recipe.scenes import recipe_scene

    recipes, outside = tmp_path / "recipes", tmp_path / "outside"
    recipes.mkdir()
    outside.mkdir()
    face = json.dumps({"face": Face().to_dict()})
    (outside / "face.json").write_text(face)
    (outside / "scene.toml").write_text((ROOT / "scenes" / "office.toml").read_text())
    (recipes / "inside.json").write_text(face)
    (recipes / "link.json").symlink_to(outside / "face.json")  # a file symlink that leads outside
    (recipes / "dir").symlink_to(outside)  # a folder symlink that leads outside
    (recipes / "hop.json").symlink_to(recipes / "link.json")  # inside → inside → outside
    (recipes / "scene.toml").symlink_to(outside / "scene.toml")
    r = recipes / "r.toml"

    def recipe(face=None, scene="office"):
        body = f'scene = "{scene}"\n[[group]]\nname = "a"\n' + (f'face = "{face}"\n' if face is not None else "")
        r.write_text(body)
        return str(r)

    for bad in ["../outside/face.json", str(outside / "face.json"), "link.json", "dir/face.json", "hop.json",
                "~/../../etc/hostname", "/etc/hostname", "../../../../../../etc/passwd"]:
        with pytest.raises(RecipeError, match="outside|not found"):
            load_recipe(recipe(face=bad))
    for bad in ["../outside/scene.toml", "scene.toml", "dir/scene.toml", str(outside / "scene.toml")]:
        with pytest.raises(RecipeError, match="outside"):
            recipe_scene(load_recipe(recipe(scene=bad)))
    assert load_recipe(recipe(face="inside.json")).groups[0].face == str(recipes / "inside.json")
    # passed explicitly on the command line: allowed
    assert load_recipe(recipe(face="link.json"), allow_outside=True).groups[0].face == str(outside / "face.json")
    assert recipe_scene(load_recipe(recipe(scene="scene.toml")), allow_outside=True).boxes
    # a NUL byte or an empty path is an error, not a crash
    for bad in ["a\\u0000b", ""]:
        with pytest.raises(RecipeError):
            load_recipe(recipe(face=bad))


def test_cli_allow_outside_is_the_only_way_out(tmp_path, capsys):
    from crowdgen.cli.main import main

    (tmp_path / "outside.toml").write_text((ROOT / "scenes" / "office.toml").read_text())
    (tmp_path / "rec").mkdir()
    r = tmp_path / "rec" / "r.toml"
    r.write_text('scene = "../outside.toml"\n[[group]]\nname = "a"\n')
    assert main(["recipe", "check", str(r)]) == 2
    assert "outside" in capsys.readouterr().err
    assert main(["recipe", "check", str(r), "--allow-outside"]) == 0


def test_written_files_stay_inside_the_output_directory(tmp_path):
    """Names come from the recipe; every file a build writes, and every asset path in its
    stage, resolves inside --out."""
    from pxr import Sdf, Usd

    summary = build(parse_text("office: 1 very smart-looking old woman, 2 passers-by"), tmp_path / "out",
                    options(tmp_path, glb=True))
    out = (tmp_path / "out").resolve()
    assert all(p.resolve().is_relative_to(out) for p in out.rglob("*"))
    stage = Usd.Stage.Open(str(summary.stage))
    assets = [a.Get() for prim in stage.Traverse() for a in prim.GetAttributes()
              if a.GetTypeName() == Sdf.ValueTypeNames.Asset and a.Get() is not None]
    # paths are relative to the layer that holds them (a character's layer is in characters/)
    resolved = [Path(a.resolvedPath) for a in assets]
    assert assets and all(a.resolvedPath for a in assets), [a.path for a in assets if not a.resolvedPath]
    assert all(p.resolve().is_relative_to(out) and p.is_file() for p in resolved)


def _png_header(width: int, height: int) -> bytes:
    """A PNG that claims width × height pixels but holds almost no pixel data (a decompression bomb's header)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + chunk(b"IEND", b""))


def test_every_cap_gives_a_clear_error(tmp_path):
    from crowdgen.impression.features import MAX_IMAGE_PIXELS, load_image
    from crowdgen.jobs.runner import MAX_JOBS, run_jobs
    from crowdgen.recipe.scenes import MAX_BOXES, MAX_SCENE_BYTES, MAX_SPAWNS, parse_scene
    from crowdgen.recipe.schema import (MAX_CHARACTERS, MAX_FACE_BYTES, MAX_GROUP_COUNT, MAX_GROUPS, MAX_ITERATIONS,
                                        MAX_PHRASE_CHARS, MAX_RECIPE_BYTES)
    from crowdgen.render.renderer import MAX_RESOLUTION

    def refused(fn, pattern):
        with pytest.raises(CrowdgenError) as info:
            fn()
        assert info.value.exit_code == 2 and re.search(pattern, str(info.value)), str(info.value)

    group = '[[group]]\nname = "g{k}"\ncount = {n}\n'
    refused(lambda: parse_text(f"office: {MAX_GROUP_COUNT + 1} men"), f"cap of {MAX_GROUP_COUNT}")
    refused(lambda: parse_text('scene = "office"\n' + group.format(k=0, n=MAX_GROUP_COUNT + 1)),
            rf"outside \[1, {MAX_GROUP_COUNT}\]")
    half = MAX_CHARACTERS // 2
    refused(lambda: parse_text('scene = "office"\n' + group.format(k=0, n=half) + group.format(k=1, n=half + 1)),
            f"cap of {MAX_CHARACTERS}")
    refused(lambda: parse_text('scene = "office"\n' + "".join(group.format(k=k, n=1) for k in range(MAX_GROUPS + 1))),
            f"more than {MAX_GROUPS} groups")
    refused(lambda: parse_text(f'scene = "office"\nmax_iterations = {MAX_ITERATIONS + 1}\n' + group.format(k=0, n=1)),
            rf"outside \[0, {MAX_ITERATIONS}\]")
    refused(lambda: parse_text("office: " + ", ".join(["1 man"] * 1000)), f"longer than {MAX_PHRASE_CHARS}")
    big = tmp_path / "big.toml"
    big.write_text('scene = "office"\n' + group.format(k=0, n=1) + "#" * MAX_RECIPE_BYTES)
    refused(lambda: load_recipe(str(big)), f"larger than {MAX_RECIPE_BYTES}")
    big_scene = tmp_path / "scene.toml"
    big_scene.write_text("#" * (MAX_SCENE_BYTES + 1))
    refused(lambda: load_scene(str(big_scene), base=tmp_path), f"larger than {MAX_SCENE_BYTES}")
    box = {"name": "b", "center": [0, 0, 0], "size": [1, 1, 1]}
    refused(lambda: parse_scene({"box": [dict(box, name=f"b{i}") for i in range(MAX_BOXES + 1)]}, "s", "s"),
            f"at most {MAX_BOXES} boxes")
    refused(lambda: parse_scene({"spawn": [{"name": f"s{i}", "position": [0, 0, 0]} for i in range(MAX_SPAWNS + 1)]},
                                "s", "s"), f"{MAX_SPAWNS} spawn points")
    refused(lambda: run_jobs([], n_jobs=MAX_JOBS + 1), f"between 1 and {MAX_JOBS}")
    refused(lambda: run_jobs([], n_jobs=0), f"between 1 and {MAX_JOBS}")
    refused(lambda: build(parse_text("office: 1 man"), tmp_path / "o", options(tmp_path, max_iterations=MAX_ITERATIONS
                                                                                + 1)), "--max-iterations")
    # input face file
    from crowdgen.face import load_face_model
    from crowdgen.recipe.expand import CharacterJob, input_face

    face = tmp_path / "face.json"
    face.write_text(" " * (MAX_FACE_BYTES + 1))
    refused(lambda: input_face(CharacterJob("a-0", "a", 0, 1, "person", face_file=str(face)), load_face_model()),
            f"larger than {MAX_FACE_BYTES}")
    # photo size, render resolution, synthesis budget
    import warnings

    from PIL import Image

    huge = tmp_path / "huge.png"
    huge.write_bytes(_png_header(10_000, 10_000))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # PIL's own warning, before our cap
        refused(lambda: load_image(huge), f"cap of {MAX_IMAGE_PIXELS // 1_000_000} megapixels")
    from crowdgen.render import FaceRenderer

    refused(lambda: FaceRenderer(load_face_model(), MAX_RESOLUTION + 1), str(MAX_RESOLUTION))
    from crowdgen.synthesis.optimizer import SynthesisConfig

    refused(lambda: SynthesisConfig(max_iterations=100_000), "max_iterations must be in")


def test_cli_caps_exit_2_without_traceback(tmp_path, capsys):
    from crowdgen.cli.main import main

    out = str(tmp_path / "out")
    for argv, words in [(["build", "office: 1 man", "--out", out, "--jobs", "65"], "--jobs must be between"),
                        (["build", "office: 1 man", "--out", out, "--jobs", "0"], "--jobs must be between"),
                        (["build", "office: 1 man", "--out", out, "--max-iterations", "2001"], "--max-iterations"),
                        (["build", "office: 1 man", "--out", out, "--job", "preview", "--preview-delay", "1e9"],
                         "--preview-delay"),
                        (["recipe", "check", "office: 10001 guards"], "cap of 10000")]:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert words in err and "Traceback" not in err, err
    assert not Path(out).exists()  # refused before anything was written


# ====================================== no pickle / eval on user-supplied data
UNSAFE_CALLS = {"eval", "exec", "compile", "__import__"}
UNSAFE_MODULES = {"pickle", "cPickle", "dill", "shelve", "marshal", "joblib.load"}


def _unsafe_uses(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), str(path))
    found = []
    name = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path.name
    for node in ast.walk(tree):
        where = f"{name}:{getattr(node, 'lineno', 0)}"
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            found += [f"{where} imports {n}" for n in names if n.split(".")[0] in UNSAFE_MODULES]
        if not isinstance(node, ast.Call):
            continue
        func, kw = node.func, {k.arg: k.value for k in node.keywords}
        if isinstance(func, ast.Name) and func.id in UNSAFE_CALLS:
            if func.id == "__import__" and node.args and isinstance(node.args[0], ast.Name) \
                    and node.args[0].id == "__name__":
                continue  # __import__(__name__): the module itself (build-key digests)
            found.append(f"{where} calls {func.id}()")
        if isinstance(func, ast.Attribute):
            owner = func.value.id if isinstance(func.value, ast.Name) else ""
            if func.attr == "load" and owner == "torch":
                ok = isinstance(kw.get("weights_only"), ast.Constant) and kw["weights_only"].value is True
                found += [] if ok else [f"{where} torch.load without weights_only=True"]
            if func.attr == "load" and owner in ("np", "numpy"):
                bad = isinstance(kw.get("allow_pickle"), ast.Constant) and kw["allow_pickle"].value is not False
                found += [f"{where} np.load with allow_pickle"] if bad or "allow_pickle" not in kw else []
            if func.attr in ("load", "loads") and owner in ("pickle", "yaml", "marshal", "dill", "joblib"):
                found.append(f"{where} {owner}.{func.attr}()")
            if func.attr in ("run", "Popen", "call", "check_output", "check_call") and owner == "subprocess":
                if isinstance(kw.get("shell"), ast.Constant) and kw["shell"].value is True:
                    found.append(f"{where} subprocess with shell=True")
    return found


def test_no_pickle_eval_or_unsafe_loading_in_the_package(tmp_path):
    files = sorted((ROOT / "crowdgen").rglob("*.py")) + sorted((ROOT / "scripts").glob("*.py"))
    assert len(files) > 40
    problems = [p for f in files for p in _unsafe_uses(f)]
    assert problems == []
    # the scan does find what it looks for
    probe = tmp_path / "probe.py"
    probe.write_text("import pickle\nimport numpy as np\nimport torch\neval('1')\nnp.load('x')\n"
                     "torch.load('m.pt')\nnp.load('y', allow_pickle=True)\nimport subprocess\n"
                     "subprocess.run('ls', shell=True)\ntorch.load('m.pt', weights_only=True)\n")
    assert len(_unsafe_uses(probe)) == 6, _unsafe_uses(probe)


# ============================================================ determinism
def test_parallel_builds_are_byte_identical_whatever_the_finishing_order(tmp_path, baseline):
    """Two 2-worker loky builds in which opposite characters are slow (so results come back in
    different orders) and the sequential baseline: every file but build.json is byte-identical."""
    orders = []
    for run, slow in (("first-slow", NAMES[0]), ("last-slow", NAMES[-1])):
        fn = make_preview_job(delay=1.2, slow=[slow])
        summary = build(parse_text(PHRASE), tmp_path / run, options(tmp_path / f"{run}-cache", job_fn=fn, n_jobs=2,
                                                                    glb=True))
        orders.append(summary.reports[0].computed)
        assert summary.reports[0].backend == "loky" and summary.computed and not summary.cached
    assert orders[0] != orders[1] and any(order != NAMES for order in orders)
    assert tree_digests(tmp_path / "first-slow") == tree_digests(tmp_path / "last-slow") == tree_digests(baseline)


def test_fuzz_counts_are_reported(capsys):
    """Runs last in this file: prints the number of fuzz examples run (docs/reliability.md)."""
    if not COUNTS:
        pytest.skip("no fuzz test ran")
    with capsys.disabled():
        total = sum(COUNTS.values())
        print(f"\nfuzz examples: {total} ({', '.join(f'{k} {v}' for k, v in COUNTS.items())}); slowest "
              f"{max(SLOWEST.values()):.3f} s")
