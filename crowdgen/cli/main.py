"""Entry point of the ``crowdgen`` command."""
from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings

from crowdgen.datacheck import DataWarning
from crowdgen.errors import CrowdgenError
from crowdgen.face.build import APPEARANCE_ENV, APPEARANCES

# Modules that contribute sub-commands, each with ``register(subparsers)``.
COMMAND_MODULES = (
    "crowdgen.face.cli",
    "crowdgen.impression.cli",
    "crowdgen.reconstruct.cli",
    "crowdgen.synthesis.cli",
    "crowdgen.recipe.cli",
    "crowdgen.export.cli",
    "crowdgen.cli.doctor",
    "crowdgen.studio.cli",
)


def _show_warning(message, category, filename, lineno, file=None, line=None, _default=warnings.showwarning):
    """Data warnings as the CLI's own lines (``crowdgen: warning: …``); others as Python prints them."""
    if issubclass(category, DataWarning):
        print(f"crowdgen: warning: {message}", file=file or sys.stderr)
    else:
        _default(message, category, filename, lineno, file, line)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="crowdgen",
        description="Generate 3D faces and crowds that give chosen personality impressions.",
    )
    parser.add_argument("--appearance", choices=APPEARANCES, default=None,
                        help="skin of the faces: 'photo' (learned from photographs, CC BY-NC-SA data; the "
                             f"default) or 'procedural' (CC0 only); sets ${APPEARANCE_ENV} for this run")
    sub = parser.add_subparsers(dest="group", metavar="COMMAND")
    sub.required = True
    sub.groups = {}  # command groups that later stages extend, by name
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:  # a stage not built yet
            if exc.name == name:
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.appearance is not None:  # read by every face model load, in this process and its workers
        os.environ[APPEARANCE_ENV] = args.appearance
    warnings.showwarning = _show_warning
    warnings.simplefilter("default", DataWarning)  # each distinct problem once per process
    try:
        code = args.func(args)
    except CrowdgenError as exc:
        print(f"crowdgen: error: {exc.format()}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("crowdgen: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and closed: not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:  # disk full, permissions, read-only file system: the machine's state, not a bug
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"crowdgen: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    return int(code or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
