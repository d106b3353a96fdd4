"""CLI: ``crowdgen face synth`` and ``crowdgen edits add|stats``."""
from __future__ import annotations

import json
import math
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from crowdgen.errors import CrowdgenError, ValueRangeError, check_seed
from crowdgen.export.gltf import expression_glb_bytes
from crowdgen.export.outdir import claim_output_dir, publish_staged
from crowdgen.face.expressions import EXPRESSION_MODES, channel_deltas
from crowdgen.face.macro import Macro
from crowdgen.impression.strength import DEFAULT_STRENGTH, parse_strength
from crowdgen.mesh.face import part_sources
from crowdgen.mesh.part import METRES_PER_UNIT
from crowdgen.recipe.schema import LAMBDA_RANGE


def _locked(text: str | None) -> dict[str, float]:
    if not text:
        return {}
    out = {}
    for item in text.split(","):
        if not item.strip():
            continue
        if "=" not in item:
            raise CrowdgenError(f"expected NAME=BETA, got {item.strip()!r}", where="--lock",
                                hint="for example --lock mouth-angles-up=0.4,chin-width-incr=0.2")
        name, value = item.split("=", 1)
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise ValueRangeError(f"β of {name.strip()!r} must be a number, got {value!r}", where="--lock") from None
    return out


def _macro(text: str) -> dict[str, float]:
    from crowdgen.face.macro import Macro

    values = {}
    for item in text.split(","):
        if not item.strip():
            continue
        if "=" not in item:
            raise CrowdgenError(f"expected NAME=VALUE, got {item.strip()!r}", where="--macro",
                                hint="for example --macro gender=1,age=0.6,caucasian=1,african=0,asian=0")
        name, value = (x.strip() for x in item.split("=", 1))
        try:
            values[name] = float(value)
        except ValueError:
            raise ValueRangeError(f"macro {name!r} must be a number, got {value!r}", where="--macro") from None
    Macro.from_dict(values)  # validates names and ranges
    return values


def write_synthesis_outputs(result, out: Path, stem: str = "face", force: bool = False) -> list[Path]:
    """JSON result, front/¾ PNGs, GLB and USDA of a synthesized face, written whole or not at all
    (into a new, empty or earlier crowdgen output folder: :mod:`crowdgen.export.outdir`)."""
    with claim_output_dir(out, force=force) as folder:
        return _write_synthesis(result, folder, stem)


def _write_synthesis(result, folder, stem: str) -> list[Path]:
    from PIL import Image

    from crowdgen.export import export_glb, face_parts
    from crowdgen.face import load_face_model

    model = load_face_model()
    staging = Path(tempfile.mkdtemp(prefix=".staging-", dir=folder.path))
    try:
        for view, image in result.renders.items():
            Image.fromarray(image).save(staging / f"{view}.png")
        parts = face_parts(model, result.vertices, result.texture, appearance=result.appearance)
        if result.expression:
            glb = expression_glb_bytes(parts, stem, expression_targets(model, result), list(result.expression),
                                       list(result.expression.values()))
            (staging / f"{stem}.glb").write_bytes(glb)
        else:
            export_glb(parts, staging / f"{stem}.glb", name_prefix=stem)
        _write_usd(parts, staging / f"{stem}.usda", stem, result)
        record = result.to_json()
        (staging / f"{stem}.json").write_text(json.dumps(record, indent=1) + "\n")
        return publish_staged(folder, staging, {"command": "face synth", "stem": stem})
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def expression_targets(model, result) -> dict[str, np.ndarray]:
    """Per head part, the (C, k, 3) metre offsets of the result's resting-expression channels."""
    macro = result.input_face.macro if result.input_face is not None else Macro()
    deltas = channel_deltas(model, result.expression, macro)
    return {name: deltas[:, src] * METRES_PER_UNIT for name, src in part_sources(model).items()}


