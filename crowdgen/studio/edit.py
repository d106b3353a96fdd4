"""The studio's editing rules and mesh updates, as pure functions over faces and arrays.

A character being edited is its *inputs* (the start :class:`~crowdgen.face.Face`, the locked
attributes and the synthesis settings: what a recipe group holds) and the face on screen (θ and
the resting expression). A slider sets an attribute's *effective* β: its lock value when locked,
else the start face's β plus what the last synthesis moved it by. Dragging it by Δ moves the start
face (or the lock) and the face on screen by the same Δ; locking keeps the effective value as
the lock (the paper's interactive editing: keep what you like, synthesize the rest again).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field, replace

import numpy as np

from crowdgen.errors import CrowdgenError
from crowdgen.face import BETA_RANGE, REGIONS, Face
from crowdgen.face.topology import vertex_normals
from crowdgen.mesh import METRES_PER_UNIT, hair_sheets, part_sources
from crowdgen.mesh.part import NO_NORMAL

#: Rows whose position or normal moved less than this (metres, unit normal) are not sent.
CHANGE_EPS = 1e-7


@dataclass(frozen=True)
class Inputs:
    """What a recipe group says about one character (and what a build runs from)."""

    face: Face
    locked: dict[str, float] = field(default_factory=dict)
    impressions: dict[str, float] = field(default_factory=dict)  # type → weight, in the recipe's order
    strength: str | float = "clear"
    lam: float = 0.5
    expression: str = "resting"
    seed: int = 0  # the group's seed salt (crowdgen.recipe.expand.character_seed); 0: the names alone


def attribute_table(model) -> list[dict]:
    """Every named attribute, by region in the model's order: name, label, region, kind."""
    rank = {r: i for i, r in enumerate(REGIONS)}
    specs = [model.attribute(n) for n in model.attribute_names]
    specs.sort(key=lambda s: (rank.get(s.region, len(rank)), s.kind != "geometry"))
    return [{"name": s.name, "label": s.label, "region": s.region, "kind": s.kind} for s in specs]


def check_beta(name: str, value) -> float:
    """A β from a request: a finite number in BETA_RANGE, else an error naming the attribute."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise CrowdgenError(f"value must be a number, got {value!r}", where=f"attribute {name!r}")
    lo, hi = BETA_RANGE
    if not lo <= value <= hi:
        raise CrowdgenError(f"value {value:g} is outside [{lo:g}, {hi:g}]", where=f"attribute {name!r}")
    return float(value)


def effective(inputs: Inputs, moved: dict[str, float], name: str) -> float:
    """The β a slider shows: the lock, else the start face's β plus the synthesis's move ``moved``."""
    if name in inputs.locked:
        return inputs.locked[name]
    return inputs.face.attributes.get(name, 0.0) + moved.get(name, 0.0)


def set_attribute(inputs: Inputs, moved: dict[str, float], name: str, value: float) -> tuple[Inputs, float]:
    """``(inputs with the slider of name at value, Δβ to add to the face on screen)``. The start
    face's own β stays in BETA_RANGE (a value the synthesis moved far is clipped there)."""
    lo, hi = BETA_RANGE
    d = value - effective(inputs, moved, name)
    if name in inputs.locked:
        return replace(inputs, locked={**inputs.locked, name: value}), d
    start = inputs.face.attributes.get(name, 0.0)
    new = float(np.clip(start + d, lo, hi))
    return replace(inputs, face=_with_beta(inputs.face, name, new)), d + (new - (start + d))


def set_lock(inputs: Inputs, moved: dict[str, float], name: str, on: bool) -> Inputs:
    """Lock at the effective β (the face on screen does not move), or unlock (the start face takes the
    value back, less the synthesis's move, so the slider still shows the same)."""
    lo, hi = BETA_RANGE
    if on == (name in inputs.locked):
        return inputs
    if on:
        value = float(np.clip(effective(inputs, moved, name), lo, hi))
        return replace(inputs, face=_with_beta(inputs.face, name, 0.0),
                       locked={**inputs.locked, name: value})
    locked = dict(inputs.locked)
    value = locked.pop(name)
    start = float(np.clip(value - moved.get(name, 0.0), lo, hi))
    return replace(inputs, face=_with_beta(inputs.face, name, start), locked=locked)


def _with_beta(face: Face, name: str, beta: float) -> Face:
    attributes = {k: v for k, v in face.attributes.items() if k != name}
    if beta != 0.0:
        attributes[name] = beta
    return replace(face, attributes=attributes)


