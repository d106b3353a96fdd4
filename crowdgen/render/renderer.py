"""Offscreen rendering of a face: the image I_θ the classifiers look at.

Lambertian reflectance under 2nd-order SH light. Irradiance is smooth, so it
is evaluated per vertex on the CPU (``crowdgen.render.sh``) and handed to
pyrender's unlit ("flat") shader as a vertex colour that multiplies the
albedo texture. The flat shader works on gamma-encoded values, so the colour
passed is ``E^(1/2.2)``: for a 2.2-gamma albedo ``a``, ``(a_lin · E)^(1/2.2) =
a · E^(1/2.2)`` exactly.

With ``realism=True`` (the default) a render also has what makes it read as a
photographed person (``crowdgen.render.realism``): hair (an anchored cap or
curtain, ``crowdgen.face.hair``), brow hair strips anchored to the brow ridge
(``crowdgen.face.brows``), skin detail, lash lines and age cues over the albedo,
an iris with a catchlight, ambient occlusion and a soft specular term. They
come from the character's :class:`~crowdgen.face.model.Appearance`: given, kept
in the :class:`~crowdgen.render.camera.Framing` (fixed per face, like the camera
and light), or estimated from the head. ``realism=False`` renders the bare head.

pyrender runs on OSMesa (CPU) by default and on EGL when ``PYOPENGL_PLATFORM=egl``
(a GPU machine), chosen by :func:`crowdgen.render.gl_fixes.prepare_opengl` before the first
renderer imports pyrender.
"""
from __future__ import annotations

import atexit
import hashlib
import sys
import weakref
from dataclasses import dataclass

import numpy as np

from crowdgen.errors import ValueRangeError
from crowdgen.face import brows as brows_mod
from crowdgen.face import hair as hair_mod
from crowdgen.face.model import Appearance, FaceModel
from crowdgen.face.topology import split_by_uv, vertex_normals
from crowdgen.render import camera as cam
from crowdgen.render import gl_fixes, realism
from crowdgen.render.sh import DEFAULT_SH, as_rgb_coefficients, shade

GAMMA = 2.2
BACKGROUND = (0.5, 0.5, 0.5)
#: Plain, light-neutral backdrop of the realistic renders (sRGB).
REALISTIC_BACKGROUND = (0.62, 0.62, 0.60)
#: The parts of the realistic look; ``FaceRenderer.layers`` can switch them off one by one (ablations).
REALISM_LAYERS = ("hair", "brows", "skin", "eyes", "occlusion", "specular")
TEETH_COLOUR = (0.55, 0.50, 0.46)  # seen only in the shadow between the lips
MAX_RESOLUTION = 2048
VIEWS = {"front": 0.0, "three_quarter": 35.0, "profile": 90.0}


@dataclass
class RenderResult:
    image: np.ndarray  # (H, W, 3) uint8
    landmarks: np.ndarray | None  # (68, 2) pixel positions (x right, y down) or None
    landmarks5: np.ndarray | None  # (5, 2)
    mask: np.ndarray  # (H, W) bool: pixels covered by the head


def _close_if_alive(ref) -> None:
    renderer = ref()
    if renderer is not None:
        renderer.close()


