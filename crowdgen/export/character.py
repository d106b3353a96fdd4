"""A character of a scene (its parts or body, placement and metadata) and the scene's geometry:
placement matrices, environment boxes, the camera's look-at. Shared by the USD and glTF writers."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from crowdgen.body.model import posed_bounds
from crowdgen.mesh.part import MeshPart

#: Name of the metadata dictionary: USD customData ``crowdgen`` on the character prim, glTF
#: ``extras.crowdgen`` on the character's node.
METADATA_KEY = "crowdgen"
#: A head-only character Xform sits this far above its spawn point: the hm08 head is
#: modelled at 0.58–0.85 m above the origin, the body's feet about 0.86 m below it.
#: (A character with a body stands on its spawn point: its soles are at y = 0.)
HEAD_ORIGIN_HEIGHT = 0.86


@dataclass
class StageCharacter:
    """One character of a scene stage."""

    name: str
    parts: list[MeshPart]  # local coordinates, metres (from ``face_parts``)
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)  # spawn point on the floor, metres
    yaw: float = 0.0  # degrees about +Y; 0 faces +Z
    custom_data: dict = field(default_factory=dict)
    theta: np.ndarray | None = None  # needed in blend-shape mode
    body: object | None = None  # a crowdgen.body.Body; then ``parts`` are the body's parts
    lods: tuple = ()  # the body at levels of detail 1, 2, … (crowdgen.body.lod), same skeleton
    clips: tuple = ()  # animations of its skeleton (crowdgen.body.animation.Clip); the first, its idle, plays

    @property
    def matrix(self) -> np.ndarray:
        """The character's placement (a body stands on its point, a bare head is lifted)."""
        return character_matrix(self.position, self.yaw, 0.0 if self.body is not None else HEAD_ORIGIN_HEIGHT)

    def bounds(self) -> np.ndarray:
        """(2, 3) local corners of the character as it stands (posed body, or the head parts)."""
        if self.body is not None:
            return np.array(posed_bounds(self.body))
        lo = np.min([p.positions.min(0) for p in self.parts], axis=0)
        hi = np.max([p.positions.max(0) for p in self.parts], axis=0)
        return np.array([lo, hi])


def character_matrix(position: Sequence[float], yaw: float, lift: float = HEAD_ORIGIN_HEIGHT) -> np.ndarray:
    """4×4 column-vector transform of a character: rotate about Y, then translate
    (``lift`` metres above ``position``)."""
    c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
    m = np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1.0]])
    m[:3, 3] = np.asarray(position, dtype=np.float64) + (0.0, lift, 0.0)
    return m


def box_mesh(size: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """(8, 3) corners and (12, 3) outward counter-clockwise triangles of a box centred at 0."""
    corners = (np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij")).reshape(3, -1).T - 0.5) * size
    quads = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]])
    tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    return corners, tris


def box_matrix(center: Sequence[float], yaw: float) -> np.ndarray:
    return character_matrix(center, yaw, 0.0)


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """4×4 column-vector camera-to-world transform (USD cameras look down −Z, +Y up)."""
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross((0.0, 1.0, 0.0), back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, up, back, eye
    return m


def character_metadata(data: dict | None) -> dict:
    """The ``crowdgen`` metadata dictionary of a character (or stage) as plain values: the one
    form both formats store (USD customData ``crowdgen``, glTF ``extras.crowdgen``), so they hold
    the same keys and values. Keys given as ``"crowdgen:seed"`` or ``"seed"`` both become ``seed``;
    dictionaries are sorted by key (equal input gives equal bytes)."""
    if not data:
        return {}
    return plain_value({(k[len(METADATA_KEY) + 1:] if k.startswith(METADATA_KEY + ":") else k): v
                        for k, v in data.items()})


def plain_value(value):
    """``value`` as plain Python: dicts (str keys, sorted), lists, bool, int, float (a NaN or
    infinity as its string, which JSON cannot hold), anything else as its string."""
    if isinstance(value, dict):
        return {str(k): plain_value(value[k]) for k in sorted(value, key=str)}
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else str(float(value))
    if isinstance(value, (list, tuple, np.ndarray)):
        return [plain_value(v) for v in value]
    return str(value)
