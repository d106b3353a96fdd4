"""CLI: ``crowdgen attributes list``, ``crowdgen face random``, ``crowdgen model build``."""
from __future__ import annotations

import json
import sys

from crowdgen.errors import check_seed


def _progress(message: str) -> None:
    print(f"[crowdgen] {message}", file=sys.stderr)


def cmd_attributes_list(args) -> int:
    from crowdgen.face import load_face_model

    from crowdgen.face.regions import region_index

    if args.region is not None:
        region_index(args.region)  # unknown region → error listing the valid ones
    model = load_face_model(progress=_progress)
    rows = [s for s in model.attributes if args.region is None or s.region == args.region]
    if args.json:
        print(json.dumps([{"name": s.name, "label": s.label, "region": s.region, "kind": s.kind,
                           "direction": s.direction} for s in rows], indent=1))
        return 0
    print(f"{'name':38s} {'region':13s} {'kind':9s} dir  label")
    for s in rows:
        print(f"{s.name:38s} {s.region:13s} {s.kind:9s} {s.direction:4s} {s.label}")
    print(f"\n{len(rows)} attributes", file=sys.stderr)
    return 0


def cmd_model_build(args) -> int:
    from crowdgen.face import load_face_model
    from crowdgen.face.model import default_model_path

    model = load_face_model(progress=_progress)
    print(f"face model: {default_model_path()} ({model.meta['n_vertices']} vertices, "
          f"{len(model.attributes)} attributes, θ of {model.theta_size})")
    return 0


def cmd_face_random(args) -> int:
    from crowdgen.face import load_face_model
    from crowdgen.export.bundle import write_face_outputs
    from crowdgen.face.sampling import random_face

    model = load_face_model(progress=_progress)
    face = random_face(model, check_seed(args.seed, "--seed"))
    written = write_face_outputs(model, face, args.out, seed=args.seed, resolution=args.resolution, force=args.force)
    for path in written:
        print(path)
    return 0


def register(sub) -> None:
    attributes = sub.add_parser("attributes", help="facial attributes of the face model")
    attr_sub = attributes.add_subparsers(dest="command", metavar="COMMAND", required=True)
    listing = attr_sub.add_parser("list", help="print name, region, kind and direction of every attribute")
    listing.add_argument("--region", default=None, help="only this region")
    listing.add_argument("--json", action="store_true", help="machine-readable output")
    listing.set_defaults(func=cmd_attributes_list)

    model = sub.add_parser("model", help="the face model cache")
    model_sub = model.add_subparsers(dest="command", metavar="COMMAND", required=True)
    build = model_sub.add_parser("build", help="build (or verify) the cached face model")
    build.set_defaults(func=cmd_model_build)

    face = sub.add_parser("face", help="single faces")
    face_sub = face.add_subparsers(dest="command", metavar="COMMAND", required=True)
    sub.groups["face"] = face_sub  # later stages add commands to the face group (face synth)
    rnd = face_sub.add_parser("random", help="a seeded random face: meshes, renders, θ")
    rnd.add_argument("--seed", type=int, default=0)
    rnd.add_argument("--out", required=True, help="output directory")
    rnd.add_argument("--resolution", type=int, default=224, help="render size in pixels (default 224)")
    rnd.add_argument("--force", action="store_true", help="write into a folder that holds no crowdgen output")
    rnd.set_defaults(func=cmd_face_random)

