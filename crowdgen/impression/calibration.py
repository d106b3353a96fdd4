"""Impression scores relative to a population of CG faces.

The classifiers are calibrated on photographs: relative to the OMI faces, bald
CG renders read as extreme (FINDINGS.md: "glum and out of domain"), so the
photo-relative probability of a type can sit at 0 or 1 for every render and
give an optimiser nothing to climb. The *CG-relative* probability compares a
render's continuous type score ``s`` with the scores of a reference population
of 200 random CG faces (the same seeds as the similarity reference):

    p_cg = sigmoid(1.702 · (s − median_cg) / scale_cg)

0.5 means "as hostile-looking as a typical crowdgen face". The optimiser's
results report both (``scores_*`` is CG-relative, ``scores_photo_*`` photo-relative). The
optimizer's cost no longer uses ``p_cg`` (it saturated after edits no one could see): it follows
levels in SDs of the photographed population (:mod:`crowdgen.impression.ensemble`).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from crowdgen.datacheck import DataCheck
from crowdgen.errors import AssetError
from crowdgen.face.signature import check_data_file

CALIBRATION_PATH = Path(__file__).resolve().parents[1] / "data" / "cg_calibration.json"


@dataclass(frozen=True)
class CGCalibration:
    types: tuple[str, ...]
    median: np.ndarray  # (8,)
    scale: np.ndarray  # (8,)
    meta: dict

    def probabilities(self, type_scores: np.ndarray) -> np.ndarray:
        z = (np.asarray(type_scores, dtype=np.float64) - self.median) / self.scale
        return 1.0 / (1.0 + np.exp(-1.702 * np.clip(z, -40.0, 40.0)))  # clipped: no overflow far out


@lru_cache(maxsize=1)
def load_calibration(path: str | None = None) -> CGCalibration:
    path = Path(path or CALIBRATION_PATH)
    try:
        data = json.loads(path.read_text())
        types = tuple(data["types"])
        median = np.asarray(data["median"], dtype=np.float64)
        scale = np.asarray(data["scale"], dtype=np.float64)
    except (OSError, ValueError, KeyError) as exc:
        raise AssetError(f"cannot read the CG score calibration: {exc}", where=str(path),
                         hint="regenerate it with scripts/build_cg_calibration.py") from exc
    if median.shape != (len(types),) or scale.shape != (len(types),) or not (scale > 0).all():
        raise AssetError("CG score calibration has inconsistent arrays", where=str(path))
    return CGCalibration(types, median, scale, data.get("meta", {}))


CALIBRATION_FIX = "python scripts/build_cg_calibration.py"
CALIBRATION_EFFECT = "CG-relative scores (scores_* in results) are centred on another face model's population"


def check_calibration(model, path: str | None = None) -> DataCheck:
    """Whether the CG score calibration can be used with face model ``model``."""
    path = str(path or CALIBRATION_PATH)
    return check_data_file(model, "CG score calibration", path, lambda: load_calibration(path).meta,
                           CALIBRATION_FIX, CALIBRATION_EFFECT)
