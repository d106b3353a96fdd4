"""Writing files whole (a reader never sees half a file), images encoded the same on every machine, and
the one rule for names that become file names and USD prim names."""
from __future__ import annotations

import io
import os
import re
import secrets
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


def png_bytes(image: np.ndarray) -> bytes:
    """An (H, W, 3 or 4) uint8 image encoded as PNG by PIL (the same bytes for the same pixels)."""
    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(buffer, format="PNG")
    return buffer.getvalue()


def prim_name(name: str) -> str:
    """A valid USD prim identifier for ``name`` (other characters become ``_``)."""
    out = re.sub(r"[^A-Za-z0-9_]", "_", name)
    return out if out and not out[0].isdigit() else f"_{out}"
