"""Photo albedo of the head texels: the light removed, what is not skin masked, the unseen side
filled by symmetry, and the rest blended into a base albedo without a seam.

The input is what the fitted mesh sees of the photo: per head texel the sampled sRGB colour, its
camera-space normal, its pixel and a visibility weight (front-facing, not hidden). Then:

1. **Masks** (photo pixels): the eye openings and the open mouth (landmark polygons, dilated) are
   never skin; elsewhere a robust colour model of the upper cheeks and nose bridge flags pixels
   much darker, much brighter or of another chroma (hair over the forehead, glasses frames,
   background). The brows and the lower face (beard, moustache, lips) are exempt from the colour
   test: they belong to the person.
2. **Light**: second-order SH irradiance fitted per colour channel to the unmasked texels
   (iteratively reweighted, so brows, stubble and highlights do not bend it), each channel scaled
   to the mean of the renderer's default light over the same texels; albedo = photo / fitted shading in
   linear RGB, so a render under the default light keeps the photo's exposure but not its
   shadows.
3. **Symmetry**: a texel the photo does not see takes its mirror texel's albedo (nearest texel to
   the mirrored position on the neutral head).
4. **Blend**: outside the covered texels the base albedo is recoloured by the covered texels'
   smoothed log-ratio to it (normalised convolution in the atlas), and the photo is feathered in,
   so the low frequencies agree across the border.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw
from scipy import ndimage

from crowdgen.render.renderer import GAMMA
from crowdgen.render.sh import DEFAULT_SH, sh_basis

#: Dilation of the eye-opening polygons (fraction of the inter-ocular distance).
EYE_DILATION = 0.06
#: Dilation of the inner-lip polygon of an open mouth.
MOUTH_DILATION = 0.03
#: Colour test: a pixel is not skin when its log luminance is below / above the skin median by
#: these, or its log chroma is this far (robust σ units, floored) from the skin's.
DARKER, BRIGHTER, CHROMA_SIGMAS = np.log(0.5), np.log(1.9), 4.0
#: Pull of the fitted light toward the default light's shape, per SH coefficient (none on the
#: ambient term; order 1 is the light's direction, order 2 its fine shape). Measured on 20 OMI
#: photos (every 20th of the first 400): the mean left-right log-albedo difference of the front
#: skin is 0.146 with this pull, 0.140 with almost none, 0.168 / 0.195 / 0.205 with 4×, 10× and
#: 100× (the last is dividing by the default light), while a render lit by the default light is
#: reproduced better the stronger the pull: a weak pull takes some of a face's own albedo
#: (brows, beard, lips) for light.
LIGHT_PRIOR = np.array([0.0, 0.05, 0.05, 0.05, 0.3, 0.3, 0.3, 0.3, 0.3])
#: Minimum number of texels the light is fitted on.
MIN_LIGHT_TEXELS = 400


@dataclass(frozen=True)
class TexelView:
    """What the fitted mesh sees of one photo, per head texel."""

    colour: np.ndarray   # (P, 3) sampled sRGB in [0, 1]
    normal: np.ndarray   # (P, 3) unit camera-space normals (z toward the viewer)
    pixel: np.ndarray    # (P, 2) photo pixel (x right, y down)
    weight: np.ndarray   # (P,) visibility × front-facing, in [0, 1]


@dataclass(frozen=True)
class PhotoAlbedo:
    albedo: np.ndarray   # (P, 3) sRGB: photo albedo blended into the base
    weight: np.ndarray   # (P,) how much of each texel is the photo's (after masks, symmetry, feather)
    light: np.ndarray    # (3, 9) fitted SH irradiance (normalised to the default light's mean)
    quality: dict        # coverage, masked share, light fit residual


def _polygon_mask(shape: tuple[int, int], polygons: list[np.ndarray] = (), lines: list[np.ndarray] = (),
                  line_width: float = 1.0) -> np.ndarray:
    img = Image.new("L", (shape[1], shape[0]), 0)
    draw = ImageDraw.Draw(img)
    for poly in polygons:
        draw.polygon([tuple(map(float, p)) for p in poly], fill=255)
    for line in lines:
        draw.line([tuple(map(float, p)) for p in line], fill=255, width=max(1, int(round(line_width))),
                  joint="curve")
    return np.asarray(img) > 0


def _dilate(mask: np.ndarray, radius_px: float) -> np.ndarray:
    r = int(np.ceil(radius_px))
    if r <= 0:
        return mask
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    return ndimage.binary_dilation(mask, structure=(xx * xx + yy * yy) <= radius_px * radius_px)


def _log_colour(rgb: np.ndarray) -> np.ndarray:
    """(…, 3) sRGB → (log luminance, log r/g, log b/g)."""
    c = np.maximum(rgb, 1.0 / 255.0)
    lum = c @ np.array([0.299, 0.587, 0.114])
    return np.stack([np.log(lum), np.log(c[..., 0] / c[..., 1]), np.log(c[..., 2] / c[..., 1])], axis=-1)


def not_skin(image: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
    """(H, W) float in [0, 1]: how surely each photo pixel is not the skin of a neutral face."""
    h, w = image.shape[:2]
    lm = np.asarray(landmarks, dtype=np.float64)
    iod = float(np.linalg.norm(lm[42:48].mean(0) - lm[36:42].mean(0)))
    hard = _dilate(_polygon_mask((h, w), [lm[36:42], lm[42:48]]), EYE_DILATION * iod)
    hard |= _dilate(_polygon_mask((h, w), [lm[60:68]]), MOUTH_DILATION * iod)
    # skin reference: upper cheeks and the nose bridge
    seeds = [0.45 * lm[41] + 0.25 * lm[2] + 0.30 * lm[31], 0.45 * lm[46] + 0.25 * lm[14] + 0.30 * lm[35],
             0.5 * (lm[28] + lm[29])]
    yy, xx = np.mgrid[0:h, 0:w]
    seed = np.zeros((h, w), dtype=bool)
    for c in seeds:
        seed |= (xx - c[0]) ** 2 + (yy - c[1]) ** 2 <= (0.12 * iod) ** 2
    colour = _log_colour(image.astype(np.float64) / 255.0)
    ref = colour[seed & ~hard]
    if len(ref) < 20:
        return hard.astype(np.float64)
    med = np.median(ref, axis=0)
    sd = np.maximum(1.4826 * np.median(np.abs(ref - med), axis=0), [0.1, 0.03, 0.03])
    d_lum = colour[..., 0] - med[0]
    d_chroma = np.hypot((colour[..., 1] - med[1]) / sd[1], (colour[..., 2] - med[2]) / sd[2])
    soft = np.maximum.reduce([
        np.clip((DARKER - d_lum) / 0.3 + 1.0, 0.0, 1.0) * (d_lum < DARKER + 0.3),
        np.clip((d_lum - BRIGHTER) / 0.3 + 1.0, 0.0, 1.0) * (d_lum > BRIGHTER - 0.3),
        np.clip((d_chroma - CHROMA_SIGMAS) / 2.0 + 0.5, 0.0, 1.0),
    ])
    # the person's own hair and colour: brows, and the lower face (beard, moustache, lips)
    exempt = _polygon_mask((h, w), [np.r_[lm[1:16], lm[35:30:-1]]], [lm[17:22], lm[22:27]], 0.24 * iod)
    exempt |= _dilate(_polygon_mask((h, w), [lm[[31, 30, 35]]]), 0.1 * iod)  # nose wings and nostrils
    soft = np.where(exempt, 0.0, soft)
    # beyond the face outline (jaw contour, closed over a forehead as high again as the brows
    # are above the eyes) lies the background, the ears and the hair
    axis = (lm[42:48].mean(0) - lm[36:42].mean(0)) / iod
    up = np.array([axis[1], -axis[0]])
    brow_height = float(np.dot(lm[17:27].mean(0) - lm[36:48].mean(0), up))
    top = [lm[k] + up * (brow_height + 0.35 * iod) * f for k, f in ((26, 0.8), (24, 1.0), (19, 1.0), (17, 0.8))]
    outline = _polygon_mask((h, w), [np.r_[lm[0:17], top]])
    outside = ndimage.distance_transform_edt(~outline)
    soft = np.maximum(soft, np.clip(outside / (0.08 * iod), 0.0, 1.0))
    return np.maximum(soft, hard.astype(np.float64))


def fit_light(linear: np.ndarray, normals: np.ndarray, weight: np.ndarray, rounds: int = 3) -> np.ndarray:
    """(3, 9) SH irradiance with ``linear ≈ a_c · shade(n)`` over the weighted texels, for a
    constant albedo ``a_c`` per channel absorbed into the coefficients; iteratively reweighted and
    pulled toward the default light's shape (:data:`LIGHT_PRIOR`), since a face's own albedo
    (brows, beard, lips) would otherwise pass for light."""
    H = sh_basis(normals)
    sel = weight > 0.05
    if sel.sum() < MIN_LIGHT_TEXELS:
        return np.tile(DEFAULT_SH, (3, 1))
    Hs, ys, ws = H[sel], linear[sel], weight[sel]
    default = Hs @ DEFAULT_SH
    gamma = np.zeros((3, 9))
    robust = np.ones(len(ys))
    reg = np.diag(LIGHT_PRIOR) * np.sqrt(ws.sum())
    for _ in range(rounds):
        sw = np.sqrt(ws * robust)[:, None]
        A = np.vstack([Hs * sw, reg])
        for c in range(3):
            dc = float(np.median(ys[:, c] / np.maximum(default, 1e-4)))
            prior = dc * DEFAULT_SH
            gamma[c] = np.linalg.lstsq(A, np.r_[ys[:, c] * sw[:, 0], reg @ prior], rcond=None)[0]
        pred = np.maximum(Hs @ gamma.T, 1e-4)
        rel = np.abs(np.log(np.maximum(ys, 1e-4) / pred)).mean(axis=1)
        robust = 1.0 / (1.0 + (rel / 0.15) ** 2)
    return gamma


def light_removed(view: TexelView, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(albedo sRGB (P, 3), fitted light (3, 9)): the photo divided by its fitted SH shading, the
    shading scaled to the default light's mean over the fitted texels."""
    linear = np.clip(view.colour, 0.0, 1.0) ** GAMMA
    w = view.weight * (1.0 - mask)
    gamma = fit_light(linear, view.normal, w)
    H = sh_basis(view.normal)
    fitted = np.maximum(H @ gamma.T, 1e-4)
    default = np.maximum(H @ np.tile(DEFAULT_SH, (3, 1)).T, 1e-4)
    sel = w > 0.05
    if sel.sum() >= MIN_LIGHT_TEXELS:
        # per channel: the fitted "light" also holds the mean skin colour, which stays in the albedo
        scale = (fitted[sel] * w[sel, None]).sum(axis=0) / (default[sel] * w[sel, None]).sum(axis=0)
    else:
        scale = np.ones(3)
    gamma = gamma / scale[:, None]
    shading = np.maximum(fitted / scale, 0.15)
    albedo = np.clip(linear / shading, 0.0, 1.0) ** (1.0 / GAMMA)
    return albedo, gamma


