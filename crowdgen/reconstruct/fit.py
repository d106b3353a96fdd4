"""3-D face reconstruction from one photo: macro identity, attributes, pose and texture.

Shape: the 68 iBUG landmark vertices of ``V(g, a, e, β) = V0 + Σ w_k(macro) D_k + Σ β_a ΔV_a``
(gender g, age a, ethnicity e = softmax(z), geometry attributes β ∈ [0, 1]) are
projected by a weak-perspective camera (scale s, image roll φ, translation t and
optionally yaw ψ about the vertical axis) and fitted to the photo's 68 detected
landmarks by regularised least squares (``scipy.optimize.least_squares``, robust
soft-L1 loss, analytic Jacobian except for the 4 macro parameters).  Residuals are
in units of ``σ · inter-ocular distance``; the jaw contour (points 0–16) is a
silhouette, not a fixed surface point, and is down-weighted.  A Gaussian prior pulls
β, age, ethnicity logits and yaw toward their defaults.

Texture: every head texel is placed on the fitted mesh, posed and projected; where it
is front-facing and not hidden (a point z-buffer of the skin and eyeballs) the photo
is sampled there; the photo's light is removed, what is not skin masked, the unseen side
filled by symmetry, and the result blended into the model's albedo (skin tone fitted to
the photo) elsewhere (:mod:`crowdgen.reconstruct.photo_texture`).
θ = ``model.encode(vertices, texture)``.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy import ndimage
from scipy.optimize import least_squares

from crowdgen.blas import single_thread_blas
from crowdgen.errors import ImageError, ValueRangeError
from crowdgen.face import load_face_model
from crowdgen.face.landmarks import eye_frame, from_eye_frame, to_eye_frame
from crowdgen.face.macro import Macro, macro_weights
from crowdgen.face.hair import choose_style
from crowdgen.face.model import Face, FaceModel, appearance_for
from crowdgen.face.photo_space import mirror_texels
from crowdgen.face.regions import REGIONS
from crowdgen.face.sampling import random_face
from crowdgen.face.topology import vertex_normals
from crowdgen.impression import dlib_models
from crowdgen.render import FaceRenderer
from crowdgen.reconstruct.photo_texture import PhotoAlbedo, TexelView, not_skin, photo_albedo, seen_skin
from crowdgen.similarity.metric import load_reference

#: Geometry attributes fitted by default: those that move the 68 landmarks by more than
#: ~0.6 % of the inter-ocular distance (RMS, after removing a 2-D similarity), without
#: ears and rigid head moves.  Both ends of a slider are fitted, each β ∈ [0, 1].
DEFAULT_ATTRIBUTES: tuple[str, ...] = (
    "chin-height-incr", "chin-height-decr", "head-scale-horiz-incr", "head-scale-horiz-decr",
    "head-scale-vert-incr", "head-scale-vert-decr", "head-oval", "head-round",
    "mouth-trans-up", "mouth-trans-down", "mouth-trans-in", "mouth-trans-out",
    "eyebrows-trans-up", "eyebrows-trans-down", "eyebrows-angle-up", "eyebrows-angle-down",
    "chin-bones-incr", "chin-bones-decr", "chin-width-incr", "chin-width-decr", "chin-triangle",
    "nose-scale-vert-incr", "nose-scale-vert-decr", "nose-trans-up", "nose-trans-down",
    "nose-point-down", "nose-point-up", "nose-base-up", "nose-base-down",
    "nose-scale-horiz-incr", "nose-scale-horiz-decr", "nose-width3-incr", "nose-width3-decr",
    "nose-hump-incr", "nose-trans-in", "nose-trans-out",
    "mouth-scale-horiz-incr", "mouth-scale-horiz-decr", "mouth-scale-vert-incr", "mouth-scale-vert-decr",
    "mouth-upperlip-width-incr", "mouth-lowerlip-width-incr", "mouth-lowerlip-width-decr",
    "mouth-angles-up", "mouth-angles-down", "mouth-lowerlip-height-incr", "mouth-lowerlip-height-decr",
    "mouth-upperlip-height-incr", "mouth-upperlip-height-decr", "mouth-lowerlip-middle-up",
    "eyes-trans-up", "eyes-trans-down", "eyes-trans-in", "eyes-trans-out", "eyes-scale-incr",
    "eyes-scale-decr", "eyes-height2-incr", "eyes-height2-decr",
)
CONTOUR = slice(0, 17)
#: Landmark noise assumed by the residual scale: σ = 2 % of the inter-ocular distance.
LANDMARK_SIGMA = 0.02


@dataclass(frozen=True)
class Pose:
    """Weak perspective: ``u = s · R(roll) · (x, −y) of Ry(yaw)(X − pivot) + (tx, ty)`` in pixels."""

    scale: float          # pixels per model unit (decimetre)
    roll: float           # radians, image plane
    tx: float
    ty: float
    yaw: float = 0.0      # radians about the vertical axis (+: subject turns to image left)
    pivot: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def rotate(self, points: np.ndarray) -> np.ndarray:
        """Yawed points (N, 3) about the pivot (camera frame, z toward the viewer)."""
        return _yaw(points - np.asarray(self.pivot), self.yaw)

    def project(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) model points → (N, 2) pixels (x right, y down)."""
        q = self.rotate(points)[:, :2] * (1.0, -1.0)
        c, s = np.cos(self.roll), np.sin(self.roll)
        return self.scale * (q @ np.array([[c, s], [-s, c]])) + (self.tx, self.ty)

    def to_dict(self) -> dict:
        return {"scale_px_per_dm": self.scale, "roll_deg": float(np.degrees(self.roll)), "tx": self.tx,
                "ty": self.ty, "yaw_deg": float(np.degrees(self.yaw)), "pivot": list(self.pivot)}


