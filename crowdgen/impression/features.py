"""Face features for impression models: dlib 128-D descriptor + landmark geometry.

Photographs go through HOG detection and the 68-point predictor.  Renders of the
3-D face pass their projected landmark vertices instead (``landmarks68``), which
skips detection and the non-commercial 68-point model.  In both cases the
descriptor is computed on dlib's aligned 150 px face chip built from the five
points (eye corners, nose base) taken from the 68 landmarks, so photos and
renders are aligned by the same rule.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from crowdgen.errors import ImageError
from crowdgen.face.landmarks import FIVE_FROM_68
from crowdgen.impression import dlib_models
from crowdgen.impression.dlib_torch import descriptors
from crowdgen.impression.geometry import geometry_features

DESCRIPTOR_DIM = 128
#: Largest photo read (pixels; documented in docs/reliability.md): a bigger one is refused before decoding.
MAX_IMAGE_PIXELS = 40_000_000
#: Bump when extraction changes, so cached features are recomputed.
EXTRACTOR_VERSION = "dlib20-hog1-chip150p025-v1"


@dataclass(frozen=True)
class FaceFeatures:
    """Features of one face."""

    descriptor: np.ndarray      # (128,) float64, dlib ResNet embedding
    landmarks68: np.ndarray     # (68, 2) float64, image pixels (x, y)
    geometry: np.ndarray        # (F,) float64, see geometry.GEOMETRY_FEATURE_NAMES
    bbox: tuple[int, int, int, int]  # left, top, right, bottom

    @property
    def vector(self) -> np.ndarray:
        """Descriptor followed by geometry: the model's input vector."""
        return np.concatenate([self.descriptor, self.geometry])


