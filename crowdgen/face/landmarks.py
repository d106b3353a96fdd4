"""Landmark vertices: the 68-point iBUG convention and dlib's 5-point subset.

The vertex of each landmark was found by running dlib's 68-point predictor on
renders of several macro faces and taking, per landmark, the visible vertex
nearest to the detections (``scripts/fit_landmarks.py`` regenerates the file).
The 5-point set follows dlib's ``shape_predictor_5_face_landmarks`` order:
outer and inner corner of the subject's left eye (image right), then of the right eye,
then the bottom of the nose.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources

import numpy as np

from crowdgen.errors import AssetError

LANDMARK_FILE = "landmarks.json"
#: iBUG-68 indices that correspond to dlib's 5 points.
FIVE_FROM_68 = (45, 42, 36, 39, 33)


@dataclass(frozen=True)
class LandmarkSet:
    ibug68: np.ndarray  # (68,) head-vertex indices
    five: np.ndarray  # (5,)
    meta: dict


def load_landmarks() -> LandmarkSet | None:
    """The shipped landmark vertices, or None while they have not been fitted yet."""
    path = resources.files("crowdgen.data").joinpath(LANDMARK_FILE)
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        ibug = np.asarray(data["ibug68"], dtype=np.int64)
        five = np.asarray(data["five"], dtype=np.int64)
    except (ValueError, KeyError) as exc:
        raise AssetError(f"malformed landmark file: {exc}", where=str(path)) from exc
    if ibug.shape != (68,) or five.shape != (5,):
        raise AssetError("landmark file must list 68 and 5 vertices", where=str(path))
    return LandmarkSet(ibug, five, data.get("meta", {}))


def eye_frame(lm: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(eye mid-point, unit eye-line vector, inter-ocular distance) of (68, 2) landmarks."""
    right, left = lm[36:42].mean(0), lm[42:48].mean(0)
    d = left - right
    iod = float(np.linalg.norm(d))
    return 0.5 * (left + right), d / max(iod, 1e-9), iod


def to_eye_frame(vec: np.ndarray, axis: np.ndarray, iod: float) -> np.ndarray:
    """Image vectors (N, 2) → eye frame (along the eye line, perpendicular), in IOD units."""
    return np.stack([vec @ axis, vec @ np.array([-axis[1], axis[0]])], axis=1) / iod


def from_eye_frame(vec: np.ndarray, axis: np.ndarray, iod: float) -> np.ndarray:
    return iod * (vec[:, :1] * axis + vec[:, 1:] * np.array([-axis[1], axis[0]]))
