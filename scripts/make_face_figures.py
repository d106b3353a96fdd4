"""Figures for docs/face_model.md: regions, base faces, attribute edits, the named photo directions.

Usage: python scripts/make_face_figures.py [--only photo_directions …]  (writes docs/img/*.png)
"""
from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from crowdgen.face import REGIONS, Face, Macro, load_face_model
from crowdgen.face.catalogue import PHOTO_DIRECTIONS
from crowdgen.face.model import appearance_for
from crowdgen.render import FaceRenderer, frame_face

OUT = Path(__file__).resolve().parents[1] / "docs" / "img"
REGION_COLOURS = np.array([
    (0.90, 0.30, 0.30), (0.95, 0.65, 0.20), (0.95, 0.90, 0.30), (0.40, 0.80, 0.35),
    (0.30, 0.75, 0.85), (0.35, 0.45, 0.90), (0.70, 0.40, 0.85), (0.75, 0.75, 0.75),
])


def label(image: np.ndarray, text: str) -> Image.Image:
    img = Image.fromarray(image)
    canvas = Image.new("RGB", (img.width, img.height + 16), "white")
    canvas.paste(img, (0, 16))
    ImageDraw.Draw(canvas).text((3, 2), text, fill="black")
    return canvas


def sheet(tiles: list[Image.Image], columns: int) -> Image.Image:
    w, h = tiles[0].size
    rows = (len(tiles) + columns - 1) // columns
    out = Image.new("RGB", (w * columns, h * rows), "white")
    for i, tile in enumerate(tiles):
        out.paste(tile, ((i % columns) * w, (i // columns) * h))
    return out


FIGURES = ("regions", "base_faces", "attributes", "photo_directions")


def photo_direction_sheet(model, renderer) -> Image.Image:
    """Each named photo direction at β = −1, 0, +1 on a woman and a man of 40 (the beard on the man only)."""
    people = [Face(Macro(gender=g, age=0.6, african=0.1, asian=0.1, caucasian=0.8), 0.4) for g in (0.05, 0.95)]
    tiles = []
    for name in PHOTO_DIRECTIONS:
        for person in people:
            framing = frame_face(model, model.geometry(person), appearance=appearance_for(person))
            for beta in (-1.0, 0.0, 1.0):
                if name == "beard" and person.macro.gender < 0.5:
                    tiles.append(label(np.full((256, 256, 3), 255, np.uint8), "(men only)"))
                    continue
                end = "more" if beta > 0 else "less"
                face = replace(person, attributes={f"tex-photo-{name}-{end}": abs(beta)} if beta else {})
                img = renderer.render(model.geometry(face), model.texture(face), framing=framing).image
                tiles.append(label(img, f"{name} {beta:+.0f}" if beta else f"{name}: as drawn"))
    return sheet(tiles, 6)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=FIGURES, default=FIGURES)
    only = set(ap.parse_args().only)
    OUT.mkdir(parents=True, exist_ok=True)
    model = load_face_model()
    renderer = FaceRenderer(model, 256)
    if "photo_directions" in only:
        photo_direction_sheet(model, renderer).save(OUT / "photo_directions.png")
    if "regions" in only:
        regions_sheet(model).save(OUT / "regions.png")
    if "base_faces" in only:
        base_faces_sheet(model, renderer).save(OUT / "base_faces.png")
    if "attributes" in only:
        attributes_sheet(model, renderer).save(OUT / "attributes.png")
    print("wrote", *sorted(f"{name}.png" for name in only))


def regions_sheet(model) -> Image.Image:
    bare = FaceRenderer(model, 256, realism=False)  # the region map is drawn on the bare head
    base = Face(Macro(gender=0.5, age=0.5))
    v = model.geometry(base)
    region_texture = REGION_COLOURS[model.texel_map.region]
    tiles = [label(bare.render(v, region_texture, view=view).image, view)
             for view in ("front", "three_quarter", "profile")]
    legend = Image.new("RGB", (256, 272), "white")
    draw = ImageDraw.Draw(legend)
    for i, name in enumerate(REGIONS):
        draw.rectangle((10, 20 + 28 * i, 30, 40 + 28 * i), fill=tuple(int(255 * c) for c in REGION_COLOURS[i]))
        count = int((model.region == i).sum())
        draw.text((40, 24 + 28 * i), f"{name} ({count} vertices)", fill="black")
    return sheet(tiles + [legend], 4)


def base_faces_sheet(model, renderer) -> Image.Image:
    faces = []
    for g in (0.0, 1.0):
        for eth, name in (((1, 0, 0), "african"), ((0, 1, 0), "asian"), ((0, 0, 1), "caucasian")):
            for age in (0.5, 0.9):
                macro = Macro(gender=g, age=age, african=eth[0], asian=eth[1], caucasian=eth[2])
                face = Face(macro)
                v = model.geometry(face)
                img = renderer.render(v, model.texture(face), framing=frame_face(model, v, face=face)).image
                faces.append(label(img, f"{'male' if g else 'female'} {name} {macro.age_years:.0f}y"))
    return sheet(faces, 6)


def attributes_sheet(model, renderer) -> Image.Image:
    edits = ["mouth-angles-up", "mouth-angles-down", "eyebrows-angle-down", "nose-point-up",
             "chin-width-incr", "eyes-scale-incr", "tex-beard-shadow-more", "tex-lip-tint-more"]
    base = Face(Macro(gender=0.8, age=0.6, african=0.1, asian=0.2, caucasian=0.7))
    v0, t0 = model.geometry(base), model.texture(base)
    framing = frame_face(model, v0, face=base)
    tiles = [label(renderer.render(v0, t0, framing=framing).image, "base")]
    for name in edits:
        face = Face(base.macro, attributes={name: 1.0})
        img = renderer.render(model.geometry(face), model.texture(face), framing=framing).image
        tiles.append(label(img, f"{model.attribute(name).label} (beta=1)"))
    return sheet(tiles, 5)


if __name__ == "__main__":
    main()
