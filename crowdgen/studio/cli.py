"""CLI: ``crowdgen studio [RECIPE_OR_BUILD_DIR] [--port 8765] [--no-browser]``."""
from __future__ import annotations

import socket
import sys
import threading
import webbrowser

from crowdgen.errors import CrowdgenError

DEFAULT_PORT = 8765
HOST = "127.0.0.1"  # never another interface: the studio writes files and runs jobs for whoever asks


def _bind(port: int) -> socket.socket:
    if not 0 <= port <= 65535:
        raise CrowdgenError(f"must be in [0, 65535], got {port}", where="--port")
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        sock.bind((HOST, port))
    except OSError as exc:
        sock.close()
        raise CrowdgenError(f"cannot listen on {HOST}:{port}: {exc.strerror or exc}", where="--port",
                            hint="another program (or studio) uses it: pass --port 0 for a free one") from None
    sock.listen(64)
    return sock


def cmd_studio(args) -> int:
    import uvicorn

    from crowdgen.studio.project import Project
    from crowdgen.studio.server import create_app

    sock = _bind(args.port)
    print("crowdgen studio: opening the project (models load in a few seconds)…", file=sys.stderr)
    project = Project(args.recipe, cache_dir=args.cache, use_cache=not args.no_cache)
    if project.recipe_changed_since_build:
        print(f"crowdgen studio: {project.path} has changed since this build; characters whose inputs changed "
              "open unbuilt", file=sys.stderr)
    project.face_glb(next(iter(project.characters.values())))  # the first view is ready when the page asks
    port = sock.getsockname()[1]
    app = create_app(project, port_ref={"port": port})
    url = f"http://{HOST}:{port}/"
    print(f"crowdgen studio: {url}  ({len(project.characters)} characters of {project.recipe.name!r}; Ctrl-C stops)",
          flush=True)
    if not args.no_browser:
        threading.Timer(0.5, webbrowser.open, (url,)).start()
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="off", timeout_graceful_shutdown=1))
    server.run(sockets=[sock])
    return 0


def register(sub) -> None:
    s = sub.add_parser("studio", help="the interactive editor in the browser: a recipe's characters, sliders, "
                                      "locks, live synthesis, save back (docs/studio.md)")
    s.add_argument("recipe", nargs="?", default=None, metavar="RECIPE_OR_BUILD_DIR",
                   help="a recipe .toml (or phrase), or a folder `crowdgen build` wrote (its recipe is opened); "
                        "without one, a single character to try things on")
    s.add_argument("--port", type=int, default=DEFAULT_PORT,
                   help=f"port on {HOST} (default {DEFAULT_PORT}; 0: any free one)")
    s.add_argument("--no-browser", action="store_true", help="do not open a browser (print the address only)")
    s.add_argument("--cache", default=None, metavar="DIR", help="the character cache (default: the build's)")
    s.add_argument("--no-cache", action="store_true", help="neither read nor write the character cache")
    s.set_defaults(func=cmd_studio)
