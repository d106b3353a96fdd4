"""The edits dataset and the per-type edit statistics that drive Region-Move.

File format (JSON Lines, ``*.jsonl``): the first line is a header, every other
line one edit::

    {"format": "crowdgen.edits/1", "theta_size": 640, "components_per_region": 40,
     "regions": ["eyes", …], "description": "…"}
    {"impression": "hostile", "author": "jane@studio", "source": "artist",
     "base_theta": [640 numbers], "edited_theta": [640 numbers], "note": "optional"}

``source`` is ``"artist"`` for recorded human edits and ``"derived"`` for the
shipped default set. The statistics are recomputed from whatever the file
holds: for type P, ``Δv_r`` is the mean over its edits of ``‖v_r' − v_r‖`` and
``Δt_r`` likewise for texture, and region r is chosen with probability
``0.5·Δv_r/ΣΔv + 0.5·Δt_r/ΣΔt`` (the paper's Region-Move).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crowdgen.datacheck import DataCheck
from crowdgen.errors import CrowdgenError
from crowdgen.face.signature import check_data_file
from crowdgen.face.regions import REGIONS
from crowdgen.synthesis.targets import impression_word

EDITS_FORMAT = "crowdgen.edits/1"
DEFAULT_EDITS = Path(__file__).resolve().parents[1] / "data" / "default_edits.jsonl"


@dataclass(frozen=True)
class EditRecord:
    impression: str
    base_theta: np.ndarray
    edited_theta: np.ndarray
    author: str
    source: str
    note: str = ""

    def to_json(self) -> dict:
        return {"impression": self.impression, "author": self.author, "source": self.source,
                "base_theta": np.round(self.base_theta, 5).tolist(),
                "edited_theta": np.round(self.edited_theta, 5).tolist(), "note": self.note}


def header(theta_size: int, components: int, description: str, face_model: str | None = None) -> dict:
    """The header line; ``face_model``: the id of the face model the θ were computed on."""
    out = {"format": EDITS_FORMAT, "theta_size": theta_size, "components_per_region": components,
           "regions": list(REGIONS), "description": description}
    if face_model:
        out["face_model"] = face_model
    return out


EDITS_FIX = "python scripts/build_default_edits.py"
EDITS_EFFECT = "Region-Move draws regions from edits measured on another face model"


def check_edits(model, path: str | os.PathLike | None = None) -> DataCheck:
    """Whether an edits file (default: the shipped one) can be used with face model ``model``."""
    path = Path(path or DEFAULT_EDITS)
    return check_data_file(model, "default edits", path, lambda: read_edits(path, model.theta_size)[0], EDITS_FIX,
                           EDITS_EFFECT)


def read_edits(path: str | os.PathLike, theta_size: int | None = None) -> tuple[dict, list[EditRecord]]:
    """Read and validate an edits file; errors name the file and line."""
    path = Path(path)
    try:
        lines = path.read_bytes().decode("utf-8").splitlines()
    except OSError as exc:
        raise CrowdgenError(f"cannot read edits file: {exc.strerror}", where=str(path)) from exc
    except UnicodeDecodeError as exc:
        raise CrowdgenError(f"edits file is not UTF-8 text (byte {exc.start})", where=str(path)) from None
    if not lines:
        raise CrowdgenError("edits file is empty (expected a header line)", where=str(path))
    records = []
    head = None
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        where = f"{path}:{number}"
        try:
            item = json.loads(line)
        except json.JSONDecodeError as exc:
            raise CrowdgenError(f"not valid JSON ({exc.msg}, column {exc.colno})", where=where) from None
        if head is None:
            if not isinstance(item, dict) or item.get("format") != EDITS_FORMAT:
                raise CrowdgenError(f"first line must be a header with \"format\": \"{EDITS_FORMAT}\"", where=where)
            head = item
            size = theta_size or int(item.get("theta_size", 0))
            continue
        records.append(_record(item, size, where))
    if head is None:
        raise CrowdgenError("edits file has no header line", where=str(path))
    return head, records


def _record(item, size: int, where: str) -> EditRecord:
    if not isinstance(item, dict):
        raise CrowdgenError("each edit must be a JSON object", where=where)
    missing = [k for k in ("impression", "base_theta", "edited_theta", "author", "source") if k not in item]
    if missing:
        raise CrowdgenError(f"edit is missing field(s): {', '.join(missing)}", where=where)
    arrays = []
    for key in ("base_theta", "edited_theta"):
        try:
            arr = np.asarray(item[key], dtype=np.float64)
        except (TypeError, ValueError):
            raise CrowdgenError(f"field {key!r} must be a list of numbers", where=where) from None
        if arr.shape != (size,) or not np.isfinite(arr).all():
            raise CrowdgenError(f"field {key!r} must hold {size} finite numbers, got shape {arr.shape}", where=where)
        arrays.append(arr)
    return EditRecord(impression_word(str(item["impression"]), where=f"{where}: field 'impression'"),
                      arrays[0], arrays[1], str(item["author"]), str(item["source"]), str(item.get("note", "")))


def write_edits(path: str | os.PathLike, head: dict, records: list[EditRecord]) -> None:
    """Write atomically (temporary file, then rename)."""
    path = Path(path)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    lines = [json.dumps(head)] + [json.dumps(r.to_json()) for r in records]
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)


def append_edits(path: str | os.PathLike, records: list[EditRecord], theta_size: int, components: int) -> int:
    """Append edits to ``path`` (created with a header if missing). Returns the new total."""
    path = Path(path)
    if path.exists():
        head, existing = read_edits(path, theta_size)
    else:
        head, existing = header(theta_size, components, "recorded edits"), []
    write_edits(path, head, existing + records)
    return len(existing) + len(records)


@dataclass(frozen=True)
class EditStatistics:
    """Per-type region-choice probabilities (type → (8,) array) and edit counts."""

    region_probabilities: dict[str, np.ndarray]
    counts: dict[str, int]
    mean_geometry_change: dict[str, np.ndarray]
    mean_texture_change: dict[str, np.ndarray]

    def for_targets(self, weights: dict[str, float]) -> np.ndarray:
        """Region probabilities for a weighted multi-impression target."""
        p = sum(w * self.region_probabilities[t] for t, w in weights.items())
        return p / p.sum()


def edit_statistics(records: list[EditRecord], components: int, types) -> EditStatistics:
    """Δv_r, Δt_r and the Region-Move probabilities for every type."""
    n_regions = len(REGIONS)
    half = n_regions * components
    probs, counts, dv_all, dt_all = {}, {}, {}, {}
    for t in types:
        mine = [r for r in records if r.impression == t]
        counts[t] = len(mine)
        if not mine:
            dv = dt = np.ones(n_regions)
        else:
            delta = np.stack([r.edited_theta - r.base_theta for r in mine])
            dv = np.linalg.norm(delta[:, :half].reshape(len(mine), n_regions, components), axis=2).mean(axis=0)
            dt = np.linalg.norm(delta[:, half:].reshape(len(mine), n_regions, components), axis=2).mean(axis=0)
        pv = dv / dv.sum() if dv.sum() > 0 else np.full(n_regions, 1 / n_regions)
        pt = dt / dt.sum() if dt.sum() > 0 else pv
        probs[t] = 0.5 * pv + 0.5 * pt
        dv_all[t], dt_all[t] = dv, dt
    return EditStatistics(probs, counts, dv_all, dt_all)
