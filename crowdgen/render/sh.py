"""Second-order spherical-harmonics (SH) lighting of a Lambertian surface.

Shading is ``s(n) = Σ_k γ_k H_k(n)`` over the 9 real SH functions up to order 2,
each pre-multiplied by the Lambertian convolution factor Â_l/π (1, 2/3, 1/4,
Ramamoorthi & Hanrahan 2001) and normalised so that ``γ = (1, 0, …, 0)`` is a
uniform white environment with shading 1 everywhere. γ is given per colour
channel, shape (3, 9) or (9,) for white light. Normals are in camera space:
x right, y up, z towards the viewer.
"""
from __future__ import annotations

import numpy as np

from crowdgen.errors import ValueRangeError

_Y00 = 0.282095
_C1 = 0.488603
_C2 = 1.092548
_C20 = 0.315392
_C22 = 0.546274
_K = np.array([1.0, 2 / 3, 2 / 3, 2 / 3, 1 / 4, 1 / 4, 1 / 4, 1 / 4, 1 / 4]) / _Y00

#: Default light: bright soft ambient, a key from the front and slightly above,
#: a little darker underneath; a soft portrait light like the training photos.
DEFAULT_SH = np.array([0.78, 0.16, 0.30, 0.02, 0.0, 0.03, -0.05, 0.0, -0.02])


def sh_basis(normals: np.ndarray) -> np.ndarray:
    """(N, 9) irradiance basis H_k(n) for unit normals (N, 3)."""
    x, y, z = normals[:, 0], normals[:, 1], normals[:, 2]
    y_lm = np.stack([
        np.full_like(x, _Y00), _C1 * y, _C1 * z, _C1 * x,
        _C2 * x * y, _C2 * y * z, _C20 * (3 * z * z - 1), _C2 * x * z, _C22 * (x * x - y * y),
    ], axis=1)
    return y_lm * _K


def as_rgb_coefficients(coefficients) -> np.ndarray:
    """Validate SH coefficients and broadcast white light to (3, 9)."""
    gamma = np.asarray(coefficients, dtype=np.float64)
    if gamma.shape == (9,):
        gamma = np.tile(gamma, (3, 1))
    if gamma.shape != (3, 9) or not np.all(np.isfinite(gamma)):
        raise ValueRangeError(f"SH lighting needs 9 coefficients (or 3×9 for RGB), got shape {gamma.shape}")
    return gamma


def shade(normals: np.ndarray, coefficients=DEFAULT_SH) -> np.ndarray:
    """(N, 3) linear irradiance per normal, clamped at 0."""
    return np.clip(sh_basis(normals) @ as_rgb_coefficients(coefficients).T, 0.0, None)
