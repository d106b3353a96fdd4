"""The unit of work (one character's optimization), its result and its content hash."""
from __future__ import annotations

import functools
import hashlib
import inspect
import json
import os
import resource
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

import crowdgen
from crowdgen.face import Face, load_face_model
from crowdgen.face.model import default_model_path
from crowdgen.impression import DEFAULT_MODEL_PATH
from crowdgen.impression.ensemble import load_ensemble
from crowdgen.render import FaceRenderer
from crowdgen.synthesis import SynthesisConfig, synthesize
from crowdgen.synthesis.api import face_theta
from crowdgen.synthesis.evaluator import FaceEvaluator

JOB_FORMAT = 1


@dataclass(frozen=True)
class JobSpec:
    """What a worker needs: the input face and the optimization settings (no placement)."""

    name: str
    face: Face
    impressions: dict[str, float]
    lam: float
    seed: int
    max_iterations: int
    locked: tuple[tuple[str, float], ...] = ()  # (attribute, β) kept fixed
    strength: str | float = "clear"
    expression: str = "resting"

    def canonical(self) -> dict:
        return {"face": self.face.to_dict(), "impressions": {k: float(self.impressions[k]) for k in sorted(self.impressions)},
                "lam": float(self.lam), "seed": int(self.seed), "max_iterations": int(self.max_iterations),
                "locked": [[n, float(b)] for n, b in sorted(self.locked)],
                "strength": self.strength, "expression": self.expression}


@dataclass
class CharacterResult:
    """A finished character, normalised to the dtypes the cache stores (so fresh and
    cached results give byte-identical exports)."""

    theta: np.ndarray  # (640,) float64
    vertices: np.ndarray  # (n, 3) float64, decimetres
    texture: np.ndarray  # (P, 3) float32 albedo
    scores_before: dict[str, float]
    scores_after: dict[str, float]
    identity_distance: float
    cost_trace: list[float]
    iterations: int
    seconds: float
    descriptor: np.ndarray | None = None  # identity descriptor, when the job gives one
    front: np.ndarray | None = None  # (H, W, 3) uint8 front render the scores were read from
    theta_input: list[float] | None = None  # θ the synthesis started from
    expression: dict = field(default_factory=dict)  # resting-expression channel → weight (not in vertices)
    outcome: dict = field(default_factory=dict)  # strength, levels, reached, shortfall (see synthesize)
    worker: dict = field(default_factory=dict)  # pid, peak RSS (MB): measurement only

    @property
    def reached(self) -> bool:
        return bool(self.outcome.get("reached", True))

    @classmethod
    def from_result(cls, r) -> "CharacterResult":
        """Any result-like object (``crowdgen.synthesis`` result or a stand-in)."""
        desc = getattr(r, "descriptor", None)
        renders = getattr(r, "renders", None)
        front = renders.get("front") if isinstance(renders, dict) else getattr(r, "front", None)
        return cls(
            theta=np.asarray(r.theta, dtype=np.float64).copy(),
            vertices=np.asarray(r.vertices, dtype=np.float64).copy(),
            texture=np.asarray(r.texture, dtype=np.float32).copy(),
            scores_before={str(k): float(v) for k, v in sorted(dict(r.scores_before).items())},
            scores_after={str(k): float(v) for k, v in sorted(dict(r.scores_after).items())},
            identity_distance=float(r.identity_distance),
            cost_trace=[float(c) for c in r.cost_trace],
            iterations=int(r.iterations),
            seconds=float(r.seconds),
            descriptor=None if desc is None else np.asarray(desc, dtype=np.float64).ravel().copy(),
            front=None if front is None else np.asarray(front, dtype=np.uint8).copy(),
            theta_input=_theta_input(r),
            expression={str(k): float(v) for k, v in sorted(dict(getattr(r, "expression", {}) or {}).items())},
            outcome=_outcome(r),
        )

    def meta(self) -> dict:
        return {"scores_before": self.scores_before, "scores_after": self.scores_after,
                "identity_distance": self.identity_distance, "cost_trace": self.cost_trace,
                "iterations": self.iterations, "seconds": self.seconds, "theta_input": self.theta_input,
                "expression": self.expression, "outcome": self.outcome}


def _theta_input(r) -> list[float] | None:
    details = getattr(r, "details", None) or {}
    theta = details.get("theta_input", getattr(r, "theta_input", None))
    return None if theta is None else [float(x) for x in theta]


#: What a character's record and USD customData carry about its target level.
OUTCOME_KEYS = ("strength", "levels", "reached", "shortfall", "levels_before", "levels_after", "expression_mode")


def _outcome(r) -> dict:
    details = getattr(r, "details", None) or {}
    return json.loads(json.dumps({k: details[k] for k in OUTCOME_KEYS if k in details}))


@dataclass(frozen=True)
class Failure:
    """A job that raised: the character and a one-line reason (plus the traceback)."""

    name: str
    message: str
    detail: str = ""


