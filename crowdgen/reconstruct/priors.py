"""Per-impression normal priors over θ, for the optimiser's Prior-Move.

Built by ``scripts/reconstruct_omi.py`` from the 3-D reconstructions of the 804 OMI
training faces: for each of the 8 impression types, the faces in the top tercile of
that type's combined rating give a mean and a diagonal standard deviation of θ
(so of every region's v_r and t_r), plus the type-separating direction
``mean(type) − mean(opposite type)``; the overall mean and sd are over all faces.

The same statistics are also kept for the *offsets* ``θ − θ_macro``: each
reconstruction minus the θ of its own macro identity (sex, age, ethnicity,
height) with no attributes. Absolute θ blocks carry the macro identity and even
the head's position (a woman's head sits ~1.7 dm lower than the population mean),
so pasting a drawn absolute v_r into another face tears it at the region seams;
the optimiser's Prior-Move therefore draws offsets and adds them to the
character's own macro θ (:meth:`ImpressionPriors.sample_offset`).

*Photographic demographics* (:meth:`ImpressionPriors.demographic_offset`): a least-
squares fit, over the adult reconstructions, of the offsets on the rated gender,
age and ethnicity shares. MakeHuman's macro sliders under-express the sex differences that
photographed faces show (as the 68 landmarks and the photo texture carry them):
with them alone the impression model put CG men only 17 points above CG women on
OMI's gender scale. A character's starting face is its macro θ plus this offset
(``docs/impressions.md``). Only the geometry is kept: a photo colours just the
texels it covers, under its camera's white balance, and the texture terms painted
masks with edges on the front of the face.

The file ``crowdgen/data/impression_priors.npz`` is derived from One Million
Impressions and is therefore **CC BY-NC-SA 4.0** (non-commercial, share-alike); see
``impression_priors.LICENSE.txt``.  It holds θ coordinates, so it is tied to the face model it
was built on: its metadata records that model's id (``face_model``), and :func:`check_priors`
says whether this machine's model is numerically the same (:mod:`crowdgen.face.signature`).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from crowdgen.datacheck import DataCheck, warn_unusable
from crowdgen.errors import AssetError, unknown_name
from crowdgen.face.regions import REGIONS
from crowdgen.face.signature import check_built_on
from crowdgen.impression.labels import IMPRESSION_TYPES, OPPOSITE
from crowdgen.similarity.metric import DATA_DIR, load_checked_npz

PRIORS_PATH = DATA_DIR / "impression_priors.npz"
PRIORS_FORMAT = "crowdgen-impression-priors/1"
LICENSE = ("CC BY-NC-SA 4.0: derived from the One Million Impressions data "
           "(Peterson et al. 2022); non-commercial, share-alike")
PARTS = ("v", "t")


@dataclass(frozen=True)
class ImpressionPriors:
    """Diagonal Gaussian priors over θ per impression type (see the module docstring)."""

    type_mean: np.ndarray      # (8, D)
    type_sd: np.ndarray        # (8, D)
    type_count: np.ndarray     # (8,)
    overall_mean: np.ndarray   # (D,)
    overall_sd: np.ndarray     # (D,)
    directions: np.ndarray     # (8, D) mean(type) - mean(opposite)
    n_components: int
    meta: dict
    types: tuple[str, ...] = IMPRESSION_TYPES
    offset_type_mean: np.ndarray | None = None   # (8, D) of θ − θ_macro
    offset_type_sd: np.ndarray | None = None     # (8, D)
    offset_overall_mean: np.ndarray | None = None
    offset_overall_sd: np.ndarray | None = None
    # photographic demographics, geometry part only (the texture halves are zero)
    demographic_gender: np.ndarray | None = None  # (D,) θ offset per unit of macro gender (0 woman … 1 man)
    demographic_age: np.ndarray | None = None     # (D,) θ offset per decade of age
    demographic_ethnicity: np.ndarray | None = None  # (2, D) per unit share of African, Asian (European: reference)
    demographic_centre: np.ndarray | None = None  # (gender, age in years, African, Asian share) of the fitted faces
    demographic_age_range: np.ndarray | None = None  # (youngest, oldest) rated age fitted (years)

    @property
    def has_demographics(self) -> bool:
        return self.demographic_gender is not None

    def demographic_offset(self, gender: float, age_years: float, ethnicity) -> np.ndarray:
        """θ offset that photographed faces of this gender, age and ethnicity mix (African,
        Asian, European shares) show beyond their macro θ: ``b_g·(g − ḡ) + b_a·(clip(age) −
        ā)/10 + B_e·(shares − s̄)`` (zero at the population centre)."""
        if not self.has_demographics:
            raise AssetError("these impression priors hold no demographic offsets; "
                             "rebuild them with scripts/reconstruct_omi.py")
        g0, a0, af0, as0 = self.demographic_centre
        lo, hi = self.demographic_age_range
        age = float(np.clip(age_years, lo, hi))
        shares = np.asarray(ethnicity, dtype=np.float64)
        shares = shares / shares.sum()
        return (self.demographic_gender * (float(gender) - g0) + self.demographic_age * (age - a0) / 10.0
                + (shares[0] - af0) * self.demographic_ethnicity[0] + (shares[1] - as0) * self.demographic_ethnicity[1])

    # ----------------------------------------------------------- indexing
    def _type(self, name: str | None) -> int | None:
        if name is None or name == "overall":
            return None
        if name not in self.types:
            raise unknown_name("impression type", name, self.types)
        return self.types.index(name)

    def block(self, region: str, part: str = "v") -> slice:
        """Slice of θ holding ``v_r`` (part "v") or ``t_r`` (part "t") of a region."""
        if region not in REGIONS:
            raise unknown_name("region", region, REGIONS)
        if part not in PARTS:
            raise unknown_name("θ part", part, PARTS)
        m = self.n_components
        start = (PARTS.index(part) * len(REGIONS) + REGIONS.index(region)) * m
        return slice(start, start + m)

    def mean(self, type: str | None = None, region: str | None = None, part: str = "v") -> np.ndarray:
        """Mean θ of a type (None/"overall": all faces), or of one region's v_r / t_r."""
        k = self._type(type)
        vec = self.overall_mean if k is None else self.type_mean[k]
        return vec.copy() if region is None else vec[self.block(region, part)].copy()

    def sd(self, type: str | None = None, region: str | None = None, part: str = "v") -> np.ndarray:
        k = self._type(type)
        vec = self.overall_sd if k is None else self.type_sd[k]
        return vec.copy() if region is None else vec[self.block(region, part)].copy()

    def direction(self, type: str, region: str | None = None, part: str = "v") -> np.ndarray:
        """mean(type) − mean(OPPOSITE[type]) in θ (or in one region block)."""
        vec = self.directions[self._type(type)]
        return vec.copy() if region is None else vec[self.block(region, part)].copy()

    # ----------------------------------------------------------- sampling
    def sample(self, type: str | None, region: str, rng: np.random.Generator, part: str = "both",
               scale: float = 1.0):
        """A draw of a region's coefficients from N(mean, (scale·sd)²) of the type.

        ``part`` "v" or "t" → one (m,) array; "both" → ``(v_r, t_r)``.
        """
        if part == "both":
            return tuple(self.sample(type, region, rng, p, scale) for p in PARTS)
        mu, sd = self.mean(type, region, part), self.sd(type, region, part)
        return mu + scale * sd * rng.standard_normal(mu.shape)

    @property
    def has_offsets(self) -> bool:
        return self.offset_type_mean is not None

    def offset_mean(self, type: str | None = None, region: str | None = None, part: str = "v") -> np.ndarray:
        """Mean of θ − θ_macro over a type's faces (or all faces), whole or one block."""
        self._need_offsets()
        k = self._type(type)
        vec = self.offset_overall_mean if k is None else self.offset_type_mean[k]
        return vec.copy() if region is None else vec[self.block(region, part)].copy()

    def offset_sd(self, type: str | None = None, region: str | None = None, part: str = "v") -> np.ndarray:
        self._need_offsets()
        k = self._type(type)
        vec = self.offset_overall_sd if k is None else self.offset_type_sd[k]
        return vec.copy() if region is None else vec[self.block(region, part)].copy()

    def sample_offset(self, type: str | None, region: str, rng: np.random.Generator, part: str = "v",
                      scale: float = 1.0) -> np.ndarray:
        """A draw of a region's offset from its macro θ, N(mean, (scale·sd)²) of the type."""
        mu, sd = self.offset_mean(type, region, part), self.offset_sd(type, region, part)
        return mu + scale * sd * rng.standard_normal(mu.shape)

    def _need_offsets(self):
        if not self.has_offsets:
            raise AssetError("these impression priors hold no offset statistics; "
                             "rebuild them with scripts/reconstruct_omi.py")

    def sample_theta(self, type: str | None, rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
        """A whole θ drawn from the type's diagonal Gaussian."""
        mu, sd = self.mean(type), self.sd(type)
        return mu + scale * sd * rng.standard_normal(mu.shape)

    def log_density(self, theta: np.ndarray, type: str | None = None) -> float:
        """Diagonal-Gaussian log density of θ under a type's prior (up to a constant)."""
        mu, sd = self.mean(type), self.sd(type)
        z = (np.asarray(theta, dtype=np.float64) - mu) / sd
        return float(-0.5 * z @ z - np.log(sd).sum())

    def compatible_with(self, model) -> bool:
        """True if the priors were built on a face model numerically the same as ``model``."""
        return check_priors(model, self).ok


def load_priors(path: str | os.PathLike | None = None, model=None) -> ImpressionPriors:
    """Read the shipped priors (or ``path``); :class:`AssetError` if missing, corrupt or edited.

    With ``model``, warns (:class:`~crowdgen.datacheck.DataWarning`) when they cannot be used with it.
    """
    path = Path(path) if path is not None else PRIORS_PATH
    arrs, meta = load_checked_npz(path, PRIORS_FORMAT, "impression priors")
    need = ("type_mean", "type_sd", "type_count", "overall_mean", "overall_sd", "directions")
    missing = [k for k in need if k not in arrs]
    if missing:
        raise AssetError(f"impression priors lack {', '.join(missing)}", where=str(path))
    types = tuple(meta.get("types", IMPRESSION_TYPES))
    d = arrs["overall_mean"].shape[0]
    m = int(meta.get("n_components", d // (2 * len(REGIONS))))
    if arrs["type_mean"].shape != (len(types), d) or d != 2 * len(REGIONS) * m:
        raise AssetError(f"impression priors have inconsistent shapes {arrs['type_mean'].shape}", where=str(path))
    pri = ImpressionPriors(
        *(np.asarray(arrs[k], dtype=np.float64) for k in need[:2]), np.asarray(arrs["type_count"]),
        *(np.asarray(arrs[k], dtype=np.float64) for k in need[3:]), m, meta, types)
    offsets = ("offset_type_mean", "offset_type_sd", "offset_overall_mean", "offset_overall_sd")
    if all(k in arrs for k in offsets):
        if arrs["offset_type_mean"].shape != (len(types), d):
            raise AssetError(f"impression priors: offset statistics have shape {arrs['offset_type_mean'].shape}",
                             where=str(path))
        pri = replace(pri, **{k: np.asarray(arrs[k], dtype=np.float64) for k in offsets})
    demographics = ("demographic_gender", "demographic_age", "demographic_ethnicity", "demographic_centre",
                    "demographic_age_range")
    if all(k in arrs for k in demographics):
        shapes = tuple(arrs[k].shape for k in demographics)
        if shapes != ((d,), (d,), (2, d), (4,), (2,)):
            raise AssetError(f"impression priors: demographic offsets have shapes {shapes}", where=str(path))
        pri = replace(pri, **{k: np.asarray(arrs[k], dtype=np.float64) for k in demographics})
    if model is not None:
        warn_unusable([check_priors(model, pri, path)])
    return pri


PRIORS_FIX = "python scripts/reconstruct_omi.py (rebuilds the priors on this face model)"
PRIORS_EFFECT = "synthesis runs without Prior-Move and without the photographic demographic offset"


def check_priors(model, priors: ImpressionPriors | None = None, path=None) -> DataCheck:
    """Whether the priors (shipped, or ``priors``) can be used with ``model``."""
    path = Path(path) if path is not None else PRIORS_PATH
    if priors is None:
        try:
            priors = load_priors(path)
        except AssetError as exc:
            return DataCheck("impression priors", str(path), False, exc.message, PRIORS_FIX, PRIORS_EFFECT)
    check = check_built_on(model, priors.meta.get("face_model"), "impression priors", path, PRIORS_FIX,
                           PRIORS_EFFECT)
    if check.ok and not priors.has_offsets:
        return DataCheck("impression priors", str(path), False, "it holds no offset statistics", PRIORS_FIX,
                         PRIORS_EFFECT)
    return check


__all__ = ["ImpressionPriors", "LICENSE", "OPPOSITE", "PRIORS_FORMAT", "PRIORS_PATH", "check_priors", "load_priors"]
