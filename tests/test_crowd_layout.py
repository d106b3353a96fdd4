"""Crowds at scale, recipe side: caps, the long street, the plaza of 10,000, grow-to-fit, scene regions.

Expansion only (no synthesis): every test here runs in well under a second of its own."""
from __future__ import annotations

import hashlib
import json
import time

import numpy as np
import pytest
from scipy.spatial import cKDTree

from crowdgen.recipe import expand, load_recipe, load_scene, parse_text
from crowdgen.recipe.expand import _fill
from crowdgen.recipe.scenes import parse_scene
from crowdgen.recipe.schema import MAX_CHARACTERS, MAX_GROUP_COUNT, RecipeError
from crowdgen.errors import CrowdgenError

#: sha256 (16 hex) of [name, seed, position, yaw, spawn] of every character, computed with the
#: expansion before the street grew and placement was vectorised (commit 1fa8e38): the shipped
#: recipes and two crowds that fill the street's and the office's first region keep their places.
BEFORE = {"recipes/office.toml": "f6965066882ccffc", "recipes/street.toml": "c569bcd043296d10",
          "recipes/enemies.toml": "449263b019a8fa1d", "street: 100 men, 40 bosses": "00e22e67f23ecda0",
          "office: 30 people, 4 guards": "a8ca20deaf35576e"}


def jobs_of(recipe):
    return expand(recipe, load_scene(recipe.scene))


def xz(jobs) -> np.ndarray:
    return np.array([(j.position[0], j.position[2]) for j in jobs])


def min_distance(points: np.ndarray) -> float:
    return float(cKDTree(points).query(points, k=2)[0][:, 1].min())


def toml(groups: str, scene: str = "street") -> str:
    return f'name = "t"\nscene = "{scene}"\n' + groups


@pytest.mark.parametrize("arg", sorted(BEFORE))
def test_existing_recipes_keep_every_character_and_place(arg):
    rows = [[j.name, j.seed, [round(float(v), 4) for v in j.position], float(j.yaw), j.spawn]
            for j in jobs_of(load_recipe(arg))]
    assert hashlib.sha256(json.dumps(rows).encode()).hexdigest()[:16] == BEFORE[arg]


def greedy(bounds, n, spacing, taken, seed):
    """The point-by-point placement that _fill replaced (the reference it must match)."""
    x0, z0, x1, z1 = bounds
    xs, zs = np.arange(x0 + spacing / 2, x1, spacing), np.arange(z0 + spacing / 2, z1, spacing)
    grid = np.stack(np.meshgrid(xs, zs), -1).reshape(-1, 2)
    grid = grid[np.random.default_rng(seed).permutation(len(grid))]
    out, others = [], np.array(taken, dtype=np.float64).reshape(-1, 2)
    for p in grid:
        if len(out) == n:
            break
        if len(others) and np.min(np.linalg.norm(others - p, axis=1)) < spacing - 1e-9:
            continue
        out.append(p)
        others = np.vstack([others, p])
    return np.array(out).reshape(-1, 2)


@pytest.mark.parametrize("seed", range(6))
def test_vectorised_placement_equals_the_greedy_one(seed):
    rng = np.random.default_rng(seed)
    bounds = (-6.0, -3.0, 6.0 + rng.uniform(0, 3), 4.0)
    taken = rng.uniform(-6, 8, (int(rng.integers(0, 60)), 2))
    spacing = float(rng.choice([0.7, 0.8, 1.0, 1.3]))
    n = int(rng.integers(5, 80))
    placed = _fill([bounds], n, spacing, taken, [seed], RecipeError)
    assert np.array_equal(placed, greedy(bounds, n, spacing, taken, seed))