class FaceRenderer:
    """One reusable offscreen renderer for faces of one :class:`FaceModel`."""

    def __init__(self, model: FaceModel, resolution: int = 224, sh=DEFAULT_SH, background=None,
                 realism: bool = True):
        if not isinstance(resolution, int) or not 16 <= resolution <= MAX_RESOLUTION:
            raise ValueRangeError(f"render resolution must be an integer in [16, {MAX_RESOLUTION}], got {resolution!r}")
        gl_fixes.prepare_opengl()  # the platform; else every render compiles new shader programs
        import pyrender
        self._pyrender = pyrender
        self.model = model
        self.resolution = resolution
        self.realism = bool(realism)
        self.layers = set(REALISM_LAYERS)
        self.sh = as_rgb_coefficients(sh)
        if background is None:
            background = REALISTIC_BACKGROUND if self.realism else BACKGROUND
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
        self._textures: dict = {}
        self._skin: dict = {}  # (albedo digest, appearance) → (skin texture, mean linear albedo)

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

    def _primitive(self, name, vertices, normals, colour_linear, material):
        src, uv, tris = self._parts[name]
        colour = np.concatenate([colour_linear[src] ** (1 / GAMMA), np.ones((len(src), 1))], axis=1)
        return self._pyrender.Primitive(
            positions=vertices[src].astype(np.float32), normals=normals[src].astype(np.float32),
            texcoord_0=uv, color_0=colour.astype(np.float32), indices=tris, material=material,
        )

    def _texture(self, key, image, channels):
        """A pyrender texture per (kind, appearance), reused between renders."""
        tex = self._textures.get(key)
        if tex is None:
            if len(self._textures) > 64:
                self._textures.clear()
            tex = self._textures[key] = self._pyrender.Texture(source=image, source_channels=channels)
        return tex

    def appearance_of(self, vertices: np.ndarray, texture: np.ndarray, framing: cam.Framing | None,
                      appearance: Appearance | None = None) -> Appearance:
        if appearance is not None:
            return appearance
        if framing is not None and framing.appearance is not None:
            return framing.appearance
        return self.model.estimate_appearance(vertices, texture)

    def render(
        self,
        vertices: np.ndarray,
        texture: np.ndarray,
        *,
        view: str | float = "front",
        framing: cam.Framing | None = None,
        sh=None,
        appearance: Appearance | None = None,
    ) -> RenderResult:
        """Render a face given its vertices (n, 3) and head-texel albedo (P, 3).

        ``appearance`` (hair, brows, eye colour, identity cues) defaults to the
        framing's, else it is estimated from the head (``FaceModel.estimate_appearance``).
        """
        return self.render_many(vertices, texture, [(0.0, 0.0, sh)], view=view, framing=framing,
                                appearance=appearance)[0]

    def render_many(self, vertices: np.ndarray, texture: np.ndarray, shots, *, view: str | float = "front",
                    framing: cam.Framing | None = None, appearance: Appearance | None = None) -> list[RenderResult]:
        """Several renders of one face, one per shot ``(dx_px, dy_px, sh)`` or ``(dx_px, dy_px, sh,
        orbit_deg)``: the camera moved by (dx, dy) pixels, lit by ``sh`` (None: the renderer's light)
        and taken round the head so that it looks turned by ``orbit_deg`` more (the light stays with
        the head). The mesh, textures and appearance are prepared once; shots with the same light
        reuse the uploaded meshes, so an extra orbit costs one rasterisation."""
        pyrender = self._pyrender
        if isinstance(view, str) and view not in VIEWS:
            raise ValueRangeError(f"unknown view {view!r}; use one of {', '.join(VIEWS)}")
        yaw = VIEWS[view] if isinstance(view, str) else float(view)
        framing = framing or cam.frame_face(self.model, vertices, texture=texture, appearance=appearance)
        posed = cam.rotate_about(vertices, framing.pivot, yaw)
        normals = vertex_normals(posed, self._all_triangles)
        lm = self.model.landmarks
        prepared = None
        if self.realism:
            app = self.appearance_of(vertices, texture, framing, appearance)
            prepared = self._prepare(vertices, posed, normals, texture, app, framing, yaw)
        else:
            albedo_tex = pyrender.Texture(source=self.model.texture_image(texture), source_channels="RGB")
        meshes_by_light: dict = {}
        results = []
        for dx, dy, sh, *orbit in shots:
            orbit = float(orbit[0]) if orbit else 0.0
            sh = self.sh if sh is None else as_rgb_coefficients(sh)
            key = sh.tobytes()
            meshes = meshes_by_light.get(key)
            if meshes is None:
                irradiance = shade(normals, sh)
                if prepared is not None:
                    # the opaque parts in one mesh, drawn in list order: pyrender draws its meshes in the
                    # order of a set (object addresses), so where two surfaces tie in depth (an eyelid
                    # closed onto the eyeball) the pixel would differ from process to process
                    prims = self._realistic_primitives(prepared, normals, irradiance, sh)
                    meshes = [pyrender.Mesh([p for p in prims if not p.is_transparent])]
                    meshes += [pyrender.Mesh([p]) for p in prims if p.is_transparent]
                else:
                    skin_mat = pyrender.MetallicRoughnessMaterial(baseColorTexture=albedo_tex,
                                                                  baseColorFactor=(1.0, 1.0, 1.0, 1.0))
                    eye_mat = pyrender.MetallicRoughnessMaterial(baseColorTexture=self._eye_texture,
                                                                 baseColorFactor=(1.0, 1.0, 1.0, 1.0))
                    teeth_mat = pyrender.MetallicRoughnessMaterial(baseColorFactor=(*TEETH_COLOUR, 1.0))
                    meshes = [pyrender.Mesh([
                        self._primitive("skin", posed, normals, irradiance, skin_mat),
                        self._primitive("eyes", posed, normals, irradiance, eye_mat),
                        self._primitive("teeth", posed, normals, irradiance, teeth_mat),
                    ])]
                meshes_by_light[key] = meshes
            shot = framing.shifted(dx, dy, self.resolution) if (dx or dy) else framing
            scene = pyrender.Scene(bg_color=(*self.background, 1.0), ambient_light=(0, 0, 0))
            for mesh in meshes:
                scene.add(mesh)
            camera = pyrender.OrthographicCamera(xmag=shot.half_size, ymag=shot.half_size, znear=0.01, zfar=100.0)
            scene.add(camera, pose=shot.orbit_pose(orbit))
            colour, depth = self._renderer.render(scene, flags=pyrender.RenderFlags.FLAT)
            image = np.ascontiguousarray(colour[..., :3])
            landmarks = landmarks5 = None
            if lm is not None:
                seen = cam.rotate_about(posed, framing.pivot, orbit) if orbit else posed
                landmarks = shot.project(seen[lm.ibug68], self.resolution)
                landmarks5 = shot.project(seen[lm.five], self.resolution)
            results.append(RenderResult(image=image, landmarks=landmarks, landmarks5=landmarks5, mask=depth > 0))
        return results

    def _prepare(self, vertices, posed, normals, texture, app, framing, yaw) -> dict:
        """Everything of a realistic render that does not depend on the light."""
        model = self.model
        on = self.layers
        if "occlusion" in on:
            ao, hair_ao = realism.occlusion(model, app.hair if "hair" in on else "bald")
        else:
            ao, hair_ao = np.ones(len(vertices)), None
        skin_tex, mean_lin = self._skin_texture(texture, app, "skin" in on)
        prep = {"app": app, "posed": posed, "ao": ao, "mean_lin": mean_lin, "skin_tex": skin_tex,
                "spec": realism.blinn(normals) * realism.shininess(model) * ("specular" in on)}
        prep["eye_tex"] = (self._texture(("eye", app.iris_colour), realism.eye_texture(model, app), "RGB")
                           if "eyes" in on else self._eye_texture)
        hair = hair_mod.build_hair(model, app.hair, app.seed, app.hair_colour) if "hair" in on else None
        if hair is not None:
            hp = cam.rotate_about(hair.place(vertices), framing.pivot, yaw)
            prep["hair"] = hair
            prep["hair_pos"] = hp
            prep["hair_normals"] = vertex_normals(hp, hair.triangles)
            h_ao = hair_ao if hair_ao is not None and len(hair_ao) == len(hp) else np.ones(len(hp))
            base = float(np.mean(app.hair_colour)) ** GAMMA
            tangent = cam.rotate_about(hair.tangent, np.zeros(3), yaw)
            prep["hair_ao"] = h_ao
            prep["hair_sheen"] = realism.hair_sheen(tangent) * 0.035 / max(base, 0.02) * h_ao
            prep["hair_tex"] = self._texture(("hair", app.hair, app.seed, app.hair_colour), hair.texture, "RGB")
        if "brows" in on:
            drawn = brows_mod.drawn_over(model, app.brows, app.gender)
            brows = brows_mod.build_brows(model, drawn, app.seed)
            floor = framing.brow_floor if app is framing.appearance else None  # fitted to that ribbon
            bp = cam.rotate_about(brows.place(vertices, floor), framing.pivot, yaw)
            prep["brows"] = brows
            prep["brow_pos"] = bp
            prep["brow_normals"] = vertex_normals(bp, brows.triangles)
            prep["brow_tex"] = self._texture(("brows", drawn, app.seed), brows.texture, "RGBA")
        return prep

    def _skin_texture(self, texture: np.ndarray, app: Appearance, overlay: bool):
        """(the uploaded skin texture, its mean linear albedo) of an albedo, reused while the albedo
        stays the same: a search's geometry and expression moves keep the texture, and building and
        uploading it is a third of a render's cost."""
        albedo = np.ascontiguousarray(texture, dtype=np.float64)
        key = (hashlib.blake2b(albedo.data, digest_size=16).digest(), app, overlay)
        hit = self._skin.get(key)
        if hit is None:
            if overlay:
                albedo = realism.skin_overlay(self.model, app).apply(albedo)
            mean_lin = float(np.clip(albedo.mean(axis=0), 0.05, 1.0).mean()) ** GAMMA
            tex = self._pyrender.Texture(source=self.model.texture_image(albedo), source_channels="RGB")
            if len(self._skin) >= 4:  # a chain alternates between few textures (current, proposed)
                self._skin.pop(next(iter(self._skin)))
            hit = self._skin[key] = (tex, mean_lin)
        return hit

    def _realistic_primitives(self, prep: dict, normals, irradiance, sh) -> list:
        pyrender = self._pyrender
        posed, ao = prep["posed"], prep["ao"]
        light = irradiance * ao[:, None] ** 1.3 + (prep["spec"] / prep["mean_lin"])[:, None] * float(
            sh[:, 0].mean() / DEFAULT_SH[0])
        white = (1.0, 1.0, 1.0, 1.0)
        skin_mat = pyrender.MetallicRoughnessMaterial(baseColorTexture=prep["skin_tex"], baseColorFactor=white)
        eye_mat = pyrender.MetallicRoughnessMaterial(baseColorTexture=prep["eye_tex"], baseColorFactor=white)
        teeth_mat = pyrender.MetallicRoughnessMaterial(baseColorFactor=(*TEETH_COLOUR, 1.0))
        prims = [
            self._primitive("skin", posed, normals, light, skin_mat),
            self._primitive("eyes", posed, normals, irradiance * (0.55 + 0.45 * ao[:, None]), eye_mat),
            self._primitive("teeth", posed, normals, irradiance * ao[:, None] ** 2, teeth_mat),
        ]
        if "hair" in prep:
            hair, hp, hn = prep["hair"], prep["hair_pos"], prep["hair_normals"]
            h_light = shade(hn, sh) * (0.35 + 0.65 * prep["hair_ao"][:, None]) + prep["hair_sheen"][:, None]
            colour = np.concatenate([h_light ** (1 / GAMMA), np.ones((len(hp), 1))], axis=1)
            mat = pyrender.MetallicRoughnessMaterial(baseColorTexture=prep["hair_tex"], baseColorFactor=white,
                                                     doubleSided=True)
            prims.append(pyrender.Primitive(positions=hp.astype(np.float32), normals=hn.astype(np.float32),
                                            texcoord_0=hair.uv, color_0=colour.astype(np.float32),
                                            indices=hair.triangles.astype(np.uint32), material=mat))
        if "brows" in prep:
            brows, bp = prep["brows"], prep["brow_pos"]
            b_light = np.einsum("nk,nkd->nd", brows.anchor_weight, light[brows.anchor_index])
            colour = np.concatenate([b_light ** (1 / GAMMA), np.ones((len(bp), 1))], axis=1)
            # alpha < 1 in the factor marks the material transparent: pyrender 0.1.45 never flags
            # RGBA textures as such, and transparent meshes must be drawn after the skin
            mat = pyrender.MetallicRoughnessMaterial(baseColorTexture=prep["brow_tex"],
                                                     baseColorFactor=(1.0, 1.0, 1.0, 0.999), alphaMode="BLEND",
                                                     doubleSided=True)
            prims.append(pyrender.Primitive(positions=bp.astype(np.float32),
                                            normals=prep["brow_normals"].astype(np.float32),
                                            texcoord_0=brows.uv, color_0=colour.astype(np.float32),
                                            indices=brows.triangles.astype(np.uint32), material=mat))
        return prims
