"""Run character jobs: cached, in-process, on local loky workers, or on a Dask cluster.

* Every job's key is looked up in the :class:`~crowdgen.jobs.cache.ResultCache`
  first; a finished job is stored the moment it comes back, so an interrupted
  run resumes with every finished character kept.
* A cache entry that cannot be written (disk full, read-only folder) is reported
  once; the run goes on with the results kept in memory.
* A job that raises becomes a :class:`~crowdgen.jobs.spec.Failure` naming its
  character; the other jobs go on.
* A worker that dies (killed, out of memory) breaks the loky pool: the unfinished
  jobs are run again, at most ``max_retries`` times; if workers keep dying, the
  remaining jobs then run one at a time, so a death names its job: that job fails,
  the others are built. Dask reschedules a lost
  worker's tasks itself (``distributed.scheduler.allowed-failures``, default 3)
  and reports a task that kept killing workers as failed.
* On Dask, results come back to this process, which alone writes the cache: workers
  need the same crowdgen code and data, not a shared file system. A worker whose code or
  data differ from the client's (``model_versions``) fails its jobs rather than caching
  results under the wrong key (docs/cluster.md).
* The progress bar shows the ETA and, as results arrive, the failures and the characters
  per minute per worker (:func:`progress_postfix`).
"""
from __future__ import annotations

import functools
import os
import sys
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator, Mapping

from crowdgen.errors import CrowdgenError
from crowdgen.jobs.cache import ResultCache
from crowdgen.jobs.spec import CharacterResult, Failure, JobSpec, execute, job_key, model_versions, synthesis_job

MAX_JOBS = 64
#: loky replaces a worker whose memory grew this much since its first job (its own default
#: is 300 MB). Each replacement costs a worker start (~5–10 s: imports, models, renderer).
#: The renderer used to grow ~5 MB per render (pyrender's shader cache, fixed by
#: crowdgen.render.gl_fixes), which made this limit fire every few jobs; it stays as a
#: safety net against leaks in native libraries. Override with $CROWDGEN_WORKER_LEAK_MB.
WORKER_LEAK_MB = 600


@dataclass
class RunReport:
    """What a run did, per character name."""

    results: dict[str, CharacterResult] = field(default_factory=dict)
    failures: dict[str, Failure] = field(default_factory=dict)
    computed: list[str] = field(default_factory=list)
    cached: list[str] = field(default_factory=list)
    corrupt: list[str] = field(default_factory=list)  # cache entries found corrupt and recomputed
    retries: int = 0  # pool restarts after a worker died
    cache_write_error: str | None = None  # why results stopped being cached (disk full, read-only), if they did
    seconds: float = 0.0
    backend: str = "sequential"

    @property
    def ok(self) -> bool:
        return not self.failures


def check_n_jobs(n_jobs: int) -> None:
    if not 1 <= n_jobs <= MAX_JOBS:
        raise CrowdgenError(f"--jobs must be between 1 and {MAX_JOBS}, got {n_jobs}")


def _sequential(fn: Callable, specs: Iterable, run: Callable = execute) -> Iterator[tuple[str, object]]:
    for spec in specs:
        yield run(fn, spec)


def call_task(fn: Callable, task) -> tuple[str, object]:
    """``(task.name, fn(task))`` in a worker; an exception becomes a :class:`Failure` naming the task."""
    try:
        return task.name, fn(task)
    except Exception as exc:  # noqa: BLE001 - reported per task
        return task.name, Failure(task.name, f"{type(exc).__name__}: {exc}".splitlines()[0][:500],
                                  traceback.format_exc(limit=8))


def worker_leak_limit_mb() -> int:
    """Memory growth (MB, after a worker's first job) at which loky replaces a worker."""
    try:
        return max(100, int(os.environ.get("CROWDGEN_WORKER_LEAK_MB", WORKER_LEAK_MB)))
    except ValueError:
        return WORKER_LEAK_MB


