"""A region texture space learned from photographs (the paper's t_r, fitted on real skin).

Built by ``scripts/build_photo_texture_space.py`` from the photo albedos of the OMI training
faces (:mod:`crowdgen.reconstruct.photo_texture`): per region r of :data:`REGIONS`, the mean
albedo ``μ_r``, m orthonormal components ``U_r`` and their SDs ``σ_r`` (PCA over the kept faces
symmetrised), so a region's texels are ``μ_r + U_r (σ_r ⊙ c_r)`` for coefficients
``c_r`` in population SDs.

*Demographics*: the coefficients are regressed on the rated gender (0–1), age (decades),
ethnicity shares (African, Asian; European the reference) and the skin tone fitted to the photo
(0 lightest … 1 darkest within the ethnicity mix, as ``Face.skin_tone``): ``c = A d + b + r``,
with the residual ``r`` drawn from its joint covariance over all regions, one per sex
(``r = L ε``): a face's regions share its skin, so they vary together, and women draw no beard.
:meth:`PhotoTextureSpace.sample_code` draws ``ε`` from a seed, so a 70-year-old man gets an old
man's skin and another seed another old man's.

*Named directions* (:func:`fit_direction`): the change of the coefficients that comes with a
named property of the photographed skin (rated age, fitted skin tone, a measured beard shadow),
regressed over the kept faces with the other demographics held fixed, per two population SDs of
the property. They are means over hundreds of faces, so they stay smooth across the region
borders; ``scripts/build_photo_texture_directions.py`` writes them for the shipped space
(``crowdgen/data/photo_texture_directions.npz``), and the face model offers them as texture
attributes (``tex-photo-*``, :data:`crowdgen.face.catalogue.PHOTO_DIRECTIONS`).

The data files ``crowdgen/data/photo_texture_space.npz`` and ``photo_texture_directions.npz``
derive from One Million Impressions photos and are therefore **CC BY-NC-SA 4.0**
(``photo_texture_space.LICENSE.txt``, ``photo_texture_directions.LICENSE.txt``). The space holds
per-texel arrays of one head layout, and loading checks that layout against the model's; the
directions record the digest of the space they were fitted in.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from crowdgen.checked_npz import load_checked_npz, save_checked_npz
from crowdgen.errors import AssetError, ValueRangeError
from crowdgen.face.regions import REGIONS

SPACE_PATH = Path(__file__).resolve().parents[1] / "data" / "photo_texture_space.npz"
SPACE_FORMAT = "crowdgen-photo-texture-space-v1"
LICENSE = "CC BY-NC-SA 4.0 (derived from One Million Impressions photos; see photo_texture_space.LICENSE.txt)"
#: Demographic predictors, in this order: rated gender / 100, age in decades, African share, Asian
#: share, fitted skin tone.
PREDICTORS = ("gender", "age_decades", "african", "asian", "skin_tone")
DIRECTIONS_PATH = SPACE_PATH.with_name("photo_texture_directions.npz")
DIRECTIONS_FORMAT = "crowdgen-photo-texture-directions-v1"
DIRECTIONS_LICENSE = ("CC BY-NC-SA 4.0 (derived from One Million Impressions photos and ratings; "
                      "see photo_texture_directions.LICENSE.txt)")
#: A named direction's unit (β = 1): this many population SDs of its property.
DIRECTION_SDS = 2.0


def layout_digest(flat_index: np.ndarray, region: np.ndarray) -> str:
    """Identity of a texel layout (which atlas texels, in which regions)."""
    h = hashlib.sha256(np.ascontiguousarray(flat_index, dtype=np.int64).tobytes())
    h.update(np.ascontiguousarray(region, dtype=np.int64).tobytes())
    return h.hexdigest()[:16]


def _pca(x: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean (D,), basis (D, k) orthonormal, sd (k,)) of the rows of x, k ≤ m, via the Gram matrix."""
    mean = x.mean(axis=0)
    xc = x - mean
    gram = xc @ xc.T / (len(x) - 1)
    vals, vecs = np.linalg.eigh(gram)
    order = np.argsort(vals)[::-1][:m]
    vals, vecs = np.maximum(vals[order], 0.0), vecs[:, order]
    keep = vals > vals[0] * 1e-8
    vals, vecs = vals[keep], vecs[:, keep]
    basis = xc.T @ vecs / np.sqrt(vals * (len(x) - 1))
    # sign convention: the largest |entry| of each component is positive
    flip = np.sign(basis[np.abs(basis).argmax(axis=0), np.arange(basis.shape[1])])
    return mean, basis * flip, np.sqrt(vals)


