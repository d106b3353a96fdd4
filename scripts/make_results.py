"""Regenerate docs/results.md and its figures: the paper's results grid, graded independently.

- 5 base faces (gender, age, ethnicity) × 8 types at the default strength, each result with the
  change the optimizer's scorers agreed on, the independent validator's change and rank
  (:mod:`crowdgen.validation`, never used by the search) and a map of how far each vertex moved;
- the same 8 types on one face with ``expression = "none"`` beside ``"resting"``;
- multi-impression examples (smart+hostile, friendly+silly, confident+humorous).

Usage: .venv/bin/python scripts/make_results.py [--budget 150] [--jobs 2]   (~10–15 minutes on 2 cores)
"""
from __future__ import annotations

import argparse
import io
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from joblib import Parallel, delayed  # noqa: E402
from PIL import Image, ImageDraw  # noqa: E402

from crowdgen.face import Face, Macro, load_face_model  # noqa: E402
from crowdgen.impression import IMPRESSION_TYPES  # noqa: E402
from crowdgen.render import frame_face  # noqa: E402
from crowdgen.synthesis import SynthesisConfig, synthesize  # noqa: E402
from crowdgen.validation import load_validator  # noqa: E402
from crowdgen.validation.records import RESOLUTION, Record, ranks, render_pair  # noqa: E402
from crowdgen.render import FaceRenderer  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
IMG = ROOT / "docs" / "img"
BASES = {
    "man, caucasian, 35": Macro(gender=1.0, age=0.6, african=0.0, asian=0.0, caucasian=1.0),
    "woman, asian, 30": Macro(gender=0.0, age=0.55, african=0.0, asian=1.0, caucasian=0.0),
    "man, african, 50": Macro(gender=1.0, age=0.75, african=1.0, asian=0.0, caucasian=0.0),
    "woman, mixed, 65": Macro(gender=0.0, age=0.85, african=0.2, asian=0.1, caucasian=0.7),
    "young man, asian/caucasian, 25": Macro(gender=1.0, age=0.5, african=0.0, asian=0.6, caucasian=0.4),
}
MULTI = ["smart+hostile", "friendly+silly", "confident+humorous"]
EXPRESSION_FACE = "woman, asian, 30"
#: colour scale of the displacement maps (millimetres)
MAX_MM = 6.0


def tile(image: np.ndarray, lines: list[str], width: int = 224) -> Image.Image:
    img = Image.fromarray(image).resize((width, width))
    canvas = Image.new("RGB", (width, width + 14 * len(lines) + 4), "white")
    canvas.paste(img, (0, 0))
    draw = ImageDraw.Draw(canvas)
    for i, line in enumerate(lines):
        draw.text((3, width + 2 + 14 * i), line, fill="black")
    return canvas


def grid(rows: list[list[Image.Image]]) -> Image.Image:
    w = max(t.width for r in rows for t in r)
    h = max(t.height for r in rows for t in r)
    out = Image.new("RGB", (w * max(len(r) for r in rows), h * len(rows)), "white")
    for i, row in enumerate(rows):
        for j, t in enumerate(row):
            out.paste(t, (j * w, i * h))
    return out


def displacement_map(model, before: np.ndarray, after: np.ndarray, framing, size: int = 224) -> np.ndarray:
    """Front view of the face, each skin vertex a dot coloured by how far it moved (mm, 0–MAX_MM)."""
    skin = model.part == 0
    xy = framing.project(before[skin], size)
    mm = np.linalg.norm(after[skin] - before[skin], axis=1) * 100.0  # decimetres → millimetres
    order = np.argsort(before[skin][:, 2])  # far vertices first, so the front ones stay on top
    fig = plt.figure(figsize=(size / 100, size / 100), dpi=100)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.scatter(xy[order, 0], xy[order, 1], c=mm[order], s=0.6, cmap="magma", vmin=0.0, vmax=MAX_MM, linewidths=0)
    ax.set_xlim(0, size)
    ax.set_ylim(size, 0)
    ax.set_facecolor("black")
    ax.axis("off")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", facecolor="black")
    plt.close(fig)
    return np.asarray(Image.open(buf).convert("RGB").resize((size, size)))