def _loky_worker_init(limit_bytes: int) -> None:
    """Ignore Ctrl-C in a worker (the main process stops the pool; a worker's own traceback would
    only clutter the terminal) and raise loky's leak limit (a private knob; ignored if it moved)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        from joblib.externals.loky import process_executor

        if hasattr(process_executor, "_MAX_MEMORY_LEAK_SIZE"):
            process_executor._MAX_MEMORY_LEAK_SIZE = limit_bytes
    except ImportError:  # pragma: no cover
        pass


def _loky(fn: Callable, specs: Iterable, n_jobs: int, run: Callable = execute) -> Iterator[tuple[str, object]]:
    from joblib import Parallel, delayed, parallel_config

    limit = worker_leak_limit_mb() * 1024 * 1024
    with parallel_config(backend="loky", initializer=_loky_worker_init, initargs=(limit,)):
        parallel = Parallel(n_jobs=n_jobs, return_as="generator_unordered")
        yield from parallel(delayed(run)(fn, spec) for spec in specs)


def _worker_died_errors() -> tuple[type, ...]:
    from concurrent.futures.process import BrokenProcessPool

    from joblib.externals.loky.process_executor import TerminatedWorkerError

    return (TerminatedWorkerError, BrokenProcessPool)


def _dask_client(scheduler):
    """A ``distributed.Client`` for an address (or the client/cluster given)."""
    try:
        from distributed import Client
    except ImportError as exc:
        raise CrowdgenError("--scheduler needs dask[distributed] (pip install 'crowdgen[dask]')") from exc
    if hasattr(scheduler, "submit"):
        return scheduler, False
    address = getattr(scheduler, "scheduler_address", scheduler)
    try:
        return Client(address, timeout="15s"), True
    except (OSError, TimeoutError, ValueError) as exc:
        raise CrowdgenError(f"cannot connect to the Dask scheduler: {exc}", where=str(address),
                            hint="start one with `dask scheduler` and workers with `dask worker ADDRESS`") from None


@functools.cache
def _untrim_malloc() -> None:
    """Give glibc malloc its usual thresholds back in a Dask worker.

    Dask's nanny starts workers with ``MALLOC_TRIM_THRESHOLD_=65536``
    (``distributed.nanny.pre-spawn-environ``). Setting it also freezes malloc's mmap
    threshold at 128 KiB, so every array above that size is mmapped and unmapped
    afresh, and a synthesis job ran 30% slower (2.05 s vs 1.55 s a job, 2 workers,
    ``docs/performance.md``). Raising both thresholds at run time (``mallopt``) restores
    the speed on any cluster, whoever started its workers. A no-op off glibc. Runs once
    per process (cached).
    """
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_top_pad, m_mmap_threshold = -1, -2, -3  # <malloc.h>
        libc.mallopt(m_mmap_threshold, 32 * 1024 * 1024)
        libc.mallopt(m_trim_threshold, 64 * 1024 * 1024)
        libc.mallopt(m_top_pad, 16 * 1024 * 1024)
    except (OSError, AttributeError):  # not glibc
        pass


def _dask_execute(fn: Callable, spec: JobSpec, versions: dict | None = None, run: Callable = execute):
    """One job on a Dask worker. ``versions``: the client's :func:`model_versions`; a worker whose
    code or data differ fails the job (its result would be cached under the client's key)."""
    _untrim_malloc()
    here = worker_identity()
    if versions is not None:
        differ = sorted(k for k in set(versions) | set(model_versions())
                        if versions.get(k) != model_versions().get(k))
        if differ:
            return spec.name, Failure(spec.name, f"worker {here} has other crowdgen code or data than the client "
                                                 f"({', '.join(differ)} differ); install the same crowdgen version "
                                                 f"and build the same face model on every worker")
    name, outcome = run(fn, spec)
    if isinstance(outcome, CharacterResult):
        outcome.worker["address"] = here
    return name, outcome


def worker_identity() -> str:
    """This process as a worker: its Dask address, or ``host:pid`` outside a Dask worker."""
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        import socket

        return f"{socket.gethostname()}:{os.getpid()}"


def _dask_failure(name: str, exc: BaseException) -> Failure:
    """A job that came back from Dask as an error: a KilledWorker, a cancelled task, …"""
    message = f"{type(exc).__name__}: {exc}".splitlines()[0][:500]
    allowed = getattr(exc, "allowed_failures", None)
    if allowed is not None:  # distributed.scheduler.KilledWorker
        message = (f"its Dask worker died {allowed + 1} times running it (distributed.scheduler.allowed-failures "
                   f"is {allowed}); {message}")
    elif type(exc).__name__.endswith("CancelledError"):
        message = f"{message} (the Dask scheduler went away or the task was cancelled)"
    return Failure(name, message)


class _Slots:
    """How many jobs to have on the cluster at once: its worker threads (at least 1), asked of the
    scheduler at most every ``every`` seconds, so that workers that join or leave are used."""

    def __init__(self, client, every: float = 2.0):
        self.client, self.every, self.when, self.n = client, every, -float("inf"), 1

    def __call__(self) -> int:
        if time.monotonic() - self.when >= self.every:
            self.when = time.monotonic()
            try:
                self.n = max(1, sum(self.client.nthreads().values()))
            except Exception:  # noqa: BLE001 - scheduler unreachable: keep the last count (its futures fail)
                pass
        return self.n


def _dask(fn: Callable, specs: Iterable, scheduler, run: Callable = execute) -> Iterator[tuple[str, object]]:
    """Jobs on a Dask cluster, handed out as threads come free (at most one per worker thread): a
    worker that dies then had only its running job, so only that job is counted against
    ``allowed-failures`` (the scheduler assigns up front all tasks of a small batch, and blames a dead
    worker for all of them), and a crowd's specs are not all pickled at once. A future is dropped as
    its result is taken, so the workers do not hold a crowd's results until the end."""
    import asyncio
    import uuid

    from distributed import as_completed

    client, own = _dask_client(scheduler)
    tag = uuid.uuid4().hex[:8]
    versions = model_versions()
    waiting = iter(specs)  # taken as threads come free: a task's payload is made only then
    pending: dict = {}  # future → name
    done = as_completed(loop=client.loop)
    slots = _Slots(client)

    def submit() -> None:
        while len(pending) < slots() and client.status == "running":  # not once the scheduler is lost
            spec = next(waiting, None)
            if spec is None:
                return
            future = client.submit(_dask_execute, fn, spec, versions, run, key=f"crowdgen-{spec.name}-{tag}",
                                   pure=False)
            pending[future] = spec.name
            done.add(future)

    try:
        submit()
        for future in done:
            name = pending.pop(future)
            submit()  # the freed thread gets its next job before this result is fetched
            try:
                outcome = future.result()
            except (Exception, asyncio.CancelledError) as exc:  # noqa: BLE001 - KilledWorker, a lost scheduler
                outcome = name, _dask_failure(name, exc)
            del future
            yield outcome
        for spec in waiting:  # the client lost its scheduler: its futures were cancelled
            yield spec.name, Failure(spec.name, f"not run: the connection to the Dask scheduler was lost "
                                                f"(client {client.status})")
    finally:
        for future in pending:  # stopped early (Ctrl-C): the unfinished jobs are cancelled
            future.cancel()
        pending.clear()
        if own:
            client.close()


def map_tasks(fn: Callable, tasks: Iterable, *, n_jobs: int = 1, scheduler=None) -> Iterator[tuple[str, object]]:
    """``(task.name, fn(task) or Failure)`` of each task (any picklable object with a ``name``) as it
    finishes: in this process, on ``n_jobs`` loky workers or on a Dask cluster, like the character
    jobs. ``tasks`` is read lazily (a task is made when a worker is about to take it). A worker that
    dies raises (loky's ``TerminatedWorkerError``); Dask reschedules its task."""
    check_n_jobs(n_jobs)
    if scheduler is not None:
        return _dask(fn, tasks, scheduler, run=call_task)
    if n_jobs > 1:
        return _loky(fn, tasks, n_jobs, run=call_task)
    return _sequential(fn, tasks, run=call_task)


#: The bar: count, elapsed time, ETA, tqdm's (smoothed) rate, then :func:`progress_postfix`.
BAR_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} [{elapsed}, ETA {remaining}, {rate_fmt}{postfix}]"


