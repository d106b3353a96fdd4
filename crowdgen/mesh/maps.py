"""Material maps derived from a base-colour image, for exporters.

:func:`detail_normal_map` turns the fine detail painted into a skin texture (pores, lines,
wrinkles: darker than the skin around them) into a tangent-space normal map, as texture tools
derive a bump from an albedo: the image's luminance less its blur (σ = :data:`DETAIL_SIGMA` px)
is a height in which dark detail lies lower; the map's normals are that height's slope
(OpenGL / glTF convention: +X toward +u, +Y toward +v, the top of the image).
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

DETAIL_SIGMA = 4.0
#: Height per unit of luminance detail, in pixels: sets how strongly the detail tilts the normals.
DETAIL_STRENGTH = 6.0


def detail_normal_map(image: np.ndarray, strength: float = DETAIL_STRENGTH, sigma: float = DETAIL_SIGMA) -> np.ndarray:
    """(H, W, 3) uint8 tangent-space normal map of the detail in an (H, W, 3) uint8 sRGB image."""
    rgb = np.asarray(image, dtype=np.float64)[..., :3] / 255.0
    luminance = rgb @ np.array([0.2126, 0.7152, 0.0722])
    height = strength * (luminance - ndimage.gaussian_filter(luminance, sigma, mode="nearest"))
    d_row, d_col = np.gradient(height)
    n = np.dstack([-d_col, d_row, np.ones_like(height)])  # rows run down the image, +Y runs up
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    return np.round((n * 0.5 + 0.5) * 255).astype(np.uint8)


def vertex_tangents(positions: np.ndarray, normals: np.ndarray, uv: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(n, 4) float32 tangents for a normal map: xyz along +u on the surface (made orthogonal to
    the normal), w the handedness, so that ``cross(normal, xyz) · w`` runs along +v, the map's +Y
    (``uv`` in the OBJ convention, v up), as glTF's TANGENT attribute asks."""
    p = np.asarray(positions, dtype=np.float64)[triangles]
    t = np.asarray(uv, dtype=np.float64)[triangles]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    inv = np.where(np.abs(det) > 1e-12, 1.0 / np.where(np.abs(det) > 1e-12, det, 1.0), 0.0)[:, None]
    tangent_f = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * inv
    bitangent_f = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * inv
    n = np.asarray(normals, dtype=np.float64)
    tangent = np.zeros_like(n)
    bitangent = np.zeros_like(n)
    for k in range(3):
        np.add.at(tangent, triangles[:, k], tangent_f)
        np.add.at(bitangent, triangles[:, k], bitangent_f)
    tangent -= n * np.einsum("ij,ij->i", n, tangent)[:, None]
    length = np.linalg.norm(tangent, axis=1)
    # a vertex whose triangles have no usable UVs: any direction across the normal
    fallback = np.cross(n, np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]]))
    tangent = np.where(length[:, None] > 1e-12, tangent / np.maximum(length, 1e-12)[:, None], fallback)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    w = np.where(np.einsum("ij,ij->i", np.cross(n, tangent), bitangent) < 0.0, -1.0, 1.0)
    return np.column_stack([tangent, w]).astype(np.float32)