def run(macro: Macro, spec: str, seed: int, budget: int, expression: str = "resting"):
    import torch  # noqa: PLC0415 - one thread per worker process

    torch.set_num_threads(1)
    return synthesize(Face(macro), spec, seed=seed, expression=expression,
                      config=SynthesisConfig(max_iterations=budget))


class Grader:
    """Renders before / after as `crowdgen impressions validate` does and reads both with the validator."""

    def __init__(self, model):
        self.model = model
        self.validator = load_validator()
        self.renderer = FaceRenderer(model, RESOLUTION)

    def change(self, r) -> np.ndarray:
        record = Record(Path("-"), "-", np.asarray(r.details["theta_input"]), r.theta, r.expression, r.input_face,
                        r.impressions, {})
        before, after = render_pair(record, self.model, self.renderer)
        return self.validator.change([before], [after])[0]


def cell_lines(r, target_types, change) -> list[str]:
    rank = ranks(change[None])[0]
    lv = r.details["levels"]
    own = " ".join(f"{t[:5]} {lv[t]['change']:+.2f}/{lv[t]['needed']:.1f}" for t in target_types)
    val = " ".join(f"{t[:5]} {change[IMPRESSION_TYPES.index(t)]:+.2f} #{rank[IMPRESSION_TYPES.index(t)]}"
                   for t in target_types)
    return [f"own {own}{'' if r.reached else ' x'}", f"validator {val}", f"id {r.identity_distance:.2f}"]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--budget", type=int, default=SynthesisConfig().max_iterations)
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    IMG.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    model = load_face_model()
    grader = Grader(model)
    labels = list(BASES)
    tasks = [(labels[b], t, 100 * b + k, "resting") for b in range(len(labels)) for k, t in enumerate(IMPRESSION_TYPES)]
    e = labels.index(EXPRESSION_FACE)
    tasks += [(EXPRESSION_FACE, t, 100 * e + k, "none") for k, t in enumerate(IMPRESSION_TYPES)]
    tasks += [(labels[0], spec, 500 + i, "resting") for i, spec in enumerate(MULTI)]
    results = Parallel(n_jobs=args.jobs, verbose=5)(
        delayed(run)(BASES[label], spec, seed, args.budget, mode) for label, spec, seed, mode in tasks)
    by_task = {(label, spec, mode): r for (label, spec, _, mode), r in zip(tasks, results)}
    md = ["# Results", "",
          f"Regenerated by `scripts/make_results.py --budget {args.budget}` at the default settings "
          "(strength `clear`: +1.5 SD of the photographed population; λ = 0.5; resting expression on).", "",
          "Under each face: **own** is the change the optimizer's scorers agreed on over the level asked for "
          "(population SD; `x`: not reached), **validator** the change the independent validator reads from "
          "the renders (validator SD) with the target's rank among the 8 types (#1 = the largest change), and "
          "the identity distance. Below each face, how far each vertex moved (black 0, white "
          f"≥ {MAX_MM:g} mm, expression included).", ""]

    # 1. grid: base faces × 8 types, with displacement maps
    rows, table, changes, firsts = [], [], [], []
    for label in labels:
        face = Face(BASES[label])
        faces_row, maps_row, cells = [], [], []
        for t in IMPRESSION_TYPES:
            r = by_task[(label, t, "resting")]
            ch = grader.change(r)
            changes.append(ch[IMPRESSION_TYPES.index(t)])
            firsts.append(ranks(ch[None])[0][IMPRESSION_TYPES.index(t)] == 1)
            faces_row.append(tile(r.renders["front"], [t] + cell_lines(r, [t], ch)))
            v0 = model.decode_geometry(np.asarray(r.details["theta_input"]))
            framing = frame_face(model, v0, appearance=r.appearance)
            maps_row.append(tile(displacement_map(model, v0, r.shown_vertices, framing), [f"{t}: displacement"]))
            lv = r.details["levels"][t]
            cells.append(f"{lv['change']:+.2f} / {ch[IMPRESSION_TYPES.index(t)]:+.2f} "
                         f"#{ranks(ch[None])[0][IMPRESSION_TYPES.index(t)]}")
        first = by_task[(label, IMPRESSION_TYPES[0], "resting")]
        rows += [[tile(first.renders["input_front"], [label, "input"])] + faces_row,
                 [tile(np.zeros((224, 224, 3), np.uint8), ["displacement", f"0 - {MAX_MM:g} mm"])] + maps_row]
        table.append((label, cells))
        del face
    grid(rows).save(IMG / "results_grid.png")
    md += ["## Base faces × 8 impression types", "", "![results grid](img/results_grid.png)", "",
           "Target change: the optimizer's agreed change (population SD) / the validator's (validator SD), "
           "and the validator's rank of the target among the 8 types:", "",
           "| base face | " + " | ".join(IMPRESSION_TYPES) + " |", "|---|" + "---|" * len(IMPRESSION_TYPES)]
    md += [f"| {label} | " + " | ".join(cells) + " |" for label, cells in table]
    md += ["", f"Validator: the target's change ranks first of the 8 in {int(np.sum(firsts))}/{len(firsts)} runs; "
               f"mean target change {np.mean(changes):+.2f} validator SD; the target rose in "
               f"{int(np.sum(np.array(changes) > 0))}/{len(changes)}. These 5 faces were not used for tuning, "
               "but they are only 40 runs: `benchmarks/bench_impressions.py` reports 48+ runs per mode "
               "(docs/performance.md).", ""]

    # 2. expression none vs resting
    tiles_r, tiles_n, lines = [], [], []
    for t in IMPRESSION_TYPES:
        for mode, tiles in (("resting", tiles_r), ("none", tiles_n)):
            r = by_task[(EXPRESSION_FACE, t, mode)]
            ch = grader.change(r)
            tiles.append(tile(r.renders["front"], [f"{t}, {mode}"] + cell_lines(r, [t], ch)))
        rr, rn = by_task[(EXPRESSION_FACE, t, "resting")], by_task[(EXPRESSION_FACE, t, "none")]
        lines.append(f"| {t} | {rr.details['levels'][t]['change']:+.2f} | {rn.details['levels'][t]['change']:+.2f} | "
                     f"{', '.join(f'{k} {v:.2f}' for k, v in rr.expression.items()) or '—'} |")
    grid([tiles_r, tiles_n]).save(IMG / "results_expression.png")
    md += [f"## Resting expression on and off ({EXPRESSION_FACE})", "", "![expression](img/results_expression.png)", "",
           "Top row `expression = \"resting\"` (default), bottom row `\"none\"` (identity edits only), same seeds.", "",
           "| target | agreed change, resting | agreed change, none | resting expression chosen |", "|---|---|---|---|",
           *lines, ""]

    # 3. multi-impression
    tiles, lines = [], []
    for spec in MULTI:
        r = by_task[(labels[0], spec, "resting")]
        types = spec.split("+")
        ch = grader.change(r)
        tiles.append(tile(r.renders["front"], [spec] + cell_lines(r, types, ch)))
        lv = r.details["levels"]
        lines.append(f"| {spec} | " + ", ".join(f"{t} {lv[t]['change']:+.2f}/{lv[t]['needed']:.1f}" for t in types)
                     + " | " + ", ".join(f"{t} {ch[IMPRESSION_TYPES.index(t)]:+.2f}" for t in types)
                     + f" | {'yes' if r.reached else 'no'} | {r.identity_distance:.2f} |")
    grid([tiles]).save(IMG / "results_multi.png")
    md += ["## Multi-impression targets (man, caucasian, 35)", "", "![multi](img/results_multi.png)", "",
           "| targets | agreed change / level (SD) | validator change | reached | identity distance |",
           "|---|---|---|---|---|", *lines, "",
           f"Total time: {time.perf_counter() - t0:.0f} s ({args.jobs} processes).", ""]
    (ROOT / "docs" / "results.md").write_text("\n".join(md))
    print("wrote docs/results.md")


if __name__ == "__main__":
    main()