def mirror_texels(positions: np.ndarray, tolerance: float = np.inf) -> np.ndarray:
    """(P,) each texel's mirror texel (nearest to (−x, y, z) on the neutral head); itself when
    none lies within ``tolerance`` (model units)."""
    dist, index = cKDTree(positions).query(positions * (-1.0, 1.0, 1.0))
    return np.where(dist <= tolerance, index, np.arange(len(positions)))


def share_calibration(shares: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per ethnicity (columns of ``shares`` (N, k); the rest of each row, 1 − Σ, is the European
    share), the mean rated share of the faces it is not the largest share of, and of the faces it
    is: what a macro share of 0 and of 1 correspond to.

    Raters split their votes: a face everyone sees as Black has a rated African share of about
    0.57, not 1. Queried with a macro share of 1, a regression on rated shares would extrapolate
    twice as far as any photographed face (orange, over-saturated dark skin)."""
    shares = np.asarray(shares, dtype=np.float64)
    lead = np.column_stack([shares, 1.0 - shares.sum(axis=1)]).argmax(axis=1)
    none = np.array([shares[lead != j, j].mean() for j in range(shares.shape[1])])
    clear = np.array([shares[lead == j, j].mean() if (lead == j).any() else 1.0 for j in range(shares.shape[1])])
    return none, clear


def macro_shares(shares: np.ndarray, none: np.ndarray, clear: np.ndarray) -> np.ndarray:
    """Rated shares in macro units: 0 at ``none``, 1 at ``clear`` (linear, not clipped)."""
    return (np.asarray(shares, dtype=np.float64) - none) / np.maximum(clear - none, 1e-9)


def predictor_matrix(demographics: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 5) :data:`PREDICTORS` of (N, 5) demographics (rated gender 0–100 / 100, age in years, rated
    African and Asian shares, skin tone): age in decades and the shares in macro units
    (:func:`share_calibration` over these faces); and the calibration (none, clear)."""
    d = np.array(demographics, dtype=np.float64)
    share_none, share_clear = share_calibration(d[:, 2:4])
    d[:, 2:4] = macro_shares(d[:, 2:4], share_none, share_clear)
    return d * (1.0, 0.1, 1.0, 1.0, 1.0), share_none, share_clear


def fit_space(model, albedo_u8: np.ndarray, demographics: np.ndarray, m: int = 40) -> tuple[dict, dict]:
    """Arrays of the texture space from (N, P, 3) uint8 albedos and (N, 5) demographics
    (rated gender 0–100 / 100, age in years, rated African and Asian shares, skin tone); and fit
    statistics. The shares are regressed in macro units (:func:`share_calibration`), so that the
    code of a macro-African face is that of the photographed faces raters see as Black."""
    d, share_none, share_clear = predictor_matrix(demographics)
    tm = model.texel_map
    mirror = mirror_texels(model.texel_positions)
    x = albedo_u8.astype(np.float32) / 255.0
    # symmetrised faces: what is left of the photo's light after its removal is mostly one-sided,
    # and a face's own asymmetries are small beside it
    x = 0.5 * (x + x[:, mirror])
    n_half = len(albedo_u8)
    arrays: dict[str, np.ndarray] = {"texel_flat": tm.flat_index, "texel_region": tm.region}
    coeffs, stats = [], {"n_faces": int(n_half), "explained": {}, "rms_8bit": {}}
    for r, name in enumerate(REGIONS):
        idx = np.flatnonzero(tm.region == r)
        xr = x[:, idx].reshape(len(x), -1).astype(np.float64)
        mean, basis, sd = _pca(xr, m)
        c = (xr - mean) @ basis / sd
        total = float(((xr - mean) ** 2).sum())
        resid = xr - mean - (c * sd) @ basis.T
        stats["explained"][name] = round(1.0 - float((resid ** 2).sum()) / max(total, 1e-12), 4)
        stats["rms_8bit"][name] = round(float(np.sqrt((resid ** 2).mean()) * 255), 2)
        k = basis.shape[1]
        pad = m - k
        arrays[f"mean_{r}"] = mean.astype(np.float32)
        # int8 per component (scale = max |entry| / 127): half the bytes of float16, and the
        # texture error it adds stays below 0.5/255 for codes within 3 SDs (measured in stats)
        basis = np.pad(basis, ((0, 0), (0, pad)))
        scale = np.maximum(np.abs(basis).max(axis=0), 1e-12) / 127.0
        arrays[f"basis_{r}"] = np.round(basis / scale).astype(np.int8)
        arrays[f"basis_scale_{r}"] = scale.astype(np.float32)
        q = arrays[f"basis_{r}"] * scale
        probe = np.random.default_rng(r).standard_normal((16, m)) * np.pad(sd, (0, pad))
        stats.setdefault("quantisation_rms_8bit", {})[name] = round(
            float(np.sqrt(((probe @ (q - basis).T) ** 2).mean()) * 255), 3)
        arrays[f"sd_{r}"] = np.pad(sd, (0, pad)).astype(np.float32)
        coeffs.append(np.pad(c, ((0, 0), (0, pad))))
    c = np.concatenate(coeffs, axis=1)                        # (2N, R·m)
    centre = d.mean(axis=0)
    X = np.column_stack([np.ones(len(d)), d - centre])
    coef, *_ = np.linalg.lstsq(X, c, rcond=None)
    resid = c - X @ coef
    # the residual's joint covariance over all regions: a face's regions share its skin, light and
    # colour cast, so they are drawn together (independent draws paint patches at region borders);
    # one per sex, so that women draw no beard shadow
    factors = []
    for group in (d[:, 0] < 0.5, d[:, 0] >= 0.5):
        cov = resid[group].T @ resid[group] / max(int(group.sum()) - X.shape[1], 1)
        vals, vecs = np.linalg.eigh(cov)
        factors.append(vecs * np.sqrt(np.maximum(vals, 0.0)))
    arrays.update(demographic_centre=centre, demographic_intercept=coef[0], demographic_slopes=coef[1:],
                  residual_factor=np.stack(factors).astype(np.float32))
    stats["share_calibration"] = {"none": [round(float(v), 3) for v in share_none],
                                  "clear": [round(float(v), 3) for v in share_clear]}
    stats["faces_per_sex"] = {"women": int((d[:, 0] < 0.5).sum()), "men": int((d[:, 0] >= 0.5).sum())}
    r2 = 1.0 - resid.var(axis=0) / np.maximum(c.var(axis=0), 1e-12)
    stats["demographic_r2_first"] = {name: round(float(r2[r * m]), 3) for r, name in enumerate(REGIONS)}
    return arrays, stats


def save_space(path: Path, arrays: dict, meta: dict) -> Path:
    return save_checked_npz(path, arrays, meta)


def demographic_code(centre, intercept, slopes, gender: float, age_years: float, ethnicity,
                     skin_tone: float) -> np.ndarray:
    """``b + A (d − centre)``: the regression of the coefficients on the predictors d."""
    eth = np.asarray(ethnicity, dtype=np.float64)
    eth = eth / max(eth.sum(), 1e-9)
    d = np.array([gender, age_years / 10.0, eth[0], eth[1], skin_tone])
    return intercept + (d - centre) @ slopes


def residual_draw(seed: int, n: int) -> np.ndarray:
    """The standard-normal residual of a random face's texture coefficients (from its seed)."""
    return np.random.default_rng([int(seed) % (1 << 63), 0x5EED]).standard_normal(n)


def residual(factors: np.ndarray, gender: float, seed: int) -> np.ndarray:
    """A random face's residual code: ``L ε`` with the factor of its sex (``factors`` (2, n, n))."""
    factor = np.asarray(factors[1 if gender >= 0.5 else 0], dtype=np.float64)
    return np.einsum("ij,j->i", factor, residual_draw(seed, len(factor)))  # not BLAS: same bits in any process


@dataclass(frozen=True)
class PhotoTextureSpace:
    """The photo texture space for one texel layout; see the module docstring."""

    blocks: tuple                 # per region: (texel index (k,), mean (3k,), basis (3k, m), sd (m,))
    centre: np.ndarray            # (5,) demographic centre
    intercept: np.ndarray         # (R·m,)
    slopes: np.ndarray            # (5, R·m)
    residual_factor: np.ndarray   # (2, R·m, R·m) L with L Lᵀ the residual covariance of women, of men
    n_texels: int
    digest: str                   # the file's SHA-256 (what named directions are tied to)
    meta: dict

    @property
    def n_components(self) -> int:
        return self.blocks[0][2].shape[1]

    def demographic_code(self, gender: float, age_years: float, ethnicity, skin_tone: float) -> np.ndarray:
        """(R·m,) expected coefficients of a face of this gender (0–1), age, (African, Asian,
        European) shares and skin tone."""
        return demographic_code(self.centre, self.intercept, self.slopes, gender, age_years, ethnicity, skin_tone)

    def sample_code(self, gender: float, age_years: float, ethnicity, skin_tone: float, seed: int,
                    scale: float = 1.0) -> np.ndarray:
        """Coefficients of a random face of these demographics (the residual drawn from ``seed``)."""
        return (self.demographic_code(gender, age_years, ethnicity, skin_tone)
                + scale * residual(self.residual_factor, gender, seed))

    def texture(self, code: np.ndarray) -> np.ndarray:
        """(P, 3) sRGB albedo of coefficients ``code`` (R·m,)."""
        code = np.asarray(code, dtype=np.float64)
        m = self.n_components
        if code.shape != (len(self.blocks) * m,):
            raise ValueRangeError(f"a photo texture code has {len(self.blocks) * m} values, got {code.shape}")
        out = np.empty((self.n_texels, 3))
        for r, (idx, mean, basis, sd) in enumerate(self.blocks):
            out[idx] = (mean + basis @ (code[r * m:(r + 1) * m] * sd)).reshape(-1, 3)
        return np.clip(out, 0.0, 1.0)

    def encode(self, texture: np.ndarray) -> np.ndarray:
        """(R·m,) coefficients of a (P, 3) albedo (least squares; the bases are orthonormal)."""
        texture = np.asarray(texture, dtype=np.float64)
        parts = [((texture[idx].ravel() - mean) @ basis) / np.where(sd > 0, sd, 1.0)
                 for idx, mean, basis, sd in self.blocks]
        return np.concatenate(parts)


def _orthonormal(basis: np.ndarray) -> np.ndarray:
    """The int8-rounded components made orthonormal again (QR, signs kept), so that encoding a
    decoded code returns it; all-zero (unused) components stay zero."""
    live = np.abs(basis).sum(axis=0) > 0
    q, r = np.linalg.qr(basis[:, live])
    out = np.zeros_like(basis)
    out[:, live] = q * np.sign(np.diag(r))
    return out


@lru_cache(maxsize=2)
def _load(path: str, digest: str) -> PhotoTextureSpace:
    arrays, meta = load_checked_npz(path, SPACE_FORMAT, "photo texture space")
    if layout_digest(arrays["texel_flat"], arrays["texel_region"]) != digest:
        raise AssetError("the photo texture space was built for another head texel layout", where=path,
                         hint="rebuild it: python scripts/build_photo_texture_space.py")
    blocks = []
    for r in range(len(REGIONS)):
        idx = np.flatnonzero(arrays["texel_region"] == r)
        basis = _orthonormal(arrays[f"basis_{r}"].astype(np.float64) * arrays[f"basis_scale_{r}"].astype(np.float64))
        blocks.append((idx, arrays[f"mean_{r}"].astype(np.float64), basis, arrays[f"sd_{r}"].astype(np.float64)))
    with np.load(path, allow_pickle=False) as npz:
        stored = str(npz["sha256"])
    return PhotoTextureSpace(tuple(blocks), arrays["demographic_centre"], arrays["demographic_intercept"],
                             arrays["demographic_slopes"], arrays["residual_factor"].astype(np.float64),
                             len(arrays["texel_flat"]), stored, meta)


def load_photo_space_for(flat_index: np.ndarray, region: np.ndarray, path: str | Path | None = None
                         ) -> PhotoTextureSpace:
    """The shipped photo texture space, checked against a texel layout (atlas texels and regions)."""
    return _load(str(path or SPACE_PATH), layout_digest(flat_index, region))


# ------------------------------------------------------------------ named directions
def luminance(rgb: np.ndarray) -> np.ndarray:
    """Rec. 709 luma of sRGB values (..., 3)."""
    return np.asarray(rgb, dtype=np.float64) @ np.array([0.2126, 0.7152, 0.0722])


def beard_shadow(albedo: np.ndarray, texel_region: np.ndarray) -> np.ndarray:
    """(N,) how much darker the beard area (jaw and chin regions) is than the cheeks, per albedo
    (N, P, 3): the measure the beard direction is regressed on."""
    lum = luminance(albedo)
    beard = np.isin(texel_region, [REGIONS.index("jaw"), REGIONS.index("chin")])
    return lum[:, texel_region == REGIONS.index("cheeks")].mean(axis=1) - lum[:, beard].mean(axis=1)


def fit_direction(codes: np.ndarray, prop: np.ndarray, covariates: np.ndarray, sds: float = DIRECTION_SDS
                  ) -> tuple[np.ndarray, dict]:
    """The coefficient change (R·m,) per ``sds`` population SDs of ``prop`` (N,), the
    ``covariates`` (N, k) held fixed (multiple least squares over the N faces' ``codes``
    (N, R·m)); and its fit statistics (the property's SD, the share of the codes' variance it
    explains)."""
    codes, prop = np.asarray(codes, dtype=np.float64), np.asarray(prop, dtype=np.float64)
    cov = np.asarray(covariates, dtype=np.float64).reshape(len(prop), -1)
    sd = float(prop.std())
    if sd <= 0:
        raise ValueRangeError("a direction's property does not vary over the faces")
    X = np.column_stack([np.ones(len(prop)), (prop - prop.mean()) / sd, cov - cov.mean(axis=0)])
    coef, *_ = np.linalg.lstsq(X, codes, rcond=None)
    alone = np.column_stack([np.ones(len(prop)), cov - cov.mean(axis=0)])
    rest, *_ = np.linalg.lstsq(alone, codes, rcond=None)
    gain = float(((codes - alone @ rest) ** 2).sum() - ((codes - X @ coef) ** 2).sum())
    return coef[1] * sds, {"n_faces": int(len(prop)), "property_sd": round(sd, 6),
                           "explained_share": round(gain / max(float(((codes - codes.mean(0)) ** 2).sum()), 1e-12), 5)}


def load_directions_for(space: PhotoTextureSpace, path: str | Path | None = None) -> dict[str, np.ndarray]:
    """Name → (R·m,) coefficient change of the named directions fitted in ``space`` (the shipped
    file); :class:`AssetError` when the file was fitted in another space."""
    path = str(path or DIRECTIONS_PATH)
    arrays, meta = _load_directions(path)
    if meta.get("space_digest") != space.digest:
        raise AssetError("the photo texture directions were fitted in another photo texture space", where=path,
                         hint="rebuild them: python scripts/build_photo_texture_directions.py")
    codes = arrays["codes"]
    if codes.shape[1] != len(space.blocks) * space.n_components:
        raise AssetError(f"the photo texture directions have {codes.shape[1]} coefficients, the space "
                         f"{len(space.blocks) * space.n_components}", where=path)
    return {name: codes[k].astype(np.float64) for k, name in enumerate(meta["names"])}


@lru_cache(maxsize=2)
def _load_directions(path: str) -> tuple[dict, dict]:
    return load_checked_npz(path, DIRECTIONS_FORMAT, "photo texture directions")
