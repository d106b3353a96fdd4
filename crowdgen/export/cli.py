"""CLI: ``crowdgen scene render`` — a picture of a built crowd stage."""
from __future__ import annotations

from crowdgen.errors import CrowdgenError


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise CrowdgenError(f"--size must be WIDTHxHEIGHT in pixels, e.g. 1600x900, got {text!r}") from None
    return w, h


def cmd_render(args) -> int:
    from crowdgen.export.scene_render import render_scene

    out = render_scene(args.stage, args.out, size=_size(args.size), camera=args.camera,
                       closeups=not args.no_closeups)
    print(out)
    return 0


def register(sub) -> None:
    scene = sub.add_parser("scene", help="built crowd stages")
    scene_sub = scene.add_subparsers(dest="command", metavar="COMMAND", required=True)
    r = scene_sub.add_parser("render", help="render a built stage (all characters in place) to a PNG")
    r.add_argument("stage", metavar="BUILD_DIR_OR_STAGE", help="the --out folder of `crowdgen build`, or a stage file")
    r.add_argument("--out", required=True, help="PNG file to write")
    r.add_argument("--size", default="1600x900", help="size of the scene view, WIDTHxHEIGHT (default 1600x900)")
    r.add_argument("--camera", default="characters", choices=("characters", "stage"),
                   help="characters: frame the characters and the furniture near them (default); "
                        "stage: the stage's /World/Camera")
    r.add_argument("--no-closeups", action="store_true",
                   help="leave out the strip of per-character full-length views below the scene")
    r.set_defaults(func=cmd_render)
