"""Spots for sitting: scene activities, seated poses, a chair per character, no furniture passed through."""
from __future__ import annotations

import numpy as np
import pytest

from crowdgen.body import BodyParams, build_body, load_body_model
from crowdgen.body.clothing import make_clothing
from crowdgen.errors import CrowdgenError
from crowdgen.face import Face, Macro
from crowdgen.jobs.seating import penetration, seat_character
from crowdgen.recipe import expand, load_scene, parse_text
from crowdgen.recipe.scenes import parse_scene


@pytest.fixture(scope="module")
def seated(model):
    macro = Macro(gender=1.0, weight=0.7)
    face = Face(macro, 0.5, {})
    body = build_body(macro, BodyParams(clothing=make_clothing("male_elegantsuit01", np.random.default_rng(0)),
                                        pose="sit"), model.geometry(face), 0, face_model=model,
                      model=load_body_model())
    return body, np.concatenate([p.positions for p in body.posed_parts()])


def test_desk_spots_are_for_sitting():
    office = load_scene("office")
    assert office.spawn("desk-1").activity == "sit" and office.spawn("door").activity == "stand"
    jobs = expand(parse_text("office: 1 silly man, 1 smart woman, 1 confident boss"), office)
    assert [j.pose for j in jobs] == ["sit", "sit", "sit"] and [j.spawn for j in jobs] == ["desk-1", "desk-2",
                                                                                            "desk-3"]
    with pytest.raises(CrowdgenError, match="spawn activity") as info:
        parse_scene({"spawn": [{"name": "a", "position": [0, 0, 0], "activity": "sitt"}]}, "x", "x.toml")
    assert "did you mean 'sit'" in str(info.value) and "spawn[0].activity" in str(info.value)


def test_chair_fits_the_body_and_desk_is_not_passed_through(seated):
    body, points = seated
    office = load_scene("office")
    desk = office.spawn("desk-2")
    seat_h = body.metrics["seat_height_m"]
    seating = seat_character("c", points, seat_h, desk.position, desk.facing, office.boxes)
    assert seating.penetration_m == 0.0
    world = points @ np.eye(3) + np.asarray(seating.position)  # facing 0: no rotation
    for box in office.boxes:
        assert penetration(world, box) == 0.0, box.name
    seat = next(b for b in seating.chair if b.name.endswith("_seat"))
    assert abs(seat.center[1] + seat.size[1] / 2 - seat_h) < 1e-9  # the thighs rest on the seat's top
    for box in seating.chair:  # the chair holds the body without passing through it
        assert penetration(world, box) == 0.0, box.name
    # too close to the desk: the character slides back (away from where it faces) until clear
    near = seat_character("c", points, seat_h, (desk.position[0], 0.0, -1.9), 0.0, office.boxes)
    assert near.pushed_m > seating.pushed_m and near.penetration_m == 0.0
    assert near.position[2] < -1.9 and near.position[0] == desk.position[0]
    far = seat_character("c", points, seat_h, (desk.position[0], 0.0, -3.2), 0.0, office.boxes)
    assert far.pushed_m == 0.0 and far.position == (desk.position[0], 0.0, -3.2)
