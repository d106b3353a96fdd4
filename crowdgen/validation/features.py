"""Image features of the independent validator: pure functions over arrays.

Deliberately unlike the optimiser's features (dlib ResNet descriptor + named
landmark ratios of the *projected mesh*): landmarks are *detected* on the image
(dlib HOG detector + 68-point predictor, or a box from the non-background pixels
of a render when the detector misses), the face is cropped by a similarity
transform on the eye and mouth centres, and described by hand-made texture
statistics (HOG, uniform LBP), patch colours (CIE Lab) and the Procrustes-aligned
68 landmark coordinates.
"""
from __future__ import annotations

import dlib
import numpy as np

from crowdgen.errors import ImageError
from crowdgen.impression import dlib_models

#: Bump when any feature changes, so cached features are recomputed and old model files refused.
FEATURE_VERSION = "val-v1-crop112-hog8x9-lbp7-lab4-gpa68"
CROP = 112
#: Canonical crop positions (x, y) of the image-left eye centre, image-right eye centre and mouth centre.
CANONICAL = np.array([[38.0, 46.0], [74.0, 46.0], [56.0, 84.0]])
HOG_CELL, HOG_BINS = 8, 9
LBP_GRID = 7
#: Colour patches of the crop: (x0, y0, x1, y1) forehead, image-left cheek, image-right cheek, chin.
PATCHES = ((44, 16, 68, 28), (26, 62, 42, 76), (70, 62, 86, 76), (48, 96, 64, 104))
BLOCKS = ("hog", "lbp", "colour", "shape")
#: Where the 68 points came from, per image.
SOURCES = ("detector", "detector-upsampled", "background-box")
#: Fallback box from the non-background bounding box (x0, y0, w, h): left, top, right, bottom as
#: fractions of the non-background width / height (set from renders the detector found).
FALLBACK_BOX = (0.07, 0.29, 0.85, 0.91)


# --------------------------------------------------------------------------- landmarks
def background_box(image: np.ndarray, tol: int = 6) -> tuple[int, int, int, int]:
    """Face box (left, top, right, bottom) guessed from the pixels unlike the corner colour.

    Renders have a flat background; the head (with hair) is the rest.  The box is placed
    inside the head's bounding box by :data:`FALLBACK_BOX`."""
    img = np.asarray(image, dtype=np.int16)
    mask = np.abs(img - img[0, 0]).max(axis=2) > tol
    if mask.sum() < 64:
        raise ImageError("no face detected and no foreground to fall back on (flat image)")
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    x0, y0, w, h = cols[0], rows[0], cols[-1] + 1 - cols[0], rows[-1] + 1 - rows[0]
    fl, ft, fr, fb = FALLBACK_BOX
    return int(x0 + fl * w), int(y0 + ft * h), int(x0 + fr * w), int(y0 + fb * h)


def detect_landmarks(image: np.ndarray) -> tuple[np.ndarray, str]:
    """(68, 2) landmarks (x, y pixels) of the largest face and their source (see :data:`SOURCES`)."""
    img = np.ascontiguousarray(np.asarray(image, dtype=np.uint8)[..., :3])
    det = dlib_models.detector()
    rects, source = list(det(img, 0)), SOURCES[0]
    if not rects:
        rects, source = list(det(img, 1)), SOURCES[1]
    if rects:
        rect = max(rects, key=lambda r: r.width() * r.height())
    else:
        rect, source = dlib.rectangle(*background_box(img)), SOURCES[2]
    shape = dlib_models.shape_predictor_68()(img, rect)
    return np.array([[p.x, p.y] for p in shape.parts()], dtype=np.float64), source


def anchor_points(landmarks: np.ndarray) -> np.ndarray:
    """(..., 3, 2) image-left eye centre, image-right eye centre and mouth centre."""
    lm = np.asarray(landmarks, dtype=np.float64)
    return np.stack([lm[..., 36:42, :].mean(-2), lm[..., 42:48, :].mean(-2), lm[..., 48:68, :].mean(-2)], -2)


