"""The studio's one worker thread, and the synthesis runs it streams.

Everything that renders runs on this one thread (an OpenGL context belongs to the thread that made
it, and the renderers are shared): syntheses, the validator's reading, bodies. A run records its
events (progress with the cost, the best cost and the 8 scores; the current best θ for the view)
for the page's event stream, and is stopped by raising out of the optimizer's ``observe`` hook.
"""
from __future__ import annotations

import functools
import multiprocessing
import threading
import time
import traceback
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from crowdgen.errors import CrowdgenError
from crowdgen.impression import IMPRESSION_TYPES
from crowdgen.jobs.cache import decode_result, encode_result
from crowdgen.jobs.spec import CharacterResult, job_key, kept_face, synthesis_job
from crowdgen.studio import reader

#: How often (s) a run hands the page the current best face (each one a mesh delta).
FACE_EVERY_S = 0.25


class Stopped(Exception):
    """Raised in the optimizer's hook when the user stops a run."""


@dataclass
class Run:
    """One synthesis of one character: its events, the best face so far, and how it ended."""

    character: str
    started: float = field(default_factory=time.perf_counter)
    events: list[dict] = field(default_factory=list)
    stop: threading.Event = field(default_factory=threading.Event)
    best_theta: np.ndarray | None = None
    phase: str = "preparing"  # preparing → searching → finishing → done | stopped | failed
    finished: threading.Event = field(default_factory=threading.Event)

    def add(self, kind: str, **data) -> None:
        self.events.append({"type": kind, "t": round(time.perf_counter() - self.started, 3), **data})

    @property
    def over(self) -> bool:
        return self.phase in ("done", "stopped", "failed")


class Engine:
    """The worker thread and the runs in flight (one per character)."""

    def __init__(self, project, job_fn=None):
        self.project, self.job_fn = project, job_fn or synthesis_job
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="studio-engine")
        self.runs: dict[str, Run] = {}

    def submit(self, fn, *args) -> Future:
        return self.pool.submit(fn, *args)

    def warm(self, name: str) -> Future:
        """Load what the first synthesis needs while the user looks; the future gives the input's scores."""
        ch = self.project.character(name)
        return self.submit(_warm, self.project.spec(ch))

    def start(self, name: str) -> Run:
        """Queue a synthesis of ``name``'s current inputs; a second one while it runs is refused."""
        p = self.project
        with p.lock:
            ch = p.character(name)
            run = self.runs.get(name)
            if run is not None and not run.over:
                raise Busy(f"a synthesis of {name} is already running: stop it or wait for it", where=name)
            if not ch.current.inputs.impressions:
                raise CrowdgenError("choose at least one impression (a weight above 0)", where="impressions")
            run = self.runs[name] = Run(name)
            snapshot = ch.current
        run.add("queued")
        self.submit(self._synthesize, run, ch, snapshot)
        return run

    def _synthesize(self, run: Run, ch, snapshot) -> None:
        p = self.project
        spec = p.spec(ch, snapshot.inputs)
        last = [0.0, None]

        def observe(i, cost, best_cost, best_theta, best_evaluation):
            if run.stop.is_set():
                raise Stopped
            run.phase = "searching"
            event = {"iteration": i, "cost": round(float(cost), 5), "best_cost": round(float(best_cost), 5)}
            now = time.perf_counter()
            if best_theta is not last[1] and now - last[0] >= FACE_EVERY_S:
                last[:] = [now, best_theta]
                run.best_theta = np.array(best_theta)
                event["scores"] = best_evaluation.scores()
                event["face"] = True
            run.add("progress", **event)

        try:
            if run.stop.is_set():
                raise Stopped
            run.add("started", budget=spec.max_iterations, seed=spec.seed)
            raw = self.job_fn(spec, observe=observe) if self.job_fn is synthesis_job else self.job_fn(spec)
            run.phase = "finishing"
            # as a build holds it: through the cache's encoding (outcome keys sorted, dtypes fixed)
            result = decode_result(encode_result(CharacterResult.from_result(raw)))
            validator = _validator_change(raw, result)
            if p.cache is not None:  # the build finds it under its own key
                p.cache.put(job_key(spec, self.job_fn), result)
            details = getattr(raw, "details", None) or {}
            with p.lock:
                new = p.result_snapshot(snapshot.inputs, result, moved=details.get("attribute_betas", {}),
                                        validator=validator, label="synthesized")
                ch.push(new)
                ch.dragging = None
            run.phase = "done"
            run.add("done", iterations=result.iterations, scores_before=result.scores_before,
                    scores_after=result.scores_after, validator=validator, reached=result.reached,
                    seconds=round(result.seconds, 2))
        except Stopped:
            run.phase = "stopped"
            run.add("stopped", message="stopped: the character keeps its face from before the run")
        except CrowdgenError as exc:
            run.phase = "failed"
            run.add("failed", message=exc.format())
        except Exception as exc:  # noqa: BLE001 - reported to the page as one line, logged here
            traceback.print_exc()
            run.phase = "failed"
            run.add("failed", message=f"synthesis failed: {type(exc).__name__}: {exc}".splitlines()[0][:300])
        finally:
            run.finished.set()


class Busy(CrowdgenError):
    """A second synthesis of a character that is being synthesized (HTTP 409)."""


@functools.lru_cache(maxsize=1)
def _validator_process() -> ProcessPoolExecutor:
    """The validator's process (``crowdgen.studio.reader``), started on first use."""
    return ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))


def _warm(spec) -> dict:
    """Score the first character's input face (loads the models, the renderer and the scoring network
    the synthesis uses) and start the validator's process: the input's 8 scores."""
    scores = kept_face(spec).scores_after
    _validator_process().submit(reader.load)  # loads it there meanwhile
    return scores


def _validator_change(raw, result: CharacterResult) -> dict | None:
    """The independent validator's change (its SD units) from the input's front render to the result's."""
    renders = getattr(raw, "renders", None)
    if not isinstance(renders, dict) or renders.get("input_front") is None or result.front is None:
        return None
    pending = _validator_process().submit(reader.validator_change, renders["input_front"], result.front)
    change = pending.result(timeout=300)
    return {t: round(c, 3) for t, c in zip(IMPRESSION_TYPES, change)}
