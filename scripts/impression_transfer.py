#!/usr/bin/env python
"""Acceptance of render realism: do the photo-trained impression models read the CG heads?

    python scripts/impression_transfer.py                 # measure, write docs/img sheets + the docs table
    python scripts/impression_transfer.py --json out.json --no-docs
    PYTHONPATH=<old checkout> python scripts/impression_transfer.py --legacy --json before.json --no-docs

On six base heads (women and men × African-, Asian- and European-weighted
ethnicity mixes, age 38, mid skin tone) it measures, with the shipped OMI model:

* the predicted OMI gender gap men − women (target ≥ 30 points) and predicted age
  against the macro age over a 20–77 year sweep of the same person (jitter-averaged;
  Pearson r, target ≥ 0.7);
* how many heads lie inside the photo population: descriptor distance to the
  nearest OMI training face below the 99th percentile of the training faces' own
  nearest-neighbour distances;
* the score noise under nuisance changes (random ±1.5 px camera shifts, ±3° light
  turns, ±2 % light level), for one render and jitter-averaged (FaceEvaluator's
  pattern), as the SD of Cp = 1 − p_cg (CG-relative probability, what the cost uses);
* edit responses: the change of p_cg per edit and head, counted as a success when it
  has the expected sign and exceeds twice the jitter-averaged noise floor; and the
  edits that move scores against what a person would expect.

``--legacy`` uses only the APIs of the renderer before realism (commit 582c349), so the
"before" numbers come from the same protocol. The table goes into
``docs/impressions.md`` under "Render realism and impression transfer" (the section is
replaced; other sections are kept); contact sheets go to ``docs/img/realism_*.png``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path and not any("crowdgen" in p for p in sys.path[:1]):
    sys.path.append(str(ROOT))

from crowdgen.face import Face, Macro, load_face_model  # noqa: E402
from crowdgen.impression import IMPRESSION_TYPES, extract_features, load_default_model  # noqa: E402
from crowdgen.impression.calibration import load_calibration  # noqa: E402
from crowdgen.impression.ensemble import load_ensemble  # noqa: E402
from crowdgen.render import FaceRenderer, frame_face  # noqa: E402
from crowdgen.synthesis.evaluator import jittered_light  # noqa: E402

try:
    from crowdgen.face.model import appearance_for  # noqa: E402
except ImportError:  # --legacy on a checkout from before appearances
    appearance_for = None

OMI_DIR = ROOT.parent / "shared" / "data" / "omi"
DOC = ROOT / "docs" / "impressions.md"
IMG = ROOT / "docs" / "img"
SECTION = "## Render realism and impression transfer"
MIXES = {"African mix": (0.7, 0.15, 0.15), "Asian mix": (0.15, 0.7, 0.15), "European mix": (0.15, 0.15, 0.7)}
BASE_AGE = 0.6  # 38 years
AGE_SWEEP = (0.4, 0.5, 0.6, 0.7, 0.8, 0.9)  # 20, 25, 38, 51, 64, 77 years
JITTER = 4  # renders per jitter-averaged evaluation
#: The jitter pattern this acceptance was measured with: (dx, dy) camera shifts in pixels, the key
#: light turned (degrees about the vertical and horizontal axes) and its intensity factor.
JITTER_PATTERN = (
    (0.0, 0.0, 0.0, 0.0, 1.00),
    (1.0, -0.5, 4.0, 0.0, 0.97),
    (-0.5, 1.5, -4.0, 3.0, 1.03),
    (-1.5, -1.0, 0.0, -3.0, 1.00),
    (0.5, 2.0, 3.0, -2.0, 0.98),
    (2.0, 0.5, -3.0, 2.0, 1.02),
    (-2.0, 0.0, 2.0, 4.0, 0.99),
    (0.0, -2.0, -2.0, -4.0, 1.01),
)
NUISANCE_DRAWS = 5

#: Edits with the impressions a person would expect them to raise (+) or lower (−).
#: (name, attributes or "expr:<expression>", {type: expected sign}, what a person sees)
EDITS = [
    ("mouth corners up", {"mouth-angles-up": 1.0}, {"friendly": +1, "hostile": -1}, "a slight smile"),
    ("inner brows lowered", {"eyebrows-angle-down": 0.7, "eyebrows-trans-down": 0.7}, {"hostile": +1},
     "a V-shaped, lowered brow"),
    ("smile expression", "expr:smile", {"friendly": +1, "humorous": +1}, "a smile (MakeHuman expression units)"),
    ("brows level", {"eyebrows-angle-up": 1.0}, {"smart": +1}, "calm, level brows"),
    ("surprise expression", "expr:surprise", {"silly": +1}, "raised brows, wide eyes, open mouth"),
    ("eyes wide open", {"eyes-height2-incr": 1.0}, {"confident": +1}, "an alert, open gaze"),
    ("strong jaw", {"chin-width-incr": 1.0}, {"confident": +1, "hostile": +1}, "a wider chin and jaw"),
    ("weak chin", {"chin-height-decr": 1.0}, {"unconfident": +1}, "a short, receding chin"),
    ("brows lowered", {"eyebrows-trans-down": 1.0}, {"boring": +1, "hostile": +1}, "heavy, low brows"),
    # checks of what a person would expect, not used as acceptance edits
    ("mouth corners down", {"mouth-angles-down": 1.0}, {"friendly": -1, "hostile": +1}, "a downturned mouth"),
    ("brows raised", {"eyebrows-trans-up": 1.0}, {"hostile": -1}, "raised brows"),
    ("frown expression", "expr:frown", {"hostile": +1, "friendly": -1}, "a frown"),
    ("sad expression", "expr:sad", {"unconfident": +1, "friendly": -1}, "sad inner brows, mouth down"),
    ("bigger eyes", {"eyes-scale-incr": 0.7}, {"friendly": +1, "hostile": -1}, "larger eyes (baby face)"),
    ("fuller lips", {"mouth-lowerlip-volume-incr": 0.7, "mouth-upperlip-volume-incr": 0.7}, {"friendly": +1},
     "fuller lips"),
    ("wider mouth", {"mouth-scale-horiz-incr": 1.0}, {"friendly": 0, "humorous": 0}, "a wider mouth, no smile"),
    ("wider nose", {"nose-scale-horiz-incr": 1.0}, {"friendly": 0, "humorous": 0}, "a wider nose"),
    ("longer chin", {"chin-height-incr": 1.0}, {"friendly": 0, "humorous": 0}, "a longer chin, no smile"),
]
ACCEPTANCE = ("mouth corners up", "inner brows lowered", "smile expression", "brows level", "surprise expression",
              "eyes wide open", "strong jaw", "weak chin")
REQUIRED_TYPES = ("smart", "silly", "confident", "unconfident")


def face_arrays(model, face: Face, photo: bool):
    """(vertices, texture) of a base head: MakeHuman's macro and attributes, plus with ``photo``
    the photographic demographic offset that synthesis starts from (crowdgen.synthesis.api.face_theta)."""
    v, t = model.geometry(face), model.texture(face)
    if photo:
        from crowdgen.synthesis.api import demographic_offset  # noqa: PLC0415

        off = demographic_offset(model, face)
        zero = np.zeros_like(off)
        v = v + model.decode_geometry(off) - model.decode_geometry(zero)
        t = t + model.decode_texture(off) - model.decode_texture(zero)
    return v, t


def shifted(framing, dx: float, dy: float, resolution: int):
    scale = 2.0 * framing.half_size / resolution
    return dataclasses.replace(framing, centre=framing.centre + np.array([-dx * scale, dy * scale]))


class Probe:
    """Renders and scores faces the same way in the realistic and the legacy pipeline."""

    def __init__(self, legacy: bool, resolution: int = 224, photo: bool = False):
        self.legacy = legacy
        self.photo = photo and not legacy  # add the photographic demographic offset (the product's start faces)
        self.model = load_face_model()
        self.imp = load_default_model()
        self.cal = load_calibration()
        self.renderer = FaceRenderer(self.model, resolution)
        self.res = resolution
        self.pattern = JITTER_PATTERN
        self.renders = 0
        self.render_s = 0.0
        self.feature_s = 0.0

    def framing(self, face: Face, vertices, seed: int | None = None):
        if self.legacy:
            return frame_face(self.model, vertices)
        return frame_face(self.model, vertices, appearance=appearance_for(face, seed))

    def arrays(self, face: Face, edit=None):
        v, t = face_arrays(self.model, face, self.photo)
        if isinstance(edit, str) and edit.startswith("expr:"):
            from crowdgen.face.expressions import expression_delta  # noqa: PLC0415

            v = v + expression_delta(self.model, edit[5:], face.macro)
        elif edit:
            v, t = face_arrays(self.model, dataclasses.replace(face, attributes={**face.attributes, **edit}), self.photo)
        return v, t

    def images(self, v, t, framing, shots):
        """RenderResults for shots (dx, dy, sh-or-None)."""
        t0 = time.perf_counter()
        if hasattr(self.renderer, "render_many"):
            out = self.renderer.render_many(v, t, shots, framing=framing)
        else:
            out = [self.renderer.render(v, t, framing=shifted(framing, dx, dy, self.res), sh=sh) for dx, dy, sh in shots]
        self.render_s += time.perf_counter() - t0
        self.renders += len(shots)
        return out

    def features(self, results) -> np.ndarray:
        t0 = time.perf_counter()
        vec = np.mean([extract_features(r.image, landmarks68=r.landmarks).vector for r in results], axis=0)
        self.feature_s += time.perf_counter() - t0
        return vec

    def evaluate(self, v, t, framing, k: int = 1, offset=(0.0, 0.0, 0.0, 0.0, 1.0)) -> np.ndarray:
        """Mean feature vector over the first k shots of the jitter pattern, all moved by ``offset``."""
        base = self.renderer.sh
        ox, oy, oa, ob, og = offset
        shots = []
        for dx, dy, a, b, g in self.pattern[:k]:
            sh = None if (a, b, g, oa, ob, og) == (0, 0, 1, 0, 0, 1) else jittered_light(base, a + oa, b + ob, g * og)
            shots.append((dx + ox, dy + oy, sh))
        return self.features(self.images(v, t, framing, shots))

    def scores(self, x: np.ndarray) -> dict:
        s = np.asarray(self.imp.type_scores(x[None]))[0]
        attrs = self.imp.predict_attributes(x[None])
        return {"type_scores": s, "p_cg": self.cal.probabilities(s), "p_photo": 1 / (1 + np.exp(-s)),
                "gender": float(np.asarray(attrs["gender"])[0]), "age": float(np.asarray(attrs["age"])[0]),
                "descriptor": x[:128]}


def omi_threshold() -> tuple[np.ndarray, float, np.ndarray]:
    from crowdgen.impression.train import load_dataset  # noqa: PLC0415

    ds = load_dataset(OMI_DIR)
    desc = ds.X[:, :128]
    d = np.linalg.norm(desc[:, None] - desc[None], axis=2)
    np.fill_diagonal(d, np.inf)
    nn = d.min(axis=1)
    return desc, float(np.percentile(nn, 99)), nn


def base_heads() -> list[tuple[str, Face]]:
    heads = []
    for gender, gname in ((0.0, "woman"), (1.0, "man")):
        for mix, (af, asn, ca) in MIXES.items():
            heads.append((f"{gname}, {mix}", Face(Macro(gender=gender, age=BASE_AGE, african=af, asian=asn, caucasian=ca))))
    return heads


def measure(legacy: bool, jitter: int, quick: bool = False, photo: bool = False) -> dict:
    probe = Probe(legacy, photo=photo)
    k = 1 if legacy or len(probe.pattern) == 1 else jitter
    heads = base_heads()
    omi_desc, threshold, _ = omi_threshold()
    rng = np.random.default_rng(0)
    out = {"legacy": legacy, "photo_demographics": probe.photo, "jitter": k, "heads": [], "threshold": threshold}
    images = []
    for label, face in heads:
        v, t = probe.arrays(face)
        fr = probe.framing(face, v)
        x1 = probe.evaluate(v, t, fr, 1)
        xk = probe.evaluate(v, t, fr, k)
        s1, sk = probe.scores(x1), probe.scores(xk)
        images.append(probe.images(v, t, fr, [(0.0, 0.0, None)])[0].image)
        nn = float(np.linalg.norm(omi_desc - s1["descriptor"], axis=1).min())
        # noise: nuisance draws for one render and for the jitter-averaged evaluation
        draws = [(rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3), rng.uniform(-3, 3),
                  rng.uniform(0.98, 1.02)) for _ in range(2 if quick else NUISANCE_DRAWS)]
        cp1 = np.array([1 - probe.scores(probe.evaluate(v, t, fr, 1, d))["p_cg"] for d in draws])
        cpk = np.array([1 - probe.scores(probe.evaluate(v, t, fr, k, d))["p_cg"] for d in draws])
        cp2 = np.array([1 - probe.scores(probe.evaluate(v, t, fr, min(k, 2), d))["p_cg"] for d in draws])
        # the same person at each age: its appearance draws (hair style and colour, brows, iris) stay,
        # what follows the age (greying, brows, skin cues, men's balding) changes
        ages, ages_single = [], []
        seed = None if legacy else appearance_for(face).seed
        for a in (AGE_SWEEP[::2] if quick else AGE_SWEEP):
            fa = dataclasses.replace(face, macro=dataclasses.replace(face.macro, age=a))
            va, ta = probe.arrays(fa)
            fra = probe.framing(fa, va, seed=seed)
            ages.append((fa.macro.age_years, probe.scores(probe.evaluate(va, ta, fra, k))["age"]))
            ages_single.append((fa.macro.age_years, probe.scores(probe.evaluate(va, ta, fra, 1))["age"]))
        edits = {}
        for name, edit, _, _ in EDITS:
            if quick and name not in ACCEPTANCE:
                continue
            ve, te = probe.arrays(face, edit)
            se = probe.scores(probe.evaluate(ve, te, fr, k))
            edits[name] = (se["p_cg"] - sk["p_cg"]).tolist()
        out["heads"].append({
            "label": label, "gender_true": face.macro.gender, "gender": s1["gender"], "age": s1["age"],
            "age_years": face.macro.age_years, "nn_distance": nn, "inside": nn < threshold,
            "p_cg": sk["p_cg"].tolist(), "p_photo": s1["p_photo"].tolist(),
            "noise_single": cp1.std(axis=0, ddof=1).tolist(), "noise_jitter": cpk.std(axis=0, ddof=1).tolist(),
            "noise_jitter2": cp2.std(axis=0, ddof=1).tolist(),
            "age_sweep": ages, "age_sweep_single": ages_single, "edits": edits,
        })
    out["timing"] = {"renders": probe.renders, "render_ms": 1000 * probe.render_s / max(probe.renders, 1),
                     "features_ms": 1000 * probe.feature_s / max(probe.renders, 1)}
    out["images"] = images
    return out


def summarise(res: dict) -> dict:
    h = res["heads"]
    men = [x["gender"] for x in h if x["gender_true"] > 0.5]
    women = [x["gender"] for x in h if x["gender_true"] < 0.5]
    sweep = np.array([a for x in h for a in x["age_sweep"]])
    # within-head r: each head's sweep centred on its own means (OMI's adult men are rated 8 years
    # older than its women, so the model's age level differs between heads of the same macro age)
    centred = np.concatenate([np.asarray(x["age_sweep"]) - np.asarray(x["age_sweep"]).mean(axis=0) for x in h])
    per_head = [float(np.corrcoef(np.asarray(x["age_sweep"]).T)[0, 1]) for x in h]
    noise1 = np.array([x["noise_single"] for x in h])
    noisek = np.array([x["noise_jitter"] for x in h])
    noise2 = np.array([x.get("noise_jitter2", x["noise_single"]) for x in h])
    return {
        "gender_gap": float(np.mean(men) - np.mean(women)),
        "gender_men": float(np.mean(men)), "gender_women": float(np.mean(women)),
        "age_r": float(np.corrcoef(sweep[:, 0], sweep[:, 1])[0, 1]),
        "age_r_single": (float(np.corrcoef(*np.array([a for x in h for a in x["age_sweep_single"]]).T)[0, 1])
                         if all("age_sweep_single" in x for x in h) else None),
        "age_r_within": float(np.corrcoef(centred[:, 0], centred[:, 1])[0, 1]),
        "age_r_heads": per_head,
        "age_r_head_min": float(min(per_head)),
        "age_pred_levels": [float(np.mean(np.asarray(x["age_sweep"])[:, 1])) for x in h],
        "age_pred_range": (float(sweep[:, 1].min()), float(sweep[:, 1].max())),
        "age_pred_base": float(np.mean([x["age"] for x in h])),
        "inside": int(sum(x["inside"] for x in h)), "n": len(h),
        "nn": [x["nn_distance"] for x in h],
        "noise_single_mean": float(noise1.mean()), "noise_single_max": float(noise1.mean(axis=0).max()),
        "noise_jitter_mean": float(noisek.mean()), "noise_jitter_max": float(noisek.mean(axis=0).max()),
        "noise_jitter2_mean": float(noise2.mean()), "noise_jitter2_max": float(noise2.mean(axis=0).max()),
        "noise_floor": noisek.mean(axis=0),
        "friendly_photo": float(np.mean([x["p_photo"][IMPRESSION_TYPES.index("friendly")] for x in h])),
    }


def edit_table(res: dict, floor: np.ndarray) -> list[dict]:
    rows = []
    for name, edit, expect, what in EDITS:
        deltas = [x["edits"].get(name) for x in res["heads"]]
        if any(d is None for d in deltas):
            continue
        d = np.array(deltas)  # (heads, 8) change of p_cg
        for typ, sign in expect.items():
            i = IMPRESSION_TYPES.index(typ)
            med = float(np.median(d[:, i]))
            if sign == 0:
                ok = int((np.abs(d[:, i]) <= 2 * floor[i]).sum())
            else:
                ok = int(((np.sign(d[:, i]) == sign) & (np.abs(d[:, i]) > 2 * floor[i])).sum())
            rows.append({"edit": name, "what": what, "type": typ, "expected": sign, "median": med,
                         "ok": ok, "n": len(d), "acceptance": name in ACCEPTANCE})
    return rows


def contact_sheet(images, labels, path: Path, title: str) -> None:
    from PIL import Image, ImageDraw  # noqa: PLC0415

    w, h = images[0].shape[1], images[0].shape[0]
    sheet = Image.new("RGB", (w * len(images), h + 32), "white")
    draw = ImageDraw.Draw(sheet)
    draw.text((4, 2), title, fill="black")
    for i, (img, label) in enumerate(zip(images, labels)):
        sheet.paste(Image.fromarray(img), (i * w, 32))
        draw.text((i * w + 4, 18), label, fill="black")
    sheet.save(path)


def sheet_images(legacy: bool, resolution: int = 256, photo: bool = False):
    model = load_face_model()
    with FaceRenderer(model, resolution) as renderer:
        out = []
        for _, face in base_heads():
            v, t = face_arrays(model, face, photo and not legacy)
            fr = frame_face(model, v) if legacy else frame_face(model, v, face=face)
            out.append(renderer.render(v, t, framing=fr).image)
    return out


def age_sheet(path: Path, resolution: int = 192) -> None:
    """The European-mix woman and man at each age of the sweep, as the sweep renders them."""
    from PIL import Image  # noqa: PLC0415

    model = load_face_model()
    heads = [h for h in base_heads() if h[0].endswith("European mix")]
    rows = []
    with FaceRenderer(model, resolution) as renderer:
        for _, face in heads:
            seed = appearance_for(face).seed
            row = []
            for a in AGE_SWEEP:
                fa = dataclasses.replace(face, macro=dataclasses.replace(face.macro, age=a))
                v, t = face_arrays(model, fa, True)
                row.append(renderer.render(v, t, framing=frame_face(model, v, appearance=appearance_for(fa, seed))).image)
            rows.append(np.concatenate(row, axis=1))
    Image.fromarray(np.concatenate(rows, axis=0)).save(path)


def markdown(after: dict, before: dict | None, cost: dict, diag: dict | None = None,
             macro: dict | None = None) -> str:
    sa = summarise(after)
    sb = summarise(before) if before else None
    sm = summarise(macro) if macro else None
    floor = sa["noise_floor"]
    rows = edit_table(after, floor)

    def col(key, fmt, sb_=sb):
        return (fmt.format(sb_[key]) if sb_ else "—", fmt.format(sm[key]) if sm else "—", fmt.format(sa[key]))

    lines = [SECTION, "",
             "`python scripts/impression_transfer.py` regenerates this section and the sheets below "
             "(shipped OMI model; six base heads: women and men × African-, Asian- and European-weighted "
             f"mixes, {Macro(age=BASE_AGE).age_years:.0f} years, 224 px renders with mesh landmarks). "
             "*Before*: the bare renderer of commit 582c349 (its landmarks and CG calibration); "
             "*after*: hair, brow strips, skin detail, age folds and fine lines, iris and catchlight, occlusion and specular "
             "(`crowdgen.render.realism`), refitted landmarks and calibration. *After, photo demographics*: "
             "the same renderer on the faces synthesis starts from, MakeHuman's macro θ plus the photographic "
             "demographic offset of their gender, age and ethnicity (`ImpressionPriors.demographic_offset`: the "
             "reconstructed OMI faces' shape offsets regressed on their ratings; geometry only). The edit "
             "table and the noise figures are measured on these.", "",
             "![before](img/realism_before.png)", "", "![after, macro only](img/realism_macro_only.png)", "",
             "![after](img/realism_after.png)", "",
             "The age sweep (European-mix woman and man, photo demographics, "
             + ", ".join(f"{Macro(age=a).age_years:.0f}" for a in AGE_SWEEP) + " years; the same person at each age):", "",
             "![age sweep](img/realism_age_sweep.png)", "",
             "| measure | target | before | after, macro only | after, photo demographics |", "|---|---|---|---|---|"]
    g = col("gender_gap", "{:.1f}")
    men_women = (f" ({sm['gender_men']:.0f} vs {sm['gender_women']:.0f})" if sm else "")
    lines.append(f"| predicted OMI gender, men − women (points) | ≥ 30 | {g[0]} | {g[1]}{men_women} | {g[2]} "
                 f"({sa['gender_men']:.0f} vs {sa['gender_women']:.0f}) |")
    ap_ = col("age_r", "{:.2f}")
    single = "" if sa.get("age_r_single") is None else f"; one render {sa['age_r_single']:.2f}"
    lines.append(f"| predicted age vs macro age, r over 20–77 y, 6 heads × 6 ages pooled (the same person at each age, "
                 f"jitter-averaged{'' if sb is None else '; before: one render'}) | ≥ 0.7 | {ap_[0]} | {ap_[1]} | "
                 f"{ap_[2]} (predicted {sa['age_pred_range'][0]:.0f}–{sa['age_pred_range'][1]:.0f} y{single}) |")
    a = col("age_r_head_min", "{:.2f}")
    heads_r = ", ".join(f"{r:.2f}" for r in sa["age_r_heads"])
    lines.append(f"| the same, each head's sweep alone: lowest r of the six | — | {a[0]} | {a[1]} | {a[2]} "
                 f"(per head {heads_r}) |")
    aw = col("age_r_within", "{:.2f}")
    lines.append(f"| the same, the six sweeps each centred on its head's mean, pooled | — | {aw[0]} | {aw[1]} | {aw[2]} |")
    ins = [f"{x['inside']}/{x['n']}" if x else "—" for x in (sb, sm)]
    lines.append(f"| heads inside the photo population (NN distance < {after['threshold']:.3f}) | ≥ 5/6 | {ins[0]} | "
                 f"{ins[1]} | {sa['inside']}/{sa['n']} (distances {', '.join(f'{d:.2f}' for d in sa['nn'])}) |")
    n1 = col("noise_single_mean", "{:.3f}")
    nk = col("noise_jitter_mean", "{:.3f}")
    lines.append(f"| score noise, SD of Cp (mean over types and heads), one render | — | {n1[0]} | {n1[1]} | {n1[2]} "
                 f"(worst type {sa['noise_single_max']:.3f}) |")
    lines.append(f"| score noise, jitter-averaged (2 renders) | — | — | — | {sa['noise_jitter2_mean']:.3f} "
                 f"(worst type {sa['noise_jitter2_max']:.3f}) |")
    lines.append(f"| score noise, jitter-averaged ({after['jitter']} renders) | ≤ 0.05 | — | {nk[1]} | {nk[2]} "
                 f"(worst type {sa['noise_jitter_max']:.3f}) |")
    fp = col("friendly_photo", "{:.3f}")
    lines.append(f"| photo-relative friendly, mean p | — | {fp[0]} | {fp[1]} | {fp[2]} |")
    lines += ["", "Edit responses: median change of the CG-relative probability p_cg over the six heads, and on "
              "how many heads the change has the expected sign and exceeds twice the jitter-averaged noise "
              "floor of that type (for \"0\" rows: stays within it). Acceptance edits first.", "",
              "| edit (what a person sees) | type | expected | median Δp | heads |", "|---|---|---|---|---|"]
    for r in rows:
        sign = {1: "up", -1: "down", 0: "no change"}[r["expected"]]
        mark = "" if r["acceptance"] else " ·"
        lines.append(f"| {r['edit']} ({r['what']}){mark} | {r['type']} | {sign} | {r['median']:+.3f} | "
                     f"{r['ok']}/{r['n']} |")
    wrong = [r for r in rows if r["ok"] < 5]
    lines += ["", "Rows marked · are checks, not acceptance edits. Edits that still move scores the wrong way "
              "(or do not move them) on more than one head: " +
              ("; ".join(f"{r['edit']} → {r['type']} ({r['median']:+.3f}, {r['ok']}/{r['n']})" for r in wrong)
               if wrong else "none") + "."]
    covered = {t: any(r["acceptance"] and r["type"] == t and r["expected"] > 0 and r["ok"] >= 5 for r in rows)
               for t in REQUIRED_TYPES}
    lines += ["", "Types raised by at least one acceptance edit on ≥ 5/6 heads: " +
              ", ".join(f"{t} {'yes' if ok else 'NO'}" for t, ok in covered.items()) + "."]
    if diag:
        ph, sw = diag["photo"], np.array(diag["swap"])
        shape_effect = float(np.mean(np.abs(sw[:, 2] - sw[:, 1])))
        lines += ["", "Where the model reads gender (why MakeHuman's macro alone falls short of 30): on OMI photographs "
                  f"({diag['photo_n']['women']} women, {diag['photo_n']['men']} men) painting everything but the "
                  f"inner face grey (no hair, no background) moves predicted gender only from "
                  f"{ph['women'][0]:.0f} to {ph['women'][1]:.0f} (women) and {ph['men'][0]:.0f} to "
                  f"{ph['men'][1]:.0f} (men): it reads the inner face. On the CG heads, swapping the macro gender "
                  f"under a fixed appearance (same hair, brows, skin cues) moves it by {shape_effect:.0f} points on "
                  "average, while the appearance layers barely change the gap (men − women without: " +
                  ", ".join(f"{k} {v:.1f}" for k, v in diag["ablation"].items()) +
                  "): what limited the gap was the MakeHuman head shape as this descriptor reads it, not its "
                  "appearance. The photographic demographic offset adds the shape (and skin) differences that "
                  "photographed men and women show beyond MakeHuman's gender slider."]
    lines += ["", f"Cost per render (this run, 2 shared CPU cores, OSMesa): realistic render "
              f"{cost['render_ms']:.0f} ms vs bare {cost['legacy_render_ms']:.0f} ms; features "
              f"(chip + descriptor + geometry) {cost['features_ms']:.0f} ms; a jitter-averaged evaluation "
              f"({after['jitter']} renders, batched descriptors) {cost['eval_jitter_ms']:.0f} ms vs "
              f"{cost['eval_single_ms']:.0f} ms for one render.", ""]
    return "\n".join(lines)


def diagnostics() -> dict:
    """Where the classifier reads gender: photos without hair and background, and CG heads
    whose macro gender is swapped under a fixed appearance (hair, brows, skin cues)."""
    from PIL import Image, ImageDraw  # noqa: PLC0415

    from crowdgen.face.model import appearance_for  # noqa: PLC0415
    from crowdgen.impression.labels import read_ratings  # noqa: PLC0415

    imp = load_default_model()
    ratings = read_ratings(OMI_DIR)
    gender = ratings.column("gender")
    photo = {"women": [], "men": []}
    for path, g in zip(ratings.image_paths, gender):
        group = "women" if g < 20 else "men" if g > 80 else None
        if group is None or len(photo[group]) >= 15 or not path.is_file():
            continue
        img = np.asarray(Image.open(path).convert("RGB"))
        try:
            f = extract_features(img)
        except Exception:  # noqa: BLE001 - a photo without a detection is skipped
            continue
        lm = f.landmarks68
        top = lm[17:27][::-1].copy()
        top[:, 1] -= 0.25 * np.linalg.norm(lm[36] - lm[45])
        mask = Image.new("L", (img.shape[1], img.shape[0]), 0)
        ImageDraw.Draw(mask).polygon([tuple(p) for p in np.concatenate([lm[:17], top])], fill=255)
        inner = np.where(np.asarray(mask)[..., None] > 0, img, np.uint8(150))
        photo[group].append((float(imp.predict_attributes(f)["gender"]),
                             float(imp.predict_attributes(extract_features(inner, landmarks68=lm))["gender"])))
    model = load_face_model()
    swap = []
    with FaceRenderer(model, 224) as r:
        for _, face in base_heads():
            other = dataclasses.replace(face, macro=dataclasses.replace(face.macro, gender=1 - face.macro.gender))
            app = appearance_for(face)
            preds = []
            for f in (face, other):
                v, t = model.geometry(f), model.texture(f)
                res = r.render(v, t, framing=frame_face(model, v, appearance=app))
                preds.append(float(imp.predict_attributes(extract_features(res.image, landmarks68=res.landmarks))["gender"]))
            swap.append((face.macro.gender, preds[0], preds[1]))
        ablation = {}
        for name, off in (("no hair", {"hair"}), ("no brow strips", {"brows"}), ("no skin detail", {"skin"}),
                          ("bare head", set(r.layers))):
            saved = set(r.layers)
            r.layers = saved - off
            g = []
            for _, face in base_heads():
                v, t = model.geometry(face), model.texture(face)
                res = r.render(v, t, framing=frame_face(model, v, face=face))
                g.append((face.macro.gender, float(imp.predict_attributes(
                    extract_features(res.image, landmarks68=res.landmarks))["gender"])))
            r.layers = saved
            g = np.array(g)
            ablation[name] = float(g[g[:, 0] > 0.5, 1].mean() - g[g[:, 0] < 0.5, 1].mean())
    return {"photo": {k: np.mean(v, axis=0).tolist() for k, v in photo.items()},
            "photo_n": {k: len(v) for k, v in photo.items()}, "swap": swap, "ablation": ablation}


def timing() -> dict:
    from crowdgen.face.model import appearance_for  # noqa: PLC0415
    from crowdgen.synthesis.evaluator import FaceEvaluator  # noqa: PLC0415

    model = load_face_model()
    face = Face(Macro(gender=0.0, age=BASE_AGE), hair="long")
    v, t = model.geometry(face), model.texture(face)
    out = {}
    for realism, key in ((True, "render_ms"), (False, "legacy_render_ms")):
        with FaceRenderer(model, 224, realism=realism) as r:
            fr = frame_face(model, v, face=face)
            r.render(v, t, framing=fr)
            t0 = time.perf_counter()
            for _ in range(10):
                res = r.render(v, t, framing=fr)
            out[key] = 100 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    for _ in range(10):
        extract_features(res.image, landmarks68=res.landmarks)
    out["features_ms"] = 100 * (time.perf_counter() - t0)
    with FaceRenderer(model, 224) as r:
        for k, key in ((1, "eval_single_ms"), (JITTER, "eval_jitter_ms")):
            ev = FaceEvaluator(model, load_ensemble(), r, frame_face(model, v, appearance=appearance_for(face)),
                               views=k)
            ev.evaluate_arrays(v, t)
            t0 = time.perf_counter()
            for _ in range(5):
                ev.evaluate_arrays(v, t)
            out[key] = 200 * (time.perf_counter() - t0)
    return out


def write_section(text: str) -> None:
    doc = DOC.read_text()
    if SECTION in doc:
        start = doc.index(SECTION)
        nxt = doc.find("\n## ", start + len(SECTION))
        doc = doc[:start] + text + ("\n" + doc[nxt + 1:] if nxt >= 0 else "")
    else:
        doc = doc.rstrip("\n") + "\n\n" + text
    DOC.write_text(doc.rstrip("\n") + "\n")


def _jsonable(res: dict) -> dict:
    return json.loads(json.dumps({k: v for k, v in res.items() if k != "images"},
                                 default=lambda o: o.tolist() if isinstance(o, np.ndarray) else float(o)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--legacy", action="store_true", help="only the pre-realism renderer APIs (for 'before')")
    ap.add_argument("--json", type=Path, help="also write the measurements here")
    ap.add_argument("--before", type=Path, default=IMG / "realism_before.json",
                    help="measurements of the 'before' pipeline (from a --legacy run)")
    ap.add_argument("--no-docs", action="store_true", help="do not touch docs/")
    ap.add_argument("--quick", action="store_true", help="fewer renders (smoke test)")
    ap.add_argument("--macro-only", action="store_true",
                    help="base heads without the photographic demographic offset (for 'after, macro only')")
    ap.add_argument("--macro", type=Path, default=IMG / "realism_macro_only.json",
                    help="measurements of the macro-only heads (from a --macro-only run)")
    ap.add_argument("--jitter", type=int, default=JITTER)
    args = ap.parse_args()
    t0 = time.perf_counter()
    res = measure(args.legacy, args.jitter, args.quick, photo=not args.macro_only)
    print(json.dumps({k: v for k, v in summarise(res).items() if k != "noise_floor"}, indent=1, default=float))
    if args.json:
        args.json.write_text(json.dumps(_jsonable(res), indent=1) + "\n")
    if args.macro_only:
        if not args.no_docs:
            contact_sheet(sheet_images(False), [lab for lab, _ in base_heads()], IMG / "realism_macro_only.png",
                          "after, macro only: realism layers on MakeHuman's macro heads")
        return
    if args.legacy:
        if not args.no_docs:
            contact_sheet(sheet_images(True), [lab for lab, _ in base_heads()], IMG / "realism_before.png",
                          "before: bare renderer (commit 582c349)")
        return
    if not args.no_docs:
        before = json.loads(args.before.read_text()) if args.before.is_file() else None
        macro = json.loads(args.macro.read_text()) if args.macro.is_file() else None
        contact_sheet(sheet_images(False, photo=True), [lab for lab, _ in base_heads()], IMG / "realism_after.png",
                      "after: realism layers on the synthesis start faces (macro + photographic demographics)")
        age_sheet(IMG / "realism_age_sweep.png")
        write_section(markdown(res, before, timing(), diagnostics(), macro))
        print("wrote", DOC, "and", IMG / "realism_after.png")
    print(f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
