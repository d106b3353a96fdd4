"""A fix for PyOpenGL's per-context storage under OSMesa/EGL (render leak and slowdown).

``OpenGL.contextdata.getContext()`` returns the current context as a ctypes
pointer object, a *fresh* one on every call. ctypes pointers hash by address but
compare by identity, so every dictionary keyed by them misses:

* pyrender keys its compiled shader programs by it, so **every render compiled
  and kept new shader programs**: +0.83 MB resident per render of an unchanged
  scene (400 renders: 228 → 558 MB), +5.3 MB and ~50 ms per realistic face render;
* PyOpenGL's own ``contextdata`` storage (``setValue``, used whenever GL keeps a
  reference to a Python array) added a new per-context dictionary on each call,
  all with the same hash, so each lookup walked all of them: a render slowed from
  30 to 41 ms over 300 renders and kept slowing down.

:func:`install` makes ``getContext`` return the context's address (an int), so
both caches key by a stable value. It is idempotent; the renderers call it (through
:func:`prepare_opengl`) before they create a GL context. ``benchmarks/bench_face_model.py`` prints the
memory per render and ``tests/test_render.py`` checks both caches stay flat.
"""
from __future__ import annotations

import ctypes
import os

import numpy as np


def as_key(context):
    """A stable, hashable id for a GL context handle (its address when it is a pointer)."""
    if context is None or isinstance(context, int):
        return context
    try:
        return int(ctypes.cast(context, ctypes.c_void_p).value or 0)
    except (TypeError, ctypes.ArgumentError):
        return context


def install() -> None:
    """Patch ``OpenGL.contextdata.getContext`` (once)."""
    import OpenGL.contextdata as contextdata

    if getattr(contextdata.getContext, "_crowdgen_fixed", False):
        return
    original = contextdata.getContext

    def stable_get_context(context=None):
        return as_key(original(context))

    stable_get_context._crowdgen_fixed = True
    contextdata.getContext = stable_get_context


def prepare_opengl() -> None:
    """Choose the OpenGL platform and patch what pyrender needs; call before the first ``import pyrender``.

    pyrender runs on OSMesa (CPU) unless ``PYOPENGL_PLATFORM`` says otherwise (``egl`` on a GPU
    machine); PyOpenGL reads the variable once, when it is first imported. pyrender 0.1.45 still
    uses ``np.infty``, which numpy 2 removed. Idempotent."""
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    if not hasattr(np, "infty"):
        np.infty = np.inf
    install()