def _yaw(p: np.ndarray, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * p[:, 0] + s * p[:, 2], p[:, 1], -s * p[:, 0] + c * p[:, 2]], axis=1)


@dataclass
class ReconstructionResult:
    face: Face                      # parametric face (macro, skin tone, attributes)
    theta: np.ndarray               # (640,) θ of the fitted mesh with the photo texture
    pose: Pose
    residual_px: float              # mean landmark distance over the 68 points (pixels)
    texture_coverage: float         # mean blend weight of the photo over the head texels
    vertices: np.ndarray = field(repr=False)
    texture: np.ndarray = field(repr=False)
    texture_weight: np.ndarray = field(repr=False)
    landmarks_photo: np.ndarray = field(repr=False)
    landmarks_fit: np.ndarray = field(repr=False)
    residual_inner_px: float = 0.0  # mean over points 17-67
    cost: float = 0.0
    texture_quality: dict = field(default_factory=dict)  # see crowdgen.reconstruct.photo_texture
    light: np.ndarray | None = field(default=None, repr=False)  # (3, 9) the photo's fitted SH light

    def summary(self) -> dict:
        return {"face": self.face.to_dict(), "pose": self.pose.to_dict(),
                "residual_px": self.residual_px, "residual_inner_px": self.residual_inner_px,
                "texture_coverage": self.texture_coverage, "texture_quality": self.texture_quality}


def with_hair_length(face: Face, length: str) -> Face:
    """The face with a hair style of this length (``"long"`` or ``"short"``, e.g. read from its photo by
    :mod:`crowdgen.impression.hair_length`), drawn with the seed its ``"auto"`` style would use."""
    seed = appearance_for(replace(face, hair="auto")).seed
    return replace(face, hair=choose_style(face.macro.gender, face.macro.age_years, seed, length=length))


def detect_landmarks(image: np.ndarray, path: str | None = None) -> np.ndarray:
    """(68, 2) landmarks of the largest face (HOG detector, upsampling once if needed)."""

    det = dlib_models.detector()
    rects = list(det(image, 0)) or list(det(image, 1))
    if not rects:
        raise ImageError("no face detected", where=path)
    rect = max(rects, key=lambda r: r.width() * r.height())
    shape = dlib_models.shape_predictor_68()(image, rect)
    return np.array([[p.x, p.y] for p in shape.parts()], dtype=np.float64)


def detection_offset(image: np.ndarray, landmarks: np.ndarray) -> np.ndarray | None:
    """dlib's detections minus the given (68, 2) ``landmarks`` of a render, in the eye frame of
    ``landmarks`` (IOD units); None when dlib finds no face."""
    try:
        det = detect_landmarks(image)
    except ImageError:
        return None
    _, axis, iod = eye_frame(landmarks)
    return to_eye_frame(det - landmarks, axis, iod)


