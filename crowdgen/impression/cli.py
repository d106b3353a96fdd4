"""``crowdgen impressions ...`` sub-commands: train, evaluate, score, compare, validate."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from crowdgen.errors import ImageError
from crowdgen.validation import cli as validation_cli

FEATURE_SET_CHOICES = ("both", "descriptor", "geometry")


def register(subparsers) -> None:
    """Add the ``impressions`` command group."""
    group = subparsers.add_parser("impressions", help="train, evaluate and apply face-impression models",
                                  description="Personality-impression models fitted on One Million "
                                              "Impressions (CC BY-NC-SA 4.0).")
    sub = group.add_subparsers(dest="impressions_command", metavar="SUBCOMMAND")
    sub.required = True

    p = sub.add_parser("train", help="fit a model on an OMI-style data folder")
    p.add_argument("--data", required=True, type=Path, help="folder with attribute_means.csv and images/")
    p.add_argument("--out", required=True, type=Path, help="model file to write (.npz)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--feature-set", choices=FEATURE_SET_CHOICES, default="both")
    p.add_argument("--head", choices=("ridge", "logistic"), default="ridge")
    p.add_argument("--cv", type=int, default=5, metavar="K", help="CV folds recorded in the metadata (0: none)")
    p.add_argument("--cache-dir", type=Path, default=None, help="feature cache folder")
    p.set_defaults(func=_train)

    p = sub.add_parser("evaluate", help="accuracy and Pearson r per impression type")
    p.add_argument("--data", required=True, type=Path)
    p.add_argument("--model", type=Path, default=None, help="model file (default: the shipped model)")
    p.add_argument("--cv", type=int, default=None, metavar="K",
                   help="refit K-fold cross-validation on --data instead of applying a model")
    p.add_argument("--feature-set", choices=FEATURE_SET_CHOICES, default="both", help="with --cv")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument("--cache-dir", type=Path, default=None)
    p.set_defaults(func=_evaluate)

    p = sub.add_parser("score", help="impression probabilities (and predicted gender, age) of face images")
    p.add_argument("images", nargs="+", type=Path, metavar="IMAGE")
    p.add_argument("--model", type=Path, default=None)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_score)

    p = sub.add_parser("compare", help="CV table of LM-R (geometry), CNN-R (descriptor) and both")
    p.add_argument("--data", required=True, type=Path)
    p.add_argument("--cv", type=int, default=5, metavar="K")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.add_argument("--cache-dir", type=Path, default=None)
    p.set_defaults(func=_compare)

    validation_cli.register(sub)


def _model(path):
    from crowdgen.impression import ImpressionModel, load_default_model  # noqa: PLC0415
    return load_default_model() if path is None else ImpressionModel.load(path)


def _progress() -> bool:
    return sys.stderr.isatty()


def _print_table(rows: dict[str, dict]) -> None:
    """rows: label -> metrics dict; one block of accuracy / r columns per label."""
    from crowdgen.impression.labels import IMPRESSION_TYPES  # noqa: PLC0415
    labels = list(rows)
    print(f"{'type':<12}" + "".join(f"{lab + ' acc':>14}{lab + ' r':>12}" for lab in labels) + f"{'n':>6}")
    for t in IMPRESSION_TYPES:
        cells = "".join(f"{rows[lab]['types'][t]['accuracy']:>14.3f}{rows[lab]['types'][t]['r']:>12.3f}"
                        for lab in labels)
        print(f"{t:<12}{cells}{rows[labels[0]]['types'][t]['n']:>6}")
    print(f"{'mean':<12}" + "".join(f"{rows[lab]['mean_accuracy']:>14.3f}{rows[lab]['mean_r']:>12.3f}"
                                    for lab in labels))


def _train(args: argparse.Namespace) -> int:
    from crowdgen.impression.train import load_dataset, train  # noqa: PLC0415
    ds = load_dataset(args.data, args.cache_dir, _progress())
    model = train(ds, seed=args.seed, feature_set=args.feature_set, head=args.head, cv=args.cv)
    model.save(args.out)
    cv = model.meta.get("cv")
    summary = f"; {cv['k']}-fold CV mean accuracy {cv['mean_accuracy']:.3f}, mean r {cv['mean_r']:.3f}" if cv else ""
    print(f"wrote {args.out} ({len(ds.hashes)} faces, {len(ds.failed)} without a face{summary})")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from crowdgen.impression.train import cross_validate, evaluate, load_dataset, training_overlap  # noqa: PLC0415
    ds = load_dataset(args.data, args.cache_dir, _progress())
    if args.cv is not None:
        result = cross_validate(ds, args.cv, args.feature_set, args.seed)
        label = f"{args.cv}-fold CV"
    else:
        model = _model(args.model)
        result = evaluate(model, ds)
        overlap = training_overlap(model, ds)
        if overlap:
            print(f"crowdgen: warning: {overlap} of {len(ds.hashes)} faces were used to fit this model; "
                  "these are not held-out scores", file=sys.stderr)
        label = "test"
    if ds.failed:
        print(f"crowdgen: warning: {len(ds.failed)} images skipped (no face or unreadable)", file=sys.stderr)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        _print_table({label: result})
    return 0


def _score(args: argparse.Namespace) -> int:
    from crowdgen.impression.features import extract_features, load_image  # noqa: PLC0415
    model = _model(args.model)
    results, failed = [], 0
    for path in args.images:
        try:
            feats = extract_features(load_image(path), path=str(path))
        except ImageError as exc:
            failed += 1
            print(f"crowdgen: error: {exc.format()}", file=sys.stderr)
            continue
        attrs = model.predict_attributes(feats)
        results.append({"image": str(path), "probability": model.probability(feats),
                        "gender": attrs["gender"], "age": attrs["age"]})
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for res in results:
            probs = "  ".join(f"{t} {p:.2f}" for t, p in res["probability"].items())
            print(f"{res['image']}: {probs}  | gender {res['gender']:.0f} age {res['age']:.0f} (OMI 0-100)")
    if failed:
        print(f"crowdgen: {failed} of {len(args.images)} images could not be scored", file=sys.stderr)
        return 2
    return 0


def _compare(args: argparse.Namespace) -> int:
    from crowdgen.impression.model import FEATURE_SET_LABELS  # noqa: PLC0415
    from crowdgen.impression.train import compare, load_dataset  # noqa: PLC0415
    ds = load_dataset(args.data, args.cache_dir, _progress())
    result = compare(ds, args.cv, args.seed)
    if args.json:
        print(json.dumps({FEATURE_SET_LABELS[k]: v for k, v in result.items()}, indent=2))
    else:
        print(f"{args.cv}-fold CV on {len(ds.hashes)} faces (seed {args.seed})")
        _print_table({FEATURE_SET_LABELS[k]: v for k, v in result.items()})
    return 0
