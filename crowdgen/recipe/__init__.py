"""Scene recipes: TOML or phrase → groups of characters → one job per character.

Public surface::

    from crowdgen.recipe import load_recipe, expand, load_scene
    recipe = load_recipe("office: 1 silly man, 1 smart woman, 1 confident boss")
    jobs = expand(recipe, load_scene(recipe.scene))   # [CharacterJob(name="silly-man-0", seed=…), …]
"""
from crowdgen.recipe.expand import CharacterJob, character_seed, expand, input_face
from crowdgen.recipe.parse import load_recipe, parse_phrase, parse_text, parse_toml
from crowdgen.recipe.roles import ROLES, get_role
from crowdgen.recipe.scenes import SceneTemplate, load_scene
from crowdgen.recipe.schema import Group, Placement, Recipe, RecipeError

__all__ = ["CharacterJob", "Group", "Placement", "ROLES", "Recipe", "RecipeError", "SceneTemplate",
           "character_seed", "expand", "get_role", "input_face", "load_recipe", "load_scene", "parse_phrase",
           "parse_text", "parse_toml"]
