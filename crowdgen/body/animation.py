"""Animation data for a body: clips of joint local transforms (and morph-target weights) per frame.

Pure functions over arrays; writing clips to glTF/USD is the export stage's. A :class:`Clip`
holds, for every frame, each joint's local transform (joint → parent; the root joint: → body
space) as glTF node TRS — the convention of :meth:`crowdgen.body.Body.gltf_skin` — so a writer
can use the arrays as animation samplers (times ``Clip.times``) or as a UsdSkel
``SkelAnimation`` directly; the bind pose stays in the skin's inverse bind matrices.

* :func:`idle_clip` — a seamless idle loop around the body's own pose (standing or seated):
  breathing, a weight shift with the feet planted (standing), slight head movement and blinks
  (ARKit ``eyeBlinkLeft``/``eyeBlinkRight`` weights), phased per character by its seed.
* :func:`bvh_clip` — a MakeHuman ``.bvh`` (default skeleton) retargeted onto the body's
  ``game_engine`` rig (:data:`BVH_JOINT_MAP`); :func:`available_clips` lists the CC0 poses.
"""
from __future__ import annotations

import functools
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from crowdgen.body import skeleton as skel_mod
from crowdgen.body.bvh import Bvh, read_bvh
from crowdgen.errors import AssetError, CrowdgenError, ValueRangeError, check_seed, unknown_name
from crowdgen.face.texture import smoothstep
from crowdgen.mesh.part import MeshPart, frozen_array

#: MakeHuman's 15 CC0 poses (``makehuman-assets``), shipped with the package (``crowdgen/data/poses``).
POSES_DIR = Path(__file__).resolve().parents[1] / "data" / "poses"
BLINK_SHAPES = ("eyeBlinkLeft", "eyeBlinkRight")
#: The poses every crowd character carries as extra clips (``crowdgen build``): the standing
#: ones that read well, a run and a fighting stance (docs/animation.md).
CROWD_CLIPS = ("standing02", "standing03", "standing05", "run01", "fight01")


# ------------------------------------------------------------------ clips
@dataclass(frozen=True, eq=False)
class Clip:
    """Joint local transforms per frame for one body's skeleton.

    ``rotations`` (F, J, 4) float32 unit quaternions (x, y, z, w), sign-continuous over frames;
    ``translations`` (F, J, 3) float32 metres; joints in the body's order (``joints``). Frame ``k``
    is at ``k / fps`` seconds. ``morph_weights``: ARKit shape name → (F,) float32 weights in
    [0, 1]. A ``loop`` clip's last frame equals its first, so it plays seamlessly on repeat.
    """

    name: str
    fps: float
    joints: tuple[str, ...]
    rotations: np.ndarray
    translations: np.ndarray
    morph_weights: dict[str, np.ndarray] = field(default_factory=dict)
    loop: bool = False

    def __post_init__(self):
        f, j = self.rotations.shape[:2]
        if self.rotations.shape != (f, len(self.joints), 4) or self.translations.shape != (f, j, 3) or f < 1:
            raise CrowdgenError(f"clip {self.name!r}: rotations {self.rotations.shape} and translations "
                                f"{self.translations.shape} do not fit {len(self.joints)} joints")
        for shape, w in self.morph_weights.items():
            if np.shape(w) != (f,):
                raise CrowdgenError(f"clip {self.name!r}: weights of {shape!r} must have shape ({f},)")

    @property
    def n_frames(self) -> int:
        return len(self.rotations)

    @property
    def duration(self) -> float:
        """Seconds from the first frame to the last."""
        return (self.n_frames - 1) / self.fps

    @property
    def times(self) -> np.ndarray:
        """(F,) float32 seconds of each frame (glTF sampler input)."""
        return (np.arange(self.n_frames) / self.fps).astype(np.float32)

    def local_matrices(self, frames=slice(None)) -> np.ndarray:
        """(F, J, 4, 4) float64 local transforms (column vectors) of ``frames`` (default all; an int
        gives (J, 4, 4))."""
        q = self.rotations[frames].astype(np.float64)
        return skel_mod.rigid(quaternion_matrices(q), self.translations[frames].astype(np.float64))


