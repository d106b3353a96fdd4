"""Build report of a crowd: ``report.md``, a contact sheet of the faces, cost curves, and
histograms of the seconds per character and of the strength reached.

Per-character images stay bounded at crowd scale: the contact sheet and the cost curves show an
evenly spaced sample of at most :data:`MAX_SHEET_FACES` / :data:`MAX_COST_CURVES` characters (in
recipe order; the report says so), and the table lists the first :data:`MAX_TABLE_ROWS`."""
from __future__ import annotations

import io
from pathlib import Path
from typing import Sequence

import numpy as np

from crowdgen.fileio import write_atomic
from crowdgen.render import FaceRenderer

MAX_SHEET_COLUMNS = 6
MAX_SHEET_FACES = 60  # faces on the contact sheet (10 rows of 6); a larger crowd shows a sample
MAX_COST_CURVES = 100  # cost curves drawn; a larger crowd shows a sample
MAX_TABLE_ROWS = 1000  # rows of the characters' table; characters/*.json hold every character
MAX_LISTED = 50  # variety notes and characters short of their level listed in report.md
HIST_BINS = 30


def _fmt_impressions(impressions: dict[str, float]) -> str:
    return ", ".join(f"{t} {w:g}" for t, w in impressions.items()) or "none (kept face)"


def _level_text(entry: dict, t: str, short: bool = False) -> str:
    """``hostile +1.21/1.50 SD`` (the change the scorers agreed on over the level asked for)."""
    level = (entry.get("levels") or {}).get(t)
    name = t[:5] if short else t
    if level is None:
        before, after = entry["scores_before"].get(t, float("nan")), entry["scores_after"].get(t, float("nan"))
        return f"{name} {before:.2f}→{after:.2f}"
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


def sample(entries: Sequence[dict], k: int) -> list[dict]:
    """At most ``k`` entries, evenly spaced in recipe order (all of them when there are few)."""
    if len(entries) <= k:
        return list(entries)
    return [entries[i] for i in np.linspace(0, len(entries) - 1, k).round().astype(int)]


def histograms(entries: Sequence[dict]) -> bytes:
    """Two histograms: seconds per character (computed and cached apart) and the strength each
    target reached, in population SD, coloured by the level asked (a dashed line at each)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax in (left, right):  # counts of characters and targets
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    seconds = [np.array([e["seconds"] for e in entries if e["cached"] == c], dtype=np.float64) for c in (False, True)]
    if any(len(x) for x in seconds):
        edges = np.histogram_bin_edges(np.concatenate(seconds), bins=HIST_BINS)
        left.hist([x for x in seconds], bins=edges, stacked=True, label=["computed", "from cache (first run)"],
                  color=["tab:blue", "tab:gray"])
        left.legend(fontsize=7)
    left.set_xlabel("seconds per character")
    left.set_ylabel("characters")
    left.set_title(f"time: {len(entries)} characters", fontsize=9)
    levels = [(v["needed"], v["change"], v["reached"]) for e in entries for v in (e.get("levels") or {}).values()]
    if levels:
        needed, change, reached = (np.array(x, dtype=np.float64) for x in zip(*levels))
        asked = sorted(set(needed.round(2).tolist()))
        groups = [change[needed.round(2) == a] for a in asked]
        edges = np.histogram_bin_edges(np.concatenate([change, needed]), bins=HIST_BINS)
        colours = [f"C{k % 10}" for k in range(len(asked))]
        right.hist(groups, bins=edges, stacked=True, color=colours, label=[f"asked {a:g} SD" for a in asked])
        for a, c in zip(asked, colours):
            right.axvline(a, color=c, ls="--", lw=1)
        right.legend(fontsize=7)
        right.set_title(f"strength reached: {int(reached.sum())} of {len(reached)} targets at their level",
                        fontsize=9)
    else:
        right.set_title("strength reached: no character has a target", fontsize=9)
    right.set_xlabel("change of the target impression (population SD)")
    right.set_ylabel("targets")
    fig.tight_layout()
    data = _png(fig)
    plt.close(fig)
    return data


def _time_and_strength_lines(entries: Sequence[dict]) -> list[str]:
    """report.md's lines under the histograms: seconds per character and strength reached, in figures."""
    lines = ["## Time and strength", "", "![histograms](histograms.png)", ""]
    computed = [e for e in entries if not e["cached"]]
    if computed:
        s = np.array([e["seconds"] for e in computed])
        slow = max(computed, key=lambda e: e["seconds"])
        lines.append(f"- seconds per computed character ({len(computed)}): median {np.median(s):.1f}, "
                     f"90th percentile {np.percentile(s, 90):.1f}, slowest {slow['seconds']:.1f} ({slow['name']}); "
                     f"{len(entries) - len(computed)} from cache")
    levels = [v for e in entries for v in (e.get("levels") or {}).values()]
    if levels:
        ratio = np.array([v["change"] / v["needed"] for v in levels if v["needed"] > 0])
        lines.append(f"- strength reached: {sum(v['reached'] for v in levels)} of {len(levels)} targets at the level "
                     f"asked" + (f"; change / level asked: median {np.median(ratio):.2f}, lowest {ratio.min():.2f}"
                                 if len(ratio) else ""))
    return lines + [""]


