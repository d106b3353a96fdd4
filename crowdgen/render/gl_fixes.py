"""A fix for pyrender 0.1.45's shader-program cache (the render memory leak).

pyrender keys compiled shader programs by ``(OpenGL.contextdata.getContext(),
shader names, defines)``. On OSMesa (and EGL) that context is a fresh ctypes
pointer object on every call, and ctypes pointers compare by identity, so the
key never matches: **every render compiled and kept new shader programs**. On
this machine that was +0.83 MB of resident memory per render of an unchanged
scene (400 renders: 228 → 558 MB) plus a shader compile each time; long-lived
crowd workers grew without bound.

:func:`install` replaces ``ShaderProgramCache.get_program`` with a version that
keys by the context's address (an int), so each program is compiled once per
context. It is idempotent and applied when :mod:`crowdgen.render.renderer` is
imported; ``benchmarks/bench_face_model.py`` prints the memory per render.
"""
from __future__ import annotations

import ctypes
import os


def context_key() -> int:
    """A stable, hashable id of the current OpenGL context (its address)."""
    import OpenGL.contextdata

    ctx = OpenGL.contextdata.getContext()
    try:
        return int(ctypes.cast(ctx, ctypes.c_void_p).value or 0)
    except (TypeError, ctypes.ArgumentError):
        return hash(ctx)  # already a plain value (e.g. an int handle)


def _get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
    from pyrender.shader_program import ShaderProgram

    defines = dict(defines or {})
    files = [f for f in (vertex_shader, fragment_shader, geometry_shader) if f is not None]
    key = (context_key(), tuple(os.path.basename(f) for f in files), tuple(sorted(defines.items())))
    program = self._program_cache.get(key)
    if program is None:
        paths = [os.path.join(self.shader_dir, f) if f is not None else None
                 for f in (vertex_shader, fragment_shader, geometry_shader)]
        program = self._program_cache[key] = ShaderProgram(
            vertex_shader=paths[0], fragment_shader=paths[1], geometry_shader=paths[2], defines=defines)
    return program


def install() -> None:
    """Patch pyrender's program cache (once)."""
    from pyrender import shader_program

    cache_cls = shader_program.ShaderProgramCache
    if getattr(cache_cls.get_program, "_crowdgen_fixed", False):
        return
    _get_program._crowdgen_fixed = True
    cache_cls.get_program = _get_program