def _write_usd(parts, path: Path, name: str, result) -> None:
    from crowdgen.export.usd import write_face_usd

    custom = {
        "crowdgen:impressions": result.impressions,
        "crowdgen:strength": result.details["strength"]["label"],
        "crowdgen:reached": result.reached,
        "crowdgen:levels": result.details["levels"],
        "crowdgen:expression": result.expression,
        "crowdgen:seed": result.seed,
        "crowdgen:lambda": result.lam,
        "crowdgen:scores": result.scores_after,
        "crowdgen:identityDistance": result.identity_distance,
        "crowdgen:theta": f"{name}.json",
    }
    write_face_usd(parts, path, name, custom)


def reached_line(details: dict) -> str:
    """One line: the level asked for each target and the change the scorers agreed on."""
    parts = [f"{t} {v['change']:+.2f} of {v['needed']:+.2f} SD {'reached' if v['reached'] else 'NOT reached'}"
             for t, v in details["levels"].items()]
    return f"strength {details['strength']['label']}: " + "; ".join(parts)


def shortfall_line(details: dict) -> str:
    short = [f"{t} by {s:.2f} SD" for t, s in details["shortfall"].items() if s > 0]
    return f"reached: false: the level was not reached ({', '.join(short)})"


def cmd_face_synth(args) -> int:
    from crowdgen.face.sampling import random_face
    from crowdgen.synthesis import SynthesisConfig, parse_impressions, synthesize

    seed = check_seed(args.seed, "--seed")  # validate everything before any heavy work
    weights = parse_impressions(args.impression, args.weights, where="--impression")
    locked = _locked(args.lock)
    if not (math.isfinite(args.lam) and 0 <= args.lam <= LAMBDA_RANGE[1]):
        raise ValueRangeError(f"must be in [0, {LAMBDA_RANGE[1]:g}], got {args.lam}", where="--lambda")
    config = SynthesisConfig(max_iterations=args.max_iterations, sampler=args.sampler,
                             photo_directions=args.photo_directions)
    if args.input and args.macro:
        raise CrowdgenError("give either --input or --macro, not both")
    if args.input:
        face = args.input
    else:
        from crowdgen.face import load_face_model

        macro = _macro(args.macro) if args.macro else {}
        face = random_face(load_face_model(), seed, **macro)

    def progress(i, cost):
        if not args.quiet and i % 10 == 0:
            print(f"[synth] iteration {i:4d}  cost {cost:.4f}", file=sys.stderr)

    strength = parse_strength(args.strength, where="--strength")
    result = synthesize(face, weights, lam=args.lam, seed=seed, locked=locked, config=config,
                        strength=strength, expression=args.expression, progress=progress)
    for path in write_synthesis_outputs(result, args.out, force=args.force):
        print(path)
    before, after = result.details["levels_before"], result.details["levels_after"]
    levels = ", ".join(f"{t} {before[t]:+.2f} → {after[t]:+.2f}" for t in weights)
    print(f"[synth] {result.iterations} iterations, {result.seconds:.1f} s; level (population SD) {levels}; "
          f"identity distance {result.identity_distance:.3f}", file=sys.stderr)
    print(f"[synth] {reached_line(result.details)}", file=sys.stderr)
    if not result.reached:
        print(f"crowdgen: warning: {shortfall_line(result.details)}; try another --seed, a larger "
              "--max-iterations, a smaller --lambda or a lower --strength", file=sys.stderr)
    if result.details.get("unchanged"):
        print("crowdgen: warning: no edit lowered the cost: the result is the input face, unchanged "
              f"(its {'+'.join(weights)} level stays {', '.join(f'{after[t]:+.2f}' for t in weights)} SD); "
              "try another --seed, a larger --max-iterations or a smaller --lambda", file=sys.stderr)
    moves = result.details["moves"]
    print(f"[synth] priors: {result.details['priors']}; proposals: {moves['region']} Region-Move, "
          f"{moves['prior']} Prior-Move, {moves['expression']} Expression-Move", file=sys.stderr)
    return 0


