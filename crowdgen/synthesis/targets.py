"""Target impressions: parsing ``hostile+smart`` and weight specs, and the cost weights.

Weights are *normalised* to sum to 1, so the impression part of the cost
``Σ_k w_k Cp_k`` stays in [0, 1] whatever the number of types and λ keeps the
same meaning for one or several impressions.
"""
from __future__ import annotations

import math

from crowdgen.errors import CrowdgenError, ValueRangeError
from crowdgen.impression import IMPRESSION_TYPES
from crowdgen.impression.labels import SYNONYMS, impression_word, opposites_in  # noqa: F401 (re-exported)
from crowdgen.impression.strength import (DEFAULT_STRENGTH, STRENGTHS, Strength,  # noqa: F401 (re-exported)
                                         parse_strength)


def parse_impressions(spec, weights: str | dict | None = None, where: str = "impressions") -> dict[str, float]:
    """``"hostile+smart"`` (or a list, or a dict type→weight) → normalised weights.

    ``weights`` is ``"hostile=1,smart=0.5"`` or a dict; unnamed types weigh 1.
    """
    if isinstance(spec, dict):
        raw = {}
        for k, v in spec.items():
            t = impression_word(k, where=where)
            raw[t] = raw.get(t, 0.0) + _weight(v, k)
    else:
        if not isinstance(spec, (str, list, tuple)):
            raise CrowdgenError(f"impressions must be a string, a list of types or a dict type → weight, "
                                f"got {type(spec).__name__}", where=where)
        words = spec.replace(",", "+").split("+") if isinstance(spec, str) else [str(w) for w in spec]
        words = [w for w in words if w.strip()]
        if not words:
            raise CrowdgenError("no impression given", hint=f"use one or more of {', '.join(IMPRESSION_TYPES)}, joined by '+'")
        raw = {impression_word(w, where=where): 1.0 for w in words}
    if weights:
        items = weights.items() if isinstance(weights, dict) else _pairs(weights)
        for name, value in items:
            key = impression_word(name, where="--weights")
            if key not in raw:
                raise CrowdgenError(f"weight given for {key!r}, which is not a target impression",
                                    where="--weights", hint=f"targets: {', '.join(raw)}")
            raw[key] = _weight(value, name)
    pair = opposites_in(raw)
    if pair:
        raise CrowdgenError(f"contradictory impressions {pair[0]!r} and {pair[1]!r} (opposites)", where=where,
                            hint="a face cannot be optimised toward both ends of a pair; choose one of them")
    total = sum(raw.values())
    return {k: v / total for k, v in raw.items()}


def _pairs(text: str):
    for item in text.split(","):
        if not item.strip():
            continue
        if "=" not in item:
            raise CrowdgenError(f"expected TYPE=WEIGHT, got {item.strip()!r}", where="--weights",
                                hint="for example --weights hostile=1,smart=0.5")
        name, value = item.split("=", 1)
        yield name, value


def _weight(value, name) -> float:
    try:
        w = float(value)
    except (TypeError, ValueError):
        raise ValueRangeError(f"weight of {name!r} must be a number, got {value!r}") from None
    if not math.isfinite(w) or w <= 0:
        raise ValueRangeError(f"weight of {name!r} must be > 0, got {value!r}")
    return w


def type_needs(strength: Strength, weights: dict[str, float], z_input: dict[str, float]) -> dict[str, float]:
    """Per target type, the rise (SD) it must make: its share of the strength (weight over the
    largest weight) for a relative level; for a percentile, the distance to it (≥ 0)."""
    top = max(weights.values())
    out = {}
    for t, w in weights.items():
        need = strength.needed(z_input[t])
        out[t] = max(0.0, need * (w / top) if strength.sd is not None else need)
    return out
