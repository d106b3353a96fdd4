"""Content-addressed cache of finished characters.

An entry is one file ``<dir>/<key[:2]>/<key>.npz.ck``: a 64-hex SHA-256 of the
payload, a newline, then an uncompressed ``.npz`` (arrays plus a JSON meta array,
no pickles). Entries are written to a temporary file and renamed into place, so
an interrupted build leaves only whole entries; one whose checksum does not match
(corrupt, truncated) or whose arrays are not those of a character (names, kinds, shapes,
finite values) is reported, deleted and recomputed — never used.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import secrets
import zipfile
from pathlib import Path

import numpy as np

from crowdgen.face.build import cache_dir
from crowdgen.jobs.spec import CharacterResult

SUFFIX = ".npz.ck"


def default_cache_dir() -> Path:
    return cache_dir() / "characters"


#: What a well-formed entry holds: array name → (dtype kind, number of dimensions, size of the last axis).
_SHAPES = {"theta": ("f", 1, None), "vertices": ("f", 2, 3), "texture": ("f", 2, 3), "descriptor": ("f", 1, None),
           "front": ("u", 3, 3)}


def _check_arrays(arrays: dict) -> None:
    """Raise ValueError unless the arrays have the kinds and shapes of a character result, all finite."""
    for name, (kind, ndim, last) in _SHAPES.items():
        if name not in arrays:
            if name in ("descriptor", "front"):
                continue
            raise ValueError(f"entry lacks {name}")
        a = arrays[name]
        if a.dtype.kind != kind or a.ndim != ndim or (last is not None and a.shape[-1] != last) or a.size == 0:
            raise ValueError(f"entry array {name} has dtype {a.dtype} and shape {a.shape}")
        if kind == "f" and not np.isfinite(a).all():
            raise ValueError(f"entry array {name} is not finite")


class ResultCache:
    """Get and put :class:`CharacterResult` by job key."""

    def __init__(self, folder: str | os.PathLike | None = None):
        self.folder = Path(folder) if folder is not None else default_cache_dir()
        self.corrupt: list[str] = []  # keys found corrupt during this session

    def path(self, key: str) -> Path:
        return self.folder / key[:2] / f"{key}{SUFFIX}"

    def get(self, key: str) -> CharacterResult | None:
        """The cached result, or None when absent or corrupt (a corrupt entry is removed)."""
        path = self.path(key)
        try:
            raw = path.read_bytes()
        except FileNotFoundError:
            return None
        except OSError:
            self.corrupt.append(key)
            return None
        try:
            digest, payload = raw[:64].decode("ascii"), raw[65:]
            if raw[64:65] != b"\n" or hashlib.sha256(payload).hexdigest() != digest:
                raise ValueError("checksum mismatch")
            with np.load(io.BytesIO(payload), allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
            meta = json.loads(arrays.pop("meta").tobytes())
            _check_arrays(arrays)
            return CharacterResult(theta=arrays["theta"], vertices=arrays["vertices"], texture=arrays["texture"],
                                   descriptor=arrays.get("descriptor"), front=arrays.get("front"), **meta)
        except (ValueError, KeyError, TypeError, OSError, UnicodeDecodeError, EOFError, zipfile.BadZipFile):
            self.corrupt.append(key)
            path.unlink(missing_ok=True)
            return None

    def put(self, key: str, result: CharacterResult) -> Path:
        """Store a result atomically; returns the entry path."""
        arrays = {"theta": result.theta, "vertices": result.vertices, "texture": result.texture,
                  "meta": np.frombuffer(json.dumps(result.meta(), sort_keys=True).encode(), dtype=np.uint8)}
        for optional in ("descriptor", "front"):
            if getattr(result, optional) is not None:
                arrays[optional] = getattr(result, optional)
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        payload = buffer.getvalue()
        path = self.path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
        try:
            with open(tmp, "wb") as fh:
                fh.write(hashlib.sha256(payload).hexdigest().encode("ascii") + b"\n" + payload)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return path
