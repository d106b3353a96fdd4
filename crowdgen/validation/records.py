"""Grade synthesis results with the independent validator, re-rendering both faces.

A ``crowdgen face synth --out DIR`` folder holds ``*.json`` records of format
``crowdgen.synthesis/1``; a ``crowdgen build`` folder holds ``characters/*.json``
of format ``crowdgen.character/1``.  For each record the face before
(``theta_input``) and after (``theta`` plus ``expression``, if any) are decoded
and rendered at 256 px, front view, with one framing computed from the face
before; PNGs in the folder are never read.  Changes are in validator SD units
(:mod:`crowdgen.validation.model`).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from crowdgen.errors import CrowdgenError
from crowdgen.face import load_face_model
from crowdgen.face.expressions import expression_delta
from crowdgen.face.macro import Macro
from crowdgen.face.model import Face, appearance_for
from crowdgen.impression.labels import IMPRESSION_TYPES, check_type
from crowdgen.render import FaceRenderer, frame_face
from crowdgen.validation.model import Validator, load_validator

SYNTHESIS_FORMAT = "crowdgen.synthesis/1"
CHARACTER_FORMAT = "crowdgen.character/1"
RESOLUTION = 256
#: records rendered and read together by validate_records (bounds its memory for a crowd of any size)
RECORDS_PER_CHUNK = 32


@dataclass(frozen=True)
class Record:
    """What the validator needs from one result record."""

    path: Path
    name: str
    theta_input: np.ndarray
    theta: np.ndarray
    expression: dict[str, float]
    face: Face | None
    targets: dict[str, float]
    extra: dict          # strength / reached, echoed when present


def _format_of(path: Path) -> str | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data.get("format") if isinstance(data, dict) else None


def find_records(path: str | os.PathLike) -> list[Path]:
    """Record files of a synthesis or build folder (or the one record file given)."""
    p = Path(path)
    if p.is_file():
        return [p]
    if not p.is_dir():
        raise CrowdgenError("no such file or folder", where=str(p))
    candidates = sorted((p / "characters").glob("*.json")) + sorted(p.glob("*.json"))
    found = [c for c in candidates if _format_of(c) in (SYNTHESIS_FORMAT, CHARACTER_FORMAT)]
    if not found:
        raise CrowdgenError("no crowdgen result records here (no *.json of format crowdgen.synthesis/1 and "
                            "no characters/*.json of format crowdgen.character/1)", where=str(p),
                            hint="pass the --out folder of `crowdgen face synth` or of `crowdgen build`")
    return found


def _theta(data: dict, key: str, path: Path, size: int) -> np.ndarray:
    try:
        theta = np.asarray(data[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise CrowdgenError(f"{key!r} is not a list of numbers", where=str(path)) from None
    if theta.shape != (size,) or not np.isfinite(theta).all():
        raise CrowdgenError(f"{key!r} must be {size} finite numbers, got shape {theta.shape}", where=str(path))
    return theta


def read_record(path: str | os.PathLike, theta_size: int = 640) -> Record:
    """Parse and check one record; :class:`CrowdgenError` naming the file if it cannot be graded."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise CrowdgenError(f"cannot read result record ({type(exc).__name__})", where=str(path)) from None
    fmt = data.get("format") if isinstance(data, dict) else None
    if fmt not in (SYNTHESIS_FORMAT, CHARACTER_FORMAT):
        raise CrowdgenError(f"not a crowdgen result record (format {fmt!r})", where=str(path))
    if "theta_input" not in data:
        raise CrowdgenError("record has no 'theta_input' (the face before): it was written by an older crowdgen",
                            where=str(path), hint="re-run the synthesis or build with this crowdgen")
    if "theta" not in data:
        raise CrowdgenError("record has no 'theta' (the result face)", where=str(path))
    expression = data.get("expression") or {}
    if not isinstance(expression, dict):
        raise CrowdgenError("'expression' must be an object of unit -> weight", where=str(path))
    face_data = data.get("input_face" if fmt == SYNTHESIS_FORMAT else "face")
    try:
        face = Face.from_dict(face_data) if isinstance(face_data, dict) else None
        targets = {check_type(str(t)): float(w) for t, w in (data.get("impressions") or {}).items()}
        expression = {str(u): float(w) for u, w in expression.items()}
    except CrowdgenError as exc:
        raise CrowdgenError(exc.message, where=str(path), hint=exc.hint) from None
    except (TypeError, ValueError) as exc:
        raise CrowdgenError(f"malformed record ({exc})", where=str(path)) from None
    name = str(data.get("name") or (path.parent.name if path.stem == "face" else path.stem))
    return Record(path, name, _theta(data, "theta_input", path, theta_size), _theta(data, "theta", path, theta_size),
                  expression, face, targets, {k: data[k] for k in ("strength", "reached") if k in data})


