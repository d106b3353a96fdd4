"""Crowd variety check and layout at crowd scale (issue 20).

Usage: .venv/bin/python benchmarks/bench_variety.py [n_characters]

Times ``crowdgen.jobs.variety.check_crowd`` (every character against every earlier one, blocked
matrix products) on ``n`` random 128-D descriptors and ``n`` random 640-D θ vectors, against the
all-pairs check it replaced (full n × n matrix, then a Python loop over the rows) where that fits
in memory, and the expansion of ``recipes/plaza-10k.toml`` (10,000 characters placed on the plaza).
Prints the figures; asserts nothing.
"""
from __future__ import annotations

import resource
import sys
import time

import numpy as np


def _results(vectors: np.ndarray, kind: str):
    from crowdgen.jobs.spec import CharacterResult

    z = np.zeros((1, 3))
    return [CharacterResult(np.zeros(640) if kind == "descriptor" else v, z, z.astype(np.float32), {}, {}, 0.0, [],
                            0, 0.0, descriptor=v if kind == "descriptor" else None) for v in vectors]


def main(n: int = 10_000) -> None:
    from crowdgen.jobs.variety import all_pairs_too_close, check_crowd, descriptor_median

    descriptor_median()  # the reference set, read once (not part of the check)
    rng = np.random.default_rng(0)
    names = [f"c-{i}" for i in range(n)]
    for kind, dim, sd in (("descriptor", 128, 0.343 / 16), ("theta", 640, 0.833 / np.sqrt(2))):
        results = _results(rng.normal(0, sd, (n, dim)), kind)
        t0, c0 = time.perf_counter(), time.process_time()
        check = check_crowd(names, results, 0.12)
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
        a, b, d = check.closest
        print(f"check_crowd, {n} {kind}s ({dim}-D): {seconds:.2f} s wall, {cpu:.2f} s CPU; closest {a}/{b} at "
              f"{d:.3f}; {len(check.close)} below 0.12; peak RSS so far "
              f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
        if n <= 10_000:
            t0, c0 = time.perf_counter(), time.process_time()
            old = all_pairs_too_close(names, results, 0.12)
            print(f"  all-pairs matrix + loop (before): {time.perf_counter() - t0:.2f} s wall, "
                  f"{time.process_time() - c0:.2f} s CPU, "
                  f"same pairs: {[x[:2] for x in old] == [x[:2] for x in check.close]}")
    from crowdgen.recipe import expand, load_recipe, load_scene

    recipe = load_recipe("recipes/plaza-10k.toml")
    scene = load_scene(recipe.scene)
    t0 = time.perf_counter()
    jobs = expand(recipe, scene)
    print(f"expand recipes/plaza-10k.toml: {len(jobs)} characters in {time.perf_counter() - t0:.2f} s")
    print(f"peak RSS of this process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:2]))
