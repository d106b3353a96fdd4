"""The catalogue of named facial attributes (the paper's ~160 attributes).

Each attribute is one-directional ("nose tip up" and "nose tip down" are two
attributes) and belongs to exactly one region. Geometry attributes come from
MakeHuman targets, left and right sides merged into one symmetric attribute;
texture attributes are the procedural albedo layers of :mod:`crowdgen.face.texture`.

This module only *names* attributes; their deltas are built by
:mod:`crowdgen.face.build` and stored in the model cache.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

from crowdgen.face.regions import REGIONS

#: β range every attribute accepts; 1.0 is the full MakeHuman target.
BETA_RANGE = (-1.0, 1.0)

#: Target folders used for geometry attributes, with the region of each target
#: (first matching prefix wins; ``*`` matches the rest of the folder).
GEOMETRY_FOLDERS: dict[str, tuple[tuple[str, str], ...]] = {
    "nose": (("*", "nose"),),
    "mouth": (("*", "mouth"),),
    "eyes": (("*", "eyes"),),
    "eyebrows": (("*", "eyebrows"),),
    "cheek": (("*", "cheeks"),),
    "chin": (("chin-bones", "jaw"), ("chin-jaw-drop", "jaw"), ("chin-prognathism", "jaw"), ("*", "chin")),
    "forehead": (("*", "face_contour"),),
    "head": (("*", "face_contour"),),
    "ears": (("*", "face_contour"),),
}
#: Targets that are not facial attributes: rigid moves and turns of the whole head.
EXCLUDED_TARGETS = re.compile(r"^head-(trans|angle)-")


@dataclass(frozen=True)
class AttributeSpec:
    """One named attribute: where it acts and what it is made of."""

    name: str  # stable identifier, e.g. "nose-point-up"
    label: str  # human phrase, e.g. "nose tip up"
    region: str
    kind: str  # "geometry" or "texture"
    direction: str  # "+" or "-": which end of a MakeHuman slider / texture layer
    sources: tuple[str, ...]  # target files (geometry) or the texture layer name

    @property
    def region_index(self) -> int:
        return REGIONS.index(self.region)


# Words of MakeHuman target names → human phrases.
_PART_WORDS = {
    "nose": "nose", "mouth": "mouth", "eye": "eyes", "eyebrows": "brows", "cheek": "cheeks",
    "chin": "chin", "forehead": "forehead", "head": "head", "ear": "ears",
}
_FEATURE_WORDS = {
    "point": "tip", "base": "base", "compression": "bridge", "curve": "bridge curve",
    "flaring": "nostril flare", "greek": "greek line", "hump": "hump",
    "nostrils-angle": "nostrils", "nostrils-width": "nostrils", "point-width": "tip",
    "septumangle": "septum angle", "width1": "bridge width", "width2": "mid width",
    "width3": "base width", "volume": "volume", "angles": "corners",
    "cupidsbow": "cupid's bow", "cupidsbow-width": "cupid's bow width", "dimples": "dimples",
    "laugh-lines": "laugh lines", "lowerlip-ext": "lower lip ends", "lowerlip-height": "lower lip",
    "lowerlip-middle": "lower lip middle", "lowerlip-volume": "lower lip", "lowerlip-width": "lower lip",
    "upperlip-ext": "upper lip ends", "upperlip-height": "upper lip", "upperlip-middle": "upper lip middle",
    "upperlip-volume": "upper lip", "upperlip-width": "upper lip", "philtrum-volume": "philtrum",
    "bag": "bags", "bag-height": "bags", "corner1": "inner corners", "corner2": "outer corners",
    "epicanthus": "epicanthic fold", "eyefold-angle": "eyelid fold angle", "eyefold": "eyelid fold",
    "height1": "inner lid height", "height2": "mid lid height", "height3": "outer lid height",
    "push1": "upper lid", "push2": "lower lid", "angle": "", "bones": "bones", "cleft": "cleft",
    "height": "height", "jaw-drop": "jaw drop", "prognathism": "jut", "prominent": "prominence",
    "triangle": "triangular", "width": "width", "inner": "inner part", "nubian": "slope",
    "temple": "temples", "age": "age", "back-scale-depth": "back", "fat": "fullness",
    "flap": "flap", "lobe": "lobe", "rot": "rotation", "shape": "shape", "wing": "wing",
    "diamond": "diamond shape", "invertedtriangular": "inverted-triangle shape", "oval": "oval shape",
    "rectangular": "rectangular shape", "round": "round shape", "square": "square shape",
    "triangular": "triangle shape", "scale": "size", "concave": "concave", "convex": "convex",
}
_DIRECTION_WORDS = {
    "incr": "more", "decr": "less", "up": "up", "down": "down", "in": "in", "out": "out",
    "forward": "forward", "backward": "back", "compress": "compressed", "uncompress": "uncompressed",
    "concave": "concave", "convex": "convex", "pointed": "pointed", "round": "round",
    "square": "square", "triangle": "triangular",
}
_SCALE_WORDS = {
    ("scale-horiz", "incr"): "wider", ("scale-horiz", "decr"): "narrower",
    ("scale-vert", "incr"): "taller", ("scale-vert", "decr"): "shorter",
    ("scale-depth", "incr"): "deeper", ("scale-depth", "decr"): "shallower",
    ("scale", "incr"): "larger", ("scale", "decr"): "smaller",
    ("volume", "incr"): "fuller", ("volume", "decr"): "thinner",
    ("width", "incr"): "wider", ("width", "decr"): "narrower",
    ("height", "incr"): "taller", ("height", "decr"): "shorter",
    ("trans", "up"): "moved up", ("trans", "down"): "moved down", ("trans", "in"): "moved inward",
    ("trans", "out"): "moved outward", ("trans", "forward"): "moved forward",
    ("trans", "backward"): "moved back", ("angle", "up"): "angled up", ("angle", "down"): "angled down",
}


def symmetric_name(target: str) -> str:
    """``l-eye-scale-incr`` → ``eyes-scale-incr``; ``l-cheek-…`` → ``cheeks-…``."""
    m = re.match(r"^[lr]-(eye|cheek|ear)-(.*)$", target)
    if not m:
        return target
    return f"{m.group(1)}s-{m.group(2)}"


def human_label(name: str) -> str:
    """A readable phrase for an attribute identifier (``mouth-scale-horiz-incr`` → ``mouth wider``)."""
    tokens = name.split("-")
    part = _PART_WORDS.get(tokens[0].rstrip("s"), _PART_WORDS.get(tokens[0], tokens[0]))
    rest = tokens[1:]
    if not rest:
        return part
    direction = rest[-1] if rest[-1] in _DIRECTION_WORDS else ""
    feature_tokens = rest[:-1] if direction else rest
    feature = "-".join(feature_tokens)
    key = feature.split("-")[-1] if feature.startswith(("upperlip", "lowerlip")) else feature
    for (feat, d), phrase in _SCALE_WORDS.items():
        if key == feat and direction == d:
            sub = _FEATURE_WORDS.get(feature, "") if feature != feat else ""
            return " ".join(w for w in (part, sub, phrase) if w)
    feat_words = _FEATURE_WORDS.get(feature, feature.replace("-", " "))
    dir_words = _DIRECTION_WORDS.get(direction, direction)
    return " ".join(w for w in (part, feat_words, dir_words) if w)


#: Texture attributes: layer name → (region, label of the + end, label of the − end).
TEXTURE_LAYERS: dict[str, tuple[str, str, str]] = {
    "brow-darkness": ("eyebrows", "brows darker", "brows lighter"),
    "brow-density": ("eyebrows", "brows denser", "brows sparser"),
    "brow-thickness": ("eyebrows", "brows thicker", "brows thinner"),
    "brow-warmth": ("eyebrows", "brows warmer (auburn)", "brows cooler (ash)"),
    "lip-tint": ("mouth", "lips redder", "lips paler"),
    "lip-darkness": ("mouth", "lips darker", "lips lighter"),
    "moustache-shadow": ("mouth", "moustache shadow heavier", "moustache shadow lighter"),
    "beard-shadow": ("chin", "beard shadow heavier", "beard shadow lighter"),
    "jaw-stubble": ("jaw", "jaw stubble heavier", "jaw stubble lighter"),
    "under-eye-darkness": ("eyes", "under-eyes darker", "under-eyes lighter"),
    "eyelid-shadow": ("eyes", "eyelids darker", "eyelids lighter"),
    "cheek-flush": ("cheeks", "cheeks flushed", "cheeks paler"),
    "cheek-freckles": ("cheeks", "cheeks more freckled", "cheeks less freckled"),
    "nose-redness": ("nose", "nose redder", "nose paler"),
    "nose-shine": ("nose", "nose brighter", "nose duller"),
    "forehead-lines": ("eyebrows", "forehead lines deeper", "forehead lines fainter"),
    "temple-shadow": ("face_contour", "temples darker", "temples lighter"),
    "chin-shadow": ("chin", "chin darker", "chin lighter"),
    "nasolabial-shadow": ("cheeks", "nasolabial folds darker", "nasolabial folds lighter"),
    "jaw-shadow": ("jaw", "jawline darker", "jawline lighter"),
}


def texture_attributes() -> list[AttributeSpec]:
    specs = []
    for layer, (region, plus, minus) in TEXTURE_LAYERS.items():
        specs.append(AttributeSpec(f"tex-{layer}-more", plus, region, "texture", "+", (layer,)))
        specs.append(AttributeSpec(f"tex-{layer}-less", minus, region, "texture", "-", (layer,)))
    return specs


#: Texture directions learned from the photographed skins (photo appearance only;
#: :func:`crowdgen.face.photo_space.fit_direction`): name → (the region Region-Move files it under,
#: label of the + end, label of the − end). Each acts on the whole face, β = 1 being two population
#: SDs of its property with the other demographics held fixed.
PHOTO_DIRECTIONS: dict[str, tuple[str, str, str]] = {
    "age": ("face_contour", "skin older, as photographed", "skin younger, as photographed"),
    "tone": ("cheeks", "skin darker, as photographed", "skin lighter, as photographed"),
    "beard": ("chin", "beard shadow heavier, as photographed", "beard shadow lighter, as photographed"),
}
#: What a photo direction's AttributeSpec names as its source (``photo:<name>``).
PHOTO_SOURCE = "photo:"


def photo_direction_of(spec: AttributeSpec) -> str | None:
    """The named photo direction an attribute is (``age``, ``tone`` …), or None for any other."""
    source = spec.sources[0]
    return source[len(PHOTO_SOURCE):] if source.startswith(PHOTO_SOURCE) else None


def photo_direction_attributes(names=tuple(PHOTO_DIRECTIONS)) -> list[AttributeSpec]:
    """The ``tex-photo-<name>-more`` / ``-less`` attributes of the named photo directions."""
    specs = []
    for name in names:
        region, plus, minus = PHOTO_DIRECTIONS[name]
        specs.append(AttributeSpec(f"tex-photo-{name}-more", plus, region, "texture", "+", (PHOTO_SOURCE + name,)))
        specs.append(AttributeSpec(f"tex-photo-{name}-less", minus, region, "texture", "-", (PHOTO_SOURCE + name,)))
    return specs


def geometry_attributes(list_targets) -> list[AttributeSpec]:
    """Geometry attributes from the target folders; ``list_targets(folder)`` lists stems."""
    merged: dict[str, tuple[str, list[str]]] = {}
    for folder, rules in GEOMETRY_FOLDERS.items():
        for stem in list_targets(folder):
            if EXCLUDED_TARGETS.match(stem):
                continue
            region = next(r for prefix, r in rules if prefix == "*" or stem.startswith(prefix))
            name = symmetric_name(stem)
            merged.setdefault(name, (region, []))[1].append(f"targets/{folder}/{stem}")
    specs = []
    for name, (region, sources) in merged.items():
        direction = "-" if name.endswith(("-decr", "-down", "-in", "-backward", "-compress", "-concave")) else "+"
        specs.append(AttributeSpec(name, human_label(name), region, "geometry", direction, tuple(sorted(sources))))
    return specs
