"""Seated characters: a chair under each, and room at the desk.

A character on a spawn point for sitting (``activity = "sit"``) takes the ``sit`` pose; the
posed body (soles on the floor) then gets a chair built to its own seat height, under its
thighs with the backrest behind its back, in the character's frame. If the body, or its
chair, would pass through a piece of furniture (the desk's top, a leg, a wall), the character
and its chair slide back, away from where they face, in small steps until nothing of either
is inside any box; how far is recorded (``pushed_m``), and so is what is left if nothing
within :data:`MAX_PUSH_M` clears (``penetration_m``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crowdgen.export.character import character_matrix
from crowdgen.recipe.scenes import Box

CHAIR_COLOUR = (0.16, 0.17, 0.19)
SEAT_WIDTH_M, SEAT_DEPTH_M, SEAT_THICKNESS_M = 0.46, 0.44, 0.05
BACK_HEIGHT_M, BACK_THICKNESS_M = 0.45, 0.04
FOOT_HALF_M = 0.28
#: A point counts as inside a box when it is this far within every face (metres): soles standing
#: on a floor, or thighs resting on the seat, touch without passing through.
TOLERANCE_M = 0.004
STEP_M = 0.02
MAX_PUSH_M = 0.8


@dataclass(frozen=True)
class Seating:
    position: tuple[float, float, float]  # where the character's origin ends up
    chair: tuple[Box, ...]  # world boxes
    pushed_m: float  # how far it slid back from its spawn point
    penetration_m: float  # deepest point of the body or chair inside furniture, or of the body in its chair (0: clear)


def _points_world(points: np.ndarray, position, yaw: float) -> np.ndarray:
    m = character_matrix(position, yaw, 0.0)
    return points @ m[:3, :3].T + m[:3, 3]


def penetration(points: np.ndarray, box: Box) -> float:
    """How deep the deepest of ``points`` (world, metres) lies inside ``box`` (0 when none is)."""
    a = np.radians(box.yaw)
    d = points - np.asarray(box.center)
    local = np.column_stack([np.cos(a) * d[:, 0] - np.sin(a) * d[:, 2], d[:, 1],
                             np.sin(a) * d[:, 0] + np.cos(a) * d[:, 2]])
    depth = (np.asarray(box.size) / 2 - np.abs(local)).min(axis=1)
    return float(max(depth.max(initial=0.0) - TOLERANCE_M, 0.0))


def chair_boxes(points_local: np.ndarray, seat_height: float) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, centre, size) of a chair in the character's frame (metres; origin between the soles,
    facing +Z): the seat's top at ``seat_height`` under the thighs, from the body's back to short of
    the backs of its knees (at most :data:`SEAT_DEPTH_M`), a backrest behind the back, a post and a foot."""
    band = points_local[(points_local[:, 1] > seat_height) & (points_local[:, 1] < seat_height + BACK_HEIGHT_M)]
    back_z = float(band[:, 2].min()) if len(band) else -0.2
    # the seat ends short of the backs of the knees (whatever hangs below the seat's top in front)
    y, z = points_local[:, 1], points_local[:, 2]
    slab = points_local[(y < seat_height) & (y > seat_height - SEAT_THICKNESS_M - 0.02) & (z > back_z + 0.1)]
    front_z = min(back_z + SEAT_DEPTH_M, float(slab[:, 2].min()) - 0.01) if len(slab) else back_z + SEAT_DEPTH_M
    depth = front_z - back_z
    seat_z = back_z + depth / 2
    top = seat_height
    post_h = max(top - SEAT_THICKNESS_M - 0.04, 0.02)
    # the chair's foot stays clear of the character's own feet
    low = points_local[points_local[:, 1] < 0.06]
    reach = np.maximum(np.abs(low[:, 0]), np.abs(low[:, 2] - seat_z)).min() - 0.02 if len(low) else FOOT_HALF_M
    foot = 2 * float(np.clip(reach, 0.05, FOOT_HALF_M))
    return [
        ("seat", np.array([0.0, top - SEAT_THICKNESS_M / 2, seat_z]),
         np.array([SEAT_WIDTH_M, SEAT_THICKNESS_M, depth])),
        ("back", np.array([0.0, top + 0.05 + BACK_HEIGHT_M / 2, back_z - 0.01 - BACK_THICKNESS_M / 2]),
         np.array([SEAT_WIDTH_M, BACK_HEIGHT_M, BACK_THICKNESS_M])),
        ("post", np.array([0.0, 0.04 + post_h / 2, seat_z]), np.array([0.06, post_h, 0.06])),
        ("foot", np.array([0.0, 0.02, seat_z]), np.array([foot, 0.04, foot])),
    ]


def seat_character(name: str, points_local: np.ndarray, seat_height: float, position, yaw: float,
                   furniture) -> Seating:
    """Seat a posed character (its points in its own frame) on a chair of its seat height at
    ``position``/``yaw``, slid back from ``furniture`` (scene boxes) until clear."""
    parts = chair_boxes(points_local, seat_height)
    back = -np.array([np.sin(np.radians(yaw)), 0.0, np.cos(np.radians(yaw))])  # away from where it faces
    # a character's own floor: boxes it stands on (their top at its soles) are not furniture
    start = np.asarray(position, dtype=np.float64)
    boxes = [b for b in furniture if b.center[1] + b.size[1] / 2 > start[1] + 0.02]
    grid = np.array(np.meshgrid(*[np.linspace(-0.5, 0.5, 5)] * 3)).reshape(3, -1).T  # each box's volume
    chair_points = np.concatenate([centre + grid * size for _, centre, size in parts])
    local = np.concatenate([points_local, chair_points])
    pushed, deepest = 0.0, np.inf
    for k in range(int(round(MAX_PUSH_M / STEP_M)) + 1):
        here = start + back * (k * STEP_M)
        world = _points_world(local, here, yaw)
        deepest = max((penetration(world, b) for b in boxes), default=0.0)
        if deepest == 0.0:
            pushed = k * STEP_M
            break
    else:
        here, pushed = start, 0.0  # nothing clears: stay on the spawn point and say how deep it is
        world = _points_world(local, here, yaw)
        deepest = max((penetration(world, b) for b in boxes), default=0.0)
    m = character_matrix(here, yaw, 0.0)
    chair = tuple(Box(f"chair_{name}_{part}", tuple(float(v) for v in m[:3, :3] @ centre + m[:3, 3]),
                      tuple(float(v) for v in size), CHAIR_COLOUR, float(yaw)) for part, centre, size in parts)
    body_world = _points_world(points_local, here, yaw)
    deepest = max([deepest] + [penetration(body_world, b) for b in chair])  # nor may the chair pass through it
    return Seating(tuple(float(v) for v in here), chair, round(pushed, 3), round(float(deepest), 4))
