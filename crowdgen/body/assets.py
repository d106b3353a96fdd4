"""Readers for MakeHuman's full-body assets: body targets, rigs, skin weights, poses.

Everything is plain files under :func:`crowdgen.face.assets.asset_root` (``mpfb2``)
read with json/numpy; anny's Python model is never imported. Rig files
(``rigs/standard/rig.<name>.json``) place each bone's head and tail at the mean
of a few base-mesh vertices (the 8-vertex ``joint-*`` cubes, or listed
vertices), so joints follow any target applied to the mesh. Their ``roll`` and
``default_position`` are in Blender's frame (metres, Z up, face toward −Y).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from crowdgen.errors import AssetError, unknown_name
from crowdgen.face import assets as face_assets
from crowdgen.face.macro import AGES, GENDERS, LEVELS

#: Cube/vertex means are stored as (J, 8) index rows; shorter lists repeat to 8.
END_WIDTH = 8
HEIGHTS = ("minheight", "maxheight")
PROPORTIONS = ("uncommonproportions", "idealproportions")
#: The proportions targets exist for these ages only (no baby variant).
PROPORTION_AGES = ("child", "young", "old")


def height_target_names() -> list[str]:
    return [f"macrodetails/height/{g}-{a}-{m}muscle-{w}weight-{h}"
            for g in GENDERS for a in AGES for m in LEVELS for w in LEVELS for h in HEIGHTS]


def proportion_target_names() -> list[str]:
    return [f"macrodetails/proportions/{g}-{a}-{m}muscle-{w}weight-{p}"
            for g in GENDERS for a in PROPORTION_AGES for m in LEVELS for w in LEVELS for p in PROPORTIONS]


def _read_json(relative: str):
    path = face_assets.asset_path(relative)
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise AssetError(f"cannot read {relative}: {exc}", where=str(path)) from exc


def rig_names() -> list[str]:
    """Rigs shipped with both a skeleton and weights (``rigs/standard``)."""
    folder = face_assets.asset_root() / "rigs" / "standard"
    return sorted(p.name[4:-5] for p in folder.glob("rig.*.json") if (folder / f"weights.{p.name[4:]}").is_file())


@dataclass(frozen=True)
class RigDef:
    """A skeleton definition, joints in depth-first order (every parent before its children)."""

    name: str
    joints: tuple[str, ...]
    parents: np.ndarray  # (J,) int, -1 for the root
    head_index: np.ndarray  # (J, 8) base-mesh vertices whose mean is the bone head (joint position)
    tail_index: np.ndarray  # (J, 8) … the bone tail (sets the bone's Y axis)
    roll: np.ndarray  # (J,) radians, Blender's bone roll about its Y axis

    def index(self, name: str) -> int:
        try:
            return self.joints.index(name)
        except ValueError:
            raise unknown_name("joint", name, self.joints) from None


def _end_indices(end: dict, groups: dict[str, np.ndarray], where: str) -> np.ndarray:
    if end.get("strategy") == "CUBE":
        idx = groups.get(end.get("cube_name", ""))
    else:  # "MEAN" / "VERTEX": explicit vertex list
        idx = np.asarray(end.get("vertex_indices") or end.get("vertex_index", []), dtype=np.int64).ravel()
    if idx is None or len(idx) == 0 or END_WIDTH % len(idx):
        raise AssetError(f"unsupported bone end {end.get('strategy')!r}", where=where)
    return np.tile(idx, END_WIDTH // len(idx))


@lru_cache(maxsize=4)
def load_rig(name: str = "game_engine") -> RigDef:
    """``rigs/standard/rig.<name>.json`` as a :class:`RigDef`."""
    if name not in rig_names():
        raise unknown_name("rig", name, rig_names())
    raw = _read_json(f"rigs/standard/rig.{name}.json")
    groups = face_assets.vertex_groups()
    children: dict[str, list[str]] = {}
    for bone, spec in raw.items():
        children.setdefault(spec.get("parent") or "", []).append(bone)
    order: list[str] = []
    stack = list(reversed(children.get("", [])))
    while stack:  # depth-first, children in file order
        bone = stack.pop()
        order.append(bone)
        stack.extend(reversed(children.get(bone, [])))
    if len(order) != len(raw):
        raise AssetError("rig has bones whose parent chain does not reach a root", where=name)
    pos = {b: i for i, b in enumerate(order)}
    where = f"rig.{name}.json"
    return RigDef(
        name=name,
        joints=tuple(order),
        parents=np.array([pos[raw[b]["parent"]] if raw[b].get("parent") else -1 for b in order]),
        head_index=np.stack([_end_indices(raw[b]["head"], groups, f"{where}:{b}") for b in order]),
        tail_index=np.stack([_end_indices(raw[b]["tail"], groups, f"{where}:{b}") for b in order]),
        roll=np.array([float(raw[b].get("roll", 0.0)) for b in order]),
    )


def load_weight_matrix(rig: RigDef, n_vertices: int) -> np.ndarray:
    """Dense (V, J) skin weights of a rig (``rigs/standard/weights.<name>.json``)."""
    raw = _read_json(f"rigs/standard/weights.{rig.name}.json").get("weights", {})
    dense = np.zeros((n_vertices, len(rig.joints)))
    for bone, pairs in raw.items():
        if bone not in rig.joints or not pairs:
            continue
        a = np.asarray(pairs, dtype=np.float64).reshape(-1, 2)
        dense[a[:, 0].astype(np.int64), rig.joints.index(bone)] += a[:, 1]
    return dense


def top_influences(dense: np.ndarray, k: int = 4, fallback: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest weights per row, renormalised: ``(joints (V, k) uint16, weights (V, k))``.

    Rows sum to 1; unused slots have weight 0 and joint 0; a row without any
    weight goes wholly to joint ``fallback``.
    """
    top = np.argsort(-dense, axis=1, kind="stable")[:, :k]
    w = np.take_along_axis(dense, top, axis=1)
    total = w.sum(axis=1)
    empty = total <= 0
    w[empty, 0], top[empty, 0], total[empty] = 1.0, fallback, 1.0
    w = w / total[:, None]
    top[w == 0] = 0
    return top.astype(np.uint16), w


@lru_cache(maxsize=8)
def load_pose(skeleton: str, pose: str) -> dict[str, tuple[float, float, float]]:
    """``poses/<skeleton>_fk/<pose>.json``: bone → Blender XYZ Euler angles (radians, bone-local)."""
    folder = face_assets.asset_root() / "poses" / f"{skeleton}_fk"
    if not (folder / f"{pose}.json").is_file():
        raise unknown_name("pose", pose, sorted(p.stem for p in folder.glob("*.json")))
    raw = _read_json(f"poses/{skeleton}_fk/{pose}.json")
    return {bone: tuple(float(x) for x in angles) for bone, angles in raw.get("bone_rotations", {}).items()}
