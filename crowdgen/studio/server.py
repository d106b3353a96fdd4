"""The studio's web app (Starlette): the page, its static files and a small JSON/binary API.

Rules every request meets: only ``Host: 127.0.0.1|localhost:<port>`` (no DNS rebinding), bodies of
at most :data:`MAX_BODY` bytes, JSON bodies only, character names looked up (never used as paths),
and every error answered as ``{"error": "<field>: <what was wrong>"}`` (400, 404, 409, 413), never
a traceback. Mesh updates are binary (``crowdgen.studio.edit.pack_delta``): the rows that changed
since the mesh the page holds (``X-Mesh-Version``), or all of them when it holds another.
"""
from __future__ import annotations

import asyncio
import html
import json
import math
import sys
import tempfile
import time
import traceback
from pathlib import Path

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from crowdgen.errors import CrowdgenError
from crowdgen.export.usd import write_face_usd
from crowdgen.impression import IMPRESSION_TYPES
from crowdgen.studio import edit
from crowdgen.studio.engine import Busy, Engine
from crowdgen.studio.project import UnknownCharacter

STATIC = Path(__file__).parent / "static"
MAX_BODY = 64 * 1024  # bytes of a request body (the largest, settings, is ~300 bytes)
#: How often (s) the event stream looks for new events, and reports the phase when there are none.
TICK_S = 0.1
QUIET_S = 0.25  # a 'tick' event after this long without one


class LimitsMiddleware:
    """Refuse foreign Host headers and bodies above ``MAX_BODY`` (declared or streamed)."""

    def __init__(self, app, port_ref: dict):
        self.app, self.port_ref = app, port_ref

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        host = headers.get("host", "")
        allowed = {f"{h}:{self.port_ref.get('port')}" for h in ("127.0.0.1", "localhost")}
        if host not in allowed:
            return await _error(f"host {host!r} is not served (the studio answers on 127.0.0.1 only)", 403)(
                scope, receive, send)
        length = headers.get("content-length")
        if length is not None and (not length.isdigit() or int(length) > MAX_BODY):
            return await _error(f"request body above {MAX_BODY} bytes", 413)(scope, receive, send)
        seen = 0

        async def limited():
            nonlocal seen
            message = await receive()
            seen += len(message.get("body", b""))
            if seen > MAX_BODY:
                raise _TooLarge
            return message

        try:
            await self.app(scope, limited, send)
        except _TooLarge:
            await _error(f"request body above {MAX_BODY} bytes", 413)(scope, receive, send)


class _TooLarge(Exception):
    pass


def _error(message: str, status: int = 400) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status)


async def _json(request: Request) -> dict:
    if request.headers.get("content-type", "").split(";")[0].strip() != "application/json":
        raise CrowdgenError("requests send JSON (Content-Type: application/json)", where="body")
    try:
        data = json.loads(await request.body())
    except (ValueError, UnicodeDecodeError):
        raise CrowdgenError("the request body is not JSON", where="body") from None
    if not isinstance(data, dict):
        raise CrowdgenError("the request body must be a JSON object", where="body")
    return data


def _int(request: Request, key: str, default: int) -> int:
    value = request.query_params.get(key)
    if value is None:
        return default
    try:
        return int(value)
    except ValueError:
        raise CrowdgenError(f"must be a whole number, got {value!r}", where=key) from None


