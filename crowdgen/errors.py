"""Error types of crowdgen.

Every error a user can cause (bad input, a missing asset, a wrong name) is a
:class:`CrowdgenError`.  The CLI prints its message without a traceback and
exits with :attr:`CrowdgenError.exit_code`.
"""
from __future__ import annotations

import difflib
import operator
from typing import Iterable


class CrowdgenError(Exception):
    """Base class for errors caused by input, configuration or assets."""

    exit_code = 2

    def __init__(self, message: str, *, where: str | None = None, hint: str | None = None):
        self.message = message
        self.where = where
        self.hint = hint
        super().__init__(self.format())

    def format(self) -> str:
        text = f"{self.where}: {self.message}" if self.where else self.message
        if self.hint:
            text += f"\n  hint: {self.hint}"
        return text


class AssetError(CrowdgenError):
    """A shipped or cached asset is missing, unreadable or corrupt."""


class UnknownNameError(CrowdgenError):
    """A name (attribute, impression, region, ...) that does not exist."""


class ValueRangeError(CrowdgenError):
    """A numeric value outside its documented range."""


class ImageError(CrowdgenError):
    """An image that cannot be read or holds no detectable face."""


MAX_SEED = 2**63 - 1


def check_seed(value, where: str = "seed") -> int:
    """A seed as an int in [0, 2⁶³); :class:`ValueRangeError` naming ``where`` otherwise."""
    if isinstance(value, bool) or not hasattr(value, "__index__"):  # ints and numpy integers, not floats
        raise ValueRangeError(f"must be a whole number ≥ 0, got {value!r}", where=where)
    seed = operator.index(value)
    if not 0 <= seed <= MAX_SEED:
        raise ValueRangeError(f"must be in [0, 2^63 - 1], got {seed}", where=where,
                              hint="seeds are non-negative; derive one from a name with crowdgen.face.sampling."
                                   "seed_from(...)")
    return seed


def closest_names(name: str, candidates: Iterable[str], n: int = 3) -> list[str]:
    """The candidates most similar to ``name`` (for 'did you mean' hints)."""
    return difflib.get_close_matches(name, list(candidates), n=n, cutoff=0.4)


def unknown_name(kind: str, name: str, candidates: Iterable[str], where: str | None = None) -> UnknownNameError:
    """Build an :class:`UnknownNameError` that lists the closest valid names."""
    candidates = sorted(candidates)
    near = closest_names(name, candidates)
    hint = f"did you mean {', '.join(repr(c) for c in near)}?" if near else None
    if len(candidates) <= 12:
        valid = ", ".join(candidates)
        hint = (hint + " " if hint else "") + f"valid {kind}s: {valid}"
    return UnknownNameError(f"unknown {kind} {name!r}", where=where, hint=hint)
