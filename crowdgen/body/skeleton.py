"""A game-engine skeleton fitted to a shaped body, poses and linear blend skinning.

Joints come from MakeHuman's ``game_engine`` rig (53 joints, Unreal-style
names: ``pelvis``, ``spine_01`` … ``hand_l``, ``ball_r``; a body appends ``jaw``,
``eye_l`` and ``eye_r`` under ``head``, :mod:`crowdgen.body.face_joints`). A joint sits at the
mean of its ``joint-*`` cube vertices of the shaped mesh; its orientation is
Blender's bone frame (Y along the bone toward the tail, X/Z set by the rig's
roll), carried into the body frame (metres, Y up, +Z forward). Matrices are
4×4 for column vectors (``p' = M @ p``).

Poses: ``rest`` (the modelled A-pose), ``t-pose`` (``poses/game_engine_fk``,
the only pose file shipped for this rig) and two made here from target bone
directions, ``idle`` (arms relaxed) and ``sit`` (hips and knees at 90°,
forearms forward, as at a desk). :func:`crowdgen.body.build_body` keeps the
soles on y = 0 in every pose.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crowdgen.body.assets import RigDef, load_pose
from crowdgen.errors import unknown_name

#: Blender (x, y, z) → body frame (x, z, −y).
BLENDER_TO_BODY = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
POSES = ("rest", "idle", "sit", "t-pose")


def axis_angle(axis, angle) -> np.ndarray:
    """Rotation matrices (…, 3, 3) about unit ``axis`` (…, 3) by ``angle`` (…) radians."""
    axis = np.asarray(axis, dtype=np.float64)
    angle = np.asarray(angle, dtype=np.float64)[..., None, None]
    k = np.zeros(axis.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -axis[..., 2], axis[..., 1], -axis[..., 0]
    k = k - np.swapaxes(k, -1, -2)
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def bone_frames(heads: np.ndarray, tails: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Blender's bone rotation (J, 3, 3) from head/tail (Blender frame) and roll.

    The minimal rotation taking +Y to the bone direction, then the roll about it
    (Blender's ``vec_roll_to_mat3``).
    """
    d = tails - heads
    n = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    x, y, z = n.T
    theta = np.maximum(1.0 + y, 1e-12)
    b = np.stack([np.stack([1 - x * x / theta, x, -x * z / theta], -1),
                  np.stack([-x, y, -z], -1),
                  np.stack([-x * z / theta, z, 1 - z * z / theta], -1)], axis=1)
    flipped = 1.0 + y < 1e-6  # pointing straight down −Y: rotate 180° about Z
    b[flipped] = np.diag([-1.0, -1.0, 1.0])
    return axis_angle(n, roll) @ b


def euler_xyz(angles: np.ndarray) -> np.ndarray:
    """Blender 'XYZ' Euler angles (…, 3) → rotation matrices ``Rz @ Ry @ Rx``."""
    a = np.asarray(angles, dtype=np.float64)
    eye = np.eye(3)
    return axis_angle(eye[2], a[..., 2]) @ axis_angle(eye[1], a[..., 1]) @ axis_angle(eye[0], a[..., 0])


