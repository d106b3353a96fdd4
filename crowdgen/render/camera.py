"""Framing of the face like the training photographs (FFHQ alignment).

The OMI photographs are FFHQ-aligned: the crop is a square centred a tenth of
the way from the eye midpoint to the mouth midpoint, with half-size
``max(2.0·|eye→eye|, 1.8·|eye→mouth|)``. The same rule, applied to the 3-D eye
centres and mouth corners of the frontal face, frames every render, so a face
fills the image as a photo of it would. The framing is computed once per face
and can be kept fixed while the face is edited.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from crowdgen.face import brows as brows_mod
from crowdgen.face.model import appearance_for


@dataclass(frozen=True)
class Framing:
    centre: np.ndarray  # (2,) x, y of the image centre in model units
    half_size: float  # half the image side in model units
    pivot: np.ndarray  # (3,) centre of rotation for ¾ and profile views
    appearance: object = None  # the character's Appearance (hair, brows, …), fixed with the camera
    # the start face's depths of each brow-ribbon vertex and of the skin around it (BrowMesh.floor_for), so
    # no edit sinks the brows into the skin; None: the ribbon follows its anchors alone
    brow_floor: np.ndarray | None = None

    def shifted(self, dx_px: float, dy_px: float, resolution: int) -> "Framing":
        """The same shot moved by (dx, dy) pixels (x right, y down): for jittered renders."""
        scale = 2.0 * self.half_size / resolution
        centre = self.centre + np.array([-dx_px * scale, dy_px * scale])
        return replace(self, centre=centre)

    def camera_pose(self, distance: float = 20.0) -> np.ndarray:
        pose = np.eye(4)
        pose[:3, 3] = (self.centre[0], self.centre[1], self.pivot[2] + distance)
        return pose

    def orbit_pose(self, yaw_degrees: float, distance: float = 20.0) -> np.ndarray:
        """Camera pose that shows the head turned by ``yaw`` degrees (as :func:`rotate_about`
        would turn it) while the head stays put: the camera goes round the pivot the other way."""
        pose = self.camera_pose(distance)
        if yaw_degrees == 0.0:
            return pose
        inverse = np.eye(4)
        inverse[:3, :3] = yaw_matrix(yaw_degrees).T
        inverse[:3, 3] = self.pivot - inverse[:3, :3] @ self.pivot
        return inverse @ pose

    def project(self, points: np.ndarray, resolution: int) -> np.ndarray:
        """Orthographic projection of (N, 3) points to pixel coordinates (x right, y down)."""
        scale = resolution / (2.0 * self.half_size)
        x = (points[:, 0] - self.centre[0]) * scale + resolution / 2.0
        y = (self.centre[1] - points[:, 1]) * scale + resolution / 2.0
        return np.stack([x, y], axis=1)


def frame_points(eye_left: np.ndarray, eye_right: np.ndarray, mouth_left: np.ndarray, mouth_right: np.ndarray,
                 pivot: np.ndarray, appearance=None) -> Framing:
    eye_avg = (eye_left + eye_right) / 2
    mouth_avg = (mouth_left + mouth_right) / 2
    eye_to_eye = np.linalg.norm((eye_right - eye_left)[:2])
    eye_to_mouth = (mouth_avg - eye_avg)[:2]
    half = max(2.0 * eye_to_eye, 1.8 * np.linalg.norm(eye_to_mouth))
    centre = eye_avg[:2] + 0.1 * eye_to_mouth
    return Framing(centre=centre, half_size=float(half), pivot=pivot, appearance=appearance)


def frame_face(model, vertices: np.ndarray, texture: np.ndarray | None = None, appearance=None,
               face=None) -> Framing:
    """FFHQ-style framing of a face from its eyeballs and mouth corners.

    The framing also fixes the character's appearance (hair, brows, eye colour): the
    given ``appearance``, that of ``face`` (a :class:`~crowdgen.face.Face`), or one
    estimated from the head (and ``texture`` for the skin tone)."""
    a = model.arrays
    eyes = [vertices[a["eye_left_vertices"]].mean(axis=0), vertices[a["eye_right_vertices"]].mean(axis=0)]
    mouth = vertices[a["mouth_corner_vertices"]]
    skin = vertices[model.part == 0]
    pivot = np.array([0.0, (eyes[0][1] + mouth[0][1]) / 2, skin[:, 2].min() * 0.5 + skin[:, 2].max() * 0.5])
    if appearance is None:
        if face is not None:
            appearance = appearance_for(face)
        elif hasattr(model, "estimate_appearance"):
            appearance = model.estimate_appearance(vertices, texture)
    framing = frame_points(eyes[0], eyes[1], mouth[0], mouth[1], pivot, appearance)
    if getattr(appearance, "brows", None) is not None:
        drawn = brows_mod.drawn_over(model, appearance.brows, appearance.gender)
        ribbon = brows_mod.build_brows(model, drawn, appearance.seed)
        framing = replace(framing, brow_floor=ribbon.floor_for(np.asarray(vertices, dtype=np.float64)))
    return framing


def rotate_about(vertices: np.ndarray, pivot: np.ndarray, yaw_degrees: float) -> np.ndarray:
    """Turn the head by ``yaw`` degrees about the vertical axis through ``pivot``."""
    if yaw_degrees == 0.0:
        return vertices
    return (vertices - pivot) @ yaw_matrix(yaw_degrees).T + pivot


def yaw_matrix(yaw_degrees: float) -> np.ndarray:
    """(3, 3) rotation by ``yaw`` degrees about the vertical (y) axis."""
    t = np.radians(yaw_degrees)
    return np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])
