"""A fast stand-in for the synthesis job: tests, dry runs and fault injection.

``preview_job`` encodes the input face in θ, nudges θ by a small seeded step per
iteration (the face stays the same person) and decodes it: vertices equal ``model.decode_geometry(θ)`` exactly, as
synthesis results do. Its "scores" are a seeded placeholder, not classifier
outputs. ``make_preview_job`` adds injected faults (a job that raises, a worker
that kills itself once) for the reliability tests.
"""
from __future__ import annotations

import functools
import os
import signal
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from crowdgen.face import load_face_model
from crowdgen.impression import IMPRESSION_TYPES

CACHE_VERSION = "preview-2"


def preview_job(spec, *, fail: tuple[str, ...] = (), crash_once: tuple[str, ...] = (), marker_dir: str | None = None,
                delay: float = 0.0, slow: tuple[str, ...] = ()):
    """A result-like object for ``spec`` in a few milliseconds."""

    t0 = time.perf_counter()
    if spec.name in fail:
        raise RuntimeError(f"injected failure in {spec.name}")
    if spec.name in crash_once and marker_dir is not None:
        marker = Path(marker_dir) / f"{spec.name}.crashed"
        if not marker.exists():
            marker.write_text("1")
            os.kill(os.getpid(), signal.SIGKILL)
    if delay and (not slow or spec.name in slow):
        time.sleep(delay)
    model = load_face_model()
    theta0 = model.encode(model.geometry(spec.face), model.texture(spec.face))
    rng = np.random.default_rng(spec.seed)
    steps = min(int(spec.max_iterations), 50)
    # at most 0.02 population SD per coordinate: a step on all 640 at once soon leaves the population
    # (0.1 SD closed the eyes, 0.5 tore the regions apart), and a layout check needs faces that look like people
    theta = theta0 + 0.0004 * steps * rng.standard_normal(theta0.shape)
    before = dict(zip(IMPRESSION_TYPES, np.round(rng.uniform(0.2, 0.6, len(IMPRESSION_TYPES)), 4)))
    after = {t: round(min(1.0, p + (0.3 * spec.impressions.get(t, 0.0) if steps else 0.0)), 4) for t, p in before.items()}
    trace = list(np.round(1.0 / (1.0 + 0.3 * np.arange(steps + 1)), 6))
    return SimpleNamespace(
        theta=theta, vertices=model.decode_geometry(theta), texture=model.decode_texture(theta),
        scores_before=before, scores_after=after,
        identity_distance=float(np.linalg.norm(theta - theta0) / np.sqrt(theta.size)),
        cost_trace=trace, iterations=steps, seconds=time.perf_counter() - t0)


def make_preview_job(**faults):
    """``preview_job`` with injected faults: ``fail=(names…)``, ``crash_once=(names…)``
    with ``marker_dir`` (each named job SIGKILLs its worker on its first attempt), ``delay`` seconds
    (for the ``slow=(names…)`` only, when given)."""
    return functools.partial(preview_job, **{k: tuple(v) if isinstance(v, (list, set)) else v
                                             for k, v in faults.items()})
