"""Impressions a person can see: the independent validator's verdict on default syntheses.

Runs ``crowdgen.synthesis.synthesize`` with default settings on ``--faces`` random faces
(``crowdgen.face.sampling.random_face``, seeds from ``--first-seed``; the tuning faces were
201–203, so the default 301… are faces the settings were not tuned on) × the 8 types, plus
``--multi`` two-type targets per face, writes every result record, and grades them with the
in-project validator (:mod:`crowdgen.validation`, never used by the search). Prints, per
expression mode: the share of runs whose target change ranks first of the 8, the mean target
change (validator SD units) overall and per type, identity distance, runs reported
``reached: false``, results equal to the input, and the median time per face; and the
optimizer's own agreed change beside the validator's.

Usage: python benchmarks/bench_impressions.py [--faces 6] [--expression both] [--jobs 2] [--out DIR]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed

from crowdgen.face import load_face_model
from crowdgen.face.sampling import random_face, seed_from
from crowdgen.impression import IMPRESSION_TYPES
from crowdgen.synthesis import SynthesisConfig, synthesize
from crowdgen.validation import validate_records
from crowdgen.validation.records import summarise

MULTI_TARGETS = (("hostile", "smart"), ("friendly", "confident"), ("humorous", "smart"), ("silly", "friendly"),
                 ("boring", "unconfident"), ("confident", "hostile"))


def run_one(face_seed: int, targets: tuple[str, ...], expression: str, max_iterations: int, out: str,
            lam: float = 0.5, overrides: dict | None = None) -> str:
    """Synthesize one face toward ``targets`` and write its record; returns the record path."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch  # noqa: PLC0415 - one thread per worker process

    torch.set_num_threads(1)
    model = load_face_model()
    face = random_face(model, face_seed)
    seed = seed_from("bench_impressions", face_seed, "+".join(targets))
    result = synthesize(face, "+".join(targets), lam=lam, seed=seed, expression=expression,
                        config=SynthesisConfig(max_iterations=max_iterations, **(overrides or {})))
    record = result.to_json()
    record["name"] = f"face{face_seed}-{'+'.join(targets)}"
    path = Path(out) / f"{record['name']}.json"
    path.write_text(json.dumps(record) + "\n")
    return str(path)


def summary_of(paths: list[str]) -> dict:
    results = validate_records(paths)
    records = [json.loads(Path(p).read_text()) for p in paths]
    changes = np.array([[r["change"][t] for t in IMPRESSION_TYPES] for r in results])
    single = [i for i, r in enumerate(records) if len(r["impressions"]) == 1]
    multi = [i for i, r in enumerate(records) if len(r["impressions"]) > 1]
    s = summarise(changes[single], [list(records[i]["impressions"]) for i in single]) if single else {}
    own = [records[i]["levels"][t]["change"] for i in single for t in records[i]["impressions"]]
    unchanged = [r for r in records if r.get("unchanged")]

    def over_single(key, reduce):
        return float(reduce([records[i][key] for i in single])) if single else None

    out = {
        "runs": len(single),
        "validator": s,
        "optimizer_mean_agreed_change": float(np.mean(own)) if own else None,
        "reached": sum(bool(records[i]["reached"]) for i in single),
        "unchanged": len(unchanged),
        "unchanged_without_reached_false": sum(bool(r["reached"]) for r in unchanged),
        "identity_distance_mean": over_single("identity_distance", np.mean),
        "identity_distance_max": over_single("identity_distance", np.max),
        "seconds_median": over_single("seconds", np.median),
        "per_run": [{"name": records[i].get("name"), "validator_change": results[i]["target_change"],
                     "validator_rank": results[i]["target_rank"],
                     "optimizer_change": {t: records[i]["levels"][t]["change"] for t in records[i]["impressions"]},
                     "reached": records[i]["reached"], "expression": records[i].get("expression", {}),
                     "identity_distance": records[i]["identity_distance"], "seconds": records[i]["seconds"]}
                    for i in range(len(records))],
    }
    if multi:
        both = [all(results[i]["target_change"][t] >= 0.5 for t in records[i]["impressions"]) for i in multi]
        out["multi"] = {"runs": len(multi), "share_both_rise_0.5": float(np.mean(both)),
                        "reached": sum(bool(records[i]["reached"]) for i in multi),
                        "seconds_median": float(np.median([records[i]["seconds"] for i in multi]))}
    return out