def test_caps_are_10000_and_above_them_is_an_error_naming_the_place(tmp_path):
    assert MAX_CHARACTERS == MAX_GROUP_COUNT == 10_000
    f = tmp_path / "big.toml"
    f.write_text(toml(f'[[group]]\nname = "a"\ncount = 9000\n\n[[group]]\nname = "b"\ncount = {MAX_GROUP_COUNT + 1}\n'))
    with pytest.raises(RecipeError) as info:
        load_recipe(str(f))
    e = info.value
    assert (e.file, e.line, e.field) == (str(f), 9, "group[1].count") and "10000" in str(e)
    f.write_text(toml('[[group]]\nname = "a"\ncount = 6000\n\n[[group]]\nname = "b"\ncount = 4001\n'))
    with pytest.raises(RecipeError, match="10001 characters is above the cap of 10000 per recipe") as info:
        load_recipe(str(f))
    assert info.value.file == str(f) and info.value.exit_code == 2
    with pytest.raises(RecipeError, match="cap of 10000 characters per group") as info:
        parse_text("plaza: 10001 people")
    assert (info.value.line, info.value.column) == (1, 8)


def test_the_street_holds_250_per_group_apart_and_on_its_pavements():
    jobs = jobs_of(parse_text("street: 250 men, 250 women, 250 bosses, 250 guards, 250 old men, 250 girls"))
    assert len(jobs) == 1500 and len({j.name for j in jobs}) == 1500
    free = [j for j in jobs if j.spawn is None]
    assert min_distance(xz(jobs)) >= 0.8 - 1e-9
    regions = [r.bounds for r in load_scene("street").regions]
    inside = [any(x0 <= x <= x1 and z0 <= z <= z1 for x0, z0, x1, z1 in regions) for x, z in xz(free)]
    assert all(inside)
    # what does not fit is refused with where, how many fit and how to fix it
    with pytest.raises(RecipeError) as info:
        jobs_of(parse_text("street: 1000 men, 700 women"))
    text = str(info.value)
    assert info.value.field == "group 'woman'.count" and "only 629 of 700 characters fit at spacing 0.8 m" in text
    assert "grow = true" in text and "street" in text


def test_plaza_lays_out_10000_distinct_characters_fast():
    recipe = load_recipe("recipes/plaza-10k.toml")
    scene = load_scene("plaza")
    t0 = time.perf_counter()
    jobs = expand(recipe, scene)
    seconds = time.perf_counter() - t0
    assert len(jobs) == 10_000 and seconds < 10, seconds  # ~0.6 s here; the point-by-point pass took minutes
    assert len({j.prim_name for j in jobs}) == len({j.seed for j in jobs}) == 10_000
    points = xz(jobs)
    assert min_distance(points) >= 0.8 - 1e-9
    quarters = [r.bounds for r in scene.regions]
    crowd = xz([j for j in jobs if j.spawn is None])
    assert all(any(x0 <= x <= x1 and z0 <= z <= z1 for x0, z0, x1, z1 in quarters) for x, z in crowd)
    assert {j.spawn for j in jobs if j.spawn} == {s.name for s in scene.spawns}
    # no character stands inside a kiosk, a lamp post, a tree or the fountain
    solid = [b for b in scene.boxes if b.name != "ground" and b.center[1] - b.size[1] / 2 < 1.5]
    for b in solid:
        lo = np.array([b.center[0] - b.size[0] / 2, b.center[2] - b.size[2] / 2]) - 0.2
        hi = np.array([b.center[0] + b.size[0] / 2, b.center[2] + b.size[2] / 2]) + 0.2
        assert not np.any(np.all((crowd > lo) & (crowd < hi), axis=1)), b.name
    assert [(j.name, j.position) for j in expand(recipe, scene)[:50]] == [(j.name, j.position) for j in jobs[:50]]


SQUAD = '[[group]]\nname = "squad"\ncount = 100\nregion = {{ min = [-4.0, -3.5], max = [4.0, 0.5] }}\nspacing = 1.0\n{}'


