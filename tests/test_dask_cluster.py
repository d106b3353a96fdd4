"""crowdgen on a real Dask cluster: a scheduler and two workers started as separate processes
(``python -m distributed.cli.dask_scheduler`` / ``dask_worker``, as ``dask scheduler`` and
``dask worker`` do), reached by ``tcp://`` address like ``--scheduler``.

The workers get their own HOME and CROWDGEN_CACHE_DIR (holding only the face model, the "same
data on every worker" of docs/cluster.md) and the client caches into a ``memory://`` filesystem
that exists only in the client process: results must come back to the client, which alone
writes the cache. One worker is SIGKILLed mid-job (the job is retried, the run completes); a job
that kills every worker it runs on ends as a named failure (the scheduler allows one death a
task: ``allowed-failures=1``), and only that job fails: the runner hands out one job per worker
thread, so a dead worker had only the job that killed it.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")

from crowdgen.jobs import BuildOptions, JobSpec, ResultCache, build, run_jobs  # noqa: E402
from crowdgen.jobs.preview import make_preview_job, preview_job  # noqa: E402
from crowdgen.jobs.runner import worker_key  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEADLINE = 90  # seconds for any one run through the cluster: a hang fails the test instead of blocking CI


def _start(args, env, log: Path) -> subprocess.Popen:
    """A process in its own session, so that teardown can end it and its children (a nanny's worker)."""
    with open(log, "wb") as fh:
        return subprocess.Popen([sys.executable, "-m", *args], env=env, stdout=fh, stderr=subprocess.STDOUT,
                                start_new_session=True, cwd=log.parent)


def _stop(procs) -> None:
    for sig, wait in ((signal.SIGTERM, 10), (signal.SIGKILL, 5)):
        for p in procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, sig)
                except ProcessLookupError:
                    pass
        for p in procs:
            try:
                p.wait(wait)
            except subprocess.TimeoutExpired:
                pass


