"""Several impression models read together, in units of the photographed population.

A member is an :class:`~crowdgen.impression.model.ImpressionModel` fitted on the same OMI
faces with its own feature set (``both``, ``descriptor`` only, landmark ``geometry`` only).
Each member's type score ``s`` is expressed as ``z = (s − mean) / sd`` with the mean and SD
of that member's scores over the 804 OMI photographs, so ``z`` changes by 1 when a face
moves one standard deviation of the photographed population, whichever member reads it.

Members see different things (the descriptor is built to ignore expression, the geometry
sees only landmarks), so a change that only one of them reports is one a viewer may not
see. :func:`agreed_change` keeps what they agree on: the members' mean change less
``spread`` times their standard deviation.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from crowdgen.checked_npz import digest
from crowdgen.errors import AssetError
from crowdgen.impression.labels import IMPRESSION_TYPES
from crowdgen.impression.model import ImpressionModel

DATA = Path(__file__).resolve().parents[1] / "data"
MEMBER_FILES = {"both": "impression_model.npz", "descriptor": "impression_model_descriptor.npz",
                "geometry": "impression_model_geometry.npz"}
POPULATION_PATH = DATA / "impression_population.json"
#: How many member SDs of disagreement are taken off the mean change.
DEFAULT_SPREAD = 0.5


@dataclass(frozen=True)
class ScoreEnsemble:
    names: tuple[str, ...]
    models: tuple[ImpressionModel, ...]
    mean: np.ndarray  # (M, 8) photo mean of each member's type scores
    sd: np.ndarray    # (M, 8) photo SD

    @property
    def types(self) -> tuple[str, ...]:
        return self.models[0].types

    def z(self, features) -> np.ndarray:
        """(M, 8) for one face's features, (M, N, 8) for several: type scores in photo SD units."""
        s = np.stack([np.asarray(m.type_scores(features), dtype=np.float64) for m in self.models])
        shape = (len(self.models),) + (1,) * (s.ndim - 2) + (s.shape[-1],)
        return (s - self.mean.reshape(shape)) / self.sd.reshape(shape)


def agreed_change(z_after: np.ndarray, z_before: np.ndarray, spread: float = DEFAULT_SPREAD) -> np.ndarray:
    """Per type, the change the members agree on: ``mean_m Δz − spread · sd_m Δz`` over axis 0."""
    dz = np.asarray(z_after, dtype=np.float64) - np.asarray(z_before, dtype=np.float64)
    return dz.mean(axis=0) - spread * dz.std(axis=0)


def population_stats(models: dict[str, ImpressionModel], X: np.ndarray) -> dict:
    """The population file's content: each member's mean and SD over the photos' features ``X``."""
    out = {"types": list(IMPRESSION_TYPES), "members": {}}
    for name, m in models.items():
        s = np.asarray(m.type_scores(X), dtype=np.float64)
        out["members"][name] = {"file": MEMBER_FILES[name], "model_digest": model_digest(m),
                                "mean": np.round(s.mean(0), 6).tolist(), "sd": np.round(s.std(0), 6).tolist()}
    return out


def model_digest(model: ImpressionModel) -> str:
    """Digest of a model's arrays (what its scores depend on), to tie population statistics to it."""
    arrays = model._arrays()
    arrays.pop("meta")
    return digest(arrays)


@lru_cache(maxsize=2)
def load_ensemble(members: tuple[str, ...] = tuple(MEMBER_FILES), path: str | None = None) -> ScoreEnsemble:
    """The shipped members with their photo statistics; :class:`AssetError` if they do not match."""
    path = Path(path or POPULATION_PATH)
    try:
        data = json.loads(path.read_text())
        stats = data["members"]
    except (OSError, ValueError, KeyError) as exc:
        raise AssetError(f"cannot read the impression population statistics: {exc}", where=str(path),
                         hint="rebuild them with scripts/build_impression_ensemble.py") from exc
    models, mean, sd = [], [], []
    for name in members:
        if name not in stats:
            raise AssetError(f"no population statistics for member {name!r}", where=str(path),
                             hint="rebuild them with scripts/build_impression_ensemble.py")
        model = ImpressionModel.load(DATA / MEMBER_FILES[name])
        if stats[name]["model_digest"] != model_digest(model):
            raise AssetError(f"population statistics were computed for another {MEMBER_FILES[name]}",
                             where=str(path), hint="rebuild them with scripts/build_impression_ensemble.py")
        models.append(model)
        mean.append(stats[name]["mean"])
        sd.append(stats[name]["sd"])
    return ScoreEnsemble(tuple(members), tuple(models), np.array(mean), np.maximum(np.array(sd), 1e-6))
