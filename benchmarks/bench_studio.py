"""crowdgen studio's speed in a real browser (issue 21 targets: slider drag → updated mesh on screen
≤ 100 ms at the 90th percentile; first view of a face ≤ 2 s; progress at least every 0.5 s during a
synthesis).

Usage: .venv/bin/python benchmarks/bench_studio.py [recipe.toml] [--drags 3] [--json]

Starts ``crowdgen studio`` on a copy of the recipe (default ``recipes/office.toml``; no cache, so the
faces are the recipe's input faces and the synthesis runs in full) and drives Debian's Chromium with
Playwright (headless, WebGL on SwiftShader: the CPU draws the frames):

- first view: from navigation start to the first frame showing the face (the page's own clock;
  the .glb request → parsed → drawn), for the first character and again after switching to another;
- drag: the mouse drags an attribute slider across in 100 steps at ~60 Hz, ``--drags`` times; every
  input event's latency runs from the event to the animation frame after the one that drew a mesh
  holding its value or a later one (events a newer one superseded while a request was in flight
  count, with their longer wait). Once the slider's direction has arrived (asked for when the pointer
  enters it), the page draws a drag itself, with no request per event, and sends the value on release;
  the frames it drew that way are counted apart;
- progress: one synthesis at the recipe's budget, the gaps between the events the page received
  (ticks while the search is prepared, one event per iteration after), overall and by phase.

``--floor`` drags each slider twice more, interleaved with the normal drag (the same load for all
three): with the head's meshes hidden (every reply still draws a WebGL frame, with nothing in it)
and with ``renderer.render`` a no-op (no WebGL frame at all: the slider's own repaint, the request
and the page's frame pacing). They bound what any cheaper drawing of the face could buy.
``--drag-only`` leaves out the synthesis.
"""
from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from test_studio_browser import CHROMIUM, launch, start_studio, stop_studio  # noqa: E402


def percentiles(values) -> dict:
    v = np.asarray(values, dtype=float)
    if not v.size:
        return {"n": 0}
    return {"n": int(v.size), "p50": round(float(np.percentile(v, 50)), 1),
            "p90": round(float(np.percentile(v, 90)), 1), "max": round(float(v.max()), 1)}


def drag(page, attribute: str, steps: int = 100) -> None:
    page.fill("#search", attribute)
    box = page.locator(f'input[data-attr="{attribute}"]').bounding_box()
    y = box["y"] + box["height"] / 2
    page.mouse.move(box["x"] + box["width"] / 2, y)
    page.mouse.down()
    for k in range(steps + 1):
        page.mouse.move(box["x"] + 4 + (box["width"] - 8) * k / steps, y)
        page.wait_for_timeout(16)
    page.mouse.up()
    page.wait_for_timeout(500)


#: --floor: what the page draws while a slider is dragged (set from the benchmark, restored after)
FLOOR_MODES = {
    "face": "() => {}",
    "empty_frame": "() => { for (const m of Object.values(studio.three.meshes())) m.visible = false; }",
    "no_frame": "() => { const r = studio.three.renderer; r._render = r.render; r.render = () => {}; }",
}
RESTORE = """() => { for (const m of Object.values(studio.three.meshes())) m.visible = true;
  const r = studio.three.renderer; if (r._render) { r.render = r._render; delete r._render; } }"""


