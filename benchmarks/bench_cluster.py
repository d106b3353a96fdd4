"""Time a small preview build on local loky workers and on a separate-process Dask cluster.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_cluster.py [--characters 6] [--repeats 2]

Starts ``dask scheduler`` and two ``dask worker --nthreads 1`` processes (as docs/cluster.md
does by hand), then runs ``crowdgen build "office: N guards" --job preview`` as a fresh CLI process
with (a) ``--jobs 2`` and (b) ``--scheduler tcp://…``, each into a fresh cache, alternating,
and prints the wall time of each run and the job phase (``run_seconds`` of build.json). Loky
starts its workers in every build; the Dask workers stay up between builds, so the first Dask
build pays their imports and model load and the next ones do not.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def start(args, log: Path, env) -> subprocess.Popen:
    with open(log, "wb") as fh:
        return subprocess.Popen([sys.executable, "-m", *args], stdout=fh, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)


def build(tmp: Path, label: str, n: int, extra: list[str], env) -> tuple[float, float]:
    out, cache = tmp / f"out-{label}", tmp / f"cache-{label}"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "crowdgen.cli.main", "build", f"office: {n} guards", "--job", "preview",
                    "--out", str(out), "--cache", str(cache), "--no-glb", "--no-report", "--quiet", *extra],
                   check=True, env=env, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    return wall, json.loads((out / "build.json").read_text())["run_seconds"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--characters", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        procs = [start(["distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                        "--scheduler-file", str(tmp / "s.json")], tmp / "s.log", env)]
        try:
            while not (tmp / "s.json").exists():
                time.sleep(0.1)
            address = json.loads((tmp / "s.json").read_text())["address"]
            procs += [start(["distributed.cli.dask_worker", address, "--nthreads", "1", "--no-dashboard"],
                            tmp / f"w{i}.log", env) for i in range(2)]
            from distributed import Client

            with Client(address) as client:
                client.wait_for_workers(2, timeout=120)
            print(f"{args.characters}-character preview build, 2 workers, {os.cpu_count()} CPUs")
            print("run             wall s   job phase s")
            for r in range(args.repeats):
                for label, extra in (("loky --jobs 2", ["--jobs", "2"]), ("dask 2 workers", ["--scheduler", address])):
                    wall, run = build(tmp, f"{label.split()[0]}{r}", args.characters, extra, env)
                    print(f"{label:15s} {wall:6.1f}   {run:6.1f}")
        finally:
            for p in procs[::-1]:
                os.killpg(p.pid, signal.SIGTERM)
            for p in procs:
                p.wait(15)


if __name__ == "__main__":
    main()