def worker_key(worker: Mapping) -> str:
    """Which worker produced a result (``CharacterResult.worker``): its Dask address, else its pid."""
    return str(worker.get("address") or worker.get("pid", "?"))


def _per_minute(rate: float) -> str:
    return f"{rate:.1f}" if rate < 100 else f"{rate:.0f}"


def progress_postfix(failed: int, done_by_worker: Mapping[str, int], minutes: float) -> str:
    """The bar's postfix: failures, then characters per minute per worker, each worker's computed
    characters over the minutes since the jobs started (a worker that joined late or was replaced
    shows as the slowest), e.g. ``failed=0, 2 workers: 11.8 char/min each (slowest 10.5)``."""
    text = f"failed={failed}"
    rates = [n / minutes for n in done_by_worker.values() if n > 0] if minutes > 0 else []
    if not rates:
        return text
    if len(rates) == 1:
        return f"{text}, 1 worker: {_per_minute(rates[0])} char/min"
    return (f"{text}, {len(rates)} workers: {_per_minute(sum(rates) / len(rates))} char/min each "
            f"(slowest {_per_minute(min(rates))})")


def _look_up(specs: list[JobSpec], keys: dict, cache: ResultCache | None, report: RunReport, log,
             keep: Callable = lambda name, result, key: result) -> list[JobSpec]:
    """Put the cached results into ``report``; returns the specs still to run (corrupt entries are recomputed)."""
    todo = []
    for spec in specs:
        hit = None
        if cache is not None:
            before = len(cache.corrupt)
            hit = cache.get(keys[spec.name])
            if len(cache.corrupt) > before:
                report.corrupt.append(spec.name)
                log(f"crowdgen: cache entry of {spec.name} was corrupt (checksum); recomputing it")
        if hit is None:
            todo.append(spec)
        else:
            report.results[spec.name] = keep(spec.name, hit, keys[spec.name])
            report.cached.append(spec.name)
    return todo


