"""Output folders that crowdgen may write into, and the files in them it may replace or delete.

An output folder is accepted when it is new, empty, or holds an earlier crowdgen output:
a manifest the tool wrote (``build.json`` for builds, ``.crowdgen.json`` for single faces)
that lists every file with its SHA-256, and a checksum over the manifest itself. Anything
else is refused unless ``force``. The file-system root, the home folder and the project root
are always refused, and so is an empty path.

Only files the tool itself wrote are replaced or deleted: a file is crowdgen's when the
verified manifest lists it *and* its content still has the listed hash. A file edited since,
or one a forged or hand-edited manifest names, is never touched (a forged manifest fails its
checksum; a guessed one still cannot name a file with the wrong content). With ``force``,
files of the same names as the new ones are replaced and nothing else is deleted.

While a command writes, it holds an advisory lock (``fcntl.flock``) on ``.crowdgen.lock`` in
the folder; a second command writing into the same folder fails at once with a message.
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from crowdgen.errors import CrowdgenError

LOCK_NAME = ".crowdgen.lock"
FACE_MANIFEST = ".crowdgen.json"
BUILD_MANIFEST = "build.json"
MANIFEST_FORMAT = "crowdgen.output/1"
#: Entries of an output folder that do not make it "non-empty": the lock and staging folders.
_OWN_PREFIXES = (LOCK_NAME, ".build-staging-", ".staging-")
PROJECT_ROOT = Path(__file__).resolve().parents[2]


class OutputDirError(CrowdgenError):
    """An output folder crowdgen must not write into (or not now)."""


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def manifest_checksum(record: dict) -> str:
    """SHA-256 of a manifest without its ``checksum`` field (canonical JSON)."""
    body = {k: v for k, v in record.items() if k != "checksum"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def seal_manifest(record: dict, folder: Path, files: list[str]) -> dict:
    """``record`` with the files' hashes and its checksum: what :func:`read_manifest` accepts."""
    out = dict(record)
    out["files"] = sorted(files)
    out["file_sha256"] = {rel: file_sha256(folder / rel) for rel in out["files"]}
    out.setdefault("output_format", MANIFEST_FORMAT)
    out["checksum"] = manifest_checksum(out)
    return out


def read_manifest(path: Path) -> dict | None:
    """The manifest at ``path`` if the tool wrote it (checksum and shape verified), else None."""
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(record, dict) or record.get("checksum") != manifest_checksum(record):
        return None
    files, hashes = record.get("files"), record.get("file_sha256")
    if not isinstance(files, list) or not isinstance(hashes, dict) or set(files) != set(hashes):
        return None
    if not all(isinstance(f, str) and isinstance(hashes[f], str) for f in files):
        return None
    return record


def _forbidden(resolved: Path) -> str | None:
    home = Path.home().resolve()
    named = {Path(resolved.anchor): "the file-system root", home: "your home folder",
             PROJECT_ROOT: "the crowdgen project folder"}
    if resolved in named:
        return named[resolved]
    if home.is_relative_to(resolved) or PROJECT_ROOT.is_relative_to(resolved):
        return "a folder that contains your home or the project folder"
    return None


