"""Safe, checksummed array files: ``.npz`` without pickles, JSON metadata and a SHA-256.

One format for every data file crowdgen ships or caches (impression model,
similarity reference, priors): deterministic bytes for the same content, and a
file that was truncated, corrupted or edited is refused with an AssetError.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from pathlib import Path

import numpy as np

from crowdgen.errors import AssetError


def digest(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.asarray(arrays[name], order="C")
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_checked_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray], meta: dict) -> Path:
    """Write arrays + ``meta`` (JSON) + SHA-256 as a deterministic ``.npz`` (same input → same bytes)."""
    arrs = {k: np.asarray(v) for k, v in arrays.items()}
    if "meta" in arrs or "sha256" in arrs:
        raise ValueError("'meta' and 'sha256' are reserved array names")
    arrs["meta"] = np.array(json.dumps(meta, sort_keys=True))
    arrs["sha256"] = np.array(digest(arrs))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    for name in sorted(arrs):
        if arrs[name].dtype == object:
            raise ValueError(f"array {name!r} has dtype object (would need pickle)")
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    try:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for name in sorted(arrs):
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.asarray(arrs[name], order="C"), allow_pickle=False)
                info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                zf.writestr(info, buf.getvalue())
        os.replace(tmp, path)
    except BaseException:  # a full disk or an interrupt leaves no partial file behind
        tmp.unlink(missing_ok=True)
        raise
    return path


def load_checked_npz(path: str | os.PathLike, fmt: str | None = None, what: str = "data file"
                     ) -> tuple[dict[str, np.ndarray], dict]:
    """(arrays, meta) of a file written by :func:`save_checked_npz`; :class:`AssetError` if
    missing, truncated, edited (checksum) or of another ``meta["format"]``."""
    path = Path(path)
    if not path.is_file():
        raise AssetError(f"{what} not found", where=str(path))
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrs = {k: npz[k] for k in npz.files}
        stored = str(arrs.pop("sha256"))
        meta = json.loads(str(arrs["meta"]))
    except Exception as exc:  # zip / CRC / format / JSON errors all mean a damaged file
        raise AssetError(f"corrupt or truncated {what} ({type(exc).__name__})", where=str(path)) from exc
    if stored != digest(arrs):
        raise AssetError(f"{what} failed its SHA-256 check (corrupt or edited file)", where=str(path))
    arrs.pop("meta")
    if fmt is not None and meta.get("format") != fmt:
        raise AssetError(f"not a {fmt} file (format {meta.get('format')!r})", where=str(path))
    return arrs, meta


# ----------------------------------------------------- large cached model files
# The face and body models are built into the user's cache (tens of MB): a plain .npz with a
# JSON ``__meta__`` array and a ``<file>.sha256`` sidecar, so the check is one hash of the bytes.

def save_sidecar_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray], meta: dict) -> Path:
    """Write ``arrays`` + ``meta`` atomically as ``path`` with a ``path.sha256`` sidecar."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    np.savez(buffer, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8), **arrays)
    data = buffer.getvalue()
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    path.with_name(path.name + ".sha256").write_text(hashlib.sha256(data).hexdigest() + "\n")
    return path


def load_sidecar_npz(path: str | os.PathLike, what: str) -> tuple[dict[str, np.ndarray], dict]:
    """(arrays, meta) of a :func:`save_sidecar_npz` file; :class:`AssetError` naming ``what``
    if it or its sidecar cannot be read or the checksum does not match."""
    path = Path(path)
    sidecar = path.with_name(path.name + ".sha256")
    try:
        data = path.read_bytes()
        expected = sidecar.read_text().strip()
    except OSError as exc:
        raise AssetError(f"cannot read {what}: {exc.strerror}", where=str(path)) from exc
    if hashlib.sha256(data).hexdigest() != expected:
        raise AssetError(f"{what} file is corrupt (checksum mismatch)", where=str(path),
                         hint="delete it; it is rebuilt on next use")
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    meta = json.loads(arrays.pop("__meta__").tobytes())
    return arrays, meta
