"""The validator's reading in its own process (``crowdgen.studio.engine``): dlib's face detection holds
the interpreter for up to seconds, which would hold up the page's requests and event stream. This module
imports only the validator, so the process starts in a few seconds."""
from __future__ import annotations

import functools

import numpy as np

from crowdgen.validation import load_validator


@functools.lru_cache(maxsize=1)
def _validator():
    return load_validator()


def validator_change(before: np.ndarray, after: np.ndarray) -> list[float]:
    """The change of each impression type (validator SD units) from image ``before`` to ``after``."""
    return [float(c) for c in _validator().change([before], [after])[0]]


def load() -> None:
    """Load the validator (the studio starts its process with this while the user looks)."""
    _validator()