def print_summary(mode: str, s: dict) -> None:
    v = s["validator"]
    print(f"\n== expression = {mode!r}: {s['runs']} single-type runs ==")
    if s["runs"]:
        print_single(s, v)
    if "multi" in s:
        m = s["multi"]
        print(f"two-type targets: both rose ≥ 0.5 validator SD in {m['share_both_rise_0.5']:.0%} of {m['runs']} "
              f"(reached {m['reached']}/{m['runs']}; median {m['seconds_median']:.1f} s per face)")


def print_single(s: dict, v: dict) -> None:
    print(f"target ranked first of 8 (validator): {v['share_target_first']:.0%}   target rose: "
          f"{v['share_target_rose']:.0%}   mean target change: {v['mean_target_change']:+.2f} validator SD")
    print(f"optimizer's own agreed change: {s['optimizer_mean_agreed_change']:+.2f} population SD; "
          f"reached its level: {s['reached']}/{s['runs']}")
    print("per type (validator mean change, share first): " + ", ".join(
        f"{t} {d['mean_change']:+.2f} {d['share_first']:.0%}" for t, d in v["per_type"].items()))
    print(f"identity distance mean {s['identity_distance_mean']:.3f}, max {s['identity_distance_max']:.3f}; "
          f"results equal to the input: {s['unchanged']} ({s['unchanged_without_reached_false']} without "
          f"reached: false); median {s['seconds_median']:.1f} s per face")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, default=6)
    ap.add_argument("--first-seed", type=int, default=301)
    ap.add_argument("--types", default=",".join(IMPRESSION_TYPES))
    ap.add_argument("--multi", type=int, default=2, help="two-type targets per face")
    ap.add_argument("--expression", choices=("resting", "none", "both"), default="both")
    ap.add_argument("--max-iterations", type=int, default=SynthesisConfig().max_iterations)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--lam", type=float, default=0.5, help="λ (default: the default)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a SynthesisConfig field (for tuning studies), e.g. --set views=3")
    ap.add_argument("--out", type=Path, default=None, help="folder for the records and the summary JSON")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_impressions-"))
    out.mkdir(parents=True, exist_ok=True)
    seeds = list(range(args.first_seed, args.first_seed + args.faces))
    types = [t.strip() for t in args.types.split(",") if t.strip()]
    unknown = [t for t in types if t not in IMPRESSION_TYPES]
    if unknown:
        ap.error(f"--types: unknown type(s) {', '.join(unknown)}; choose from {', '.join(IMPRESSION_TYPES)}")
    targets = [(t,) for t in types]
    modes = ("resting", "none") if args.expression == "both" else (args.expression,)
    overrides = {}
    for item in args.set:
        name, sep, value = item.partition("=")
        if not sep or not hasattr(SynthesisConfig(), name):
            ap.error(f"--set {item!r}: expected FIELD=VALUE with a SynthesisConfig field")
        if name == "max_iterations":
            ap.error("--set max_iterations: use --max-iterations")
        default = getattr(SynthesisConfig(), name)
        overrides[name] = None if value == "none" else type(default if default is not None else 0.0)(value)
    if not targets and not args.multi:
        ap.error("nothing to run: --types is empty and --multi is 0")
    summaries = {}
    for mode in modes:
        folder = out / mode
        folder.mkdir(exist_ok=True)
        tasks = [(s, tg) for s in seeds for tg in targets]
        tasks += [(s, MULTI_TARGETS[(s + k) % len(MULTI_TARGETS)]) for s in seeds for k in range(args.multi)]
        t0 = time.perf_counter()
        paths = Parallel(n_jobs=args.jobs, verbose=5)(
            delayed(run_one)(s, tg, mode, args.max_iterations, str(folder), args.lam, overrides) for s, tg in tasks)
        print(f"{len(tasks)} syntheses in {time.perf_counter() - t0:.0f} s ({args.jobs} processes)", file=sys.stderr)
        summaries[mode] = summary_of(paths)
        print_summary(mode, summaries[mode])
    (out / "summary.json").write_text(json.dumps(summaries, indent=1) + "\n")
    print(f"\nrecords and summary.json in {out}")


if __name__ == "__main__":
    main()
