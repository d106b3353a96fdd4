"""Procedural enemies: N hostile characters with varied faces, exported to USD.

    .venv/bin/python examples/enemies.py --count 8 --out out/enemies [--jobs 2] [--preview]

The way a game team would script it: build a recipe in code, let crowdgen run one
optimization job per enemy (cached, in parallel) and write a blend-shape USD stage
(one shared head, per-enemy weights and skin textures) plus a .glb per enemy.
``--preview`` swaps the optimizer for a fast stand-in to try the pipeline in seconds.
"""
from __future__ import annotations

import argparse
import sys

from crowdgen.jobs import BuildOptions, build
from crowdgen.recipe import Group, Placement, Recipe


def enemy_recipe(count: int, seed: int = 0) -> Recipe:
    """A squad in the street: hostile and a bit confident, resampled if two look alike."""
    squad = Group(name="enemy", count=count, role="enemy", impressions={"hostile": 1.0, "confident": 0.5},
                  placement=Placement(region=(-8.0, -4.0, 8.0, 0.5), spacing=1.0, facing=0.0))
    return Recipe(name="enemies-script", scene="street", groups=(squad,), lam=0.4, seed=seed,
                  max_iterations=40, variety=0.2)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0, help="another seed gives another squad")
    ap.add_argument("--out", default="out/enemies")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--max-iterations", type=int, default=None)
    ap.add_argument("--preview", action="store_true", help="fast stand-in instead of the optimizer")
    args = ap.parse_args()
    job_fn = None
    if args.preview:
        from crowdgen.jobs.preview import make_preview_job

        job_fn = make_preview_job()
    options = BuildOptions(n_jobs=args.jobs, fmt="usdc", usd_mode="blendshapes", max_iterations=args.max_iterations,
                           job_fn=job_fn, progress=True)
    summary = build(enemy_recipe(args.count, args.seed), args.out, options)
    print(f"{summary.stage}: {len(summary.names) - len(summary.failures)} enemies "
          f"({len(summary.cached)} from cache) in {summary.seconds:.1f} s")
    for note in summary.variety:
        print("variety:", note)
    for name, message in summary.failures.items():
        print(f"failed: {name}: {message}", file=sys.stderr)
    return summary.exit_code


if __name__ == "__main__":
    sys.exit(main())
