"""Normalised face-geometry features from the 68 iBUG landmarks (pure numpy).

Landmarks are first aligned: translated to the mid-point of the two eye centres,
rotated so the eye line is horizontal (roll removed) and scaled so the
inter-ocular (eye-centre) distance is 1.  All features are then distances or
ratios in that frame, so they are invariant to translation, scale and in-plane
rotation.  Image convention: y grows downwards; vertical features are signed so
that "higher on the face" is positive where the name says so.

Index reminder (0-based iBUG): jaw 0-16 (8 = chin), brows 17-21 / 22-26
(21, 22 inner), nose bridge 27-30, nostrils 31-35 (33 = base), eyes 36-41 /
42-47 (36, 45 outer corners), outer lips 48-59 (48, 54 corners; 51 top, 57
bottom), inner lips 60-67 (62 top, 66 bottom).
"""
from __future__ import annotations

import numpy as np

GEOMETRY_FEATURE_NAMES: tuple[str, ...] = (
    "face_width_height_ratio",   # jaw width (0-16) / brow-to-chin height
    "face_width_upper",          # 0-16
    "face_width_cheek",          # 2-14
    "jaw_width_mouth_level",     # 4-12
    "jaw_width_lower",           # 5-11
    "jaw_width_chin",            # 6-10
    "jaw_taper",                 # (5-11) / (1-15)
    "chin_width",                # 7-9
    "eye_openness",              # eye height / eye width, both eyes
    "eye_width",                 # corner-to-corner width
    "eye_spacing",               # inner-corner gap 39-42
    "eye_canthal_tilt",          # outer corner above inner corner / width
    "brow_height_inner",         # inner brow above inner eye corner
    "brow_height_mid",           # brow middle above upper lid
    "brow_height_outer",         # outer brow above outer eye corner
    "brow_slope",                # outer end above inner end / brow span
    "brow_arch",                 # brow middle above the inner-outer chord
    "brow_gap",                  # 21-22
    "mouth_width",               # 48-54
    "mouth_opening",             # inner lips 62-66
    "mouth_height_outer",        # 51-57
    "mouth_corner_lift",         # corners above the lip centre line
    "mouth_corner_asymmetry",    # |left corner - right corner| vertical
    "upper_lip_thickness",       # 51-62
    "lower_lip_thickness",       # 66-57
    "nose_length",               # 27-33
    "nose_width",                # 31-35
    "nose_tip_drop",             # 30 below eye line
    "philtrum_length",           # 33-51
    "mouth_below_eyes",          # lip centre below eye line
    "chin_length",               # 57-8
    "lower_face_height",         # 33-8
    "face_height_eyes_chin",     # eye line to chin
    "mouth_nose_width_ratio",    # (48-54) / (31-35)
    "yaw_proxy",                 # |nose tip offset from jaw mid-line| / jaw width
)
N_GEOMETRY = len(GEOMETRY_FEATURE_NAMES)


def align_landmarks(landmarks: np.ndarray) -> np.ndarray:
    """Translate, roll-align and scale (N,68,2) landmarks: eye mid-point at 0, IOD 1."""
    pts = np.asarray(landmarks, dtype=np.float64)
    if pts.ndim != 3 or pts.shape[1:] != (68, 2):
        raise ValueError(f"landmarks must have shape (N, 68, 2), got {pts.shape}")
    right_eye = pts[:, 36:42].mean(axis=1)   # image-left eye
    left_eye = pts[:, 42:48].mean(axis=1)
    centre = 0.5 * (right_eye + left_eye)
    axis = left_eye - right_eye
    iod = np.linalg.norm(axis, axis=1)
    iod = np.where(iod > 0, iod, 1.0)
    c, s = axis[:, 0] / iod, axis[:, 1] / iod
    # rotation by -theta: [[c, s], [-s, c]] applied to row vectors
    rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], axis=1)  # (N,2,2)
    return np.einsum("npk,nkj->npj", pts - centre[:, None], rot) / iod[:, None, None]


def _dist(p: np.ndarray, i: int, j: int) -> np.ndarray:
    return np.linalg.norm(p[:, i] - p[:, j], axis=1)


def geometry_features(landmarks: np.ndarray) -> np.ndarray:
    """Geometry features of (N,68,2) or (68,2) landmarks → (N,F) or (F,)."""
    arr = np.asarray(landmarks, dtype=np.float64)
    single = arr.ndim == 2
    p = align_landmarks(arr[None] if single else arr)
    x, y = p[..., 0], p[..., 1]
    d = lambda i, j: _dist(p, i, j)  # noqa: E731

    brow_y = y[:, 17:27].mean(axis=1)
    eye_w = 0.5 * (d(36, 39) + d(42, 45))
    eye_h = 0.25 * (d(37, 41) + d(38, 40) + d(43, 47) + d(44, 46))
    lip_centre_y = 0.25 * (y[:, 51] + y[:, 57] + y[:, 62] + y[:, 66])
    corners_y = 0.5 * (y[:, 48] + y[:, 54])
    jaw_w = d(0, 16)
    # brows: (inner, mid, outer) of each side, mirrored so "outer" means temple side
    inner = 0.5 * ((y[:, 39] - y[:, 21]) + (y[:, 42] - y[:, 22]))
    mid = 0.5 * ((0.5 * (y[:, 37] + y[:, 38]) - y[:, 19]) + (0.5 * (y[:, 43] + y[:, 44]) - y[:, 24]))
    outer = 0.5 * ((y[:, 36] - y[:, 17]) + (y[:, 45] - y[:, 26]))
    span = 0.5 * (np.abs(x[:, 21] - x[:, 17]) + np.abs(x[:, 26] - x[:, 22]))
    slope = 0.5 * ((y[:, 21] - y[:, 17]) + (y[:, 22] - y[:, 26])) / np.maximum(span, 1e-6)
    arch = 0.5 * ((0.5 * (y[:, 17] + y[:, 21]) - y[:, 19]) + (0.5 * (y[:, 22] + y[:, 26]) - y[:, 24]))
    tilt = 0.5 * ((y[:, 39] - y[:, 36]) + (y[:, 42] - y[:, 45])) / np.maximum(eye_w, 1e-6)
    jaw_mid_x = 0.5 * (x[:, 0] + x[:, 16])

    feats = np.stack([
        jaw_w / np.maximum(y[:, 8] - brow_y, 1e-6),
        jaw_w, d(2, 14), d(4, 12), d(5, 11), d(6, 10),
        d(5, 11) / np.maximum(d(1, 15), 1e-6),
        d(7, 9),
        eye_h / np.maximum(eye_w, 1e-6), eye_w, d(39, 42), tilt,
        inner, mid, outer, slope, arch, d(21, 22),
        d(48, 54), d(62, 66), d(51, 57),
        lip_centre_y - corners_y,
        np.abs(y[:, 48] - y[:, 54]),
        d(51, 62), d(66, 57),
        d(27, 33), d(31, 35), y[:, 30], d(33, 51),
        lip_centre_y, d(57, 8), d(33, 8), y[:, 8],
        d(48, 54) / np.maximum(d(31, 35), 1e-6),
        np.abs(x[:, 30] - jaw_mid_x) / np.maximum(jaw_w, 1e-6),
    ], axis=1)
    return feats[0] if single else feats