def create_app(project, *, job_fn=None, port_ref: dict | None = None) -> Starlette:
    """The app serving ``project`` (a :class:`crowdgen.studio.project.Project`)."""
    engine = Engine(project, job_fn)
    p = project

    def mesh_response(ch, base: int, arrays: dict, **headers) -> Response:
        data = edit.pack_delta(ch.sent if base == ch.version else None, arrays)
        ch.sent, ch.version = arrays, ch.version + 1
        return Response(data, media_type="application/octet-stream",
                        headers={"X-Mesh-Version": str(ch.version), "Cache-Control": "no-store", **headers})

    async def index(request):
        first = html.escape(next(iter(p.characters)), quote=True)  # names are [A-Za-z0-9_-]: escaped anyway
        page = (STATIC / "index.html").read_text(encoding="utf-8").replace("{{first}}", first)
        return HTMLResponse(page, headers={"Cache-Control": "no-store"})

    async def favicon(request):
        return Response(status_code=204)

    async def health(request):
        return JSONResponse({"ok": True})

    async def project_info(request):
        with p.lock:
            info = p.summary()
        info.update(attributes=edit.attribute_table(p.model), impression_types=list(IMPRESSION_TYPES))
        return JSONResponse(info)

    async def character(request):
        with p.lock:
            return JSONResponse(p.describe(p.character(request.path_params["name"])))

    async def face_glb(request):
        with p.lock:
            ch = p.character(request.path_params["name"])
            data = p.face_glb(ch)
            return Response(data, media_type="model/gltf-binary",
                            headers={"X-Mesh-Version": str(ch.version), "Cache-Control": "no-store"})

    async def mesh(request):
        name = request.path_params["name"]
        source = request.query_params.get("source", "current")
        with p.lock:
            ch = p.character(name)
            if source == "current":
                arrays = p.head_arrays(ch)
            elif source == "best":
                run = engine.runs.get(name)
                if run is None or run.best_theta is None:
                    raise CrowdgenError("no synthesis of this character has a face to show yet", where="source")
                arrays = p.head_arrays(ch, theta=run.best_theta)
            elif source == "history":
                k = _int(request, "index", ch.pos)
                if not 0 <= k < len(ch.history):
                    raise CrowdgenError(f"must be in [0, {len(ch.history) - 1}], got {k}", where="index")
                arrays = p.head_arrays(ch, ch.history[k])
            else:
                raise CrowdgenError(f"must be current, best or history, got {source!r}", where="source")
            return mesh_response(ch, _int(request, "base", -1), arrays)

    def idle(ch):
        run = engine.runs.get(ch.job.name)
        if run is not None and not run.over:
            raise Busy(f"a synthesis of {ch.job.name} is running: stop it or wait for it to finish",
                       where=ch.job.name)

    async def attribute(request):
        data = await _json(request)
        with p.lock:
            ch = p.character(request.path_params["name"])
            idle(ch)
            name = data.get("name")
            if not isinstance(name, str):
                raise CrowdgenError(f"must be an attribute name, got {name!r}", where="name")
            commit = bool(data.get("commit", True))
            snapshot, value = p.set_attribute(ch, name, data.get("value"), commit=commit)
            kind = p.model.attribute(name).kind
            base = data.get("base", -1)
            base = base if isinstance(base, int) else -1
            arrays = p.head_arrays(ch, keep_hair=not commit and base == ch.version)
            return mesh_response(ch, base, arrays,
                                 **{"X-Value": repr(value), "X-Reload": "texture" if kind == "texture" else ""})

    async def direction(request):
        """What one unit of a geometry attribute moves on the head on screen (the page's drag preview);
        changes nothing (X-Mesh-Version: the mesh it applies to, X-Value: the slider's β now)."""
        with p.lock:
            ch = p.character(request.path_params["name"])
            data, value = p.direction(ch, request.query_params.get("attribute", ""))
            version = ch.version
        return Response(data, media_type="application/octet-stream",
                        headers={"X-Mesh-Version": str(version), "X-Value": repr(value), "Cache-Control": "no-store"})

    async def lock(request):
        data = await _json(request)
        with p.lock:
            ch = p.character(request.path_params["name"])
            idle(ch)
            p.set_lock(ch, data.get("name") if isinstance(data.get("name"), str) else "", data.get("locked"))
            return JSONResponse(p.describe(ch))

    async def settings(request):
        data = await _json(request)
        with p.lock:
            ch = p.character(request.path_params["name"])
            idle(ch)
            p.set_settings(ch, data)
            return JSONResponse(p.describe(ch))

    async def synthesize(request):
        data = await _json(request)
        name = request.path_params["name"]
        with p.lock:
            ch = p.character(name)
            idle(ch)
            if data:
                p.set_settings(ch, data)
        run = engine.start(name)
        return JSONResponse({"run": run.character, "phase": run.phase}, status_code=202)

    async def stop(request):
        run = engine.runs.get(request.path_params["name"])
        if run is None or run.over:
            raise CrowdgenError("no synthesis of this character is running", where=request.path_params["name"])
        run.stop.set()
        return JSONResponse({"stopping": True})

    async def events(request):
        name = request.path_params["name"]
        p.character(name)
        run = engine.runs.get(name)
        if run is None:
            raise CrowdgenError("no synthesis of this character was started", where=name)
        start = _int(request, "after", 0)

        async def stream():
            sent, last = start, time.perf_counter()
            while True:
                new = run.events[sent:]
                for event in new:
                    yield f"data: {json.dumps(event, allow_nan=False, default=_plain)}\n\n"
                sent += len(new)
                if run.over and sent >= len(run.events):
                    return
                if new:
                    last = time.perf_counter()
                elif time.perf_counter() - last >= QUIET_S:  # the page sees the run alive while it prepares
                    last = time.perf_counter()
                    yield f"data: {json.dumps({'type': 'tick', 'phase': run.phase, 't': _elapsed(run)})}\n\n"
                await asyncio.sleep(TICK_S)

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})

    def history(request, by: int):
        with p.lock:
            ch = p.character(request.path_params["name"])
            idle(ch)
            ch.step(by)
            return JSONResponse(p.describe(ch))

    async def undo(request):
        return history(request, -1)

    async def redo(request):
        return history(request, 1)

    async def character_glb(request):
        name, lod = request.path_params["name"], _int(request, "lod", 0)
        ch = p.character(name)
        data = await _on_engine(engine, lambda: p.character_glb(ch, lod))
        return Response(data, media_type="model/gltf-binary", headers={"Cache-Control": "no-store"})

    async def export(request):
        name, kind = request.path_params["name"], request.path_params["kind"]
        ch = p.character(name)
        stem = ch.job.prim_name
        if kind == "glb":
            data = await _on_engine(engine, lambda: p.character_glb(ch, 0))
            filename, media = f"{stem}.glb", "model/gltf-binary"
        elif kind == "json":
            data = await _on_engine(engine, lambda: p.character_json(ch))
            filename, media = f"{stem}.json", "application/json"
        elif kind == "usd":
            data = await _on_engine(engine, lambda: _face_usdz(p, ch))
            filename, media = f"{stem}.usdz", "model/vnd.usdz+zip"
        else:
            raise CrowdgenError(f"must be glb, json or usd, got {kind!r}", where="export")
        return Response(data, media_type=media, headers={"Content-Disposition": f'attachment; filename="{filename}"',
                                                         "Cache-Control": "no-store"})

    async def save(request):
        await _json(request)
        busy = [n for n, r in engine.runs.items() if not r.over]
        if busy:
            raise Busy(f"a synthesis of {busy[0]} is running: wait for it before saving", where="save")
        try:
            return JSONResponse(await asyncio.to_thread(p.save))
        except OSError as exc:  # a full disk, a read-only folder: the machine's state, said in one line
            raise CrowdgenError(f"cannot save: {exc.strerror or exc}", where=exc.filename or "save") from None

    async def warm(request):
        ch = p.character(request.path_params["name"])
        snapshot = ch.current
        if ch.scored is None or ch.scored[0] is not snapshot:  # scored once per state
            ch.scored = (snapshot, await asyncio.wrap_future(engine.warm(ch.job.name)))
        return JSONResponse({"scores": ch.scored[1]})

    async def on_crowdgen_error(request, exc: CrowdgenError):
        status = 409 if isinstance(exc, Busy) else 404 if isinstance(exc, UnknownCharacter) else 400
        return _error(exc.format(), status)

    async def on_other(request, exc: Exception):
        traceback.print_exception(exc, file=sys.stderr)
        return _error(f"internal error ({type(exc).__name__}); the studio's terminal shows the details", 500)

    async def not_found(request, exc):
        return _error(f"no such page or API: {request.url.path}", getattr(exc, "status_code", 404))

    c = "/api/characters/{name}"
    routes = [
        Route("/", index), Route("/favicon.ico", favicon), Route("/api/health", health),
        Route("/api/project", project_info),
        Route(c, character), Route(c + "/face.glb", face_glb), Route(c + "/mesh", mesh),
        Route(c + "/attribute", attribute, methods=["POST"]), Route(c + "/direction", direction),
        Route(c + "/lock", lock, methods=["POST"]),
        Route(c + "/settings", settings, methods=["POST"]), Route(c + "/synthesize", synthesize, methods=["POST"]),
        Route(c + "/stop", stop, methods=["POST"]), Route(c + "/events", events),
        Route(c + "/undo", undo, methods=["POST"]), Route(c + "/redo", redo, methods=["POST"]),
        Route(c + "/character.glb", character_glb), Route(c + "/export/{kind}", export),
        Route(c + "/warm", warm, methods=["POST"]), Route("/api/save", save, methods=["POST"]),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]
    app = Starlette(routes=routes, exception_handlers={CrowdgenError: on_crowdgen_error, Exception: on_other,
                                                       404: not_found, 405: not_found})
    app.state.engine = engine
    return LimitsMiddleware(app, port_ref if port_ref is not None else {})


async def _on_engine(engine: Engine, fn):
    return await asyncio.wrap_future(engine.submit(fn))


def _elapsed(run) -> float:
    return round(time.perf_counter() - run.started, 3)


def _plain(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(type(value).__name__)


def _face_usdz(p, ch) -> bytes:
    """The head on screen as a self-contained face stage (``crowdgen.export.usd.write_face_usd``, .usdz)."""
    s = ch.current
    parts = p.head_parts(ch)
    custom = {"crowdgen:impressions": s.inputs.impressions, "crowdgen:seed": p.spec(ch).seed,
              "crowdgen:lambda": s.inputs.lam, "crowdgen:synthesized": s.result is not None}
    if s.result is not None:
        custom["crowdgen:scores"] = s.result.scores_after
    with tempfile.TemporaryDirectory(prefix="crowdgen-studio-") as tmp:
        path = Path(tmp) / f"{ch.job.prim_name}.usdz"
        write_face_usd(parts, path, ch.job.prim_name, custom)
        return path.read_bytes()
