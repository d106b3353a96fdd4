"""A BVH (Biovision hierarchy) reader in plain numpy.

BVH is text: a ``HIERARCHY`` of joints (``ROOT``/``JOINT name { OFFSET x y z CHANNELS n …
children … }``, ``End Site { OFFSET … }`` for a chain's tip), then ``MOTION`` with ``Frames:``,
``Frame Time:`` and one row of channel values per frame. At rest every joint frame is parallel
to the file's axes and sits at its parent's origin plus ``OFFSET``; in a frame a joint turns by
``R``, the product of its rotation channels in the order they are listed (``Xrotation Yrotation
Zrotation`` → ``Rx · Ry · Rz``, column vectors), in degrees.

Exporters disagree on whether a joint's position channels replace its offset or add to it
(MakeHuman writes six channels on every joint, zero positions on all but the root): this reader
gives them as they are (:meth:`Bvh.positions`) and leaves the choice to its user;
:func:`crowdgen.body.animation.bvh_clip` only uses the root's motion relative to the first frame.

Errors name the file and line (:class:`crowdgen.errors.AssetError`).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crowdgen.body.skeleton import axis_angle
from crowdgen.errors import AssetError

_AXES = {"X": 0, "Y": 1, "Z": 2}
_CHANNELS = {f"{a}{kind}" for a in "XYZ" for kind in ("position", "rotation")}


@dataclass(frozen=True, eq=False)
class Bvh:
    """A parsed BVH file: the joint tree (parents first), its rest offsets and the motion.

    ``offsets`` (J, 3) and ``end_sites`` (J, 3; NaN where a joint has none) are in file units;
    ``channels[j]`` names joint ``j``'s channels and ``columns[j]`` their columns of ``motion``
    (F, C).
    """

    path: str
    joints: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    end_sites: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    columns: tuple[tuple[int, ...], ...]
    frame_time: float
    motion: np.ndarray

    @property
    def n_frames(self) -> int:
        return len(self.motion)

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def index(self, name: str) -> int:
        if name not in self.joints:
            raise AssetError(f"no joint {name!r} in the BVH hierarchy", where=self.path)
        return self.joints.index(name)

    def local_rotations(self) -> np.ndarray:
        """(F, J, 3, 3) each joint's rotation relative to its parent (rest: identity)."""
        f, n = self.n_frames, len(self.joints)
        out = np.tile(np.eye(3), (f, n, 1, 1))
        eye = np.eye(3)
        for j, (names, cols) in enumerate(zip(self.channels, self.columns)):
            for name, col in zip(names, cols):
                if name.endswith("rotation"):
                    out[:, j] = out[:, j] @ axis_angle(eye[_AXES[name[0]]], np.radians(self.motion[:, col]))
        return out

    def positions(self) -> np.ndarray:
        """(F, J, 3) the position channels (0 where a joint has none), file units."""
        out = np.zeros((self.n_frames, len(self.joints), 3))
        for j, (names, cols) in enumerate(zip(self.channels, self.columns)):
            for name, col in zip(names, cols):
                if name.endswith("position"):
                    out[:, j, _AXES[name[0]]] = self.motion[:, col]
        return out

    def world_rotations(self) -> np.ndarray:
        """(F, J, 3, 3) each joint's rotation in the file frame, which is also its turn from rest."""
        local = self.local_rotations()
        out = np.empty_like(local)
        for j, p in enumerate(self.parents):
            out[:, j] = local[:, j] if p < 0 else out[:, p] @ local[:, j]
        return out

    def posed_positions(self, world_rotations: np.ndarray | None = None) -> np.ndarray:
        """(F, J, 3) joint origins in each frame with the root held at its offset (position
        channels not applied): the pose's shape, for directions between joints."""
        g = self.world_rotations() if world_rotations is None else world_rotations
        out = np.zeros((self.n_frames, len(self.joints), 3))
        for j, p in enumerate(self.parents):
            out[:, j] = self.offsets[j] if p < 0 else out[:, p] + g[:, p] @ self.offsets[j]
        return out

    def rest_positions(self) -> np.ndarray:
        """(J, 3) joint origins at rest (file frame and units)."""
        out = np.zeros((len(self.joints), 3))
        for j, p in enumerate(self.parents):
            out[j] = self.offsets[j] + (out[p] if p >= 0 else 0.0)
        return out

    def rest_end_sites(self) -> np.ndarray:
        """(J, 3) the End Site of each joint at rest (NaN where none)."""
        return self.rest_positions() + self.end_sites