def rigid(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    out = np.zeros(rotation.shape[:-2] + (4, 4))
    out[..., :3, :3] = rotation
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


def rigid_inverse(m: np.ndarray) -> np.ndarray:
    r = np.swapaxes(m[..., :3, :3], -1, -2)
    return rigid(r, -np.einsum("...ij,...j->...i", r, m[..., :3, 3]))


def quaternions(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternions (…, 4) as (x, y, z, w), w ≥ 0, of rotation matrices (…, 3, 3)."""
    m = np.asarray(rotation, dtype=np.float64)
    t = np.stack([1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2], 1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
                  1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2], 1 + m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]], -1)
    big = t.argmax(axis=-1)
    q = np.empty(m.shape[:-2] + (4,))
    c = [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1],
         m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]]
    rows = {0: (t[..., 0], c[3], c[4], c[0]), 1: (c[3], t[..., 1], c[5], c[1]),
            2: (c[4], c[5], t[..., 2], c[2]), 3: (c[0], c[1], c[2], t[..., 3])}
    for k, comps in rows.items():
        sel = big == k
        q[sel] = np.stack([comp[sel] for comp in comps], -1)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q * np.where(q[..., 3:] < 0, -1.0, 1.0)


@dataclass(frozen=True, eq=False)
class Skeleton:
    """Joint hierarchy with its bind (rest) pose and one posed state."""

    joints: tuple[str, ...]
    parents: np.ndarray  # (J,) int, −1 for the root; parents precede children
    bind: np.ndarray  # (J, 4, 4) joint → body space at rest (the bind pose)
    local: np.ndarray  # (J, 4, 4) posed joint → parent space (the root: → body space)

    @property
    def rest_local(self) -> np.ndarray:
        """(J, 4, 4) rest transforms joint → parent."""
        return local_from_world(self.bind, self.parents)

    def world(self, local: np.ndarray | None = None) -> np.ndarray:
        """(J, 4, 4) joint → body space for ``local`` (default: the posed state)."""
        local = self.local if local is None else local
        out = np.empty_like(local)
        for j, p in enumerate(self.parents):
            out[j] = local[j] if p < 0 else out[p] @ local[j]
        return out

    def skinning_matrices(self) -> np.ndarray:
        """(J, 4, 4) world(pose) · bind⁻¹: what linear blend skinning applies."""
        return self.world() @ rigid_inverse(self.bind)

    def index(self, name: str) -> int:
        try:
            return self.joints.index(name)
        except ValueError:
            raise unknown_name("joint", name, self.joints) from None

    def path_names(self) -> list[str]:
        """UsdSkel joint paths (``Root/pelvis/spine_01`` …)."""
        out: list[str] = []
        for j, p in enumerate(self.parents):
            out.append(self.joints[j] if p < 0 else f"{out[p]}/{self.joints[j]}")
        return out


def local_from_world(world: np.ndarray, parents: np.ndarray) -> np.ndarray:
    inv = rigid_inverse(world)
    return np.stack([world[j] if p < 0 else inv[p] @ world[j] for j, p in enumerate(parents)])


def fit_skeleton(rig: RigDef, vertices: np.ndarray) -> Skeleton:
    """The rig's joints on a shaped mesh: ``vertices`` (V, 3) body frame, metres."""
    heads = vertices[rig.head_index].mean(axis=1)
    tails = vertices[rig.tail_index].mean(axis=1)
    to_blender = BLENDER_TO_BODY.T
    frames = BLENDER_TO_BODY @ bone_frames(heads @ to_blender.T, tails @ to_blender.T, rig.roll)
    bind = rigid(frames, heads)
    return Skeleton(rig.joints, rig.parents, bind, local_from_world(bind, rig.parents))


# ------------------------------------------------------------------ poses
#: Poses made here: bone → target direction (body frame, mirrored in x for ``_r``);
#: bones not listed turn with their parent.
MADE_POSES = {
    "idle": {"upperarm_l": (0.25, -1.0, 0.02), "lowerarm_l": (0.12, -1.0, 0.3)},
    "sit": {"thigh_l": (0.05, -0.08, 1.0), "calf_l": (0.0, -1.0, 0.05), "upperarm_l": (0.15, -0.85, 0.5),
            "lowerarm_l": (-0.1, -0.2, 1.0)},
}


def turn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking direction ``a`` to direction ``b``."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return np.eye(3)
    return axis_angle(axis / s, np.arctan2(s, float(a @ b)))


def pose_locals(skeleton: Skeleton, pose: str, skeleton_type: str = "game_engine") -> np.ndarray:
    """(J, 4, 4) local transforms of a named pose (joint offsets stay at rest)."""
    rest = skeleton.rest_local
    n = len(skeleton.joints)
    if pose == "rest":
        return rest.copy()
    if pose == "t-pose":
        delta = np.tile(np.eye(3), (n, 1, 1))
        for bone, angles in load_pose(skeleton_type, "t-pose").items():
            if bone in skeleton.joints:
                delta[skeleton.index(bone)] = euler_xyz(angles)
    elif pose in MADE_POSES:
        wanted = dict(MADE_POSES[pose])
        wanted.update({k[:-2] + "_r": (-d[0], d[1], d[2]) for k, d in MADE_POSES[pose].items() if k.endswith("_l")})
        bind = skeleton.bind
        # a bone's direction: its first child's offset (or its own Y axis at a chain's end)
        child = {int(p): j for j, p in reversed(list(enumerate(skeleton.parents))) if p >= 0}
        q = np.empty((n, 3, 3))  # absolute turn of each bone relative to rest, in the body frame
        for j, p in enumerate(skeleton.parents):
            name = skeleton.joints[j]
            if name in wanted:
                rest_dir = bind[child[j], :3, 3] - bind[j, :3, 3] if j in child else bind[j, :3, 1]
                q[j] = turn(rest_dir, np.asarray(wanted[name], dtype=np.float64))
            else:
                q[j] = q[p] if p >= 0 else np.eye(3)
        qp = np.stack([q[p] if p >= 0 else np.eye(3) for p in skeleton.parents])
        w = bind[:, :3, :3]
        # posed world rotation q·W = (parent's q·W_p)(W_pᵀ W)·Δ  ⇒  Δ = Wᵀ q_pᵀ q W
        delta = np.swapaxes(w, 1, 2) @ np.swapaxes(qp, 1, 2) @ q @ w
    else:
        raise unknown_name("pose", pose, POSES)
    out = rest.copy()
    out[:, :3, :3] = rest[:, :3, :3] @ delta
    return out


def skin_points(points: np.ndarray, joints: np.ndarray, weights: np.ndarray, matrices: np.ndarray,
                normals: np.ndarray | None = None):
    """Linear blend skinning of ``points`` (k, 3) with k×4 influences; returns points
    (and unit normals when given)."""
    blend = np.einsum("ki,kiab->kab", weights, matrices[joints.astype(np.int64)][:, :, :3, :])
    out = np.einsum("kab,kb->ka", blend[:, :, :3], points) + blend[:, :, 3]
    if normals is None:
        return out
    n = np.einsum("kab,kb->ka", blend[:, :, :3], normals)
    return out, n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
