"""Crowd build benchmark: a 24-character recipe on 1 and 2 local workers, loky vs Dask,
peak memory per worker, cached re-run.

    .venv/bin/python benchmarks/bench_crowd.py [--max-iterations 30] [--json out.json]

Jobs run the real synthesis (``crowdgen.synthesis.synthesize``) with a modest budget;
every run starts from an empty cache except the last two: a full ``build --force`` whose
jobs all come from the cache (the export redone), and a plain re-run that finds the
folder up to date. Figures are printed, not asserted.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from crowdgen.jobs import BuildOptions, ResultCache, build, run_jobs  # noqa: E402
from crowdgen.jobs.build import recipe_specs  # noqa: E402
from crowdgen.recipe import parse_text  # noqa: E402

RECIPE = ("street: 4 hostile men, 4 friendly women, 4 smart old men, 4 confident bosses, "
          "4 silly boys, 4 unconfident girls")


def peak_per_worker(report) -> dict[int, float]:
    peaks: dict[int, float] = defaultdict(float)
    for r in report.results.values():
        if r.worker:
            peaks[r.worker["pid"]] = max(peaks[r.worker["pid"]], r.worker["peak_rss_mb"])
    return dict(peaks)


def timed_run(specs, tmp: Path, label: str, **kw) -> dict:
    cache = ResultCache(tmp / f"cache-{label}")
    t0 = time.perf_counter()
    report = run_jobs(specs, cache=cache, **kw)
    wall = time.perf_counter() - t0
    peaks = peak_per_worker(report)
    row = {"run": label, "wall_s": round(wall, 2), "ok": len(report.results), "failed": len(report.failures),
           "workers": len(peaks), "peak_rss_mb_max": round(max(peaks.values(), default=0), 1)}
    print(f"{label:24s} {wall:7.1f} s  {row['ok']}/{len(specs)} ok  {row['workers']} worker processes, "
          f"peak RSS per worker ≤ {row['peak_rss_mb_max']:.0f} MB", flush=True)
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-iterations", type=int, default=30)
    ap.add_argument("--skip-dask", action="store_true")
    ap.add_argument("--json", default=None, help="also write the figures here")
    args = ap.parse_args()
    recipe = parse_text(RECIPE)
    specs = recipe_specs(recipe, args.max_iterations)
    print(f"{len(specs)} characters, max {args.max_iterations} iterations each, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f}", flush=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rows.append(timed_run(specs, tmp, "loky 1 worker (in-process)", n_jobs=1))
        rows.append(timed_run(specs, tmp, "loky 2 workers", n_jobs=2))
        if not args.skip_dask:
            from distributed import LocalCluster

            t0 = time.perf_counter()
            with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
                start = time.perf_counter() - t0
                rows.append(timed_run(specs, tmp, "dask LocalCluster 2", scheduler=cluster.scheduler_address))
                rows[-1]["cluster_start_s"] = round(start, 2)
        out = tmp / "out"
        build(recipe, out, BuildOptions(cache_dir=tmp / "cache-loky 2 workers", max_iterations=args.max_iterations))
        for label, force in (("cached re-run (build)", True), ("up-to-date re-run", False)):
            t0 = time.perf_counter()
            summary = build(recipe, out, BuildOptions(cache_dir=tmp / "cache-loky 2 workers",
                                                      max_iterations=args.max_iterations, force=force))
            wall = time.perf_counter() - t0
            what = ("nothing written: the folder holds this build" if summary.up_to_date else
                    f"{len(summary.cached)} from cache, {len(summary.computed)} computed (jobs "
                    f"{summary.run_seconds:.1f} s, export {summary.seconds - summary.run_seconds:.1f} s)")
            print(f"{label:24s} {wall:7.1f} s  {what}")
            rows.append({"run": label, "wall_s": round(wall, 2), "cached": len(summary.cached),
                         "computed": len(summary.computed), "jobs_s": round(summary.run_seconds, 2),
                         "up_to_date": summary.up_to_date})
    one, two = rows[0]["wall_s"], rows[1]["wall_s"]
    print(f"speed-up 1 → 2 loky workers: {one / two:.2f}× (load average now {os.getloadavg()[0]:.1f})")
    if not args.skip_dask:
        print(f"dask / loky wall time (2 workers): {rows[2]['wall_s'] / two:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"max_iterations": args.max_iterations, "rows": rows,
                                               "speedup_2_workers": round(one / two, 3)}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
