"""Test helper: damage a file the way a bad disk or an interrupted copy would."""
from __future__ import annotations

import shutil
from pathlib import Path


def flip_byte(path: Path, at: float = 0.5, mask: int = 0xFF) -> Path:
    """XOR one byte of ``path`` in place, ``at`` a fraction of its length."""
    data = bytearray(Path(path).read_bytes())
    data[int(len(data) * at)] ^= mask
    Path(path).write_bytes(bytes(data))
    return Path(path)


def damaged_copy(source: Path, target: Path, at: float = 0.5, mask: int = 0xFF) -> Path:
    """A copy of ``source`` at ``target`` with one byte flipped."""
    shutil.copy(source, target)
    return flip_byte(target, at, mask)
