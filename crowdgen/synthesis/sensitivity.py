"""What each edit does to the impression scores, measured once: the guide of the moves.

For every attribute (β = +0.6 and −0.6 from a face) and every resting-expression channel
(at 80 % of its bound), the change of each type's agreed score (ensemble members, several
views, image-detected landmarks: what :class:`~crowdgen.synthesis.evaluator.FaceEvaluator`
reads) averaged over a few random faces. Region-Move and Expression-Move draw most of their
proposals in proportion to the expected gain of the target types (the paper's data-driven
proposals, here driven by the scorers' own measured response rather than by artists' edits
alone); the rest stay unguided, so nothing is out of reach.

File: ``crowdgen/data/impression_sensitivity.npz`` (checked npz), built by
``scripts/build_impression_sensitivity.py`` for one face model.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from crowdgen.checked_npz import load_checked_npz
from crowdgen.datacheck import DataCheck
from crowdgen.face.signature import check_data_file

SENSITIVITY_PATH = Path(__file__).resolve().parents[1] / "data" / "impression_sensitivity.npz"
FORMAT = "crowdgen-impression-sensitivity/1"
#: β of the attribute probes and the share of a channel's bound the expression probes use.
PROBE_BETA = 0.6
PROBE_CHANNEL_SHARE = 0.8
SENSITIVITY_FIX = "python scripts/build_impression_sensitivity.py"
SENSITIVITY_EFFECT = "Region-Move and Expression-Move propose edits without knowing which ones help (slower)"


@dataclass(frozen=True)
class Sensitivity:
    types: tuple[str, ...]
    attributes: tuple[str, ...]
    channels: tuple[str, ...]
    attribute_gain: np.ndarray  # (A, 2, 8): agreed change at β = +PROBE_BETA, −PROBE_BETA
    channel_gain: np.ndarray    # (C, 8): agreed change at PROBE_CHANNEL_SHARE of the bound
    meta: dict

    def for_targets(self, weights: dict[str, float], attributes, channels) -> tuple[np.ndarray, np.ndarray]:
        """(A, 2) attribute gains (+, −) and (C,) channel gains of a weighted target, in the
        order of ``attributes`` and ``channels`` (0 for names the file does not hold)."""
        w = np.zeros(len(self.types))
        for t, v in weights.items():
            w[self.types.index(t)] = v
        a_index = {n: i for i, n in enumerate(self.attributes)}
        c_index = {n: i for i, n in enumerate(self.channels)}
        a_gain = np.zeros((len(attributes), 2))
        for i, n in enumerate(attributes):
            if n in a_index:
                a_gain[i] = self.attribute_gain[a_index[n]] @ w
        c_gain = np.array([self.channel_gain[c_index[n]] @ w if n in c_index else 0.0 for n in channels])
        return a_gain, c_gain


@lru_cache(maxsize=2)
def load_sensitivity(path: str | None = None) -> Sensitivity:
    arrays, meta = load_checked_npz(path or SENSITIVITY_PATH, FORMAT, what="impression sensitivity")
    return Sensitivity(tuple(meta["types"]), tuple(meta["attributes"]), tuple(meta["channels"]),
                       arrays["attribute_gain"], arrays["channel_gain"], meta)


def check_sensitivity(model, path: str | None = None) -> DataCheck:
    """Whether the sensitivity file can guide the moves of face model ``model``."""
    path = str(path or SENSITIVITY_PATH)
    return check_data_file(model, "impression sensitivity", path, lambda: load_sensitivity(path).meta,
                           SENSITIVITY_FIX, SENSITIVITY_EFFECT)
