"""Crowd builds at scale: wall time, the main process's peak memory, file sizes per character,
stage open times (payloads unloaded / loaded) and USD validation, per crowd size.

    .venv/bin/python benchmarks/bench_crowd_scale.py [--sizes 24 200] [--job preview|synthesis]
        [--max-iterations 30] [--jobs 2] [--usd-mode mesh|blendshapes|both] [--no-glb] [--json out.json]

Each size is built by ``crowdgen build`` in a fresh process (so its peak RSS is that build's alone),
from an empty character cache, on the plaza scene (``plaza: N men, …``, six groups). The preview job
(``--job preview``) places seeded faces without optimising them, so what is measured is the crowd
pipeline itself (bodies, LODs, rig, clips, layers, glTF, report); ``--job synthesis`` runs the real
search with ``--max-iterations``. ``--no-glb`` skips the .glb files (a 10,000-character build's would
take ~59 GB beside its ~29 GB of USD). Figures are printed, not asserted.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GROUPS = ("hostile men", "friendly women", "smart old men", "confident men", "silly boys", "unconfident girls")


def recipe_text(n: int) -> str:
    """A plaza recipe of ``n`` characters in six groups (the first groups take the remainder)."""
    counts = [n // len(GROUPS) + (k < n % len(GROUPS)) for k in range(len(GROUPS))]
    return "plaza: " + ", ".join(f"{c} {g}" for c, g in zip(counts, GROUPS) if c)


def build_once(n: int, job: str, mode: str, args, tmp: Path) -> dict:
    """One build in a child process: its wall time, its main process's and workers' peak RSS (from
    its build.json), its files, its stage's open times and validation."""
    out, cache = tmp / f"out-{n}-{mode}", tmp / f"cache-{n}-{mode}"
    cmd = [sys.executable, "-m", "crowdgen.cli.main", "build", recipe_text(n), "--out", str(out), "--jobs",
           str(args.jobs), "--format", "usdc", "--usd-mode", mode, "--cache", str(cache), "--job", job,
           "--max-iterations", str(args.max_iterations)] + (["--no-glb"] if args.no_glb else [])
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    log, _ = proc.communicate()
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"build of {n} failed:\n{log[-3000:]}")
    manifest = json.loads((out / "build.json").read_text())
    # seconds per face of this build's own jobs (report.md's time line): the issue bounds the run by
    # 1.2 × n × median ÷ jobs
    found = re.search(r"seconds per computed character \(\d+\): median ([0-9.]+)",
                      (out / "report.md").read_text(encoding="utf-8"))
    median = float(found.group(1)) if found else None
    return {"n": n, "mode": mode, "job": job, "glb": not args.no_glb, "wall_s": round(wall, 1),
            "face_median_s": round(median, 2) if median is not None else None,
            "run_bound_s": round(1.2 * n * median / args.jobs, 1) if median is not None else None,
            "main_peak_rss_mb": manifest["main_peak_rss_mb"], "worker_peak_rss_mb": manifest.get("worker_peak_rss_mb"),
            "assembly_peak_rss_mb": max(manifest["assembly"]["peak_rss_mb"].values(), default=None),
            "assembly_median_s": manifest["assembly"]["median_seconds"], "load_avg": round(os.getloadavg()[0], 1),
            "run_s": round(manifest["run_seconds"], 1),
            "export_s": round(manifest["export_seconds"], 1), **_files(out, n), **_open_times(out, n)}


def _files(out: Path, n: int) -> dict:
    def size(pattern: str) -> int:
        return sum(p.stat().st_size for p in out.glob(pattern) if p.is_file())

    usd = size("characters/*.usdc") + size("scene.usd*") + size("assets/*") + size("body.usdc") + size("textures/*")
    return {"usd_mb_per_char": round(usd / n / 1e6, 2), "glb_mb_per_char": round(size("glb/*.glb") / n / 1e6, 2),
            "scene_glb_mb": round(size("scene.glb") / 1e6, 1)}


def _open_times(out: Path, n: int) -> dict:
    """Stage open with payloads unloaded and loaded (in this process), and the validator's errors."""
    from pxr import Usd

    from crowdgen.export.usd_check import validate_usd

    stage_path = next(out.glob("scene.usd*"))
    t0 = time.perf_counter()
    stage = Usd.Stage.Open(str(stage_path), Usd.Stage.LoadNone)
    unloaded = time.perf_counter() - t0
    del stage
    t0 = time.perf_counter()
    stage = Usd.Stage.Open(str(stage_path), Usd.Stage.LoadAll)
    meshes = sum(1 for p in stage.Traverse() if p.GetTypeName() == "Mesh")
    loaded = time.perf_counter() - t0
    del stage
    t0 = time.perf_counter()
    errors = validate_usd(stage_path)
    return {"open_unloaded_s": round(unloaded, 3), "open_loaded_s": round(loaded, 2), "meshes": meshes,
            "validation_errors": len(errors), "validate_s": round(time.perf_counter() - t0, 1)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[24, 200])
    ap.add_argument("--job", choices=("preview", "synthesis"), default="preview")
    ap.add_argument("--max-iterations", type=int, default=30)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--usd-mode", choices=("mesh", "blendshapes", "both"), default="mesh")
    ap.add_argument("--no-glb", action="store_true", help="skip the .glb files (the stage only)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    modes = ("mesh", "blendshapes") if args.usd_mode == "both" else (args.usd_mode,)
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; job {args.job}", flush=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            for mode in modes:
                row = build_once(n, args.job, mode, args, Path(tmp))
                rows.append(row)
                for folder in Path(tmp).iterdir():  # a 1,000-character build is ~9 GB
                    shutil.rmtree(folder, ignore_errors=True)
                print(json.dumps(row), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
