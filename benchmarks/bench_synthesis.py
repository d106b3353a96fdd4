"""Synthesis benchmark: 8 types × 5 base faces, data-driven sampler vs the paper's baseline.

Prints the median wall time per face and iterations to stop, the ratio of
iterations (and seconds) the data-driven sampler needs to reach the baseline's
final cost, where the time goes, and writes a cost-vs-iteration plot.

Usage: .venv/bin/python benchmarks/bench_synthesis.py [--faces 5] [--budget 150] [--plot docs/img/cost_curves.png]
Targets (2-core CPU): median ≤ 10 s per face; data-driven reaches the baseline's
final cost in ≤ 50% of the baseline's iterations.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

BASES = [
    dict(gender=1.0, age=0.6, african=0.0, asian=0.0, caucasian=1.0),
    dict(gender=0.0, age=0.55, african=0.0, asian=1.0, caucasian=0.0),
    dict(gender=1.0, age=0.75, african=1.0, asian=0.0, caucasian=0.0),
    dict(gender=0.0, age=0.85, african=0.2, asian=0.1, caucasian=0.7),
    dict(gender=1.0, age=0.5, african=0.0, asian=0.6, caucasian=0.4),
]


#: where an evaluation's time goes (FaceEvaluator.timings)
STAGES = ("decode_s", "render_s", "descriptor_s", "features_s", "sampler_s")


def best_so_far(result) -> np.ndarray:
    """Lowest cost seen up to each iteration (including the start)."""
    start = result.details["start_cost"]
    return np.minimum.accumulate(np.r_[start, result.cost_trace])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--faces", type=int, default=5)
    parser.add_argument("--budget", type=int, default=150, help="iterations for the baseline (same cost)")
    parser.add_argument("--plot", default="docs/img/cost_curves.png")
    parser.add_argument("--json", default=None, help="also write the raw figures here")
    args = parser.parse_args()

    from crowdgen.face import Face, Macro
    from crowdgen.impression import IMPRESSION_TYPES
    from crowdgen.synthesis import SynthesisConfig, synthesize
    from crowdgen.synthesis.optimizer import should_stop

    default = SynthesisConfig()

    rows = []
    t_all = time.perf_counter()
    for f, macro in enumerate(BASES[: args.faces]):
        face = Face(Macro(**macro))
        for k, impression in enumerate(IMPRESSION_TYPES):
            seed = 1000 * f + k
            # both samplers run the full budget; where the data-driven one would have stopped
            # follows from its trace (the stop rule does not change the chain)
            dd = synthesize(face, impression, seed=seed, config=SynthesisConfig(
                max_iterations=args.budget, min_iterations=args.budget))
            stop_at = next((i for i in range(len(dd.cost_trace)) if should_stop(dd.cost_trace[: i + 1], i, default)),
                           len(dd.cost_trace) - 1)
            setup = dd.seconds - sum(dd.details["timings"][k] for k in STAGES)
            dd_stop_seconds = setup + (dd.seconds - setup) * (stop_at + 1) / dd.iterations
            base = synthesize(face, impression, seed=seed, config=SynthesisConfig(
                max_iterations=args.budget, sampler="baseline", min_iterations=args.budget))
            b_dd, b_base = best_so_far(dd), best_so_far(base)
            target = b_base[-1]
            reached = np.flatnonzero(b_dd <= target + 1e-12)
            it_dd = int(reached[0]) if reached.size else None
            it_base = int(np.flatnonzero(b_base <= target + 1e-12)[0])
            per_it = dd.seconds / max(dd.iterations, 1)
            rows.append({
                "face": f, "type": impression, "dd_seconds": dd_stop_seconds, "dd_iterations": stop_at + 1,
                "dd_cost": float(b_dd[stop_at + 1]), "dd_full_cost": float(b_dd[-1]), "base_cost": float(target), "it_dd_to_base": it_dd,
                "it_base": it_base, "base_iterations": base.iterations, "base_seconds": base.seconds,
                "sec_dd_to_base": None if it_dd is None else it_dd * per_it,
                "p_before": dd.scores_before[impression], "p_after": dd.scores_after[impression],
                "identity": dd.identity_distance, "timings": dd.details["timings"],
                "curve_dd": b_dd.tolist(), "curve_base": b_base.tolist(),
            })
            print(f"face {f} {impression:12s} dd {dd_stop_seconds:5.1f}s {stop_at + 1:3d} it  p {dd.scores_before[impression]:.2f}"
                  f"→{dd.scores_after[impression]:.2f}  id {dd.identity_distance:.2f} | baseline cost {target:.3f} "
                  f"reached by dd at it {it_dd} (baseline needed {it_base})", flush=True)

    secs = np.array([r["dd_seconds"] for r in rows])
    iters = np.array([r["dd_iterations"] for r in rows])
    # runs where the baseline never improved on the input say nothing about speed: left out
    live = [r for r in rows if r["it_base"] > 0]
    ratios = np.array([(r["it_dd_to_base"] if r["it_dd_to_base"] is not None else np.inf) / r["it_base"]
                       for r in live])
    budget_ratios = np.array([(r["it_dd_to_base"] if r["it_dd_to_base"] is not None else np.inf)
                              / r["base_iterations"] for r in rows])
    sec_ratios = np.array([(r["sec_dd_to_base"] if r["sec_dd_to_base"] is not None else np.inf)
                           / max(r["base_seconds"] * r["it_base"] / max(r["base_iterations"], 1), 1e-9) for r in live])
    timing = {k: float(np.sum([r["timings"][k] for r in rows])) for k in STAGES}
    total = sum(timing.values())
    print("\n=== synthesis benchmark ===")
    print(f"runs: {len(rows)} ({args.faces} faces × 8 types), budget {args.budget}, wall {time.perf_counter() - t_all:.0f} s")
    print(f"data-driven: median {np.median(secs):.1f} s per face (target ≤ 10), median {np.median(iters):.0f} iterations to stop")
    print(f"iterations the data-driven sampler needs to reach the baseline's final cost, over the baseline's "
          f"{args.budget} iterations: median {np.median(budget_ratios):.2f} (target ≤ 0.5); reached in "
          f"{np.isfinite(budget_ratios).sum()}/{len(rows)} runs")
    print(f"  over the iterations the baseline itself needed to first reach that cost: median {np.median(ratios):.2f} "
          f"({len(live)} runs where the baseline improved on the input; reached in {np.isfinite(ratios).sum()})")
    print(f"  seconds, same comparison: median {np.median(sec_ratios):.2f}")
    print(f"final best cost at the same budget, mean: data-driven {np.mean([r['dd_full_cost'] for r in rows]):.3f}, "
          f"baseline {np.mean([r['base_cost'] for r in rows]):.3f}")
    print(f"mean target-type probability (CG-relative): before {np.mean([r['p_before'] for r in rows]):.3f}, "
          f"after {np.mean([r['p_after'] for r in rows]):.3f}; mean identity distance {np.mean([r['identity'] for r in rows]):.3f}")
    print("time per evaluation: " + ", ".join(f"{k[:-2]} {1000 * v / sum(r['timings']['evaluations'] for r in rows):.1f} ms"
                                             for k, v in timing.items()))
    print("share of the evaluation time: " + ", ".join(f"{k[:-2]} {100 * v / total:.0f}%" for k, v in timing.items()))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 4.2))
        for r in rows:
            ax.plot(r["curve_dd"], color="tab:blue", alpha=0.25, lw=1)
            ax.plot(r["curve_base"], color="tab:orange", alpha=0.25, lw=1)
        width = max(len(r["curve_base"]) for r in rows)

        def mean_curve(key):
            padded = [np.r_[r[key], np.full(width - len(r[key]), r[key][-1])] for r in rows]
            return np.mean(padded, axis=0)

        ax.plot(mean_curve("curve_dd"), color="tab:blue", lw=2.5, label="data-driven (mean)")
        ax.plot(mean_curve("curve_base"), color="tab:orange", lw=2.5, label="baseline (mean)")
        ax.set_xlabel("iteration")
        ax.set_ylabel("best cost so far")
        ax.set_title(f"{len(rows)} runs: 8 types × {args.faces} faces")
        ax.legend()
        fig.tight_layout()
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=110)
        print(f"plot: {args.plot}")


if __name__ == "__main__":
    main()