def _stream(fn: Callable, batch: list[JobSpec], scheduler, n_jobs: int):
    """(name, result or Failure) of each job of ``batch`` as it finishes, on the chosen backend."""
    if scheduler is not None:
        return _dask(fn, batch, scheduler)
    if n_jobs > 1:  # even one job runs in a worker (joblib runs n_jobs=1 in-process), so a job
        # that kills its process (out of memory, a crash) cannot take the whole build with it
        return _loky(fn, batch, min(n_jobs, max(len(batch), 2)))
    return _sequential(fn, batch)


def _drain(fn: Callable, todo: list[JobSpec], scheduler, n_jobs: int, max_retries: int, report: RunReport, take,
           bar, log) -> None:
    """Run ``todo`` until every job has a result or a failure. A worker that dies while several jobs
    run is retried up to ``max_retries`` times; after that the jobs run one at a time, so that a death
    names the job that caused it (then that job fails, the others go on)."""
    remaining = {s.name: s for s in todo}
    breaks = 0  # worker deaths while several jobs ran at once (the culprit unknown)
    alone = False  # after more than max_retries of those: one job at a time, so a death names its job
    while remaining:
        batch = list(remaining.values())[:1] if alone else list(remaining.values())
        try:
            for name, outcome in _stream(fn, batch, scheduler, n_jobs):
                remaining.pop(name, None)
                take(name, outcome)
            for spec in batch:  # a backend that returned without every result
                if remaining.pop(spec.name, None) is not None:
                    report.failures[spec.name] = Failure(spec.name, "no result came back from the worker")
        except _worker_died_errors() as exc:
            report.retries += 1
            if alone:  # it ran by itself: this job kills its worker
                name = batch[0].name
                remaining.pop(name)
                deaths = f"worker process died {breaks + 1} times running it ({breaks} with other jobs, then alone)"
                report.failures[name] = Failure(name, f"{deaths}: {str(exc).splitlines()[0][:200]}")
                log(f"crowdgen: character {name} failed: its {deaths}")
                bar.update(1)
                continue
            breaks += 1
            if breaks > max_retries:
                alone = True
                log(f"crowdgen: worker processes died {breaks} times; running the {len(remaining)} unfinished "
                    f"jobs one at a time, so that only a job that kills its worker fails")
            else:
                log(f"crowdgen: a worker process died; retrying {len(remaining)} unfinished jobs "
                    f"({breaks}/{max_retries})")


