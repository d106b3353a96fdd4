"""Personality-impression models of faces (trained on One Million Impressions).

Public surface: :class:`ImpressionModel`, :func:`load_default_model`,
:func:`extract_features`, :data:`IMPRESSION_TYPES` and :data:`OPPOSITE`.
The shipped model is CC BY-NC-SA 4.0 (derived from OMI; non-commercial).
"""
from __future__ import annotations

import functools
from pathlib import Path

from crowdgen.impression.features import FaceFeatures, extract_features, extract_features_batch
from crowdgen.impression.labels import IMPRESSION_TYPES, OPPOSITE
from crowdgen.impression.model import ImpressionModel

DEFAULT_MODEL_PATH = Path(__file__).resolve().parents[1] / "data" / "impression_model.npz"

__all__ = ["IMPRESSION_TYPES", "OPPOSITE", "FaceFeatures", "ImpressionModel", "DEFAULT_MODEL_PATH",
           "extract_features", "extract_features_batch", "load_default_model"]


@functools.lru_cache(maxsize=1)
def load_default_model() -> ImpressionModel:
    """The shipped model (fitted on the 804 OMI training faces, seed 0), cached."""
    return ImpressionModel.load(DEFAULT_MODEL_PATH)
