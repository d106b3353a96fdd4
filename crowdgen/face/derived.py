"""Disk cache for arrays derived from the face model alone.

Some layers precompute, once per face model, things no character changes: the brow
ridge height grid and the skull radius grid (ray casts), the eyeball texel
directions, the ambient occlusion of the head under each hair style. Together they
cost about 5 s, which every fresh process paid: each crowd worker, each CLI call.

:func:`cached_arrays` keeps them next to the face model under
``$CROWDGEN_CACHE_DIR/derived`` (default ``~/.cache/crowdgen/derived``). The key is the
model's content fingerprint (:meth:`FaceModel.fingerprint`), the quantity's name and parameters, and the source of
the modules that compute it, so a code or model change recomputes. Files are
checksummed (:mod:`crowdgen.checked_npz`): a damaged one is recomputed and replaced;
an unwritable cache folder only costs the recomputation. Written atomically, so two
workers computing the same entry at once are harmless.
``CROWDGEN_DERIVED_CACHE=0`` turns the disk cache off.
"""
from __future__ import annotations

import hashlib
import importlib
import json
import os
import sys
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from crowdgen.checked_npz import load_checked_npz, save_checked_npz
from crowdgen.errors import AssetError
from crowdgen.face.build import cache_dir

DERIVED_FORMAT = "crowdgen-derived-v1"


def derived_dir() -> Path:
    return cache_dir() / "derived"


def enabled() -> bool:
    return os.environ.get("CROWDGEN_DERIVED_CACHE", "1").strip().lower() not in ("0", "false", "no", "off")


def _source_digest(modules: Iterable[str]) -> str:
    h = hashlib.sha256()
    for name in sorted(set(modules)):
        module = sys.modules.get(name) or importlib.import_module(name)  # names are the callers' literals
        h.update(name.encode() + Path(module.__file__).read_bytes())
    return h.hexdigest()[:16]


def entry_path(model, name: str, params: dict, depends: Iterable[str]) -> Path:
    key = json.dumps({"model": model.fingerprint(), "name": name, "params": params,
                      "code": _source_digest(depends), "format": DERIVED_FORMAT}, sort_keys=True)
    return derived_dir() / f"{name}-{hashlib.sha256(key.encode()).hexdigest()[:24]}.npz"


def cached_arrays(model, name: str, compute: Callable[[], dict[str, np.ndarray]], *,
                  params: dict | None = None, depends: Iterable[str] = ()) -> dict[str, np.ndarray]:
    """``compute()`` (a dict of arrays), read from the disk cache when it holds this entry.

    ``depends``: module names whose source the result depends on (the caller's own
    module is the usual one); ``params``: JSON-able parameters of the computation.
    """
    params = params or {}
    if not enabled():
        return compute()
    path = entry_path(model, name, params, depends)
    if path.is_file():
        try:
            arrays, _ = load_checked_npz(path, fmt=DERIVED_FORMAT, what=f"derived-data cache entry {name!r}")
            return arrays
        except AssetError:
            pass  # damaged: recompute and replace below
    arrays = {k: np.asarray(v) for k, v in compute().items()}
    try:
        save_checked_npz(path, arrays, {"format": DERIVED_FORMAT, "name": name, "params": params})
    except OSError:  # read-only or full cache folder: the result is still good
        pass
    return arrays
