"""Facial expressions from MakeHuman's expression units (for the "influence of expression" study).

Expressions are not part of θ: they are applied on top of a face's vertices,
``V + Σ_u w_u · E_u(ethnicity)``, each unit mixed over the three ethnicity
variants MakeHuman ships (``targets/expression/units/<ethnicity>/``).
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from crowdgen.errors import unknown_name
from crowdgen.face import assets
from crowdgen.face.macro import ETHNICITIES, Macro

#: Named expressions as unit weights (left/right units both listed where they exist).
EXPRESSIONS: dict[str, dict[str, float]] = {
    "smile": {"mouth-corner-puller": 0.7, "mouth-upward-retraction": 0.2},
    "broad smile": {"mouth-corner-puller": 1.0, "mouth-open": 0.25, "eye-left-slit": 0.25, "eye-right-slit": 0.25},
    "frown": {"eyebrows-left-down": 0.7, "eyebrows-right-down": 0.7, "mouth-depression": 0.4},
    "sad": {"eyebrows-left-inner-up": 0.8, "eyebrows-right-inner-up": 0.8, "mouth-depression": 0.6},
    "surprise": {"eyebrows-left-up": 0.8, "eyebrows-right-up": 0.8, "eye-left-opened-up": 0.5,
                 "eye-right-opened-up": 0.5, "mouth-open": 0.4},
    "contempt": {"mouth-compression": 0.5, "eyebrows-left-down": 0.3, "eyebrows-right-down": 0.3},
}


def unit_names() -> list[str]:
    return assets.target_names("expression/units/caucasian")


@lru_cache(maxsize=None)
def _unit(base_index_key: bytes, n_base: int, unit: str, ethnicity: str) -> np.ndarray:
    base_index = np.frombuffer(base_index_key, dtype=np.int64)
    idx, off = assets.load_target(f"targets/expression/units/{ethnicity}/{unit}", n_base)
    remap = np.full(n_base, -1, dtype=np.int64)
    remap[base_index] = np.arange(len(base_index))
    out = np.zeros((len(base_index), 3))
    keep = remap[idx] >= 0
    out[remap[idx[keep]]] = off[keep]
    return out


def expression_delta(model, expression: str | dict[str, float], macro: Macro) -> np.ndarray:
    """(n, 3) vertex offsets of a named expression (or unit → weight dict) for this identity."""
    units = EXPRESSIONS.get(expression) if isinstance(expression, str) else expression
    if units is None:
        raise unknown_name("expression", str(expression), EXPRESSIONS)
    known = set(unit_names())
    n_base = len(assets.load_base_mesh().vertices)
    key = model.arrays["base_index"].astype(np.int64).tobytes()
    delta = np.zeros((model.arrays["base_index"].shape[0], 3))
    for unit, weight in units.items():
        if unit not in known:
            raise unknown_name("expression unit", unit, known)
        for share, ethnicity in zip(macro.ethnicity, ETHNICITIES):
            if share > 0:
                delta += weight * share * _unit(key, n_base, unit, ethnicity)
    return delta
