"""Build report of a crowd: ``report.md``, a contact sheet of the faces, cost curves."""
from __future__ import annotations

import io
from pathlib import Path
from typing import Sequence

import numpy as np

from crowdgen.fileio import write_atomic
from crowdgen.render import FaceRenderer

MAX_SHEET_COLUMNS = 6


def _fmt_impressions(impressions: dict[str, float]) -> str:
    return ", ".join(f"{t} {w:g}" for t, w in impressions.items()) or "none (kept face)"


def _level_text(entry: dict, t: str, short: bool = False) -> str:
    """``hostile +1.21/1.50 SD`` (the change the scorers agreed on over the level asked for)."""
    level = (entry.get("levels") or {}).get(t)
    name = t[:5] if short else t
    if level is None:
        return f"{name} {entry['scores_before'].get(t, float('nan')):.2f}→{entry['scores_after'].get(t, float('nan')):.2f}"
    return f"{name} {level['change']:+.2f}/{level['needed']:.2f} SD" + ("" if level["reached"] else " ✗")


def _png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100, metadata={"Software": None})
    return buffer.getvalue()


def contact_sheet(entries: Sequence[dict], renders: Sequence[np.ndarray]) -> bytes:
    """A grid of front renders, each titled with its name, targets and achieved scores."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(len(entries), 1)
    cols = min(MAX_SHEET_COLUMNS, n)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 3.3 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, e, img in zip(axes.ravel(), entries, renders):
        ax.imshow(img)
        targets = e["impressions"]
        # full type names for one target; several are shortened so that the title fits a tile
        scores = " ".join(_level_text(e, t, short=len(targets) > 1) for t in targets) or "no target"
        ax.set_title(f"{e['name']}\n{_fmt_impressions(targets)}\n{scores}", fontsize=7)
    fig.tight_layout()
    data = _png(fig)
    plt.close(fig)
    return data


def cost_curves(entries: Sequence[dict]) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for e in entries:
        if e["cost_trace"]:
            ax.plot(np.arange(len(e["cost_trace"])), e["cost_trace"], lw=1, label=e["name"])
    ax.set_xlabel("iteration")
    ax.set_ylabel("cost")
    ax.set_title("optimization cost per character")
    if ax.lines and len(entries) <= 12:
        ax.legend(fontsize=6)
    fig.tight_layout()
    data = _png(fig)
    plt.close(fig)
    return data


def render_fronts(model, entries: Sequence[dict], resolution: int = 224) -> list[np.ndarray]:
    """Each entry's ``front`` image (the render its scores were read from), else a fresh render."""
    missing = [e for e in entries if e.get("front") is None]
    fresh = {}
    if missing:
        with FaceRenderer(model, resolution) as renderer:
            fresh = {id(e): renderer.render(e["vertices"], e["texture"]).image for e in missing}
    return [e["front"] if e.get("front") is not None else fresh[id(e)] for e in entries]