# --------------------------------------------------------------------------- alignment
def similarity_fit(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(2, 3) least-squares similarity transform taking points ``src`` (K, 2) onto ``dst``."""
    x, y = src[:, 0], src[:, 1]
    one, zero = np.ones_like(x), np.zeros_like(x)
    A = np.concatenate([np.stack([x, -y, one, zero], 1), np.stack([y, x, zero, one], 1)])
    a, b, tx, ty = np.linalg.lstsq(A, np.concatenate([dst[:, 0], dst[:, 1]]), rcond=None)[0]
    return np.array([[a, -b, tx], [b, a, ty]])


def bilinear(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Image (H, W, C) sampled at float pixel positions (edge pixels repeated outside)."""
    h, w = image.shape[:2]
    x = np.clip(x, 0, w - 1.0)
    y = np.clip(y, 0, h - 1.0)
    x0, y0 = np.minimum(x.astype(np.int64), w - 2), np.minimum(y.astype(np.int64), h - 2)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    im = image.astype(np.float64)
    top = im[y0, x0] * (1 - fx) + im[y0, x0 + 1] * fx
    bot = im[y0 + 1, x0] * (1 - fx) + im[y0 + 1, x0 + 1] * fx
    return top * (1 - fy) + bot * fy


def aligned_crop(image: np.ndarray, landmarks: np.ndarray, size: int = CROP) -> np.ndarray:
    """(size, size, 3) float RGB crop (0-255) with eyes and mouth at :data:`CANONICAL`."""
    canon = CANONICAL * (size / CROP)
    inv = similarity_fit(canon, anchor_points(landmarks))       # crop pixel -> image pixel
    gy, gx = np.mgrid[0:size, 0:size].astype(np.float64)
    x = inv[0, 0] * gx + inv[0, 1] * gy + inv[0, 2]
    y = inv[1, 0] * gx + inv[1, 1] * gy + inv[1, 2]
    return bilinear(np.asarray(image)[..., :3], x, y)


def grey(rgb: np.ndarray) -> np.ndarray:
    """Luma (Rec. 601) of (..., 3) RGB."""
    return np.asarray(rgb, dtype=np.float64) @ np.array([0.299, 0.587, 0.114])


# --------------------------------------------------------------------------- descriptors
def hog(grey_image: np.ndarray, cell: int = HOG_CELL, bins: int = HOG_BINS) -> np.ndarray:
    """HOG of a (H, W) image: unsigned orientations (bin centres 0°, 20°, … 160°, linear
    interpolation between bins), ``cell`` px cells, 2×2-cell blocks L2-Hys normalised.

    A constant image gives zeros; a linear ramp at angle φ puts its mass at φ."""
    g = np.asarray(grey_image, dtype=np.float64)
    gx, gy = np.zeros_like(g), np.zeros_like(g)
    gx[:, 1:-1] = g[:, 2:] - g[:, :-2]
    gy[1:-1, :] = g[2:, :] - g[:-2, :]
    mag = np.hypot(gx, gy)
    pos = (np.arctan2(gy, gx) % np.pi) / (np.pi / bins)
    b0 = np.floor(pos).astype(np.int64)
    w1 = pos - b0
    b0 %= bins
    b1 = (b0 + 1) % bins
    ch, cw = g.shape[0] // cell, g.shape[1] // cell
    rows, cols = np.mgrid[0:ch * cell, 0:cw * cell] // cell
    cell_id = (rows * cw + cols).ravel()
    m, w1, b0, b1 = (a[:ch * cell, :cw * cell].ravel() for a in (mag, w1, b0, b1))
    n = ch * cw * bins
    hist = (np.bincount(cell_id * bins + b0, m * (1 - w1), n) + np.bincount(cell_id * bins + b1, m * w1, n))
    hist = hist.reshape(ch, cw, bins)
    blocks = np.concatenate([hist[:-1, :-1], hist[:-1, 1:], hist[1:, :-1], hist[1:, 1:]], axis=2)
    eps = 1e-3
    blocks = blocks / np.sqrt((blocks ** 2).sum(-1, keepdims=True) + eps ** 2)
    blocks = np.minimum(blocks, 0.2)
    blocks = blocks / np.sqrt((blocks ** 2).sum(-1, keepdims=True) + eps ** 2)
    return blocks.ravel()


def _uniform_table() -> np.ndarray:
    """Code (0-255) -> bin: the 58 uniform patterns (≤ 2 circular 0/1 transitions) then one 'other'."""
    codes = np.arange(256)
    bits = (codes[:, None] >> np.arange(8)) & 1
    transitions = (bits != np.roll(bits, 1, axis=1)).sum(1)
    uniform = transitions <= 2
    table = np.full(256, 58, dtype=np.int64)
    table[uniform] = np.arange(uniform.sum())
    return table


UNIFORM = _uniform_table()
LBP_BINS = 59


def lbp_histograms(grey_image: np.ndarray, grid: int = LBP_GRID) -> np.ndarray:
    """Uniform LBP (8 neighbours, radius 1) histograms over a ``grid``×``grid`` grid,
    each normalised to sum 1 and square-rooted (Hellinger), concatenated."""
    g = np.asarray(grey_image, dtype=np.float64)
    c = g[1:-1, 1:-1]
    h, w = c.shape
    offsets = ((-1, -1), (-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1))
    code = np.zeros(c.shape, dtype=np.int64)
    for k, (dy, dx) in enumerate(offsets):
        code |= (g[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] >= c).astype(np.int64) << k
    rows = np.minimum(np.arange(h) * grid // h, grid - 1)
    cols = np.minimum(np.arange(w) * grid // w, grid - 1)
    cell_id = (rows[:, None] * grid + cols[None, :]).ravel()
    hist = np.bincount(cell_id * LBP_BINS + UNIFORM[code.ravel()], minlength=grid * grid * LBP_BINS)
    hist = hist.reshape(grid * grid, LBP_BINS).astype(np.float64)
    return np.sqrt(hist / hist.sum(1, keepdims=True)).ravel()


def rgb_to_lab(rgb: np.ndarray) -> np.ndarray:
    """CIE L*a*b* (D65) of (..., 3) sRGB in 0-255."""
    c = np.asarray(rgb, dtype=np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    M = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
    xyz = lin @ M.T / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], -1)


def patch_colours(crop: np.ndarray) -> np.ndarray:
    """Mean Lab of the :data:`PATCHES` of an aligned crop (4 × 3 numbers)."""
    lab = rgb_to_lab(crop)
    return np.concatenate([lab[y0:y1, x0:x1].reshape(-1, 3).mean(0) for x0, y0, x1, y1 in PATCHES])


# --------------------------------------------------------------------------- shape
def procrustes(landmarks: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(N, 68, 2) shapes similarity-aligned (no reflection) onto ``reference`` (68, 2),
    which is taken centred with unit Frobenius norm."""
    lm = np.asarray(landmarks, dtype=np.float64)
    lm = lm - lm.mean(-2, keepdims=True)
    lm = lm / np.linalg.norm(lm, axis=(-2, -1), keepdims=True)
    ref = reference - reference.mean(0)
    ref = ref / np.linalg.norm(ref)
    u, _, vt = np.linalg.svd(np.swapaxes(lm, -1, -2) @ ref)      # (N, 2, 2)
    d = np.sign(np.linalg.det(u @ vt))
    u[..., :, 1] *= d[..., None]
    return lm @ (u @ vt)


def mean_shape(landmarks: np.ndarray, iterations: int = 10) -> np.ndarray:
    """Generalised Procrustes mean (68, 2) of (N, 68, 2) shapes (unit norm, centred)."""
    ref = np.asarray(landmarks, dtype=np.float64)[0]
    for _ in range(iterations):
        ref = procrustes(landmarks, ref).mean(0)
        ref = (ref - ref.mean(0)) / np.linalg.norm(ref - ref.mean(0))
    return ref


# --------------------------------------------------------------------------- one image
def image_blocks(image: np.ndarray) -> tuple[dict[str, np.ndarray], str]:
    """Raw feature blocks of one RGB uint8 image and the landmark source.

    ``shape`` is the raw (136,) landmark vector in image pixels; it is Procrustes-aligned
    later against the model's reference shape."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] < 3 or img.dtype != np.uint8 or min(img.shape[:2]) < 32:
        raise ImageError(f"expected an (H, W, 3) uint8 RGB image of at least 32×32, got {img.dtype} {img.shape}")
    lm, source = detect_landmarks(img)
    crop = aligned_crop(img, lm)
    g = grey(crop)
    return {"hog": hog(g), "lbp": lbp_histograms(g), "colour": patch_colours(crop),
            "shape": lm.ravel()}, source