def head_arrays(model, vertices: np.ndarray, appearance, sources: dict | None = None,
                previous: dict | None = None) -> dict[str, np.ndarray]:
    """Per exported head part (skin, eyes, teeth, hair), ``(k, 6)`` float32 position (metres) and
    normal of each vertex, in the order of the face .glb (``crowdgen.mesh.face_parts``). ``sources``:
    ``crowdgen.mesh.part_sources(model)``, passed in by callers that ask often (it takes ~20 ms).
    With ``previous`` arrays, the hair is taken from them instead of placed again (a slider drag
    moves it on release: placing it is half the cost of an update)."""
    normals = vertex_normals(vertices, model.triangles, fallback=NO_NORMAL)
    out = {}
    for name, src in (sources or part_sources(model)).items():
        out[name] = np.hstack([vertices[src] * METRES_PER_UNIT, normals[src]]).astype(np.float32)
    if previous is not None and "hair" in previous:
        out["hair"] = previous["hair"]
        return out
    sheets = hair_sheets(model, vertices, appearance) if appearance is not None else None
    if sheets is not None:
        out["hair"] = np.hstack([sheets[1] * METRES_PER_UNIT, sheets[2]]).astype(np.float32)
    return out


def changed_rows(old: np.ndarray | None, new: np.ndarray, eps: float = CHANGE_EPS) -> np.ndarray:
    """Indices of the rows of ``new`` that differ from ``old`` (all of them without ``old``)."""
    if old is None or old.shape != new.shape:
        return np.arange(len(new), dtype=np.uint32)
    return np.flatnonzero(np.abs(new - old).max(axis=1) > eps).astype(np.uint32)


def pack_delta(old: dict[str, np.ndarray] | None, new: dict[str, np.ndarray]) -> bytes:
    """The changed rows of each part, little-endian: ``u32 parts``, then per part ``u32 name length,
    name (padded to 4 bytes), u32 count, u32 indices[count], f32 rows[count][6]`` (position, normal)."""
    return pack_rows({name: (changed_rows(None if old is None else old.get(name), rows), rows)
                      for name, rows in new.items()})


def pack_rows(parts: dict[str, tuple[np.ndarray, np.ndarray]]) -> bytes:
    """Part → ``(indices (k,), all rows (n, 6))`` in :func:`pack_delta`'s layout (the rows at the indices)."""
    chunks = [struct.pack("<I", len(parts))]
    for name, (index, rows) in parts.items():
        index = np.ascontiguousarray(index, dtype="<u4")
        raw = name.encode()
        chunks += [struct.pack("<I", len(raw)), raw + b"\0" * (-len(raw) % 4), struct.pack("<I", len(index)),
                   index.tobytes(), np.ascontiguousarray(rows[index], dtype="<f4").tobytes()]
    return b"".join(chunks)


#: β step of the central difference that :func:`attribute_direction` takes the normals' change from.
NORMAL_STEP = 0.1


def attribute_direction(model, vertices: np.ndarray, delta_vertices: np.ndarray, sources: dict,
                        step: float = NORMAL_STEP) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """What one unit of a geometry attribute's β does to the head on screen, per exported part (skin,
    eyes, teeth; not the hair, which a drag leaves in place): ``(indices, rows (n, 6))`` of the rows it
    moves, each row the position change (metres; exact: the head is linear in β) and the normal's
    change (a central difference over ±``step``). The page moves the head along it while a slider is
    dragged, with no request per frame, and takes the exact rows from the server on release.
    ``vertices`` (V, 3) decimetres on screen now, ``delta_vertices`` (V, 3) their change per unit β."""
    dv = np.asarray(delta_vertices, dtype=np.float64)
    up = vertex_normals(vertices + step * dv, model.triangles, fallback=NO_NORMAL)
    down = vertex_normals(vertices - step * dv, model.triangles, fallback=NO_NORMAL)
    rows = np.hstack([dv * METRES_PER_UNIT, (up - down) / (2.0 * step)])
    moving = np.abs(rows).max(axis=1) > CHANGE_EPS
    return {name: (np.flatnonzero(moving[src]).astype(np.uint32), rows[src].astype(np.float32))
            for name, src in sources.items()}


def unpack_delta(data: bytes) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The inverse of :func:`pack_delta`: part → (indices, rows) (for tests and the benchmark)."""
    (n,), at, out = struct.unpack_from("<I", data), 4, {}
    for _ in range(n):
        (length,) = struct.unpack_from("<I", data, at)
        name = data[at + 4: at + 4 + length].decode()
        at += 4 + length + (-length % 4)
        (count,) = struct.unpack_from("<I", data, at)
        index = np.frombuffer(data, "<u4", count, at + 4)
        rows = np.frombuffer(data, "<f4", count * 6, at + 4 + 4 * count).reshape(count, 6)
        out[name] = (index, rows)
        at += 4 + 4 * count + 24 * count
    return out