def quaternion_matrices(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (…, 3, 3) of quaternions (…, 4) as (x, y, z, w) (normalised here)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                     np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                     np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def _continuous_quaternions(rotation: np.ndarray) -> np.ndarray:
    """(F, J, 4) quaternions of (F, J, 3, 3) rotations, each frame in the previous one's hemisphere
    (so interpolating between frames never takes the long way round)."""
    q = skel_mod.quaternions(rotation)
    for f in range(1, len(q)):
        q[f] *= np.where((q[f] * q[f - 1]).sum(-1, keepdims=True) < 0, -1.0, 1.0)
    return q


def _make_clip(name: str, fps: float, body, local: np.ndarray, weights: dict, loop: bool) -> Clip:
    rot = _continuous_quaternions(local[..., :3, :3])
    trans = local[..., :3, 3]
    if loop:  # the loop's functions are periodic: the last frame is the first up to rounding
        if np.abs(local[-1] - local[0]).max() > 1e-9:
            raise RuntimeError(f"clip {name!r} does not close its loop")
        rot[-1], trans[-1] = rot[0], trans[0]
        weights = {k: np.concatenate([w[:-1], w[:1]]) for k, w in weights.items()}
    return Clip(name=name, fps=float(fps), joints=tuple(body.skeleton.joints),
                rotations=frozen_array(rot, np.float32), translations=frozen_array(trans, np.float32),
                morph_weights={k: frozen_array(w, np.float32) for k, w in weights.items()}, loop=loop)


def pose_clip(body, name: str | None = None) -> Clip:
    """A one-frame clip holding the body's own pose (``BodyParams.pose``): the same numbers as
    :meth:`Body.gltf_skin`'s translations and rotations."""
    return _make_clip(name or body.params.pose, 30.0, body, body.skeleton.local[None].copy(), {}, loop=False)


def world_matrices(local: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """(…, J, 4, 4) joint → body space of local transforms (…, J, 4, 4), parents first."""
    out = np.empty_like(local)
    for j, p in enumerate(parents):
        out[..., j, :, :] = local[..., j, :, :] if p < 0 else out[..., p, :, :] @ local[..., j, :, :]
    return out


def skinning_matrices(body, clip: Clip) -> np.ndarray:
    """(F, J, 4, 4) world(frame) · bind⁻¹ for each frame of ``clip`` on ``body``."""
    _check_joints(body, clip)
    return world_matrices(clip.local_matrices(), body.parents) @ skel_mod.rigid_inverse(body.skeleton.bind)


def posed_parts(body, clip: Clip, frame: int) -> list[MeshPart]:
    """The body's parts skinned into one frame of ``clip`` (linear blend skinning, as
    :meth:`Body.posed_parts` does for the body's own pose; morph weights not applied)."""
    _check_joints(body, clip)
    mats = world_matrices(clip.local_matrices(frame), body.parents) @ skel_mod.rigid_inverse(body.skeleton.bind)
    out = []
    for part, j, w in zip(body.parts, body.joints, body.weights):
        p, n = skel_mod.skin_points(part.positions, j, w.astype(np.float64), mats, part.normals)
        out.append(replace(part, positions=frozen_array(p), normals=frozen_array(n)))
    return out


def _check_joints(body, clip: Clip) -> None:
    if tuple(clip.joints) != tuple(body.skeleton.joints):
        raise CrowdgenError(f"clip {clip.name!r} was made for another skeleton ({len(clip.joints)} joints)")


# ------------------------------------------------------------------ idle
BREATH_HZ = 0.25
#: Breathing: each joint's turn at full inhale (degrees) about the body's x axis (spine: extend)
#: or forward axis (clavicles: lift); sign per side so both shoulders rise.
BREATH_DEG = {"spine_01": -0.5, "spine_02": -0.7, "spine_03": -0.9, "clavicle_l": 1.6, "clavicle_r": -1.6}
SWAY_M = 0.015  # the pelvis's side-to-side weight shift
SWAY_ROLL_DEG = 1.5  # the pelvis's roll with it (the loaded side's hip rises)
SWAY_PERIOD_S = 6.0
#: The spine's counter-roll, as fractions of the pelvis roll (keeps the shoulders level).
COUNTER_ROLL = {"spine_01": -0.35, "spine_02": -0.35, "spine_03": -0.3}
#: Head movement: (axis, degrees, cycles per loop), neck_01 takes 40 %, head 60 %.
HEAD_MOVES = (("y", 2.5, 1), ("y", 1.0, 2), ("x", 1.2, 1), ("x", 0.5, 3), ("z", 0.8, 1))
BLINK_GAP_S = (2.0, 6.0)
BLINK_CLOSE_S, BLINK_HOLD_S, BLINK_OPEN_S = 0.05, 0.02, 0.08  # 150 ms in all
_AXIS = {"x": np.array([1.0, 0, 0]), "y": np.array([0, 1.0, 0]), "z": np.array([0, 0, 1.0])}



def blink_track(n_frames: int, fps: float, rng: np.random.Generator) -> np.ndarray:
    """(F,) periodic blink weights over a loop of ``(F − 1) / fps`` s: closed (1) at blink peaks
    spaced 2–6 s apart (the gap across the loop's end included), each blink 150 ms; none in a loop
    shorter than 2 s. Peaks fall on frames, so every blink reaches 1."""
    period = (n_frames - 1) / fps
    t = np.arange(n_frames) / fps
    lo, hi = BLINK_GAP_S
    if period < lo:
        return np.zeros(n_frames)
    n = int(rng.integers(int(np.ceil(period / hi)), int(period // lo) + 1))
    gaps = np.full(n, period / n)
    for _ in range(100):  # gaps ≥ lo by construction, redraw until all ≤ hi
        g = lo + (period - lo * n) * rng.dirichlet(np.ones(n))
        if g.max() <= hi:
            gaps = g
            break
    peaks = np.round((rng.uniform(0, period) + np.cumsum(gaps) - gaps[0]) * fps) / fps
    dt = (t[:, None] - peaks[None, :] + period / 2) % period - period / 2  # periodic distance to each peak
    h = BLINK_HOLD_S / 2
    closing = smoothstep((dt + h + BLINK_CLOSE_S) / BLINK_CLOSE_S)
    opening = 1.0 - smoothstep((dt - h) / BLINK_OPEN_S)
    return np.where(dt < -h, closing, np.where(dt > h, opening, 1.0)).max(axis=1)


def _world_rotation(local: np.ndarray, parents: np.ndarray, j: int) -> np.ndarray:
    """(F, 3, 3) joint ``j``'s rotation in body space (the product along its chain)."""
    chain = []
    while j >= 0:
        chain.append(j)
        j = int(parents[j])
    out = local[:, chain[-1], :3, :3]
    for k in reversed(chain[:-1]):
        out = out @ local[:, k, :3, :3]
    return out


def _turn_joint(local: np.ndarray, parents: np.ndarray, j: int, delta: np.ndarray) -> None:
    """Turn joint ``j`` (and what hangs from it) about its own origin by ``delta`` (F, 3, 3),
    given in body space: ``W_j ← Δ W_j``, in place."""
    w = _world_rotation(local, parents, j)
    local[:, j, :3, :3] = local[:, j, :3, :3] @ np.swapaxes(w, 1, 2) @ delta @ w


def _turns(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(F, 3, 3) smallest rotations taking directions ``a`` (F, 3) to ``b`` (F, 3)."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1)
    axis = np.where(s[:, None] > 1e-12, axis / np.maximum(s, 1e-300)[:, None], np.array([1.0, 0, 0]))
    return skel_mod.axis_angle(axis, np.arctan2(s, np.einsum("fi,fi->f", a, b)))


def _leg_ik(local: np.ndarray, parents: np.ndarray, leg: tuple[int, int, int], target: np.ndarray,
            foot_rotation: np.ndarray, frames: np.ndarray | None = None) -> None:
    """Two-bone IK on one leg (thigh, calf, foot joints), in place: the thigh and calf turn so the
    knee stays in the leg's bend plane and the ankle reaches ``target`` (F, 3) (as near as the leg
    allows); the foot then takes the body-space rotation ``foot_rotation`` (F, 3, 3), and the toes
    follow. ``frames`` (a boolean mask) limits it to some frames."""
    th, ca, fo = leg
    world = world_matrices(local, parents)
    hip, knee, ankle = world[:, th, :3, 3], world[:, ca, :3, 3], world[:, fo, :3, 3]
    a = np.linalg.norm(knee - hip, axis=1)
    b = np.linalg.norm(ankle - knee, axis=1)
    to = target - hip
    d = np.clip(np.linalg.norm(to, axis=1), np.abs(a - b) + 1e-9, a + b)
    u = to / np.linalg.norm(to, axis=1, keepdims=True)
    pole = knee - hip
    pole = pole - np.einsum("fi,fi->f", pole, u)[:, None] * u
    pole /= np.maximum(np.linalg.norm(pole, axis=1, keepdims=True), 1e-12)
    x = (a * a - b * b + d * d) / (2 * d)
    new_knee = hip + u * x[:, None] + pole * np.sqrt(np.maximum(a * a - x * x, 0.0))[:, None]
    turn_thigh = _turns(knee - hip, new_knee - hip)
    turned_shin = np.einsum("fij,fj->fi", turn_thigh, ankle - knee)
    turn_calf = _turns(turned_shin, hip + u * d[:, None] - new_knee)
    w_thigh = turn_thigh @ world[:, th, :3, :3]
    w_calf = turn_calf @ turn_thigh @ world[:, ca, :3, :3]
    sel = slice(None) if frames is None else frames
    local[sel, th, :3, :3] = (np.swapaxes(world[:, int(parents[th]), :3, :3], 1, 2) @ w_thigh)[sel]
    local[sel, ca, :3, :3] = (np.swapaxes(w_thigh, 1, 2) @ w_calf)[sel]
    local[sel, fo, :3, :3] = (np.swapaxes(w_calf, 1, 2) @ foot_rotation)[sel]


def _legs(index) -> list[tuple[int, int, int]]:
    return [(index(f"thigh_{s}"), index(f"calf_{s}"), index(f"foot_{s}")) for s in "lr"]


def _plant_feet(local: np.ndarray, base_world: np.ndarray, parents: np.ndarray, index) -> None:
    """Keep both feet where and as they are in ``base_world`` (J, 4, 4), in place: the pelvis drops
    (the Root's translation) in frames where a leg could not reach its foot, then :func:`_leg_ik`."""
    world = world_matrices(local, parents)
    root = int(np.flatnonzero(parents < 0)[0])
    drop = np.zeros(len(local))
    for th, ca, fo in _legs(index):
        a = np.linalg.norm(base_world[ca, :3, 3] - base_world[th, :3, 3])
        b = np.linalg.norm(base_world[fo, :3, 3] - base_world[ca, :3, 3])
        ankle = base_world[fo, :3, 3]
        reach = max(np.linalg.norm(ankle - base_world[th, :3, 3]), (a + b) * (1 - 1e-4))
        hip = world[:, th, :3, 3]
        flat = np.linalg.norm((hip - ankle)[:, [0, 2]], axis=1)
        drop = np.maximum(drop, hip[:, 1] - (ankle[1] + np.sqrt(np.maximum(reach ** 2 - flat ** 2, 0.0))))
    local[:, root, 1, 3] -= drop
    n = len(local)
    for leg in _legs(index):
        fo = leg[2]
        _leg_ik(local, parents, leg, np.tile(base_world[fo, :3, 3], (n, 1)), np.tile(base_world[fo, :3, :3], (n, 1, 1)))


def idle_clip(body, seed: int, seconds: float = 4.0, fps: float = 30) -> Clip:
    """A seamless idle loop of ``seconds`` around the body's own pose (``BodyParams.pose``).

    The pose is the motion's mean. Breathing (0.25 Hz, rounded to whole breaths per loop) extends
    the spine a little and lifts the clavicles; a standing body (any pose but ``sit``) shifts its
    weight side to side (pelvis sway 1.5 cm and roll 1.5°, the spine rolling back against it) with
    two-bone IK keeping both feet where and as they were; the head turns and nods by a few degrees;
    blinks (``eyeBlinkLeft``/``eyeBlinkRight``) come every 2–6 s. A seated body keeps its pelvis and
    legs still. Phases, amplitudes (±25 %) and blink times come from ``seed``, so a crowd does not
    move in lockstep; the same seed gives the same clip. ``round(seconds · fps) + 1`` frames, the
    last equal to the first.
    """
    seed = check_seed(seed)
    if not (isinstance(seconds, (int, float)) and 0 < seconds <= 600):
        raise ValueRangeError(f"idle seconds must be in (0, 600], got {seconds!r}")
    if not (isinstance(fps, (int, float)) and 1 <= fps <= 240):
        raise ValueRangeError(f"idle fps must be in [1, 240], got {fps!r}")
    n_frames = max(2, int(round(seconds * fps)) + 1)
    period = (n_frames - 1) / fps
    t = np.arange(n_frames) / fps
    rng = np.random.default_rng([seed, 0x1D1E])
    skel = body.skeleton
    parents = skel.parents
    seated = body.params.pose == "sit"
    base = skel.local
    local = np.tile(base, (n_frames, 1, 1, 1))

    def wave(cycles: int) -> np.ndarray:
        return np.sin(2 * np.pi * cycles * t / period + rng.uniform(0, 2 * np.pi))

    def turn(name: str, axis: str, degrees: np.ndarray) -> None:
        _turn_joint(local, parents, skel.index(name), skel_mod.axis_angle(_AXIS[axis], np.radians(degrees)))

    scale = lambda: rng.uniform(0.8, 1.25)  # noqa: E731
    breath = wave(max(1, int(round(BREATH_HZ * period)))) * scale()
    sway = wave(max(1, int(round(period / SWAY_PERIOD_S)))) * scale()
    head = [(axis, deg * scale() * wave(cycles)) for axis, deg, cycles in HEAD_MOVES]
    blinks = blink_track(n_frames, fps, rng)  # drawn last: the motion's draws stay as they are

    if not seated:  # weight shift: the pelvis slides and rolls, the spine rolls back
        pelvis = skel.index("pelvis")
        root_rot = _world_rotation(local, parents, int(parents[pelvis]))
        shift = np.outer(sway * SWAY_M, [1.0, 0.0, 0.0])
        local[:, pelvis, :3, 3] += np.einsum("fji,fj->fi", root_rot, shift)  # body-space shift, parent frame
        turn("pelvis", "z", SWAY_ROLL_DEG * sway)
        for name, k in COUNTER_ROLL.items():
            turn(name, "z", k * SWAY_ROLL_DEG * sway)
    inhale = (breath + 1) / 2
    spine = np.tile(np.eye(3), (n_frames, 1, 1))
    for name, deg in BREATH_DEG.items():
        delta = skel_mod.axis_angle(_AXIS["x" if name.startswith("spine") else "z"], np.radians(deg * inhale))
        _turn_joint(local, parents, skel.index(name), delta)
        if name.startswith("spine"):
            spine = delta @ spine
        else:  # the arm keeps its direction, so the hands only ride with the shoulder
            arm = "upperarm" + name[len("clavicle"):]
            _turn_joint(local, parents, skel.index(arm), np.swapaxes(delta @ spine, 1, 2))
    for axis, deg in head:
        turn("neck_01", axis, 0.4 * deg)
        turn("head", axis, 0.6 * deg)
    if not seated:
        _plant_feet(local, skel.world(base), parents, skel.index)
    blink = {name: blinks for name in BLINK_SHAPES}
    return _make_clip("idle", fps, body, local, blink, loop=True)


# ------------------------------------------------------------------ bvh retargeting
_FINGERS = {"thumb": 1, "index": 2, "middle": 3, "ring": 4, "pinky": 5}


def _bvh_map() -> dict[str, tuple[tuple[str, ...], str | None, str | None]]:
    left = {
        "clavicle_l": (("clavicle.L", "shoulder01.L"), "clavicle.L", "upperarm01.L"),
        "upperarm_l": (("upperarm01.L", "upperarm02.L"), "upperarm01.L", "lowerarm01.L"),
        "lowerarm_l": (("lowerarm01.L", "lowerarm02.L"), "lowerarm01.L", "wrist.L"),
        "hand_l": (("wrist.L",), None, None),
        "thigh_l": (("upperleg01.L", "upperleg02.L"), "upperleg01.L", "lowerleg01.L"),
        "calf_l": (("lowerleg01.L", "lowerleg02.L"), "lowerleg01.L", "foot.L"),
        "foot_l": (("foot.L",), None, None),
        "ball_l": (tuple(f"toe{k}-1.L" for k in range(1, 6)), None, None),
    }
    for finger, k in _FINGERS.items():
        for seg in (1, 2, 3):
            left[f"{finger}_0{seg}_l"] = ((f"finger{k}-{seg}.L",), None, None)
    out = {
        "pelvis": (("spine05",), None, None),
        "spine_01": (("spine04",), None, None),
        "spine_02": (("spine03",), None, None),
        "spine_03": (("spine02", "spine01"), "spine02", "neck01"),
        "neck_01": (("neck01", "neck02", "neck03"), "neck01", "head"),
        "head": (("head",), None, None),
    }
    for name, (src, head, tail) in left.items():
        out[name] = src, head, tail
        r = lambda s: None if s is None else s[:-2] + ".R"  # noqa: E731
        out[name[:-2] + "_r"] = tuple(r(s) for s in src), r(head), r(tail)
    return out


#: game_engine joint → (MakeHuman default-skeleton joints whose turns it takes, averaged; the
#: joint at its head and the one at its tail, when it spans several): the ``reference`` lists of
#: MakeHuman's ``game_engine.mhskel`` (CC0), with twist bones averaged in. ``Root`` takes none
#: (it carries the root motion); a joint whose sources a file lacks turns with its parent.
BVH_JOINT_MAP = _bvh_map()
#: Joints a BVH must have for a body clip (the rest may be missing and follow their parents).
BVH_REQUIRED = ("spine05", "spine04", "spine03", "spine02", "spine01", "neck01", "head", "upperleg01.L",
                "lowerleg01.L", "foot.L", "upperleg01.R", "lowerleg01.R", "foot.R", "upperarm01.L", "lowerarm01.L",
                "wrist.L", "upperarm01.R", "lowerarm01.R", "wrist.R")
#: A BVH foot this close to its floor stands on it (fully below the first, not at all above the second) …
FOOT_CONTACT_M = (0.01, 0.03)
#: … and its retargeted sole is pulled down onto y = 0 from up to the first height (fading out by the second).
FOOT_LIFT_MAX_M = (0.04, 0.06)
#: The BVH frame (MakeHuman/Blender: Z up, face toward −Y) → the body frame (Y up, face toward +Z).
BVH_TO_BODY = skel_mod.BLENDER_TO_BODY


def _mean_rotation(r: np.ndarray) -> np.ndarray:
    """(F, 3, 3) the rotation nearest the mean of (F, K, 3, 3) rotations."""
    u, _, vt = np.linalg.svd(r.mean(axis=1))
    fix = np.ones(u.shape[:-1])
    fix[:, -1] = np.sign(np.linalg.det(u @ vt))
    return (u * fix[:, None, :]) @ vt


def _leg_length(points: dict[str, np.ndarray]) -> float:
    return float(np.linalg.norm(points["knee"] - points["hip"]) + np.linalg.norm(points["ankle"] - points["knee"]))


def available_clips(folder: str | os.PathLike | None = None) -> list[str]:
    """Names of the ``.bvh`` clips in ``folder`` (default :data:`POSES_DIR`), sorted."""
    return sorted(p.stem for p in _poses_folder(folder).glob("*.bvh"))


def _poses_folder(folder) -> Path:
    path = Path(folder) if folder is not None else POSES_DIR
    if not path.is_dir():
        raise AssetError("the BVH pose folder is missing", where=str(path),
                         hint="pass folder=… (MakeHuman's CC0 poses ship in crowdgen/data/poses)")
    return path


def bvh_clip(body, clip: str | os.PathLike, folder: str | os.PathLike | None = None) -> Clip:
    """A MakeHuman ``.bvh`` (default skeleton) retargeted onto the body's ``game_engine`` rig.

    ``clip`` is a path to a ``.bvh`` or a name of :func:`available_clips` in ``folder``. Each rig
    joint takes the turn from rest of its BVH joints (:data:`BVH_JOINT_MAP`; the BVH's own
    offsets are its rest, with every joint frame parallel to the file axes), carried into the body
    frame and applied to the joint's bind orientation; a joint spanning several BVH joints (the
    upper chest, neck, clavicles, limbs) takes their mean turn, swung so it points where its BVH
    chain points. Bone lengths stay the body's. The root's motion relative to the first frame is
    kept, scaled by the ratio of the legs' lengths, on the ``Root`` joint; the first frame's lowest
    point (the soles, for a standing pose) is put on y = 0. Not a loop.
    """
    if isinstance(clip, os.PathLike) or str(clip).endswith(".bvh") or "/" in str(clip) or os.sep in str(clip):
        path = Path(clip)
    else:
        names = available_clips(folder)
        if str(clip) not in names:
            raise unknown_name("BVH clip", str(clip), names, where=str(_poses_folder(folder)))
        path = _poses_folder(folder) / f"{clip}.bvh"
    bvh = _read_bvh_cached(str(path), *_file_stamp(path))
    local = retarget_bvh(body, bvh)
    return _make_clip(path.stem, bvh.fps, body, local, {}, loop=False)


def _file_stamp(path: Path) -> tuple[int, int]:
    """(mtime in ns, size) of a file, so that a cached parse is dropped when the file changes."""
    try:
        st = path.stat()
    except OSError:
        return (0, 0)  # read_bvh then says what is wrong
    return (st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=32)
def _read_bvh_cached(path: str, mtime_ns: int, size: int) -> Bvh:
    """:func:`read_bvh`, parsed once per file version: every character of a crowd plays the same clips."""
    return read_bvh(path)


@dataclass(frozen=True)
class _RigTurns:
    """What retargeting a BVH onto a rig takes from the BVH alone (no body's proportions): per frame,
    each BVH joint's turn from rest, its posed joint origins and rest origins, and each rig joint's
    turn in the body frame (``delta``, applied to the joint's bind orientation by :func:`retarget_bvh`)."""

    g: np.ndarray  # (F, B, 3, 3)
    posed: np.ndarray  # (F, B, 3)
    rest: np.ndarray  # (B, 3)
    delta: np.ndarray  # (F, J, 3, 3)


@functools.lru_cache(maxsize=32)
def _rig_turns(bvh: Bvh, joints: tuple[str, ...], parents: tuple[int, ...]) -> _RigTurns:
    """:class:`_RigTurns` of ``bvh`` on a rig of ``joints`` and ``parents`` (cached per BVH object and
    rig: a crowd's bodies share both). A rig joint spanning several BVH joints takes their mean turn,
    swung so it points where its BVH chain points; one the file lacks turns with its parent."""
    g = bvh.world_rotations()  # (F, B, 3, 3): each BVH joint's turn from rest, file frame
    posed = bvh.posed_positions(g)
    rest = bvh.rest_positions()
    c = BVH_TO_BODY
    n_frames = bvh.n_frames
    delta = np.empty((n_frames, len(joints), 3, 3))
    for j, name in enumerate(joints):
        p = parents[j]
        src, head, tail = BVH_JOINT_MAP.get(name, ((), None, None))
        have = [bvh.joints.index(s) for s in src if s in bvh.joints]
        if not have:  # Root, or a joint the file lacks: turns with its parent
            delta[:, j] = np.eye(3) if p < 0 else delta[:, p]
            continue
        turn = _mean_rotation(g[:, have])
        if head is not None and head in bvh.joints and tail in bvh.joints:
            h, k = bvh.joints.index(head), bvh.joints.index(tail)
            turn = _turns(np.einsum("fij,j->fi", turn, rest[k] - rest[h]), posed[:, k] - posed[:, h]) @ turn
        delta[:, j] = c @ turn @ c.T
    for a in (g, posed, rest, delta):
        a.setflags(write=False)
    return _RigTurns(g, posed, rest, delta)


def retarget_bvh(body, bvh: Bvh) -> np.ndarray:
    """(F, J, 4, 4) the body's joint local transforms for each frame of ``bvh`` (see :func:`bvh_clip`)."""
    missing = [n for n in BVH_REQUIRED if n not in bvh.joints]
    if missing:
        raise AssetError(f"not a MakeHuman default-skeleton BVH: no joint {', '.join(missing[:5])}"
                         + (" …" if len(missing) > 5 else ""), where=bvh.path)
    skel = body.skeleton
    turns = _rig_turns(bvh, tuple(skel.joints), tuple(int(p) for p in skel.parents))
    g, posed, rest = turns.g, turns.posed, turns.rest
    c = BVH_TO_BODY
    n_frames = bvh.n_frames
    world_rot = turns.delta @ skel.bind[None, :, :3, :3]  # each joint's turn on its bind orientation
    rest_local = skel.rest_local
    local = np.tile(rest_local, (n_frames, 1, 1, 1))
    for j, p in enumerate(skel.parents):
        if p >= 0:
            local[:, j, :3, :3] = np.swapaxes(world_rot[:, p], 1, 2) @ world_rot[:, j]
    # root motion: the pelvis's BVH counterpart (spine05), relative to the first frame, body-sized
    b = {k: rest[bvh.joints.index(v)] for k, v in (("hip", "upperleg01.L"), ("knee", "lowerleg01.L"),
                                                     ("ankle", "foot.L"))}
    m = {k: skel.bind[skel.index(v), :3, 3] for k, v in (("hip", "thigh_l"), ("knee", "calf_l"),
                                                          ("ankle", "foot_l"))}
    scale = _leg_length(m) / _leg_length(b)
    s05 = bvh.joints.index("spine05")
    root_pos = bvh.positions()[:, int(np.flatnonzero(bvh.parents < 0)[0])]
    track = root_pos - root_pos[0] + posed[:, s05] - posed[:, 0] - (posed[0, s05] - posed[0, 0])
    root = int(np.flatnonzero(skel.parents < 0)[0])
    local[:, root, :3, 3] = rest_local[root, :3, 3] + scale * track @ c.T
    # soles (the lowest point) on the floor in the first frame; feet the BVH stands on, too
    local[:, root, 1, 3] -= _lowest(body, local[0])
    if _feet_to_floor(body, bvh, local, g, posed, track, scale):
        local[:, root, 1, 3] -= _lowest(body, local[0])
    return local


def _lowest(body, local: np.ndarray) -> float:
    """The lowest skinned point of the body with joint locals ``local`` (J, 4, 4)."""
    mats = world_matrices(local, body.parents) @ skel_mod.rigid_inverse(body.skeleton.bind)
    return min(skel_mod.skin_points(part.positions, j, w.astype(np.float64), mats)[:, 1].min()
               for part, j, w in zip(body.parts, body.joints, body.weights))


def _sole_heights(body, local: np.ndarray, side: str) -> np.ndarray:
    """(F,) the lowest skinned point, per frame, of what hangs mostly from one lower leg, foot and toes."""
    skel = body.skeleton
    feet = [skel.index(f"{bone}_{side}") for bone in ("calf", "foot", "ball")]
    mats = world_matrices(local, skel.parents) @ skel_mod.rigid_inverse(skel.bind)
    low = np.full(len(local), np.inf)
    for part, j, w in zip(body.parts, body.joints, body.weights):
        rows = np.flatnonzero(np.isin(j[np.arange(len(j)), np.argmax(w, axis=1)], feet))
        for f, m in enumerate(mats):
            if len(rows):
                low[f] = min(low[f], skel_mod.skin_points(part.positions[rows], j[rows],
                                                          w[rows].astype(np.float64), m)[:, 1].min())
    return low


def _feet_to_floor(body, bvh: Bvh, local: np.ndarray, g: np.ndarray, posed: np.ndarray, track: np.ndarray,
                   scale: float) -> bool:
    """Where the BVH has a foot on its floor (its lowest foot joint within :data:`FOOT_CONTACT_M` of
    the first frame's lowest joint) but the retargeted sole hovers a few cm (:data:`FOOT_LIFT_MAX_M`)
    above y = 0 (the two rest poses differ a little, so legs land a little differently), bend that
    leg so the sole comes down onto the floor, the foot keeping its orientation; both limits fade
    smoothly, so a multi-frame clip does not pop. In place; whether a leg moved."""
    ends = posed + np.einsum("fjab,jb->fja", g, np.nan_to_num(bvh.end_sites))
    has_end = ~np.isnan(bvh.end_sites[:, 0])
    height = np.concatenate([posed[..., 2], ends[:, has_end, 2]], axis=1) + track[:, 2:3]
    floor = height[0].min()
    skel = body.skeleton
    world = world_matrices(local, skel.parents)
    moved = False
    for side, leg in zip("lr", _legs(skel.index)):
        foot = bvh.joints.index(f"foot.{side.upper()}")
        sub = [foot] + [j for j in range(len(bvh.joints)) if _descends(bvh.parents, j, foot)]
        foot_h = np.minimum(posed[:, sub, 2].min(axis=1), np.where(has_end[sub], ends[:, sub, 2], np.inf).min(axis=1))
        lo, hi = FOOT_CONTACT_M
        contact = 1.0 - smoothstep(((foot_h + track[:, 2] - floor) * scale - lo) / (hi - lo))
        gap = np.maximum(_sole_heights(body, local, side), 0.0)
        lo, hi = FOOT_LIFT_MAX_M
        pull = gap * contact * (1.0 - smoothstep((gap - lo) / (hi - lo)))  # fades in and out, no pops
        frames = pull > 1e-5
        if frames.any():
            fo = leg[2]
            target = world[:, fo, :3, 3] - np.outer(pull, [0.0, 1.0, 0.0])
            _leg_ik(local, skel.parents, leg, target, world[:, fo, :3, :3], frames)
            moved = True
    return moved


def _descends(parents: np.ndarray, j: int, ancestor: int) -> bool:
    while j >= 0:
        j = int(parents[j])
        if j == ancestor:
            return True
    return False