# ------------------------------------------------------------- versions
def _file_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


@functools.lru_cache(maxsize=None)
def function_id(fn: Callable) -> str:
    """Name and source digest of a job function (a code change invalidates its cache)."""
    base = fn
    while isinstance(base, functools.partial):
        base = base.func
    module = inspect.getmodule(base)
    ident = f"{getattr(module, '__name__', '?')}:{getattr(base, '__qualname__', repr(base))}"
    version = getattr(base, "cache_version", None) or getattr(module, "CACHE_VERSION", None)
    if version is None and module is not None and getattr(module, "__file__", None):
        version = _file_digest(Path(module.__file__))
    return f"{ident}@{version}"


@functools.lru_cache(maxsize=1)
def model_versions() -> dict[str, str]:
    """Versions of what a result depends on: face model build, impression model, the
    synthesis, render and impression code, the shipped data files and the crowdgen version."""
    versions = {"crowdgen": crowdgen.__version__, "face_model": default_model_path().name,
                "impression_model": _file_digest(DEFAULT_MODEL_PATH) if DEFAULT_MODEL_PATH.is_file() else "none",
                "job_format": str(JOB_FORMAT)}
    root = Path(crowdgen.__file__).parent
    # what a character's face and scores depend on besides the face model: the optimizer,
    # the renderer, the scoring code and every shipped data file (edits, priors, calibration,
    # similarity reference, landmarks)
    for name, files in (
        ("synthesis", sorted((root / "synthesis").glob("*.py"))),
        ("render", sorted((root / "render").glob("*.py"))),
        ("impression", sorted((root / "impression").glob("*.py"))),
        ("data", sorted(p for p in (root / "data").iterdir() if p.is_file() and p.suffix != ".py")),
    ):
        if files:
            digest = hashlib.sha256()
            for p in files:
                digest.update(p.name.encode() + p.read_bytes())
            versions[name] = digest.hexdigest()[:16]
    return versions


def job_key(spec: JobSpec, fn: Callable) -> str:
    """Content hash of a job: its spec, the job function and the model versions."""
    payload = {"spec": spec.canonical(), "function": function_id(fn), "versions": model_versions()}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


# ------------------------------------------------------------- running
def synthesis_job(spec: JobSpec, observe=None):
    """The default job: ``crowdgen.synthesis.synthesize``.

    A character without target impressions, or with a budget of 0 iterations, keeps
    its input face (with locked attributes applied) and is only scored. ``observe`` is
    passed to ``synthesize`` (crowdgen studio's live progress; it does not change the result).
    """
    if spec.impressions and spec.max_iterations > 0:
        return synthesize(spec.face, dict(spec.impressions), lam=spec.lam, seed=spec.seed,
                          locked=dict(spec.locked) or None, config=SynthesisConfig(max_iterations=spec.max_iterations),
                          strength=spec.strength, expression=spec.expression, observe=observe)
    return kept_face(spec)


@functools.lru_cache(maxsize=1)
def _evaluator_parts():
    model = load_face_model()
    return model, load_ensemble(), FaceRenderer(model, 224)


def kept_face(spec: JobSpec):
    """The input face as a result: θ (locked attributes applied), decoded mesh and texture, scores."""
    from types import SimpleNamespace

    t0 = time.perf_counter()
    model, ensemble, renderer = _evaluator_parts()
    theta = face_theta(model, spec.face)
    for name, beta in spec.locked:
        theta = theta + model.check_beta(name, beta) * model.attribute_delta_theta(name)
    evaluator = FaceEvaluator(model, ensemble, renderer)
    evaluator.fix_framing(theta)
    vertices, texture = evaluator.decode(theta)
    ev = evaluator.evaluate_arrays(vertices, texture)
    scores = ev.scores()
    return SimpleNamespace(theta=theta, vertices=vertices, texture=texture, scores_before=scores, scores_after=scores,
                           identity_distance=0.0, cost_trace=[], iterations=0, seconds=time.perf_counter() - t0,
                           descriptor=ev.descriptor, front=ev.image, theta_input=theta)


def execute(fn: Callable, spec: JobSpec) -> tuple[str, CharacterResult | Failure]:
    """Run one job in a worker; an exception becomes a :class:`Failure`, not a crash."""
    t0 = time.perf_counter()
    try:
        result = CharacterResult.from_result(fn(spec))
    except Exception as exc:  # noqa: BLE001 - reported per character
        return spec.name, Failure(spec.name, f"{type(exc).__name__}: {exc}".splitlines()[0][:500],
                                  traceback.format_exc(limit=8))
    if not result.seconds:
        result.seconds = time.perf_counter() - t0
    result.worker = {"pid": os.getpid(), "peak_rss_mb": peak_rss_mb()}
    return spec.name, result


def peak_rss_mb() -> float:
    """Peak resident memory of this process in MB: ``VmHWM`` (reset on exec, unlike
    ``ru_maxrss``, which a spawned worker inherits from its parent on Linux)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
