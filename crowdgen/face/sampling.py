"""Seeded random faces: macro identity plus a few plausible attribute edits."""
from __future__ import annotations

import hashlib
from dataclasses import replace

import numpy as np

from crowdgen.face.macro import Macro
from crowdgen.face.model import Face, FaceModel


def seed_from(*parts: object) -> int:
    """A stable 63-bit seed from identifiers (same parts → same seed, on any machine)."""
    text = "\x1f".join(str(p) for p in parts).encode()
    return int.from_bytes(hashlib.sha256(text).digest()[:8], "little") >> 1


def random_macro(rng: np.random.Generator, **fixed: float) -> Macro:
    eth = rng.dirichlet((0.5, 0.5, 0.5))
    values = dict(
        gender=float(rng.integers(0, 2)) * 0.9 + 0.05 + float(rng.uniform(-0.05, 0.05)),
        age=float(rng.uniform(0.45, 0.9)),
        african=float(eth[0]), asian=float(eth[1]), caucasian=float(eth[2]),
        muscle=0.5, weight=0.5,
    )
    values.update(fixed)
    return Macro(**values)


def random_face(model: FaceModel, seed: int, n_attributes: int = 6, scale: float = 0.5, **macro: float) -> Face:
    """A face with a random macro identity and ``n_attributes`` random edits, |β| ≤ ``scale``; with
    the photo appearance, its skin is a random photographed skin of its demographics (``skin_seed``)."""
    rng = np.random.default_rng(seed)
    names = model.base_attribute_names
    chosen = rng.choice(len(names), size=min(n_attributes, len(names)), replace=False)
    attributes = {names[i]: round(float(rng.uniform(-scale, scale)), 4) for i in sorted(chosen)}
    face = Face(random_macro(rng, **macro), float(rng.uniform(0.2, 0.8)), attributes)
    if model.appearance == "photo":
        face = replace(face, skin_seed=seed_from("skin", seed))
    return face
