"""Offscreen rendering of a face: the image I_θ the classifiers look at.

Lambertian reflectance under 2nd-order SH light. Irradiance is smooth, so it
is evaluated per vertex on the CPU (``crowdgen.render.sh``) and handed to
pyrender's unlit ("flat") shader as a vertex colour that multiplies the
albedo texture. The flat shader works on gamma-encoded values, so the colour
passed is ``E^(1/2.2)``: for a 2.2-gamma albedo ``a``, ``(a_lin · E)^(1/2.2) =
a · E^(1/2.2)`` exactly.

pyrender runs on OSMesa (CPU) by default and on EGL when ``PYOPENGL_PLATFORM=egl``
(a GPU machine); the platform must be chosen before OpenGL is imported, so this
module sets ``PYOPENGL_PLATFORM`` when it is unset.
"""
from __future__ import annotations

import atexit
import os
import sys
import weakref
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
if not hasattr(np, "infty"):  # pyrender 0.1.45 still uses the alias removed in numpy 2
    np.infty = np.inf

from crowdgen.errors import ValueRangeError  # noqa: E402
from crowdgen.face.model import FaceModel  # noqa: E402
from crowdgen.face.topology import split_by_uv  # noqa: E402
from crowdgen.render import camera as cam  # noqa: E402
from crowdgen.render.sh import DEFAULT_SH, as_rgb_coefficients, shade  # noqa: E402

GAMMA = 2.2
BACKGROUND = (0.5, 0.5, 0.5)
TEETH_COLOUR = (0.55, 0.50, 0.46)  # seen only in the shadow between the lips
MAX_RESOLUTION = 2048
VIEWS = {"front": 0.0, "three_quarter": 35.0, "profile": 90.0}


@dataclass
class RenderResult:
    image: np.ndarray  # (H, W, 3) uint8
    landmarks: np.ndarray | None  # (68, 2) pixel positions (x right, y down) or None
    landmarks5: np.ndarray | None  # (5, 2)
    mask: np.ndarray  # (H, W) bool: pixels covered by the head


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted unit normals, accumulated with bincount (fast, vectorised)."""
    a, b, c = vertices[triangles[:, 0]], vertices[triangles[:, 1]], vertices[triangles[:, 2]]
    face_n = np.cross(b - a, c - a)
    idx = triangles.ravel()
    n = len(vertices)
    rep = np.repeat(face_n, 3, axis=0)
    normals = np.stack([np.bincount(idx, rep[:, k], minlength=n) for k in range(3)], axis=1)
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)


def _close_if_alive(ref) -> None:
    renderer = ref()
    if renderer is not None:
        renderer.close()


class FaceRenderer:
    """One reusable offscreen renderer for faces of one :class:`FaceModel`."""

    def __init__(self, model: FaceModel, resolution: int = 224, sh=DEFAULT_SH, background=BACKGROUND):
        if not isinstance(resolution, int) or not 16 <= resolution <= MAX_RESOLUTION:
            raise ValueRangeError(f"render resolution must be an integer in [16, {MAX_RESOLUTION}], got {resolution!r}")
        import pyrender

        self._pyrender = pyrender
        self.model = model
        self.resolution = resolution
        self.sh = as_rgb_coefficients(sh)
        self.background = np.asarray(background, dtype=np.float64)
        self._renderer = pyrender.OffscreenRenderer(resolution, resolution)
        atexit.register(_close_if_alive, weakref.ref(self))  # release GL before interpreter teardown
        self._parts = {}
        for part, name in ((0, "skin"), (1, "eyes"), (2, "teeth")):
            sel = model.triangle_part == part
            src, uv_idx, tris = split_by_uv(model.triangles[sel], model.triangle_uv[sel])
            uv = model.uvs[uv_idx].astype(np.float64)
            if name == "eyes":
                box = model.arrays["eye_uv_box"]
                uv = (uv - box[:2]) / (box[2:] - box[:2])
            self._parts[name] = (src, uv.astype(np.float32), tris.astype(np.uint32))
        self._eye_texture = pyrender.Texture(source=model.arrays["eye_texture"], source_channels="RGB")
        self._all_triangles = model.triangles

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.delete()
            self._renderer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):  # pragma: no cover - OpenGL cannot be called once Python is shutting down
        if not sys.is_finalizing():
            try:
                self.close()
            except Exception:
                pass

    def _primitive(self, name, vertices, normals, shading, material):
        src, uv, tris = self._parts[name]
        colour = np.concatenate([shading[src] ** (1 / GAMMA), np.ones((len(src), 1))], axis=1)
        return self._pyrender.Primitive(
            positions=vertices[src].astype(np.float32), normals=normals[src].astype(np.float32),
            texcoord_0=uv, color_0=colour.astype(np.float32), indices=tris, material=material,
        )

    def render(
        self,
        vertices: np.ndarray,
        texture: np.ndarray,
        *,
        view: str | float = "front",
        framing: cam.Framing | None = None,
        sh=None,
    ) -> RenderResult:
        """Render a face given its vertices (n, 3) and head-texel albedo (P, 3)."""
        pyrender = self._pyrender
        if isinstance(view, str) and view not in VIEWS:
            raise ValueRangeError(f"unknown view {view!r}; use one of {', '.join(VIEWS)}")
        yaw = VIEWS[view] if isinstance(view, str) else float(view)
        framing = framing or cam.frame_face(self.model, vertices)
        posed = cam.rotate_about(vertices, framing.pivot, yaw)
        normals = vertex_normals(posed, self._all_triangles)
        shading = shade(normals, self.sh if sh is None else sh)

        albedo = self.model.texture_image(texture)
        skin_mat = pyrender.MetallicRoughnessMaterial(
            baseColorTexture=pyrender.Texture(source=albedo, source_channels="RGB"), baseColorFactor=(1.0, 1.0, 1.0, 1.0)
        )
        eye_mat = pyrender.MetallicRoughnessMaterial(baseColorTexture=self._eye_texture, baseColorFactor=(1.0, 1.0, 1.0, 1.0))
        teeth_mat = pyrender.MetallicRoughnessMaterial(baseColorFactor=(*TEETH_COLOUR, 1.0))
        mesh = pyrender.Mesh([
            self._primitive("skin", posed, normals, shading, skin_mat),
            self._primitive("eyes", posed, normals, shading, eye_mat),
            self._primitive("teeth", posed, normals, shading, teeth_mat),
        ])
        scene = pyrender.Scene(bg_color=(*self.background, 1.0), ambient_light=(0, 0, 0))
        scene.add(mesh)
        camera = pyrender.OrthographicCamera(xmag=framing.half_size, ymag=framing.half_size, znear=0.01, zfar=100.0)
        scene.add(camera, pose=framing.camera_pose())
        flags = pyrender.RenderFlags.FLAT
        colour, depth = self._renderer.render(scene, flags=flags)
        image = np.ascontiguousarray(colour[..., :3])
        landmarks = landmarks5 = None
        lm = self.model.landmarks
        if lm is not None:
            landmarks = framing.project(posed[lm.ibug68], self.resolution)
            landmarks5 = framing.project(posed[lm.five], self.resolution)
        return RenderResult(image=image, landmarks=landmarks, landmarks5=landmarks5, mask=depth > 0)

    def render_theta(self, theta: np.ndarray, **kwargs) -> RenderResult:
        vertices, texture = self.model.decode(theta)
        return self.render(vertices, texture, **kwargs)