def _variety_lines(summary: dict) -> list[str]:
    """The crowd's variety: its closest pair, how many were resampled, then the notes (the first few)."""
    figures, notes = summary.get("crowd_variety") or {}, summary.get("variety") or []
    if not figures and not notes:
        return []
    lines = ["## Variety", ""]
    pair = figures.get("closest_pair")
    if pair:
        what = "dlib descriptor" if figures.get("descriptor") == "descriptor" else "θ"
        lines.append(f"- closest pair of the {figures['characters']} characters: {pair['a']} and {pair['b']}, "
                     f"{pair['distance']:.3f} of the random-face median ({what}; floor {figures['threshold']:g})")
    if figures:
        lines.append(f"- resampled for being too close to an earlier character: {figures['resampled']}"
                     + (f"; still too close after the last round: {figures['still_close']}"
                        if figures.get("still_close") else ""))
    lines += [f"- {v}" for v in notes[:MAX_LISTED]]
    if len(notes) > MAX_LISTED:
        lines.append(f"- … and {len(notes) - MAX_LISTED} more notes (build.json lists them all)")
    return lines + [""]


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
                  f"types in {v['share_target_first']:.0%} of {v['pairs']} targets, "
                  f"rose in {v['share_target_rose']:.0%}, "
                  f"mean change {v['mean_target_change']:+.2f} validator SD.", ""]
    if summary.get("not_reached"):
        short = list(summary["not_reached"].items())
        lines += ["## Characters that did not reach their level", "",
                  "`reached: false` in their `characters/*.json` and USD customData.", ""]
        lines += [f"- **{n}**: " + "; ".join(f"{t} {v['change']:+.2f} of {v['needed']:+.2f} SD" for t, v in lv.items())
                  for n, lv in short[:MAX_LISTED]]
        lines += ([f"- … and {len(short) - MAX_LISTED} more (build.json's `not_reached` lists them all)"]
                  if len(short) > MAX_LISTED else []) + [""]
    return lines + _variety_lines(summary)


def _character_lines(entries: Sequence[dict], sheet_note: str | None, n_sheet: int, n_curves: int) -> list[str]:
    """The characters' table of report.md, the contact sheet and cost curves, the workers' peak memory."""
    n = len(entries)
    sampled = f" (a sample: {n_sheet} of the {n} characters, evenly spaced in recipe order)" if n_sheet < n else ""
    lines = ["## Characters", "", sheet_note or "![contact sheet](contact_sheet.png)" + sampled, "",
              "| name | role | targets | strength | change / level (population SD) | reached | validator change "
              "(rank of 8) | identity distance | iterations | seconds | source |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in entries[:MAX_TABLE_ROWS]:
        scores = "; ".join(_level_text(e, t) for t in e["impressions"]) or "—"
        reached = "—" if not e["impressions"] else ("yes" if e.get("reached", True) else "**no**")
        graded = "; ".join(f"{t} {v['change']:+.2f} (#{v['rank']})" for t, v in (e.get("validator") or {}).items())
        lines.append(f"| {e['name']} | {e['role']} | {_fmt_impressions(e['impressions'])} | "
                     f"{e.get('strength', '—') if e['impressions'] else '—'} | {scores} | {reached} | "
                     f"{graded or '—'} | "
                     f"{e['identity_distance']:.3f} | {e['iterations']} | {e['seconds']:.1f} | "
                     f"{'cache' if e['cached'] else 'computed'} |")
    if n > MAX_TABLE_ROWS:
        lines += ["", f"The first {MAX_TABLE_ROWS} of {n} characters; `characters/*.json` hold every one."]
    lines += ["", "## Cost curves", "", "![cost curves](cost_curves.png)"
              + (f" ({n_curves} of the {n} characters, evenly spaced)" if n_curves < n else ""), ""]
    peaks = [e["worker"].get("peak_rss_mb") for e in entries if e.get("worker")]
    if peaks:
        lines += [f"Peak memory of a worker process: {max(peaks):.0f} MB.", ""]
    return lines


def write_report(folder: Path, model, entries: Sequence[dict], summary: dict, *, renders=None) -> list[Path]:
    """``report.md``, ``contact_sheet.png``, ``cost_curves.png`` and ``histograms.png`` in ``folder``.

    ``entries``: one dict per character (name, group, role, impressions,
    scores_before, scores_after, identity_distance, iterations, seconds, cost_trace,
    vertices, texture, front (optional), cached, worker, levels); ``summary``: run figures,
    failures and variety (``variety`` notes, ``crowd_variety`` figures). ``renders``, if given,
    are the contact sheet's images: one per entry of :func:`sample` (entries, MAX_SHEET_FACES).
    """
    folder = Path(folder)
    sheet_note = None
    on_sheet = sample(entries, MAX_SHEET_FACES)
    if renders is None and entries:
        try:
            renders = render_fronts(model, on_sheet)
        except Exception as exc:  # noqa: BLE001 - the report must not cost the user the stage
            sheet_note = f"contact sheet unavailable: the renderer failed ({type(exc).__name__}: {exc})"
    curves = sample(entries, MAX_COST_CURVES)
    written = [write_atomic(folder / "cost_curves.png", cost_curves(curves)),
               write_atomic(folder / "histograms.png", histograms(entries))]
    if renders is not None and entries:
        written.append(write_atomic(folder / "contact_sheet.png", contact_sheet(on_sheet, renders)))
    lines = (_summary_lines(summary) + _time_and_strength_lines(entries)
             + _character_lines(entries, sheet_note, len(on_sheet), len(curves)))
    written.append(write_atomic(folder / "report.md", "\n".join(lines).encode()))
    return written