def load_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as an (H,W,3) uint8 RGB array; :class:`ImageError` if unreadable."""
    from PIL import Image, UnidentifiedImageError  # noqa: PLC0415

    try:
        with Image.open(path) as im:
            if im.width * im.height > MAX_IMAGE_PIXELS:
                raise ImageError(f"image is {im.width}×{im.height} pixels, above the cap of "
                                 f"{MAX_IMAGE_PIXELS // 1_000_000} megapixels", where=str(path),
                                 hint="scale the photo down; faces are read at a few hundred pixels")
            return np.ascontiguousarray(np.asarray(im.convert("RGB"), dtype=np.uint8))
    except FileNotFoundError as exc:
        raise ImageError("file not found", where=str(path)) from exc
    except UnidentifiedImageError:
        raise ImageError("not an image file crowdgen can read (PNG, JPEG, WebP, …)", where=str(path)) from None
    except Image.DecompressionBombError:
        raise ImageError("the image claims more pixels than it can hold (a decompression bomb)",
                         where=str(path)) from None
    except IsADirectoryError:
        raise ImageError("is a folder, not an image file", where=str(path)) from None
    except OSError as exc:
        raise ImageError(f"cannot read image: {exc.strerror or 'truncated or damaged file'}", where=str(path)) from None
    except (ValueError, SyntaxError):
        raise ImageError("cannot read image: damaged file", where=str(path)) from None


def _as_rgb(image: np.ndarray, path: str | None) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ImageError(f"expected an (H,W,3) RGB image, got shape {img.shape}", where=path)
    if min(img.shape[:2]) < 16:
        raise ImageError(f"image is {img.shape[1]}×{img.shape[0]} pixels; at least 16×16 is needed to find a face",
                         where=path)
    if img.dtype != np.uint8:
        raise ImageError(f"expected a uint8 image, got {img.dtype}", where=path)
    return np.ascontiguousarray(img[..., :3])


def _rect(dlib, points: np.ndarray):
    lo, hi = np.floor(points.min(0)), np.ceil(points.max(0))
    return dlib.rectangle(int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1]))


def _shape(dlib, points: np.ndarray, rect=None):
    parts = dlib.points([dlib.point(int(round(px)), int(round(py))) for px, py in points])
    return dlib.full_object_detection(rect if rect is not None else _rect(dlib, points), parts)


def detector_box(five: np.ndarray):
    """The box dlib's HOG detector draws around a face with these 5 points (dlib order): the
    template measured on OMI photos, so the 68-point predictor starts where it was trained to."""
    import dlib  # noqa: PLC0415

    eye_r, eye_l = five[2:4].mean(0), five[0:2].mean(0)
    mid, iod = 0.5 * (eye_r + eye_l), max(float(np.linalg.norm(eye_l - eye_r)), 1.0)
    return dlib.rectangle(int(mid[0] - 1.25 * iod), int(mid[1] - 0.72 * iod),
                          int(mid[0] + 1.25 * iod), int(mid[1] + 1.80 * iod))


def _parts(shape) -> np.ndarray:
    return np.array([[p.x, p.y] for p in shape.parts()], dtype=np.float64)


def landmarks_from_five(image: np.ndarray, five: np.ndarray) -> np.ndarray:
    """(68, 2) landmarks the 68-point predictor finds on ``image`` from the :func:`detector_box` of ``five``."""
    return _parts(dlib_models.shape_predictor_68()(np.ascontiguousarray(image), detector_box(five)))


def face_chip(image: np.ndarray, five: np.ndarray) -> np.ndarray:
    """dlib's aligned 150 px face chip (padding 0.25) of the face with these 5 points: the descriptor's input."""
    import dlib  # noqa: PLC0415

    shape = _shape(dlib, np.asarray(five, dtype=np.float64))
    return dlib.get_face_chip(np.ascontiguousarray(image), shape, size=150, padding=0.25)


def _detect(dlib, img: np.ndarray, path: str | None):
    det = dlib_models.detector()
    rects = list(det(img, 0)) or list(det(img, 1))
    if not rects:
        raise ImageError("no face detected", where=path)
    return max(rects, key=lambda r: r.width() * r.height())


def descriptor_from_five(img: np.ndarray, five: np.ndarray) -> np.ndarray:
    """128-D descriptor of the face whose 5 points (dlib order) are given."""
    chip = face_chip(img, five)
    # the torch port of dlib's network: same weights, same output to < 1e-6, ~13× faster;
    # imported here, so that importing this module does not load torch (~1 s)

    return descriptors(chip)[0]


def extract_features(image_rgb_uint8: np.ndarray, landmarks68: np.ndarray | None = None,
                     landmarks5: np.ndarray | None = None, path: str | None = None) -> FaceFeatures:
    """Features of the (largest) face in an RGB uint8 image.

    ``landmarks68`` (68,2) skips detection (renders pass projected mesh landmarks);
    ``landmarks5`` (5,2, dlib order) gives the descriptor's alignment and seeds the
    68-point predictor.  Without either, HOG detection (upsampling once if needed)
    picks the largest face.  :class:`ImageError` (naming ``path``) if there is none.
    """
    import dlib  # noqa: PLC0415

    img = _as_rgb(image_rgb_uint8, path)
    if landmarks68 is not None:
        lm68 = np.asarray(landmarks68, dtype=np.float64)
        if lm68.shape != (68, 2) or not np.isfinite(lm68).all():
            raise ImageError(f"landmarks68 must be finite with shape (68, 2), got {lm68.shape}", where=path)
        five = lm68[list(FIVE_FROM_68)]
        rect = _rect(dlib, lm68)
    else:
        if landmarks5 is not None:
            five = np.asarray(landmarks5, dtype=np.float64)
            if five.shape != (5, 2) or not np.isfinite(five).all():
                raise ImageError(f"landmarks5 must be finite with shape (5, 2), got {five.shape}", where=path)
            rect = detector_box(five)
        else:
            rect = _detect(dlib, img, path)
        lm68 = _parts(dlib_models.shape_predictor_68()(img, rect))
        if landmarks5 is None:
            five = lm68[list(FIVE_FROM_68)]
    desc = descriptor_from_five(img, five)
    bbox = (int(rect.left()), int(rect.top()), int(rect.right()), int(rect.bottom()))
    return FaceFeatures(desc, lm68, geometry_features(lm68), bbox)


def extract_features_batch(images: Iterable[np.ndarray | str | os.PathLike],
                           landmarks68: Sequence[np.ndarray | None] | None = None,
                           *, skip_errors: bool = False,
                           progress: bool = False) -> list[FaceFeatures | ImageError]:
    """Features of several images (arrays or file paths).

    With ``skip_errors`` an unreadable image or one without a face yields its
    :class:`ImageError` in the list instead of raising.
    """
    items = list(images)
    lms = list(landmarks68) if landmarks68 is not None else [None] * len(items)
    if len(lms) != len(items):
        raise ValueError("landmarks68 must have one entry per image")
    it = zip(items, lms)
    if progress:
        from tqdm import tqdm  # noqa: PLC0415
        it = tqdm(it, total=len(items), desc="face features", unit="img")
    out: list[FaceFeatures | ImageError] = []
    for item, lm in it:
        path = str(item) if isinstance(item, (str, Path, os.PathLike)) else None
        try:
            img = load_image(item) if path is not None else item
            out.append(extract_features(img, landmarks68=lm, path=path))
        except ImageError as exc:
            if not skip_errors:
                raise
            out.append(exc)
    return out