def cmd_edits_add(args) -> int:
    from crowdgen.face import load_face_model
    from crowdgen.synthesis.api import resolve_input
    from crowdgen.synthesis.edits import EditRecord, append_edits
    from crowdgen.synthesis.targets import impression_word

    model = load_face_model()
    impression = impression_word(args.impression, where="--impression")
    base, _ = resolve_input(model, args.base)
    edited, _ = resolve_input(model, args.edited)
    if np.allclose(base, edited):
        raise CrowdgenError("the edited face equals the base face: nothing to record", where=str(args.edited))
    record = EditRecord(impression, base, edited, args.author, "artist", args.note or "")
    total = append_edits(args.dataset, [record], model.theta_size, model.n_components)
    print(f"recorded 1 {impression} edit by {args.author}; {args.dataset} now holds {total} edits")
    return 0


def cmd_edits_stats(args) -> int:
    from crowdgen.face import REGIONS, load_face_model
    from crowdgen.impression import IMPRESSION_TYPES
    from crowdgen.synthesis.edits import edit_statistics, read_edits

    model = load_face_model()
    _, records = read_edits(args.dataset, model.theta_size)
    stats = edit_statistics(records, model.n_components, IMPRESSION_TYPES)
    print(f"{'type':12s} {'edits':>5s}  " + " ".join(f"{r[:8]:>8s}" for r in REGIONS))
    for t in IMPRESSION_TYPES:
        print(f"{t:12s} {stats.counts[t]:5d}  " + " ".join(f"{p:8.3f}" for p in stats.region_probabilities[t]))
    return 0


def register(sub) -> None:
    from crowdgen.synthesis.edits import DEFAULT_EDITS

    synth = sub.groups["face"].add_parser("synth", help="optimise a face toward target impressions")
    synth.add_argument("--impression", required=True, help="one or more types joined by '+', e.g. hostile+smart")
    synth.add_argument("--weights", default=None, help="TYPE=WEIGHT,… (normalised to sum 1)")
    synth.add_argument("--input", default=None, help="face JSON (from face random / synth / reconstruct)")
    synth.add_argument("--macro", default=None,
                       help="base face from macro values, e.g. gender=1,age=0.6 (others random from --seed)")
    synth.add_argument("--seed", type=int, default=0)
    synth.add_argument("--lambda", dest="lam", type=float, default=0.5, help="similarity weight λ (default 0.5)")
    synth.add_argument("--lock", default=None, help="NAME=BETA,…: attributes the optimiser must keep")
    synth.add_argument("--max-iterations", type=int, default=150)
    synth.add_argument("--strength", default=DEFAULT_STRENGTH,
                       help="how strong: subtle, clear (default), strong, population SDs above the input "
                            "(e.g. 1.2) or a percentile (p90)")
    synth.add_argument("--expression", choices=EXPRESSION_MODES, default="resting",
                       help="resting (default): the search may also set a mild resting expression, "
                            "exported as its own blend shapes; none: identity edits only")
    synth.add_argument("--sampler", choices=("data-driven", "baseline"), default="data-driven")
    synth.add_argument("--photo-directions", action="store_true",
                       help="Region-Move may also age the skin and, for men, add or take away beard shadow "
                            "(the named photo skin directions; off by default)")
    synth.add_argument("--out", required=True)
    synth.add_argument("--quiet", action="store_true")
    synth.add_argument("--force", action="store_true", help="write into a folder that holds no crowdgen output")
    synth.set_defaults(func=cmd_face_synth)

    edits = sub.add_parser("edits", help="the edits dataset behind Region-Move")
    edits_sub = edits.add_subparsers(dest="command", metavar="COMMAND", required=True)
    add = edits_sub.add_parser("add", help="record one edit (base face → edited face) for an impression")
    add.add_argument("--impression", required=True)
    add.add_argument("--base", required=True, help="face JSON before the edit")
    add.add_argument("--edited", required=True, help="face JSON after the edit")
    add.add_argument("--author", required=True)
    add.add_argument("--note", default=None)
    add.add_argument("--dataset", default=str(DEFAULT_EDITS), help="edits file (JSON Lines) to append to")
    add.set_defaults(func=cmd_edits_add)
    stats = edits_sub.add_parser("stats", help="print per-type region probabilities of a dataset")
    stats.add_argument("--dataset", default=str(DEFAULT_EDITS))
    stats.set_defaults(func=cmd_edits_stats)