def _summary_lines(summary: dict) -> list[str]:
    """The head of report.md: the build's figures, unusable data files, failures, the validator's
    verdict, characters short of their level and variety notes."""
    lines = [f"# Crowd build: {summary['recipe']} (scene {summary['scene']})", "",
             f"- characters: {summary['n_ok']} of {summary['n_characters']} built"
             f" ({summary['n_computed']} computed, {summary['n_cached']} from cache)",
             f"- backend: {summary['backend']}, wall time {summary['seconds']:.1f} s"
             f" (jobs {summary['run_seconds']:.1f} s, export {summary['export_seconds']:.1f} s)",
             f"- stage: `{summary['stage']}` ({summary['usd_mode']} mode)", ""]
    data = summary.get("data_files") or []
    unusable = [d for d in data if not d["ok"]]
    if unusable:
        lines += ["## Data files that could not be used", "",
                  "These characters were synthesized without them; see `crowdgen doctor`.", ""]
        lines += [f"- `{d['path']}` ({d['name']}): {d['problem']}; {d['effect']} (fix: {d['fix']})"
                  for d in unusable] + [""]
    elif data:
        lines[-1:-1] = [f"- data files: all {len(data)} usable (`crowdgen doctor` lists them)"]
    if summary.get("failures"):
        lines += ["## Failed characters", ""] + [f"- **{n}**: {m}" for n, m in summary["failures"].items()] + [""]
    if summary.get("validator"):
        v = summary["validator"]
        lines += ["## Independent validator", "",
                  "Read from renders of each character before and after by a model the search never used "
                  "(`crowdgen impressions validate`, docs/validation.md): the target's change ranks first of the 8 "
                  f"types in {v['share_target_first']:.0%} of {v['pairs']} targets, rose in {v['share_target_rose']:.0%}, "
                  f"mean change {v['mean_target_change']:+.2f} validator SD.", ""]
    if summary.get("not_reached"):
        lines += ["## Characters that did not reach their level", "",
                  "`reached: false` in their `characters/*.json` and USD customData.", ""]
        lines += [f"- **{n}**: " + "; ".join(f"{t} {v['change']:+.2f} of {v['needed']:+.2f} SD" for t, v in lv.items())
                  for n, lv in summary["not_reached"].items()] + [""]
    if summary.get("variety"):
        lines += ["## Variety", ""] + [f"- {v}" for v in summary["variety"]] + [""]
    return lines


def _character_lines(entries: Sequence[dict], sheet_note: str | None) -> list[str]:
    """The characters' table of report.md, the contact sheet and cost curves, the workers' peak memory."""
    lines = ["## Characters", "", sheet_note or "![contact sheet](contact_sheet.png)", "",
              "| name | role | targets | strength | change / level (population SD) | reached | validator change "
              "(rank of 8) | identity distance | iterations | seconds | source |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in entries:
        scores = "; ".join(_level_text(e, t) for t in e["impressions"]) or "—"
        reached = "—" if not e["impressions"] else ("yes" if e.get("reached", True) else "**no**")
        graded = "; ".join(f"{t} {v['change']:+.2f} (#{v['rank']})" for t, v in (e.get("validator") or {}).items())
        lines.append(f"| {e['name']} | {e['role']} | {_fmt_impressions(e['impressions'])} | "
                     f"{e.get('strength', '—') if e['impressions'] else '—'} | {scores} | {reached} | "
                     f"{graded or '—'} | "
                     f"{e['identity_distance']:.3f} | {e['iterations']} | {e['seconds']:.1f} | "
                     f"{'cache' if e['cached'] else 'computed'} |")
    lines += ["", "## Cost curves", "", "![cost curves](cost_curves.png)", ""]
    peaks = [e["worker"].get("peak_rss_mb") for e in entries if e.get("worker")]
    if peaks:
        lines += [f"Peak memory of a worker process: {max(peaks):.0f} MB.", ""]
    return lines


def write_report(folder: Path, model, entries: Sequence[dict], summary: dict, *, renders=None) -> list[Path]:
    """``report.md``, ``contact_sheet.png`` and ``cost_curves.png`` in ``folder``.

    ``entries``: one dict per character (name, group, role, impressions,
    scores_before, scores_after, identity_distance, iterations, seconds, cost_trace,
    vertices, texture, front (optional), cached, worker); ``summary``: run figures and failures.
    """
    folder = Path(folder)
    sheet_note = None
    if renders is None and entries:
        try:
            renders = render_fronts(model, entries)
        except Exception as exc:  # noqa: BLE001 - the report must not cost the user the stage
            sheet_note = f"contact sheet unavailable: the renderer failed ({type(exc).__name__}: {exc})"
    written = [write_atomic(folder / "cost_curves.png", cost_curves(entries))]
    if renders is not None and entries:
        written.append(write_atomic(folder / "contact_sheet.png", contact_sheet(entries, renders)))
    lines = _summary_lines(summary) + _character_lines(entries, sheet_note)
    written.append(write_atomic(folder / "report.md", "\n".join(lines).encode()))
    return written
