"""CLI: ``crowdgen recipe check|roles`` and ``crowdgen build``."""
from __future__ import annotations

import argparse
import json
import signal
import sys

from crowdgen.errors import CrowdgenError


def _load(args):
    from crowdgen.recipe import expand, load_recipe
    from crowdgen.recipe.scenes import recipe_scene

    recipe = load_recipe(args.recipe, allow_outside=args.allow_outside)
    template = recipe_scene(recipe, allow_outside=args.allow_outside)
    return recipe, template, expand(recipe, template)


def cmd_check(args) -> int:
    recipe, template, jobs = _load(args)
    if args.json:
        print(json.dumps({"name": recipe.name, "scene": template.name, "characters": [
            {"name": j.name, "group": j.group, "role": j.role, "impressions": j.impressions, "seed": j.seed,
             "lambda": j.lam, "max_iterations": j.max_iterations, "spawn": j.spawn, "position": j.position,
             "yaw": j.yaw} for j in jobs]}, indent=1))
        return 0
    print(f"recipe {recipe.name!r}: scene {template.name!r}, {len(recipe.groups)} groups, {len(jobs)} characters")
    for j in jobs:
        targets = ", ".join(f"{t} {w:g}" for t, w in j.impressions.items()) or "-"
        place = j.spawn or f"({j.position[0]:.1f}, {j.position[2]:.1f})"
        print(f"  {j.name:28s} {j.role:12s} {targets:28s} seed {j.seed:<20d} at {place}")
    print("ok", file=sys.stderr)
    return 0


def cmd_roles(args) -> int:
    from crowdgen.recipe.roles import ROLES, describe

    for role in ROLES:
        print(describe(role))
    return 0


def _terminate(signum, frame):  # SIGTERM → the same clean exit as Ctrl-C
    raise KeyboardInterrupt


def cmd_build(args) -> int:
    from crowdgen.jobs import BuildOptions, build
    from crowdgen.jobs.build import check_options
    from crowdgen.recipe import load_recipe

    options = BuildOptions(n_jobs=args.jobs, scheduler=args.scheduler, fmt=args.format, usd_mode=args.usd_mode,
                           max_iterations=args.max_iterations, cache_dir=args.cache, use_cache=not args.no_cache,
                           glb=not args.no_glb, report=not args.no_report, progress=not args.quiet,
                           allow_outside=args.allow_outside, force=args.force)
    check_options(options)  # before the recipe is read: an out-of-range option is named first
    recipe = load_recipe(args.recipe, allow_outside=args.allow_outside)
    if args.job == "preview":
        from crowdgen.jobs.preview import make_preview_job

        if not 0 <= args.preview_delay <= 60:
            raise CrowdgenError(f"--preview-delay must be in [0, 60] seconds, got {args.preview_delay}")
        options.job_fn = make_preview_job(delay=args.preview_delay)
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        summary = build(recipe, args.out, options)
    except KeyboardInterrupt:
        print("crowdgen: build interrupted; finished characters are cached, run the same command to resume",
              file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    if summary.up_to_date:
        print(f"{summary.stage}: up to date, {len(summary.names)} characters (the folder holds this exact build; "
              f"--force rebuilds) in {summary.seconds:.1f} s")
        return 0
    print(f"{summary.stage}: {len(summary.names) - len(summary.failures)} of {len(summary.names)} characters "
          f"({len(summary.computed)} computed, {len(summary.cached)} cached) in {summary.seconds:.1f} s")
    for name, message in summary.failures.items():
        print(f"crowdgen: failed: {name}: {message}", file=sys.stderr)
    for note in summary.variety:
        print(f"crowdgen: variety: {note}", file=sys.stderr)
    return summary.exit_code


def register(sub) -> None:
    recipe = sub.add_parser("recipe", help="scene recipes")
    recipe_sub = recipe.add_subparsers(dest="command", metavar="COMMAND", required=True)
    check = recipe_sub.add_parser("check", help="validate a recipe file or phrase without running it")
    check.add_argument("recipe", metavar="FILE_OR_PHRASE")
    check.add_argument("--json", action="store_true", help="print the expanded characters as JSON")
    check.add_argument("--allow-outside", action="store_true",
                       help="let paths in the recipe point outside its folder and the project")
    check.set_defaults(func=cmd_check)
    roles = recipe_sub.add_parser("roles", help="list the role words and their macro presets")
    roles.set_defaults(func=cmd_roles)

    b = sub.add_parser("build", help="build a crowd: recipe → optimized characters → USD stage, glTF, report")
    b.add_argument("recipe", metavar="RECIPE_OR_PHRASE")
    b.add_argument("--out", required=True, help="output directory")
    b.add_argument("--jobs", type=int, default=1, help="local worker processes (joblib/loky; default 1)")
    b.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="run the jobs on a Dask cluster")
    b.add_argument("--format", default="usda", choices=("usda", "usdc", "usdz"))
    b.add_argument("--usd-mode", default="mesh", choices=("mesh", "blendshapes"))
    b.add_argument("--max-iterations", type=int, default=None, help="optimizer budget per character (overrides the recipe)")
    b.add_argument("--cache", default=None, metavar="DIR_OR_URL",
                   help="character cache: a folder or an fsspec URL (default ~/.cache/crowdgen/characters; "
                        "docs/cluster.md)")
    b.add_argument("--no-cache", action="store_true", help="recompute every character (implies --force)")
    b.add_argument("--force", action="store_true",
                   help="rebuild even when the output folder already holds this exact build, and write into a "
                        "folder that holds no crowdgen build (same-named files are replaced, nothing else deleted)")
    b.add_argument("--no-glb", action="store_true", help="skip the .glb files")
    b.add_argument("--no-report", action="store_true", help="skip report.md and its images")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b.add_argument("--allow-outside", action="store_true",
                   help="let paths in the recipe point outside its folder and the project")
    b.add_argument("--job", default="synthesis", choices=("synthesis", "preview"),
                   help="synthesis: optimize every face (default); preview: a fast stand-in that nudges each "
                        "input face without scoring it (layout checks, tests; cached apart from synthesis)")
    # fault-injection knob for the reliability tests (docs/reliability.md): each preview job sleeps this long
    b.add_argument("--preview-delay", type=float, default=0.0, help=argparse.SUPPRESS)
    b.set_defaults(func=cmd_build)
