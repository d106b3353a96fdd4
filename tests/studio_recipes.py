"""The one-character recipe the studio tests open: a man to make smart, in the office, a budget of 3."""


def one_character_recipe(name: str) -> str:
    """The recipe text, named ``name``."""
    return f"""name = "{name}"
scene = "office"
max_iterations = 3

[[group]]
name = "hero"
role = "man"
impressions = {{ smart = 1.0 }}
"""
