"""Target impressions: parsing ``hostile+smart`` and weight specs, and the cost weights.

Weights are *normalised* to sum to 1, so the impression part of the cost
``Σ_k w_k Cp_k`` stays in [0, 1] whatever the number of types and λ keeps the
same meaning for one or several impressions.
"""
from __future__ import annotations

import math

from crowdgen.errors import CrowdgenError, ValueRangeError, unknown_name
from crowdgen.impression import IMPRESSION_TYPES

#: Words accepted for each type besides its own name.
SYNONYMS = {
    "intelligent": "smart", "clever": "smart", "dumb": "silly", "goofy": "silly",
    "kind": "friendly", "nice": "friendly", "warm": "friendly", "angry": "hostile", "mean": "hostile",
    "aggressive": "hostile", "funny": "humorous", "humourous": "humorous", "dull": "boring",
    "assertive": "confident", "dominant": "confident", "shy": "unconfident", "insecure": "unconfident",
}


def impression_word(word: str, where: str | None = None) -> str:
    """Normalise one impression word (``Hostile-looking`` → ``hostile``)."""
    w = word.strip().lower()
    if w.endswith("-looking"):
        w = w[: -len("-looking")]
    w = SYNONYMS.get(w, w)
    if w not in IMPRESSION_TYPES:
        raise unknown_name("impression", word.strip(), IMPRESSION_TYPES, where=where)
    return w


def parse_impressions(spec, weights: str | dict | None = None) -> dict[str, float]:
    """``"hostile+smart"`` (or a list, or a dict type→weight) → normalised weights.

    ``weights`` is ``"hostile=1,smart=0.5"`` or a dict; unnamed types weigh 1.
    """
    if isinstance(spec, dict):
        raw = {impression_word(k): _weight(v, k) for k, v in spec.items()}
    else:
        words = spec.replace(",", "+").split("+") if isinstance(spec, str) else list(spec)
        words = [w for w in words if w.strip()]
        if not words:
            raise CrowdgenError("no impression given", hint=f"use one or more of {', '.join(IMPRESSION_TYPES)}, joined by '+'")
        raw = {impression_word(w): 1.0 for w in words}
    if weights:
        items = weights.items() if isinstance(weights, dict) else _pairs(weights)
        for name, value in items:
            key = impression_word(name, where="--weights")
            if key not in raw:
                raise CrowdgenError(f"weight given for {key!r}, which is not a target impression",
                                    where="--weights", hint=f"targets: {', '.join(raw)}")
            raw[key] = _weight(value, name)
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