def symmetric(albedo: np.ndarray, weight: np.ndarray, mirror: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fill what a texel does not see from its mirror texel: ``(albedo, weight)``."""
    wm = weight[mirror] * (1.0 - weight)
    total = weight + wm
    out = (albedo * weight[:, None] + albedo[mirror] * wm[:, None]) / np.maximum(total, 1e-9)[:, None]
    return np.where(total[:, None] > 1e-9, out, albedo), total


def _atlas_blur(values: np.ndarray, flat_index: np.ndarray, size: int, sigma: float) -> np.ndarray:
    """Gaussian blur of per-texel values (P, C) on the atlas grid, read back at the texels."""
    img = np.zeros((size * size, values.shape[1]))
    img[flat_index] = values
    img = img.reshape(size, size, -1)
    out = np.stack([ndimage.gaussian_filter(img[..., c], sigma, mode="constant") for c in range(img.shape[2])], -1)
    return out.reshape(size * size, -1)[flat_index]


def blend_into_base(albedo: np.ndarray, weight: np.ndarray, base: np.ndarray, flat_index: np.ndarray, size: int,
                    *, sigma_colour: float = 8.0, sigma_feather: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """(blended albedo (P, 3), photo weight (P,)): the base recoloured toward the photo's low
    frequencies and the photo feathered in (``sigma_*`` in atlas texels at ``size``)."""
    scale = size / 512.0
    log_ratio = np.log(np.maximum(albedo, 1e-3) / np.maximum(base, 1e-3))
    seen = weight > 0.3
    overall = np.average(log_ratio[seen], axis=0, weights=weight[seen]) if seen.sum() > 50 else np.zeros(3)
    blurred = _atlas_blur(np.c_[log_ratio * weight[:, None], weight], flat_index, size, sigma_colour * scale)
    eps = 0.02
    smooth_ratio = (blurred[:, :3] + eps * overall) / (blurred[:, 3:] + eps)
    recoloured = np.clip(base * np.exp(smooth_ratio), 0.0, 1.0)
    # feather: erode the weight a little and blur it, so the photo fades in over a few texels
    feather = np.clip(_atlas_blur((weight ** 2)[:, None], flat_index, size, sigma_feather * scale)[:, 0], 0.0, 1.0)
    feather = np.minimum(feather, weight)
    return feather[:, None] * albedo + (1.0 - feather[:, None]) * recoloured, feather


@dataclass(frozen=True)
class SeenSkin:
    """The photo's albedo where it sees skin (its own side and, by symmetry, the other), before the blend."""

    albedo: np.ndarray   # (P, 3) sRGB, light removed, mirrored where unseen
    weight: np.ndarray   # (P,) how much of each texel the photo (or its mirror) shows
    light: np.ndarray    # (3, 9) fitted SH irradiance
    mask: np.ndarray     # (P,) how surely each texel's pixel is not skin


def seen_skin(view: TexelView, photo_mask: np.ndarray, mirror: np.ndarray) -> SeenSkin:
    """Masks, light removal and the symmetry fill for one photo (``photo_mask`` from :func:`not_skin`)."""
    h, w = photo_mask.shape
    px = np.clip(np.round(view.pixel).astype(np.int64), 0, [w - 1, h - 1])
    mask = photo_mask[px[:, 1], px[:, 0]] * (view.weight > 0)
    albedo, light = light_removed(view, mask)
    albedo, weight = symmetric(albedo, view.weight * (1.0 - mask), mirror)
    return SeenSkin(albedo, weight, light, mask)


def photo_albedo(view: TexelView, seen: SeenSkin, base: np.ndarray, flat_index: np.ndarray, size: int,
                 front: np.ndarray) -> PhotoAlbedo:
    """The seen skin blended into ``base`` (P, 3), with its quality; ``front`` (P,) bool the texels
    of the face's front (for coverage)."""
    lit = np.clip(view.colour, 0.0, 1.0) ** GAMMA
    fitted = np.maximum(sh_basis(view.normal) @ seen.light.T, 1e-4)
    # light fit residual over the seen front skin, after the mean colour is taken out
    sel = front & (view.weight > 0.5) & (seen.mask < 0.5)
    log_ratio = np.log(np.maximum(lit[sel], 1e-4) / fitted[sel])
    residual = float(np.sqrt(((log_ratio - np.median(log_ratio, axis=0)) ** 2).mean())) if sel.sum() > 50 else np.inf
    blended, feather = blend_into_base(seen.albedo, seen.weight, base, flat_index, size)
    shown = front & (view.weight > 0.5)
    quality = {
        "coverage_front": float(feather[front].mean()),
        "seen_front": float(view.weight[front].mean()),
        "masked_share": float(seen.mask[shown].mean()) if shown.any() else 1.0,
        "light_residual": residual,
    }
    return PhotoAlbedo(blended, feather, seen.light, quality)
