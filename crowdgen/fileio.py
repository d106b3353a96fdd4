"""Writing files whole (a reader never sees half a file), images encoded the same on every machine, and
the one rule for names that become file names and USD prim names."""
from __future__ import annotations

import hashlib
import io
import os
import re
import secrets
from collections import OrderedDict
from pathlib import Path

import numpy as np
from PIL import Image


def write_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to a temporary file beside ``path``, then rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with open(tmp, "xb") as fh:  # normal permissions, unlike mkstemp's 0600
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_files(folder: str | os.PathLike, files: dict[str, bytes]) -> None:
    """Write ``files`` (relative path → bytes) under ``folder``, making their folders (a private
    staging folder: no atomic rename needed)."""
    folder = Path(folder)
    for rel, data in sorted(files.items()):
        target = folder / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)


#: The last encoded images (pixel digest → PNG bytes): a character's textures go into its USD layer,
#: its .glb, each level of detail's .glb and scene.glb, and encoding is most of what writing costs.
_PNG_CACHE: OrderedDict[bytes, bytes] = OrderedDict()
_PNG_CACHE_ENTRIES = 48


#: zlib level of the PNGs a build writes: on a crowd's textures level 2 encodes 3.4× faster than
#: PIL's default 6 for files 14 % larger (measured on the 30 textures of six plaza characters).
PNG_COMPRESS_LEVEL = 2


def png_bytes(image: np.ndarray) -> bytes:
    """An (H, W, 3 or 4) uint8 image encoded as PNG by PIL (the same bytes for the same pixels)."""
    pixels = np.ascontiguousarray(image, dtype=np.uint8)
    digest = hashlib.blake2b(str(pixels.shape).encode(), digest_size=16)
    digest.update(pixels.data)
    key = digest.digest()
    hit = _PNG_CACHE.get(key)
    if hit is not None:
        _PNG_CACHE.move_to_end(key)
        return hit
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
    data = _PNG_CACHE[key] = buffer.getvalue()
    if len(_PNG_CACHE) > _PNG_CACHE_ENTRIES:
        _PNG_CACHE.popitem(last=False)
    return data


def prim_name(name: str) -> str:
    """A valid USD prim identifier for ``name`` (other characters become ``_``)."""
    out = re.sub(r"[^A-Za-z0-9_]", "_", name)
    return out if out and not out[0].isdigit() else f"_{out}"