_BIAS: dict[tuple, np.ndarray] = {}


#: An open mouth (inner-lip gap above this share of the inter-ocular distance) is closed before the
#: shape fit, so that a smile or speech does not become the identity's open slit of a mouth.
OPEN_MOUTH = 0.06


def closed_mouth(landmarks68: np.ndarray) -> np.ndarray:
    """The 68 landmarks with an open mouth closed: the inner upper and lower lip points (61–63,
    67–65) meet at their midline, and the outer lips move by half as much. Unchanged when closed."""
    lm = np.array(landmarks68, dtype=np.float64)
    iod = np.linalg.norm(lm[42:48].mean(0) - lm[36:42].mean(0))
    upper, lower = [61, 62, 63], [67, 66, 65]
    gap = lm[lower] - lm[upper]
    if np.linalg.norm(gap, axis=1).max() <= OPEN_MOUTH * iod:
        return lm
    lm[upper] += 0.5 * gap
    lm[lower] -= 0.5 * gap
    lm[[50, 51, 52]] += 0.25 * gap
    lm[[58, 57, 56]] -= 0.25 * gap
    return lm


def detector_bias(model: FaceModel, n_faces: int = 16) -> np.ndarray:
    """Mean offset (68, 2) of dlib's detections from the projected landmark vertices, in the
    eye frame (IOD units): where dlib puts each iBUG point relative to the mesh's vertex.

    Taken from the similarity reference set (200 renders of random faces, measured when it
    was built) when it was measured with this model's landmark vertices; otherwise measured once per process
    on ``n_faces`` bare-head renders (~2 s).  Subtracting it from detected landmarks makes
    them comparable to the mesh's.
    """
    key = (id(model), n_faces)
    if key in _BIAS:
        return _BIAS[key]
    try:
        offset = load_reference().offset_for(model)
        if offset is not None:
            _BIAS[key] = offset
            return _BIAS[key]
    except Exception:  # noqa: BLE001 - no usable reference set: measure instead
        pass
    import inspect  # noqa: PLC0415

    offsets = []
    bare = {"realism": False} if "realism" in inspect.signature(FaceRenderer).parameters else {}
    with FaceRenderer(model, 224, **bare) as renderer:
        for seed in range(n_faces):
            face = random_face(model, 900_000 + seed)
            res = renderer.render(model.geometry(face), model.texture(face))
            offset = detection_offset(res.image, res.landmarks)
            if offset is not None:
                offsets.append(offset)
    _BIAS[key] = np.mean(offsets, axis=0) if offsets else np.zeros((68, 2))
    return _BIAS[key]


def correct_detections(landmarks68: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """Detected landmarks moved onto the mesh-landmark convention (subtract ``bias``)."""
    _, axis, iod = eye_frame(landmarks68)
    return landmarks68 - from_eye_frame(bias, axis, iod)


def _as_image(image, path: str | None) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4) or img.dtype != np.uint8 or min(img.shape[:2]) < 16:
        raise ImageError(f"expected an (H, W, 3) uint8 RGB image, got {img.dtype} {img.shape}", where=path)
    return np.ascontiguousarray(img[..., :3])


