"""Content-addressed cache of finished characters.

An entry is one file ``<dir>/<key[:2]>/<key>.npz.ck``: a 64-hex SHA-256 of the
payload, a newline, then an uncompressed ``.npz`` (arrays plus a JSON meta array,
no pickles). Entries are written to a temporary file and renamed into place, so
an interrupted build leaves only whole entries; one whose checksum does not match
(corrupt, truncated) or whose arrays are not those of a character (names, kinds, shapes,
finite values) is reported, deleted and recomputed — never used.

The folder may also be an fsspec URL (``file:///abs/path``, ``memory://…``, ``s3://bucket/prefix``
with s3fs installed, …): the same entries, read and written through fsspec, still as a
temporary name moved into place (atomic where the filesystem's move is; on object stores an
object appears whole anyway). Only the process that runs the build reads and writes the
cache; workers never touch it (see docs/cluster.md).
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

from crowdgen.errors import CrowdgenError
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


def is_url(folder) -> bool:
    """Whether a cache folder is an fsspec URL (``protocol://…``, or chained ``a::b://…``) rather than a path."""
    return isinstance(folder, str) and "://" in folder


def _open_url(url: str):
    """``(filesystem, root path)`` of a cache URL, or a CrowdgenError saying what is missing."""
    try:
        from fsspec.core import url_to_fs
    except ImportError:  # pragma: no cover - fsspec comes with dask, which setup.sh installs
        raise CrowdgenError("a cache URL needs fsspec", where=url, hint="pip install fsspec, or give a local folder")
    try:
        fs, root = url_to_fs(url)
    except ImportError as exc:  # a known protocol whose package is absent (s3:// without s3fs, …)
        raise CrowdgenError(f"cannot open the character cache: {exc}", where=url) from None
    except (ValueError, TypeError) as exc:  # "Protocol not known: …"
        raise CrowdgenError(f"cannot open the character cache: {exc}", where=url,
                            hint="give a local folder, file:///abs/path or a URL of a protocol fsspec knows "
                                 "(s3:// needs s3fs, gs:// gcsfs, abfs:// adlfs)") from None
    return fs, root.rstrip("/")


def encode_result(result: CharacterResult) -> bytes:
    """A result as an entry: the SHA-256 of the payload, a newline, the payload (an npz)."""
    arrays = {"theta": result.theta, "vertices": result.vertices, "texture": result.texture,
              "meta": np.frombuffer(json.dumps(result.meta(), sort_keys=True).encode(), dtype=np.uint8)}
    for optional in ("descriptor", "front"):
        if getattr(result, optional) is not None:
            arrays[optional] = getattr(result, optional)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    payload = buffer.getvalue()
    return hashlib.sha256(payload).hexdigest().encode("ascii") + b"\n" + payload


def decode_result(raw: bytes) -> CharacterResult:
    """The result of an entry (:func:`encode_result`); ValueError (or a parse error) when corrupt."""
    digest, payload = raw[:64].decode("ascii"), raw[65:]
    if raw[64:65] != b"\n" or hashlib.sha256(payload).hexdigest() != digest:
        raise ValueError("checksum mismatch")
    with np.load(io.BytesIO(payload), allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    meta = json.loads(arrays.pop("meta").tobytes())
    _check_arrays(arrays)
    return CharacterResult(theta=arrays["theta"], vertices=arrays["vertices"], texture=arrays["texture"],
                           descriptor=arrays.get("descriptor"), front=arrays.get("front"), **meta)


class ResultCache:
    """Get and put :class:`CharacterResult` by job key, in a local folder or at an fsspec URL."""

    def __init__(self, folder: str | os.PathLike | None = None):
        self._fs = None  # an fsspec filesystem when the folder is a URL
        if is_url(folder):
            self._fs, self._root = _open_url(folder)
            self.folder: Path | str = folder
        else:
            self.folder = Path(folder) if folder is not None else default_cache_dir()
        self.corrupt: list[str] = []  # keys found corrupt during this session

    def path(self, key: str) -> Path | str:
        """The entry's path: a Path, or for a URL cache the path within its filesystem."""
        if self._fs is not None:
            return f"{self._root}/{key[:2]}/{key}{SUFFIX}"
        return self.folder / key[:2] / f"{key}{SUFFIX}"

    def has(self, key: str) -> bool:
        """Whether an entry for ``key`` is there (not whether it is intact: :meth:`get` checks that)."""
        path = self.path(key)
        try:
            return self._fs.isfile(path) if self._fs is not None else path.is_file()
        except OSError:
            return False

    def _read(self, path) -> bytes:
        return self._fs.cat_file(path) if self._fs is not None else path.read_bytes()

    def _remove(self, path) -> None:
        if self._fs is None:
            path.unlink(missing_ok=True)
            return
        try:
            self._fs.rm_file(path)
        except FileNotFoundError:
            pass

    def get(self, key: str) -> CharacterResult | None:
        """The cached result, or None when absent or corrupt (a corrupt entry is removed)."""
        path = self.path(key)
        try:
            raw = self._read(path)
        except FileNotFoundError:
            return None
        except OSError:
            self.corrupt.append(key)
            return None
        try:
            return decode_result(raw)
        except (ValueError, KeyError, TypeError, OSError, UnicodeDecodeError, EOFError, zipfile.BadZipFile):
            self.corrupt.append(key)
            self._remove(path)
            return None

    def put(self, key: str, result: CharacterResult) -> Path:
        """Store a result atomically; returns the entry path."""
        data = encode_result(result)
        if self._fs is not None:
            return self._put_url(self.path(key), data)
        path = self.path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
        try:
            with open(tmp, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return path

    def _put_url(self, path: str, data: bytes) -> str:
        """Write an entry through fsspec: a temporary name, then moved into place."""
        fs = self._fs
        parent, name = path.rsplit("/", 1)
        fs.makedirs(parent, exist_ok=True)
        tmp = f"{parent}/.{name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
        try:
            with fs.open(tmp, "wb") as fh:
                fh.write(data)
                fh.flush()
                try:  # a local file: on disk before the move
                    os.fsync(fh.fileno())
                except (AttributeError, io.UnsupportedOperation):  # in memory, remote: nothing to sync
                    pass
            fs.mv(tmp, path)
        except BaseException:
            try:
                fs.rm_file(tmp)
            except (OSError, ValueError):
                pass
            raise
        return path