class _Tokens:
    """Whitespace tokens with their line numbers, and errors that name the file and line."""

    def __init__(self, text: str, path: str):
        self.path = path
        self.items: list[tuple[str, int]] = [(tok, n) for n, line in enumerate(text.splitlines(), 1)
                                             for tok in line.split()]
        self.i = 0

    def error(self, message: str, line: int | None = None) -> AssetError:
        if line is None:
            line = self.items[min(self.i, len(self.items) - 1)][1] if self.items else 1
        return AssetError(f"malformed BVH: {message}", where=f"{self.path}:{line}")

    def peek(self) -> str | None:
        return self.items[self.i][0] if self.i < len(self.items) else None

    def next(self, what: str) -> tuple[str, int]:
        if self.i >= len(self.items):
            last = self.items[-1][1] if self.items else 1
            raise self.error(f"the file ends where {what} was expected", last)
        self.i += 1
        return self.items[self.i - 1]

    def expect(self, word: str) -> int:
        tok, line = self.next(repr(word))
        if tok != word:
            raise self.error(f"expected {word!r}, found {tok!r}", line)
        return line

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            raise self.error(f"expected a number ({what}), found {tok!r}", line) from None
        if not np.isfinite(value):
            raise self.error(f"{what} is not finite: {tok!r}", line)
        return value

    def integer(self, what: str) -> int:
        tok, line = self.next(what)
        if not tok.isdigit():
            raise self.error(f"expected a whole number ({what}), found {tok!r}", line)
        return int(tok)


def parse_bvh(text: str, path: str = "<bvh>") -> Bvh:
    """Parse BVH text; :class:`AssetError` at ``path:line`` for anything malformed."""
    t = _Tokens(text, path)
    t.expect("HIERARCHY")
    t.expect("ROOT")
    joints: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    ends: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    columns: list[tuple[int, ...]] = []
    n_columns = 0
    stack: list[int] = []  # open joints; -1 marks an End Site block

    def open_joint(parent: int) -> None:
        nonlocal n_columns
        name, line = t.next("a joint name")
        if name in joints:
            raise t.error(f"joint {name!r} appears twice", line)
        joints.append(name)
        parents.append(parent)
        t.expect("{")
        t.expect("OFFSET")
        offsets.append([t.number(f"{name} offset") for _ in range(3)])
        ends.append([np.nan] * 3)
        t.expect("CHANNELS")
        count = t.integer(f"{name} channel count")
        names = []
        for _ in range(count):
            tok, line = t.next("a channel name")
            if tok not in _CHANNELS:
                raise t.error(f"unknown channel {tok!r} of joint {name!r}", line)
            names.append(tok)
        channels.append(tuple(names))
        columns.append(tuple(range(n_columns, n_columns + count)))
        n_columns += count
        stack.append(len(joints) - 1)

    open_joint(-1)
    while stack:
        tok, line = t.next("JOINT, End Site or '}'")
        if tok == "}":
            stack.pop()
        elif tok == "JOINT":
            open_joint(stack[-1])
        elif tok == "End":
            t.expect("Site")
            t.expect("{")
            t.expect("OFFSET")
            ends[stack[-1]] = [t.number("End Site offset") for _ in range(3)]
            t.expect("}")
        else:
            raise t.error(f"expected JOINT, End Site or '}}', found {tok!r}", line)
    if t.peek() == "ROOT":
        raise t.error("more than one ROOT (only one skeleton per file is read)")
    t.expect("MOTION")
    t.expect("Frames:")
    n_frames = t.integer("the frame count")
    t.expect("Frame")
    t.expect("Time:")
    frame_time = t.number("the frame time")
    if frame_time <= 0:
        raise t.error(f"the frame time must be positive, got {frame_time}")
    rest = t.items[t.i:]
    if len(rest) != n_frames * n_columns:
        line = rest[min(len(rest), n_frames * n_columns) - 1][1] if rest else t.items[-1][1]
        raise t.error(f"{n_frames} frames of {n_columns} channels need {n_frames * n_columns} values, "
                      f"found {len(rest)}", line)
    try:
        motion = np.array([float(tok) for tok, _ in rest], dtype=np.float64).reshape(n_frames, n_columns)
    except ValueError:
        bad = next((tok, n) for tok, n in rest if not _is_number(tok))
        raise t.error(f"expected a channel value, found {bad[0]!r}", bad[1]) from None
    if not np.isfinite(motion).all():
        bad = next((tok, n) for tok, n in rest if not np.isfinite(float(tok)))
        raise t.error(f"channel value {bad[0]!r} is not finite", bad[1])
    if n_frames == 0:
        raise t.error("the motion has no frames")
    return Bvh(path=path, joints=tuple(joints), parents=np.array(parents, dtype=np.int64),
               offsets=np.array(offsets, dtype=np.float64), end_sites=np.array(ends, dtype=np.float64),
               channels=tuple(channels), columns=tuple(columns), frame_time=float(frame_time), motion=motion)


def _is_number(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def read_bvh(path: str | os.PathLike) -> Bvh:
    """Read and parse a ``.bvh`` file (:class:`AssetError` when missing, unreadable or malformed)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="strict")
    except (OSError, UnicodeDecodeError) as exc:
        raise AssetError(f"cannot read BVH file: {exc}", where=str(p)) from exc
    return parse_bvh(text, str(p))