class Reconstructor:
    """Reusable fitter for one face model (precomputes the landmark and texel bases)."""

    def __init__(self, model: FaceModel | None = None, attributes=DEFAULT_ATTRIBUTES, *,
                 prior_sd: float = 0.35, contour_weight: float = 0.3, fit_yaw: bool = True,
                 max_yaw_deg: float = 45.0, bias: np.ndarray | None = None):
        if model is None:
            model = load_face_model()
        if model.landmarks is None:
            raise ValueRangeError("the face model has no landmark vertices")
        self.model = model
        self.attributes = tuple(attributes)
        idx = [model.attribute_names.index(model.attribute(a).name) for a in self.attributes]
        if any(model.attributes[i].kind != "geometry" for i in idx):
            raise ValueRangeError("only geometry attributes can be fitted to landmarks")
        self.prior_sd, self.fit_yaw = float(prior_sd), bool(fit_yaw)
        self.bias = None if bias is None else np.asarray(bias, dtype=np.float64).reshape(68, 2)
        self.max_yaw = np.radians(max_yaw_deg)
        lm = model.landmarks.ibug68
        self._lm = lm
        self._v0 = model.v0[lm]
        self._macro = model.macro_deltas[:, lm].astype(np.float64)            # (K, 68, 3)
        self._attr = model.attr_geom[idx][:, lm].astype(np.float64)           # (A, 68, 3)
        self._attr_index = np.array(idx)
        self._pivot = self._v0.mean(axis=0)
        w = np.ones(68)
        w[CONTOUR] = contour_weight
        self._w = w
        # texels on the skin mesh
        skin = model.triangles[model.arrays["skin_triangle_mask"]]
        self._skin_triangles = skin
        self._texel_corners = skin[model.texel_map.triangle]                 # (P, 3)
        self._texel_bary = model.texel_map.bary.astype(np.float64)
        self._occluders = np.flatnonzero(model.part == 1)                    # eyeballs
        self._tone_texels = np.isin(model.texel_map.region,
                                    [REGIONS.index("cheeks"), REGIONS.index("face_contour")])
        self._mirror = mirror_texels(model.texel_positions, tolerance=0.05)
        normals = vertex_normals(model.v0, skin)
        front_nz = np.einsum("pk,pk->p", self._texel_bary, normals[self._texel_corners, 2])
        self._front = (front_nz > 0.5) & (model.texel_map.region != REGIONS.index("face_contour"))

    # ------------------------------------------------------------------ shape
    def _n(self) -> int:
        return 4 + len(self.attributes) + 5

    def _unpack(self, p):
        A = len(self.attributes)
        return p[0], p[1], p[2:4], p[4:4 + A], p[4 + A:]

    @staticmethod
    def _macro_of(g, a, z) -> Macro:
        e = np.exp(np.r_[0.0, z] - np.max(np.r_[0.0, z]))
        e /= e.sum()
        return Macro(gender=float(np.clip(g, 0, 1)), age=float(np.clip(a, 0, 1)),
                     african=float(e[0]), asian=float(e[1]), caucasian=float(e[2]))

    def _base(self, g, a, z) -> np.ndarray:
        w = macro_weights(self._macro_of(g, a, z))
        return self._v0 + np.tensordot(w, self._macro, axes=1)

    def _project(self, X, pose):
        s, phi, tx, ty, psi = pose
        Xr = _yaw(X - self._pivot, psi)
        q = Xr[:, :2] * (1.0, -1.0)
        c, sn = np.cos(phi), np.sin(phi)
        R = np.array([[c, -sn], [sn, c]])
        return s * q @ R.T + (tx, ty), q, R, Xr

    def _residuals(self, p, target, norm, prior):
        g, a, z, beta, pose = self._unpack(p)
        X = self._base(g, a, z) + np.tensordot(beta, self._attr, axes=1)
        u, *_ = self._project(X, pose)
        r_lm = ((u - target) * self._w[:, None] / norm).ravel()
        idx, mu, sd = prior
        return np.concatenate([r_lm, (p[idx] - mu) / sd])

    def _prior(self, macro_prior: dict | None):
        """(parameter indices, means, sds) of the Gaussian prior rows."""
        A = len(self.attributes)
        mp = dict(macro_prior or {})
        unknown = set(mp) - {"gender", "age", "ethnicity"}
        if unknown:
            raise ValueRangeError(f"macro_prior keys must be gender, age, ethnicity; got {sorted(unknown)}")
        idx = list(range(4, 4 + A)) + [1, 2, 3, 4 + A + 4]
        age_mu, age_sd = mp.get("age", (0.6, 0.5))
        eth, eth_sd = mp.get("ethnicity", ((1 / 3, 1 / 3, 1 / 3), 1.5))
        e = np.maximum(np.asarray(eth, dtype=np.float64), 1e-3)
        z_mu = np.log(e[1:] / e[0])
        mu = [0.0] * A + [age_mu, *z_mu, 0.0]
        sd = [self.prior_sd] * A + [age_sd, eth_sd, eth_sd, np.radians(20)]
        if "gender" in mp:
            idx.append(0)
            mu.append(mp["gender"][0])
            sd.append(mp["gender"][1])
        return np.array(idx), np.array(mu, dtype=np.float64), np.array(sd, dtype=np.float64)

    def _jacobian(self, p, target, norm, prior):
        g, a, z, beta, pose = self._unpack(p)
        s, phi, tx, ty, psi = pose
        base = self._base(g, a, z)
        X = base + np.tensordot(beta, self._attr, axes=1)
        u, q, R, Xr = self._project(X, pose)
        c, sn = np.cos(psi), np.sin(psi)
        Ry = np.array([[c, 0, sn], [0, 1, 0], [-sn, 0, c]])
        flip = np.array([[1.0, 0, 0], [0, -1.0, 0]])
        M = s * R @ flip @ Ry                                              # du/dX (2, 3)
        wn = (self._w / norm)[:, None]
        n_lm = 68 * 2
        idx, _, sd = prior
        J = np.zeros((n_lm + len(idx), self._n()))
        for k in range(4):  # macro: finite differences on the base shape
            h = 1e-4 if (k >= 2 or p[k] + 1e-4 <= 1.0) else -1e-4
            dp = np.zeros(4)
            dp[k] = h
            dB = (self._base(g + dp[0], a + dp[1], z + dp[2:4]) - base) / h
            J[:n_lm, k] = ((dB @ M.T) * wn).ravel()
        A = len(self.attributes)
        J[:n_lm, 4:4 + A] = (np.einsum("aic,jc->aij", self._attr, M) * wn[None]).reshape(A, -1).T
        dR = np.array([[-np.sin(phi), -np.cos(phi)], [np.cos(phi), -np.sin(phi)]])
        dRy = np.array([[-sn, 0, c], [0, 0, 0], [-c, 0, -sn]])
        cols = [q @ R.T, s * q @ dR.T, np.tile([1.0, 0.0], (68, 1)), np.tile([0.0, 1.0], (68, 1)),
                s * (X - self._pivot) @ (R @ flip @ dRy).T]
        for j, col in enumerate(cols):
            J[:n_lm, 4 + A + j] = (col * wn).ravel()
        J[n_lm + np.arange(len(idx)), idx] = 1.0 / sd
        return J

    def _initial_pose(self, target) -> np.ndarray:
        """Closed-form 2-D similarity from the mean face to the inner landmarks."""
        q = (self._v0 - self._pivot)[:, :2] * (1.0, -1.0)
        inner = slice(17, 68)
        za = q[inner, 0] + 1j * q[inner, 1]
        zb = target[inner, 0] + 1j * target[inner, 1]
        ma, mb = za.mean(), zb.mean()
        cst = np.vdot(za - ma, zb - mb) / np.vdot(za - ma, za - ma)
        t = mb - cst * ma
        return np.array([abs(cst), np.angle(cst), t.real, t.imag, 0.0])

    def fit_shape(self, landmarks68: np.ndarray, macro_prior: dict | None = None):
        """Fit macro, attributes and pose to 68 landmarks; returns (Macro, attributes, Pose, cost).

        ``macro_prior`` optionally gives Gaussian priors ``{"gender": (mean, sd), "age": (mean, sd),
        "ethnicity": ((african, asian, caucasian) shares, sd of the logits)}`` (e.g. from ratings).
        """
        target = np.asarray(landmarks68, dtype=np.float64)
        if target.shape != (68, 2) or not np.isfinite(target).all():
            raise ValueRangeError(f"landmarks68 must be finite with shape (68, 2), got {target.shape}")
        iod = np.linalg.norm(target[42:48].mean(0) - target[36:42].mean(0))
        if iod < 4:
            raise ImageError(f"face too small to reconstruct (eye distance {iod:.1f} px)")
        norm = LANDMARK_SIGMA * iod
        A = len(self.attributes)
        pose0 = self._initial_pose(target)
        prior = self._prior(macro_prior)
        p0 = np.r_[0.5, 0.6, 0.0, 0.0, np.zeros(A), pose0]
        for i, m in zip(prior[0], prior[1]):
            if i < 4:
                p0[i] = m  # start the macro at its prior mean
        big = np.inf
        yaw_lim = self.max_yaw if self.fit_yaw else 1e-9
        lo = np.r_[0, 0, -4, -4, np.zeros(A), pose0[0] * 0.5, -np.pi, -big, -big, -yaw_lim]
        hi = np.r_[1, 1, 4, 4, np.ones(A), pose0[0] * 2.0, np.pi, big, big, yaw_lim]
        p0 = np.clip(p0, lo + 1e-9, hi - 1e-9)
        with single_thread_blas():
            sol = least_squares(self._residuals, p0, jac=self._jacobian, bounds=(lo, hi), args=(target, norm, prior),
                                method="trf", loss="soft_l1", f_scale=3.0, x_scale="jac", max_nfev=200,
                                ftol=1e-6, xtol=1e-6)
        g, a, z, beta, pose = self._unpack(sol.x)
        macro = self._macro_of(g, a, z)
        attrs = {name: round(float(b), 4) for name, b in zip(self.attributes, beta) if b > 5e-3}
        P = Pose(float(pose[0]), float(pose[1]), float(pose[2]), float(pose[3]), float(pose[4]),
                 tuple(map(float, self._pivot)))
        return macro, attrs, P, float(sol.cost)

    # ---------------------------------------------------------------- texture
    def texel_view(self, image: np.ndarray, vertices: np.ndarray, pose: Pose) -> TexelView:
        """What the posed mesh sees of the photo at each head texel (colour, normal, pixel, weight)."""
        h, w = image.shape[:2]
        corners, bary = self._texel_corners, self._texel_bary
        normals = vertex_normals(vertices, self._skin_triangles)
        pos = pose.rotate(np.einsum("pk,pkd->pd", bary, vertices[corners]))
        nrm = _yaw(np.einsum("pk,pkd->pd", bary, normals[corners]), pose.yaw)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        uv = self._to_pixels(pos, pose)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
        # point z-buffer over skin texels and (splatted) eyeball vertices
        zbuf = np.full(h * w, -np.inf)
        pix = np.clip(np.round(uv).astype(np.int64), 0, [w - 1, h - 1])
        flat = pix[:, 1] * w + pix[:, 0]
        np.maximum.at(zbuf, flat[inside], pos[inside, 2])
        eye = pose.rotate(vertices[self._occluders])
        eye_px = np.round(self._to_pixels(eye, pose)).astype(np.int64)
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                e = np.clip(eye_px + (dx, dy), 0, [w - 1, h - 1])
                np.maximum.at(zbuf, e[:, 1] * w + e[:, 0], eye[:, 2])
        visible = inside & (pos[:, 2] >= zbuf[flat] - 0.03)
        facing = np.clip((nrm[:, 2] - 0.2) / 0.35, 0.0, 1.0)
        weight = np.where(visible, facing * facing * (3 - 2 * facing), 0.0)
        img = image.astype(np.float64) / 255.0
        coords = [uv[:, 1], uv[:, 0]]
        colour = np.stack([ndimage.map_coordinates(img[..., c], coords, order=1, mode="nearest")
                           for c in range(3)], axis=1)
        return TexelView(colour, nrm, uv, weight)

    def tone_matched_base(self, macro: Macro, attrs: dict, albedo: np.ndarray, weight: np.ndarray):
        """(model albedo (P, 3) of the skin tone and colour that match the photo's, fitted tone)."""
        model = self.model
        t0 = model.texture(Face(macro, 0.0, attrs))
        t1 = model.texture(Face(macro, 1.0, attrs))
        sel = self._tone_texels & (weight > 0.8)
        if sel.sum() < 50:
            sel = weight > 0.5
        if sel.sum() < 50:  # almost nothing seen: keep the model albedo
            return t0 + 0.5 * (t1 - t0), 0.5
        target = np.median(albedo[sel], axis=0)
        m0, dm = np.median(t0[sel], axis=0), np.median((t1 - t0)[sel], axis=0)
        tone = float(np.clip(dm @ (target - m0) / max(dm @ dm, 1e-12), 0.0, 1.0))
        fill = t0 + tone * (t1 - t0)
        gain = np.clip(target / np.maximum(np.median(fill[sel], axis=0), 1e-3), 0.6, 1.6)
        return np.clip(fill * gain, 0.0, 1.0), tone

    def photo_texture(self, image: np.ndarray, landmarks68: np.ndarray, macro: Macro, attrs: dict,
                      vertices: np.ndarray, pose: Pose) -> tuple[PhotoAlbedo, float]:
        """(the photo's albedo on the head texels, fitted skin tone); see
        :mod:`crowdgen.reconstruct.photo_texture`."""
        view = self.texel_view(image, vertices, pose)
        seen = seen_skin(view, not_skin(image, landmarks68), self._mirror)
        base, tone = self.tone_matched_base(macro, attrs, seen.albedo, seen.weight)
        tm = self.model.texel_map
        return photo_albedo(view, seen, base, tm.flat_index, tm.size, self._front), tone

    @staticmethod
    def _to_pixels(rotated: np.ndarray, pose: Pose) -> np.ndarray:
        q = rotated[:, :2] * (1.0, -1.0)
        c, s = np.cos(pose.roll), np.sin(pose.roll)
        return pose.scale * q @ np.array([[c, s], [-s, c]]) + (pose.tx, pose.ty)

    # ------------------------------------------------------------------- all
    def __call__(self, image: np.ndarray, landmarks68: np.ndarray | None = None, *,
                 detected: bool = True, macro_prior: dict | None = None,
                 path: str | None = None) -> ReconstructionResult:
        """Reconstruct one face.  ``landmarks68`` are detected when not given; ``detected``
        says they are dlib detections (corrected by :func:`detector_bias`), not mesh points."""
        img = _as_image(image, path)
        lm = detect_landmarks(img, path) if landmarks68 is None else np.asarray(landmarks68, dtype=np.float64)
        if lm.shape != (68, 2) or not np.isfinite(lm).all():
            raise ValueRangeError(f"landmarks68 must be finite with shape (68, 2), got {lm.shape}")
        if detected:
            fit_to = correct_detections(lm, self.bias if self.bias is not None else detector_bias(self.model))
        else:
            fit_to = lm
        fit_to = closed_mouth(fit_to)
        try:
            macro, attrs, pose, cost = self.fit_shape(fit_to, macro_prior)
        except ImageError as exc:
            raise ImageError(exc.message, where=path) from None
        model = self.model
        vertices = model.geometry(Face(macro, 0.5, attrs))
        photo, tone = self.photo_texture(img, lm, macro, attrs, vertices, pose)
        texture, weight = photo.albedo, photo.weight
        face = Face(macro, round(tone, 4), attrs)
        fit2d = pose.project(vertices[self._lm])
        d = np.linalg.norm(fit2d - fit_to, axis=1)
        theta = model.encode(vertices, texture)
        if model.appearance == "photo":  # the parametric face keeps the photo's skin
            face = replace(face, skin_code=tuple(np.round(model.split_theta(theta)[1].ravel(), 4)))
        return ReconstructionResult(
            face=face, theta=theta, pose=pose,
            residual_px=float(d.mean()), texture_coverage=float(weight.mean()),
            vertices=vertices, texture=texture, texture_weight=weight, landmarks_photo=lm,
            landmarks_fit=fit2d, residual_inner_px=float(d[17:].mean()), cost=cost, texture_quality=photo.quality,
            light=photo.light,
        )


_DEFAULT: dict[int, Reconstructor] = {}


def reconstruct(image: np.ndarray, landmarks68: np.ndarray | None = None, *, model: FaceModel | None = None,
                detected: bool = True, macro_prior: dict | None = None,
                path: str | None = None) -> ReconstructionResult:
    """Reconstruct the face in an RGB uint8 photo.

    ``landmarks68`` (68, 2) skip detection; pass ``detected=False`` when they are exact
    mesh points (e.g. a render's projected landmarks) rather than dlib detections.
    ``macro_prior``: see :meth:`Reconstructor.fit_shape`.
    """
    if model is None:
        model = load_face_model()
    rec = _DEFAULT.get(id(model))
    if rec is None or rec.model is not model:
        rec = _DEFAULT[id(model)] = Reconstructor(model)
    return rec(image, landmarks68, detected=detected, macro_prior=macro_prior, path=path)