def main(recipe: Path, drags: int, floor: bool = False, synthesis: bool = True) -> dict:
    from playwright.sync_api import sync_playwright

    tmp = Path(tempfile.mkdtemp(prefix="bench-studio-"))
    shutil.copy(recipe, tmp / recipe.name)
    t0 = time.perf_counter()
    proc, base = start_studio(tmp / recipe.name, "--no-cache")
    out = {"recipe": str(recipe), "studio_start_s": round(time.perf_counter() - t0, 2),
           "load_average": os.getloadavg(), "cpus": os.cpu_count()}
    try:
        with sync_playwright() as pw:
            browser = launch(pw)
            page = browser.new_page(viewport={"width": 1400, "height": 860})
            page.goto(base)
            page.wait_for_function("window.studio && window.studio.ready", timeout=60_000)
            out["first_view_ms"] = {"since_navigation": round(page.evaluate("studio.readyAt"), 1),
                                    "glb_request_to_screen": round(page.evaluate("studio.firstView"), 1)}
            names = page.evaluate("[...document.querySelectorAll('#characters li')].map(li => li.dataset.name)")
            if len(names) > 1:
                t = time.perf_counter()
                page.click(f'#characters li[data-name="{names[1]}"]')
                page.wait_for_function("studio.loads >= 2", timeout=30_000)
                out["first_view_ms"]["switch_character"] = round((time.perf_counter() - t) * 1000, 1)
                page.click(f'#characters li[data-name="{names[0]}"]')
                page.wait_for_function("studio.loads >= 3", timeout=30_000)
            page.wait_for_function("studio.warmed === true", timeout=120_000)  # the input's scores read
            by_mode = {m: ([], []) for m in (FLOOR_MODES if floor else ["face"])}
            for attribute in ("nose-base-down", "mouth-angles-up", "chin-jaw-drop-incr")[:drags]:
                for mode, (latencies, parts) in by_mode.items():
                    page.evaluate(FLOOR_MODES[mode])
                    n, k = page.evaluate("[studio.latencies.length, studio.parts.length]")
                    drag(page, attribute)
                    page.evaluate(RESTORE)
                    latencies += page.evaluate(f"studio.latencies.slice({n})")
                    parts += page.evaluate(f"studio.parts.slice({k})")  # per request: input → reply, reply → screen
            latencies, parts = by_mode.pop("face")
            out["drag_to_screen_ms"] = percentiles(latencies)
            # frames the page drew from its own preview (no request) and frames of a server reply
            out["drag_previewed_frames"] = sum(bool(x.get("preview")) for x in parts)
            out["drag_request_ms"] = percentiles([x["request"] for x in parts if not x.get("preview")])
            out["drag_frame_ms"] = percentiles([x["screen"] for x in parts])
            out["floor"] = {mode: {"drag_to_screen_ms": percentiles(latencies),
                                   "drag_request_ms": percentiles([x["request"] for x in parts]),
                                   "drag_frame_ms": percentiles([x["screen"] for x in parts])}
                            for mode, (latencies, parts) in by_mode.items()}
            out["software_webgl"] = page.evaluate("studio.software")
            out["load_average_after_drags"] = os.getloadavg()
            if not synthesis:
                browser.close()
                return out

            page.click("#synthesize")
            page.wait_for_function("studio.events.some(e => ['done', 'failed', 'stopped'].includes(e.type))",
                                   timeout=600_000)
            events = page.evaluate("studio.events")
            browser.close()
    finally:
        stop_studio(proc)
        shutil.rmtree(tmp, ignore_errors=True)
    received = np.array([e["received"] for e in events]) / 1000
    gaps = np.diff(received)
    searching = [i for i, e in enumerate(events[1:]) if e["type"] in ("progress", "done")
                 and events[i]["type"] in ("progress",)]
    out["synthesis"] = {"result": events[-1]["type"], "iterations": events[-1].get("iterations"),
                        "seconds": round(float(received[-1] - received[0]), 2),
                        "events": len(events), "progress_events": sum(e["type"] == "progress" for e in events),
                        "gap_s_all": {k: round(v / 1000, 3) for k, v in percentiles(gaps * 1000).items() if k != "n"},
                        "gap_s_searching": {k: round(v / 1000, 3) for k, v in
                                            percentiles(gaps[searching] * 1000).items() if k != "n"}
                        if searching else None}
    return out


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recipe", nargs="?", default=str(ROOT / "recipes" / "office.toml"))
    ap.add_argument("--drags", type=int, default=3, choices=(1, 2, 3))
    ap.add_argument("--floor", action="store_true", help="also drag with nothing / no WebGL frame drawn")
    ap.add_argument("--drag-only", action="store_true", help="leave out the synthesis")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if CHROMIUM is None:
        sys.exit("bench_studio: chromium is not installed (scripts/setup.sh installs it)")
    result = main(Path(a.recipe), a.drags, floor=a.floor, synthesis=not a.drag_only)
    if a.json:
        print(json.dumps(result, indent=1))
    else:
        print(f"machine: {result['cpus']} CPUs, load average {', '.join(f'{x:.2f}' for x in result['load_average'])}")
        print(f"studio start (models, project): {result['studio_start_s']} s")
        print(f"first view (ms): {result['first_view_ms']}")
        d = result["drag_to_screen_ms"]
        print(f"slider drag → mesh on screen: p50 {d['p50']} ms, p90 {d['p90']} ms, max {d['max']} ms "
              f"({d['n']} input events; software WebGL: {result['software_webgl']})")
        print(f"  frames drawn by the page's preview (no request): {result['drag_previewed_frames']}; "
              f"request → reply (the other frames) {result['drag_request_ms']}, "
              f"reply or input → frame on screen {result['drag_frame_ms']}")
        for mode, f in result["floor"].items():
            d = f["drag_to_screen_ms"]
            print(f"  floor, {mode.replace('_', ' ')}: p50 {d['p50']} ms, p90 {d['p90']} ms; request → reply "
                  f"{f['drag_request_ms']}, reply → frame {f['drag_frame_ms']}")
        print(f"load average after the drags: {', '.join(f'{x:.2f}' for x in result['load_average_after_drags'])}")
        if "synthesis" not in result:
            sys.exit(0)
        s = result["synthesis"]
        print(f"synthesis: {s['result']}, {s['iterations']} iterations, {s['seconds']} s, {s['events']} events")
        print(f"  gap between updates, whole run: {s['gap_s_all']}; while searching: {s['gap_s_searching']}")