@dataclass
class OutputDir:
    """A claimed output folder: the lock it holds and the files it may replace."""

    path: Path
    manifest_name: str
    force: bool = False
    previous: dict | None = None  # the verified manifest of the earlier output, if any
    created: bool = False  # the folder did not exist before: removed again if nothing is written
    _lock_fd: int | None = field(default=None, repr=False)

    def inside(self, rel: str) -> bool:
        """True if ``rel`` names a place inside the folder (no '..', not absolute, no symlinked folder out)."""
        parts = Path(rel).parts
        return bool(parts) and ".." not in parts and not Path(rel).is_absolute() and \
            (self.path / rel).parent.resolve().is_relative_to(self.path.resolve())

    def owns(self, rel: str) -> bool:
        """True if ``rel`` is a file of the earlier output inside the folder, unchanged since crowdgen wrote it."""
        if not self.previous or rel not in self.previous["file_sha256"] or not self.inside(rel):
            return False
        target = self.path / rel
        if not target.is_file() or target.is_symlink():
            return False
        try:
            return file_sha256(target) == self.previous["file_sha256"][rel]
        except OSError:
            return False

    def check_replace(self, rels) -> None:
        """Refuse, before anything is written, to replace a file crowdgen did not write."""
        if self.force:
            return
        foreign = [r for r in sorted(set(rels)) if os.path.lexists(self.path / r) and not self.owns(r)]
        if foreign:
            listed = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3 else "")
            raise OutputDirError(f"would replace {listed}, which crowdgen did not write (or which was changed "
                                 "since)", where=str(self.path),
                                 hint="move those files away, choose another --out, or pass --force to replace them")

    def stale(self, new_rels) -> list[str]:
        """Files of the earlier output that the new one does not write and that are still crowdgen's."""
        keep = set(new_rels)
        old = self.previous["files"] if self.previous else []
        return [r for r in old if r not in keep and self.owns(r)]

    def release(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing drops the flock
            self._lock_fd = None

    def __enter__(self) -> "OutputDir":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.release()
        if exc_type is not None and self.created:  # a failed command leaves no empty folder behind
            (self.path / LOCK_NAME).unlink(missing_ok=True)
            try:
                self.path.rmdir()
            except OSError:
                pass


def claim_output_dir(out, *, manifest: str = FACE_MANIFEST, force: bool = False, option: str = "--out") -> OutputDir:
    """Check, create and lock an output folder (see the module docstring); :class:`OutputDirError` if refused."""
    text = os.fspath(out) if out is not None else ""
    if not str(text).strip():
        raise OutputDirError(f"{option} is empty", hint="give the name of a new folder, e.g. --out out/office")
    path = Path(text).expanduser()
    resolved = path.resolve()
    why = _forbidden(resolved)
    if why:
        raise OutputDirError(f"refusing to write into {why}", where=str(path),
                             hint="give a new folder for the output, e.g. --out out/office")
    if path.exists() and not path.is_dir():
        raise OutputDirError("output path exists and is not a directory", where=str(path),
                             hint=f"choose a directory name for {option}")
    created = not path.exists()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputDirError(f"cannot create output directory: {exc.strerror or exc}", where=str(path)) from None
    if not os.access(path, os.W_OK):
        raise OutputDirError("output directory is not writable", where=str(path))
    claimed = OutputDir(path, manifest, force, created=created)
    try:
        fd = os.open(path / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise OutputDirError(f"cannot create the lock file: {exc.strerror or exc}", where=str(path)) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise OutputDirError("another crowdgen command is writing into this folder", where=str(path),
                             hint="wait for it to finish, or choose another --out") from None
    claimed._lock_fd = fd
    try:
        _accept_contents(claimed)
    except BaseException:
        claimed.release()
        raise
    return claimed


def _accept_contents(claimed: OutputDir) -> None:
    entries = sorted(e.name for e in claimed.path.iterdir() if not e.name.startswith(_OWN_PREFIXES))
    if not entries:
        return
    claimed.previous = read_manifest(claimed.path / claimed.manifest_name)
    if claimed.previous is not None or claimed.force:
        return
    shown = ", ".join(entries[:4]) + (f" and {len(entries) - 4} more" if len(entries) > 4 else "")
    if (claimed.path / claimed.manifest_name).exists():
        problem = (f"its {claimed.manifest_name} was not written by this crowdgen (no valid checksum: edited, "
                   "copied from an older version or forged)")
    else:
        problem = f"it is not empty and holds no crowdgen output (found {shown})"
    raise OutputDirError(f"refusing to write into this folder: {problem}", where=str(claimed.path),
                         hint="choose a new or empty folder, or pass --force to write into it (files of the same "
                              "names are replaced; nothing else is deleted)")


def publish_staged(folder: OutputDir, staging: Path, record: dict | None = None) -> list[Path]:
    """Move every file staged in ``staging`` into the folder, then write its sealed manifest.

    Refuses, before anything moves, to replace a file crowdgen did not write; removes the
    earlier output's files that this one does not rewrite (only while still crowdgen's)."""
    new = sorted(str(p.relative_to(staging)) for p in staging.rglob("*") if p.is_file())
    folder.check_replace(new)
    stale = folder.stale(new)
    written = []
    for rel in new:
        target = folder.path / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(staging / rel, target)
        written.append(target)
    for rel in stale:
        (folder.path / rel).unlink(missing_ok=True)
    manifest = seal_manifest({"format": "crowdgen.outputs/1", **(record or {})}, folder.path, new)
    tmp = folder.path / (folder.manifest_name + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1) + "\n")
    os.replace(tmp, folder.path / folder.manifest_name)
    return written


__all__ = ["BUILD_MANIFEST", "FACE_MANIFEST", "LOCK_NAME", "OutputDir", "OutputDirError", "claim_output_dir",
           "file_sha256", "manifest_checksum", "publish_staged", "read_manifest", "seal_manifest"]
