"""A mesh part: what every exporter and the body builder pass around.

Positions are metres, Y up, the face toward +Z; UVs follow the OBJ convention (v up, image row
0 at v = 1; glTF writers flip v themselves). All arrays of a part are read-only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: MakeHuman units are decimetres.
METRES_PER_UNIT = 0.1
#: The normal of a vertex that no triangle gives a direction (readers and validators reject zero normals).
NO_NORMAL = (0.0, 0.0, 1.0)
#: Roughness of an exported material (glTF, USD and OBJ alike): per part, else :data:`ROUGHNESS`.
ROUGHNESS = 0.6
PART_ROUGHNESS = {"skin": 0.55, "eyes": 0.1, "teeth": 0.35, "hair": 0.45, "outfit": 0.85, "shoes": 0.45}


@dataclass(frozen=True, eq=False)
class MeshPart:
    """One part of a face mesh; all arrays are read-only."""

    name: str  # "skin", "eyes", "teeth" or "hair"
    positions: np.ndarray  # (k, 3) float64, metres
    normals: np.ndarray  # (k, 3) float64, unit length
    uv: np.ndarray  # (k, 2) float64, OBJ convention (v up)
    triangles: np.ndarray  # (t, 3) int64 indices into positions, counter-clockwise seen from outside
    texture: np.ndarray | None  # (H, W, 3) uint8 sRGB base-colour image, or None
    base_colour: tuple[float, float, float]  # sRGB in [0, 1]; multiplies the texture
    # for exporters (renders read neither): the texture's coverage (H, W) uint8, exported as its alpha
    # with an alpha mask (hair strands), and a tangent-space normal map (H', W', 3) uint8 (+Y = +v)
    alpha: np.ndarray | None = None
    normal_map: np.ndarray | None = None

    @property
    def roughness(self) -> float:
        return PART_ROUGHNESS.get(self.name, ROUGHNESS)

    def texture_rgba(self) -> np.ndarray | None:
        """The base-colour image as exported: RGB, or RGBA with the part's coverage."""
        if self.texture is None or self.alpha is None:
            return self.texture
        return np.dstack([self.texture, self.alpha])

    @property
    def n_vertices(self) -> int:
        return len(self.positions)


def frozen_array(array: np.ndarray, dtype=None) -> np.ndarray:
    """A read-only copy (the arrays of a MeshPart, a Body are shared, never edited)."""
    out = np.array(array, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


def texture_wraps(part: MeshPart) -> bool:
    """Whether a part's UVs run outside [0, 1] (the hair's strands repeat around the head):
    its texture must be sampled with *repeat*, not clamped to the edge."""
    return part.texture is not None and len(part.uv) > 0 and bool(
        (part.uv.min() < -1e-6) or (part.uv.max() > 1.0 + 1e-6))


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """The sRGB transfer function inverted (glTF colour factors are linear)."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def part_name(part: MeshPart, name_prefix: str | None) -> str:
    """``"{prefix}_{part}"``, or the bare part name without a prefix."""
    return f"{name_prefix}_{part.name}" if name_prefix else part.name
