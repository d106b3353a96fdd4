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
    """(n, 3) vertex offsets of a named expression, or of a dict of expression units and
    resting-expression channels (:data:`RESTING_CHANNELS`) → weight, for this identity."""
    units = EXPRESSIONS.get(expression) if isinstance(expression, str) else expression
    if units is None:
        raise unknown_name("expression", str(expression), EXPRESSIONS)
    channels = {k: w for k, w in units.items() if k in RESTING_CHANNELS}
    if channels:
        units = dict(units)
        for name in channels:
            del units[name]
        for unit, w in resting_units(channels).items():
            units[unit] = units.get(unit, 0.0) + w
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


#: The resting expression a synthesis may set: channels of MakeHuman's expression units (left and
#: right together, so the face stays symmetric), each with the largest weight it may take. The
#: bounds keep a face at rest (a hint of a smile, lowered brows, narrowed eyes), not a grimace.
RESTING_CHANNELS: dict[str, tuple[dict[str, float], float]] = {
    "smile": ({"mouth-corner-puller": 1.0}, 1.0),
    "mouth-corners-down": ({"mouth-depression": 1.0, "mouth-compression": 0.6}, 0.6),
    "lips-pressed": ({"mouth-compression": 1.0}, 0.6),
    "brows-down": ({"eyebrows-left-down": 1.0, "eyebrows-right-down": 1.0}, 0.8),
    "brows-inner-up": ({"eyebrows-left-inner-up": 1.0, "eyebrows-right-inner-up": 1.0}, 0.6),
    "brows-up": ({"eyebrows-left-up": 1.0, "eyebrows-right-up": 1.0}, 0.6),
    "brows-outer-up": ({"eyebrows-left-extern-up": 1.0, "eyebrows-right-extern-up": 1.0}, 0.5),
    "eyes-narrow": ({"eye-left-slit": 1.0, "eye-right-slit": 1.0}, 0.5),
    "eyes-wide": ({"eye-left-opened-up": 1.0, "eye-right-opened-up": 1.0}, 0.4),
}
EXPRESSION_MODES = ("resting", "none")


def resting_channel_names() -> tuple[str, ...]:
    return tuple(RESTING_CHANNELS)


def resting_bounds() -> np.ndarray:
    """(C,) the largest weight of each resting-expression channel."""
    return np.array([bound for _, bound in RESTING_CHANNELS.values()])


def resting_deltas(model, macro: Macro) -> np.ndarray:
    """(C, n, 3) vertex offsets of the resting-expression channels at weight 1 for this identity."""
    return channel_deltas(model, RESTING_CHANNELS, macro)


def with_resting_expression(model, vertices: np.ndarray, macro: Macro, expression: dict[str, float]) -> np.ndarray:
    """Head vertices with resting-expression channel weights (channel → weight) applied: what the
    renders show of a face whose expression is kept apart from its identity. Unchanged without any."""
    if not expression:
        return vertices
    weights = np.array([expression.get(n, 0.0) for n in RESTING_CHANNELS])
    return vertices + np.tensordot(weights, resting_deltas(model, macro), axes=1)


def resting_units(weights: dict[str, float]) -> dict[str, float]:
    """Expression-unit weights of resting-channel weights (channel → weight)."""
    units: dict[str, float] = {}
    for name, w in weights.items():
        if name not in RESTING_CHANNELS:
            raise unknown_name("resting-expression channel", name, RESTING_CHANNELS)
        for unit, share in RESTING_CHANNELS[name][0].items():
            units[unit] = units.get(unit, 0.0) + float(w) * share
    return units


def channel_deltas(model, weights: dict[str, float], macro: Macro) -> np.ndarray:
    """(C, n, 3) offsets at weight 1 of the resting-expression channels named in ``weights``, in its order."""
    for name in weights:
        if name not in RESTING_CHANNELS:
            raise unknown_name("resting-expression channel", name, RESTING_CHANNELS)
    return np.stack([expression_delta(model, RESTING_CHANNELS[n][0], macro) for n in weights]).reshape(
        len(weights), -1, 3) if weights else np.zeros((0, len(model.arrays["base_index"]), 3))
