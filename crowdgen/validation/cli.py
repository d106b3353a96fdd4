"""``crowdgen impressions validate``: grade synthesis / build results with the independent validator."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from crowdgen.impression.labels import IMPRESSION_TYPES
from crowdgen.validation.records import report, validate_records

SHORT = {"smart": "smart", "silly": "silly", "friendly": "frnd", "hostile": "host", "humorous": "humr",
         "boring": "bore", "confident": "conf", "unconfident": "unconf"}


def register(subparsers) -> None:
    """Add ``validate`` to the ``impressions`` sub-command group."""
    p = subparsers.add_parser("validate", help="grade synthesis or build results with the independent validator",
                              description="Re-render each result's face before and after and report the change "
                                          "of every impression type in validator SD units (docs/validation.md).")
    p.add_argument("folder", type=Path, metavar="RUN_OR_BUILD_DIR",
                   help="--out folder of `crowdgen face synth` or `crowdgen build` (or one record .json)")
    p.add_argument("--json", action="store_true", help="print the results and summary as JSON")
    p.set_defaults(func=run)


def format_report(rep: dict) -> str:
    """Plain-text table: one row per character, then the summary."""
    head = f"{'name':<24}{'target':<22}" + "".join(f"{SHORT[t]:>7}" for t in IMPRESSION_TYPES) + "  rank  rose"
    lines = [f"change after - before, in {rep['units']}", head]
    for r in rep["characters"]:
        tg = ",".join(r["target_rank"]) or "-"
        rank = ",".join(str(v) for v in r["target_rank"].values()) or "-"
        rose = ",".join("yes" if v else "no" for v in r["target_rose"].values()) or "-"
        cells = "".join(f"{r['change'][t]:>+7.2f}" for t in IMPRESSION_TYPES)
        lines.append(f"{r['name'][:23]:<24}{tg[:21]:<22}{cells}  {rank:>4}  {rose}")
    s = rep["summary"]
    if s["pairs"]:
        lines.append(f"{s['runs']} runs: target ranked first {s['share_target_first']:.0%}, rose "
                     f"{s['share_target_rose']:.0%}, mean target change {s['mean_target_change']:+.2f} SD")
        lines += [f"  {t:<12} {v['runs']:>3} runs  mean change {v['mean_change']:+.2f}  first {v['share_first']:.0%}"
                  for t, v in s["per_type"].items()]
    else:
        lines.append(f"{s['runs']} runs, none with a target impression")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    rep = report(validate_records([args.folder]))
    print(json.dumps(rep, indent=2) if args.json else format_report(rep))
    return 0