@pytest.fixture(scope="module")
def cluster(tmp_path_factory, model):
    """``(address, worker cache dir, tmp)``: a scheduler and 2 nanny-managed workers, 1 thread each."""
    from crowdgen.face.model import default_model_path

    tmp = tmp_path_factory.mktemp("cluster")
    worker_cache, worker_home = tmp / "worker-cache", tmp / "worker-home"
    worker_cache.mkdir()
    worker_home.mkdir()
    face_model = default_model_path()  # built by the `model` fixture
    for f in (face_model, face_model.with_name(face_model.name + ".sha256")):
        if f.exists():
            (worker_cache / f.name).symlink_to(f)
    base = {k: v for k, v in os.environ.items() if not k.startswith("DASK_")}
    scheduler_env = {**base, "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "1"}
    worker_env = {**base, "PYTHONPATH": os.pathsep.join([str(ROOT), base.get("PYTHONPATH", "")]).rstrip(os.pathsep),
                  "HOME": str(worker_home), "CROWDGEN_CACHE_DIR": str(worker_cache), "PYOPENGL_PLATFORM": "osmesa"}
    scheduler_file = tmp / "scheduler.json"
    procs = [_start(["distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                     "--scheduler-file", str(scheduler_file), "--idle-timeout", "600"], scheduler_env,
                    tmp / "scheduler.log")]
    try:
        deadline = time.monotonic() + 60
        while not scheduler_file.exists() and time.monotonic() < deadline:
            if procs[0].poll() is not None:
                pytest.fail("dask scheduler exited:\n" + (tmp / "scheduler.log").read_text()[-2000:])
            time.sleep(0.1)
        address = json.loads(scheduler_file.read_text())["address"]
        for i in range(2):
            procs.append(_start(["distributed.cli.dask_worker", address, "--nthreads", "1", "--no-dashboard",
                                 "--name", f"w{i}", "--death-timeout", "60",
                                 "--local-directory", str(tmp / f"scratch-{i}")], worker_env, tmp / f"worker-{i}.log"))
        with distributed.Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=60)
        yield address, worker_cache, tmp
    finally:
        _stop(procs[::-1])


def _specs(model, names, max_iterations=3):
    from crowdgen.face.sampling import random_face

    return [JobSpec(name=n, face=random_face(model, i), impressions={"trustworthy": 1.0}, lam=0.1, seed=i,
                    max_iterations=max_iterations) for i, n in enumerate(names)]


def _within_deadline(fn, *args, **kw):
    """``fn(*args, **kw)`` in a thread; fails the test (instead of hanging) after DEADLINE seconds."""
    box = {}

    def target():
        try:
            box["value"] = fn(*args, **kw)
        except BaseException as exc:  # noqa: BLE001 - re-raised in the test's thread
            box["error"] = exc

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(DEADLINE)
    if thread.is_alive():
        pytest.fail(f"the run did not finish within {DEADLINE} s")
    if "error" in box:
        raise box["error"]
    return box["value"]


def test_results_come_back_to_the_client_which_alone_writes_the_cache(cluster, model):
    address, worker_cache, _ = cluster
    specs = _specs(model, [f"walker-{i}" for i in range(6)])
    fn = make_preview_job(delay=0.2)
    url = f"memory://crowdgen-test-{uuid.uuid4().hex[:8]}/characters"  # only in this process's memory
    report = _within_deadline(run_jobs, specs, fn, scheduler=address, cache=ResultCache(url))
    assert report.backend == "dask" and report.ok and sorted(report.computed) == sorted(s.name for s in specs)
    workers = {r.worker["pid"] for r in report.results.values()}
    assert os.getpid() not in workers  # computed in the worker processes
    assert all(r.worker["address"].startswith("tcp://127.0.0.1:") for r in report.results.values())
    # the same arrays as in this process
    local = run_jobs(specs[:2], fn)
    for name, r in local.results.items():
        assert (r.theta == report.results[name].theta).all() and (r.vertices == report.results[name].vertices).all()
    # the client wrote every entry (into its own memory), the workers none
    import fsspec

    fs, root = fsspec.core.url_to_fs(url)
    assert len(fs.find(root)) == 6
    assert not (worker_cache / "characters").exists()
    again = _within_deadline(run_jobs, specs, fn, scheduler=address, cache=ResultCache(url))
    assert again.computed == [] and sorted(again.cached) == sorted(s.name for s in specs)


def test_a_worker_killed_mid_job_is_replaced_and_the_run_completes(cluster, model):
    address, _, _ = cluster
    specs = _specs(model, ["slow", "quick-0", "quick-1", "quick-2"])
    fn = make_preview_job(delay=4.0, slow=["slow"])
    killed = {}

    def kill_the_slow_jobs_worker():
        with distributed.Client(address, timeout="30s") as spy:
            deadline = time.monotonic() + DEADLINE
            while time.monotonic() < deadline and not killed:
                for worker, keys in spy.processing().items():
                    if any(str(k).startswith("crowdgen-slow-") for k in keys):
                        pid = spy.run(os.getpid, workers=[worker])[worker]
                        time.sleep(1.0)  # well inside the job's 4 s
                        os.kill(pid, signal.SIGKILL)
                        killed.update(address=worker, pid=pid)
                        break
                time.sleep(0.05)

    spy = threading.Thread(target=kill_the_slow_jobs_worker, daemon=True)
    spy.start()
    report = _within_deadline(run_jobs, specs, fn, scheduler=address)
    spy.join(5)
    assert killed, "the slow job was never seen running"
    assert report.ok and sorted(report.results) == sorted(s.name for s in specs)
    assert report.results["slow"].worker["pid"] != killed["pid"]  # rerun elsewhere
    with pytest.raises(ProcessLookupError):
        os.kill(killed["pid"], 0)
    with distributed.Client(address, timeout="30s") as client:  # the nanny restarts the killed worker
        client.wait_for_workers(2, timeout=60)


def _killer_job():
    """A job that SIGKILLs whichever worker runs it when its name starts with "killer". A local function,
    so that it travels to the workers by value (cloudpickle): they cannot import tests/."""
    def kill_own_worker(spec):
        if spec.name.startswith("killer"):
            os.kill(os.getpid(), signal.SIGKILL)
        return preview_job(spec)

    return kill_own_worker


def test_a_job_that_keeps_killing_workers_is_a_named_failure(cluster, model):
    address, _, _ = cluster
    specs = _specs(model, ["killer", "fine-0", "fine-1"])
    messages = []
    report = _within_deadline(run_jobs, specs, _killer_job(), scheduler=address, log=messages.append)
    assert list(report.failures) == ["killer"], report.failures
    assert sorted(report.results) == ["fine-0", "fine-1"]
    assert "died 2 times" in report.failures["killer"].message
    assert "KilledWorker" in report.failures["killer"].message
    assert any("killer failed" in m for m in messages)
    with distributed.Client(address, timeout="30s") as client:
        client.wait_for_workers(2, timeout=60)


def test_a_build_through_the_cluster_caches_at_a_file_url(cluster, tmp_path):
    from crowdgen.jobs.build import recipe_specs
    from crowdgen.jobs.spec import job_key
    from crowdgen.recipe import parse_text

    address, worker_cache, _ = cluster
    url = (tmp_path / "cache").as_uri()  # file:///…
    fn = make_preview_job()
    summary = _within_deadline(build, parse_text("office: 2 guards"), tmp_path / "out",
                               BuildOptions(job_fn=fn, scheduler=address, cache_dir=url, glb=False, report=False))
    report = summary.reports[0]
    assert summary.exit_code == 0 and len(summary.computed) == 2 and report.backend == "dask"
    assert (tmp_path / "out" / "scene.usda").is_file()
    assert all(worker_key(r.worker).startswith("tcp://") for r in report.results.values())
    # the client wrote the entries at the URL; the same files read as a plain local-folder cache
    assert len(list((tmp_path / "cache").rglob("*.npz.ck"))) == 2 and not (worker_cache / "characters").exists()
    local = ResultCache(tmp_path / "cache")
    for spec in recipe_specs(parse_text("office: 2 guards")):
        hit = local.get(job_key(spec, fn))
        assert hit is not None and (hit.theta == report.results[spec.name].theta).all()