def render_pair(record: Record, model, renderer) -> tuple[np.ndarray, np.ndarray]:
    """(before, after) front renders of a record with one framing from the face before."""
    v0, t0 = model.decode(record.theta_input)
    v1, t1 = model.decode(record.theta)
    if record.expression:
        macro = record.face.macro if record.face is not None else Macro()
        try:
            v1 = v1 + expression_delta(model, record.expression, macro)
        except CrowdgenError as exc:
            raise CrowdgenError(exc.message, where=str(record.path), hint=exc.hint) from None
    appearance = appearance_for(record.face) if record.face is not None else None
    framing = frame_face(model, v0, texture=t0, appearance=appearance)
    return (renderer.render(v0, t0, framing=framing).image, renderer.render(v1, t1, framing=framing).image)


# --------------------------------------------------------------------------- maths
def ranks(changes: np.ndarray) -> np.ndarray:
    """(N, 8) rank of each type's change within its row: 1 = largest.  Ties share the *worst*
    rank (the number of types changing at least as much), so an unchanged face ranks 8th, not 1st."""
    c = np.asarray(changes, dtype=np.float64)
    return (c[:, None, :] >= c[:, :, None]).sum(-1)


def summarise(changes: np.ndarray, targets: Sequence[Iterable[str]], types: Sequence[str] = IMPRESSION_TYPES
              ) -> dict:
    """Summary of (N, 8) validator changes of N runs with their target types.

    Over all (run, target) pairs: ``share_target_first`` (the target's rank is ≤ the run's
    number of targets, i.e. rank 1 for a single target), ``share_target_rose``,
    ``mean_target_change``; ``per_type`` gives, per type that was a target, its number of
    runs, mean change and share ranked first.  Ties share the worst rank (see :func:`ranks`)."""
    c = np.asarray(changes, dtype=np.float64).reshape(-1, len(types))
    targets = [list(t) for t in targets]
    if len(targets) != len(c):
        raise ValueError(f"{len(c)} rows of changes but {len(targets)} target lists")
    r = ranks(c)
    col = {t: k for k, t in enumerate(types)}
    pairs = [(i, col[t], len(ts)) for i, ts in enumerate(targets) for t in ts]
    if not pairs:
        return {"runs": len(c), "pairs": 0, "share_target_first": None, "share_target_rose": None,
                "mean_target_change": None, "per_type": {}}
    i, k, n_t = (np.array(x) for x in zip(*pairs))
    change, first = c[i, k], r[i, k] <= n_t
    per_type = {t: {"runs": int((k == j).sum()), "mean_change": float(change[k == j].mean()),
                    "share_first": float(first[k == j].mean())}
                for j, t in enumerate(types) if (k == j).any()}
    return {"runs": len(c), "pairs": len(pairs), "share_target_first": float(first.mean()),
            "share_target_rose": float((change > 0).mean()), "mean_target_change": float(change.mean()),
            "per_type": per_type}


# --------------------------------------------------------------------------- records
def validate_records(paths: Iterable[str | os.PathLike], validator: Validator | None = None,
                     face_model=None) -> list[dict]:
    """One result dict per record (files, or folders expanded by :func:`find_records`)."""
    files = [f for p in paths for f in find_records(p)]
    model = face_model if face_model is not None else load_face_model()
    records = [read_record(f, model.theta_size) for f in files]
    validator = validator if validator is not None else load_validator()
    renderer = FaceRenderer(model, RESOLUTION)
    types = validator.types
    out = []
    try:
        # a chunk at a time: a crowd's renders (~0.7 MB a record) are never all held at once
        for first in range(0, len(records), RECORDS_PER_CHUNK):
            chunk = records[first:first + RECORDS_PER_CHUNK]
            pairs = [render_pair(rec, model, renderer) for rec in chunk]
            before, src_before = validator.read([b for b, _ in pairs])
            after, src_after = validator.read([a for _, a in pairs])
            del pairs
            out += _graded(chunk, before, after, src_before, src_after, types)
    finally:
        renderer.close()
    return out


def _graded(records, before, after, src_before, src_after, types) -> list[dict]:
    """Each record's result dict from its validator scores before and after (rows in record order)."""
    out = []
    for n, rec in enumerate(records):
        change = after[n] - before[n]
        rank = ranks(change[None])[0]
        targets = [t for t, w in rec.targets.items() if w > 0]
        out.append({
            "name": rec.name, "path": str(rec.path), "targets": rec.targets,
            "change": {t: float(change[k]) for k, t in enumerate(types)},
            "target_rank": {t: int(rank[types.index(t)]) for t in targets},
            "target_change": {t: float(change[types.index(t)]) for t in targets},
            "target_rose": {t: bool(change[types.index(t)] > 0) for t in targets},
            "landmark_source": {"before": src_before[n], "after": src_after[n]},
            "expression": rec.expression, **rec.extra,
        })
    return out


def report(results: list[dict], types: Sequence[str] = IMPRESSION_TYPES) -> dict:
    """``{"characters": results, "summary": summarise(...)}`` for the CLI."""
    changes = np.array([[r["change"][t] for t in types] for r in results]).reshape(-1, len(types))
    return {"characters": results, "summary": summarise(changes, [list(r["target_rank"]) for r in results], types),
            "units": "validator SD units: (prediction - mean) / SD of the validator's out-of-fold "
                     "predictions over the 804 OMI photos"}