def test_grow_enlarges_the_region_about_its_centre_until_the_group_fits(tmp_path):
    f = tmp_path / "squad.toml"
    f.write_text(toml(SQUAD.format("")))
    with pytest.raises(RecipeError) as info:
        jobs_of(load_recipe(str(f)))
    e = info.value
    assert (e.file, e.line, e.field) == (str(f), 3, "group 'squad'.region")
    assert "only 32 of 100 characters fit at spacing 1 m" in str(e) and "grow = true" in str(e)
    f.write_text(toml(SQUAD.format("grow = true\n")))
    jobs = jobs_of(load_recipe(str(f)))
    points = xz(jobs)
    assert len(jobs) == 100 and min_distance(points) >= 1.0 - 1e-9
    lo, hi = points.min(0), points.max(0)
    assert np.allclose((lo + hi) / 2, (0.0, -1.5), atol=1.0)  # grown about the centre
    assert (hi - lo)[0] > 8 and (hi - lo)[1] > 4 and (hi - lo)[0] < 3 * 8  # larger, but not without bound
    assert [j.position for j in jobs_of(load_recipe(str(f)))] == [j.position for j in jobs]  # deterministic
    # a group that fits is placed exactly as without grow
    small = toml(SQUAD.replace("100", "20").format("grow = true\n"))
    assert [j.position for j in jobs_of(parse_text(small))] == [
        j.position for j in jobs_of(parse_text(small.replace("grow = true\n", "")))]
    with pytest.raises(RecipeError, match="true or false"):
        parse_text(toml(SQUAD.format('grow = "yes"\n')))
    with pytest.raises(RecipeError, match=r"above the cap of 1,000,000\) would lie in its region") as info:
        jobs_of(parse_text(toml(SQUAD.replace("spacing = 1.0", "spacing = 0.1").replace("[4.0, 0.5]", "[120.0, 120.0]")
                                .format("")), "g.toml"))
    assert (info.value.file, info.value.line) == ("g.toml", 3)


def test_grow_on_the_scene_regions_and_named_regions():
    jobs = jobs_of(parse_text(toml('[[group]]\nname = "a"\ncount = 2500\ngrow = true\n')))
    assert len(jobs) == 2500 and min_distance(xz(jobs)) >= 0.8 - 1e-9
    far = load_scene("street").named_region("pavement-far").bounds
    jobs = jobs_of(parse_text(toml('[[group]]\nname = "b"\ncount = 40\nregion = "pavement-far"\n')))
    assert all(far[0] <= x <= far[2] and far[1] <= z <= far[3] for x, z in xz(jobs))
    with pytest.raises(RecipeError) as info:
        jobs_of(parse_text(toml('[[group]]\nname = "b"\nregion = "pavement-fa"\n'), "r.toml"))
    assert info.value.field == "group 'b'.region" and "'pavement-far'" in str(info.value)


def test_scene_regions_table_or_named_tables():
    one = parse_scene({"region": {"min": [0, 0], "max": [2, 2]}}, "s", "s")
    assert [(r.name, r.bounds) for r in one.regions] == [("region", (0.0, 0.0, 2.0, 2.0))] and one.region
    many = parse_scene({"region": [{"name": "a", "min": [0, 0], "max": [2, 2]},
                                   {"name": "b", "min": [3, 0], "max": [5, 2]}]}, "s", "s")
    assert [r.name for r in many.regions] == ["a", "b"] and many.region == (0.0, 0.0, 2.0, 2.0)
    for bad, words in ((
            [{"min": [0, 0], "max": [2, 2]}], "needs a name"),
            ([{"name": "a", "min": [0, 0], "max": [2, 2]}, {"name": "a", "min": [3, 0], "max": [5, 2]}], "duplicate"),
            ([{"name": "a", "min": [0, 0], "max": [2, 2], "grow": 1}], "unknown region key"),
            ([{"name": "a", "min": [3, 0], "max": [2, 2]}], "below")):
        with pytest.raises(CrowdgenError, match=words):
            parse_scene({"region": bad}, "s", "s.toml")