def run_jobs(specs: Iterable[JobSpec], job_fn: Callable | None = None, *, n_jobs: int = 1, scheduler=None,
             cache: ResultCache | None = None, progress: bool = False, max_retries: int = 2,
             log: Callable[[str], None] | None = None,
             sink: Callable[[str, CharacterResult, str], object] | None = None) -> RunReport:
    """Run ``specs`` (unique names) with ``job_fn`` (default: synthesis) and return a report.

    ``n_jobs > 1`` uses loky worker processes; ``scheduler`` (``tcp://host:port``, a
    ``distributed.Client`` or a cluster) runs the jobs on Dask instead. ``sink(name, result, key)``
    receives each result (cached or computed, after it is cached; ``key`` its job key) and returns what
    ``report.results`` keeps (a build keeps a light handle, so a crowd's meshes are never all held).
    """
    from tqdm import tqdm

    fn = job_fn or synthesis_job
    specs = list(specs)
    check_n_jobs(n_jobs)
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise CrowdgenError("job names must be unique")
    log = log or (lambda message: tqdm.write(message, file=sys.stderr))
    report = RunReport(backend="dask" if scheduler is not None else ("loky" if n_jobs > 1 else "sequential"))
    t0 = time.perf_counter()
    keys = {s.name: job_key(s, fn) for s in specs}
    keep = sink or (lambda name, result, key: result)
    todo = _look_up(specs, keys, cache, report, log, keep)
    bar = tqdm(total=len(specs), initial=len(report.cached), desc="characters", unit="char",
               disable=not progress, file=sys.stderr, dynamic_ncols=True, bar_format=BAR_FORMAT)
    done_by_worker: Counter = Counter()  # computed characters per worker, for the bar's throughput
    t_run = time.perf_counter()

    def take(name: str, outcome) -> None:
        """Record one finished job (and cache its result) and advance the progress bar."""
        if isinstance(outcome, Failure):
            report.failures[name] = outcome
            log(f"crowdgen: character {name} failed: {outcome.message}")
        else:
            report.computed.append(name)
            if cache is not None and not report.cache_write_error:
                try:
                    cache.put(keys[name], outcome)
                except OSError as exc:  # disk full, read-only: keep the result, stop caching
                    report.cache_write_error = f"{exc.strerror or exc} ({cache.folder})"
                    log(f"crowdgen: warning: cannot write to the character cache: "
                        f"{report.cache_write_error}; going on without caching")
            report.results[name] = keep(name, outcome, keys[name])
        if progress:
            if isinstance(outcome, CharacterResult):
                done_by_worker[worker_key(outcome.worker)] += 1
            bar.set_postfix_str(progress_postfix(len(report.failures), done_by_worker,
                                                 (time.perf_counter() - t_run) / 60), refresh=False)
        bar.update(1)

    try:
        _drain(fn, todo, scheduler, n_jobs, max_retries, report, take, bar, log)
    finally:
        bar.close()
    report.seconds = time.perf_counter() - t0
    return report
