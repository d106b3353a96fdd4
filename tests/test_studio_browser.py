"""crowdgen studio in a real browser: Debian's Chromium driven by Playwright (its own browser download is
not used). The studio runs as the CLI runs it, on a free localhost port; the test opens the page, waits
for the 3D view, moves a slider and reads the mesh back from the three.js scene, locks the attribute,
runs a short synthesis and follows its progress to a result that kept the locked value, downloads the
.glb and runs the Khronos validator on it, saves into the recipe, and keeps a screenshot
(``$CROWDGEN_TEST_ARTIFACTS``, default ``out/test-artifacts/``). On CI a missing Chromium, Playwright or
three.js bundle fails; elsewhere it skips."""
import json
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from studio_recipes import one_character_recipe

ROOT = Path(__file__).resolve().parents[1]
BUNDLE = ROOT / "crowdgen" / "studio" / "static" / "vendor" / "three-bundle.js"
CHROMIUM = os.environ.get("CROWDGEN_CHROMIUM") or shutil.which("chromium")
#: Headless Chromium draws WebGL with SwiftShader (no GPU here); running as root needs --no-sandbox.
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"]
ARTIFACTS = Path(os.environ.get("CROWDGEN_TEST_ARTIFACTS") or ROOT / "out" / "test-artifacts")
RECIPE = one_character_recipe("browser")


def _need(available: bool, what: str) -> None:
    if not available:
        if os.environ.get("CI"):
            pytest.fail(f"{what} is missing on CI (scripts/setup.sh installs it)")
        pytest.skip(f"{what} is not installed (run scripts/setup.sh)")


def start_studio(recipe: Path, *extra: str):
    """The studio as the CLI runs it (``--port 0``: a free port); returns (process, base URL)."""
    proc = subprocess.Popen([sys.executable, "-m", "crowdgen.cli.main", "studio", str(recipe), "--port", "0",
                             "--no-browser", *extra], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 90
    for line in proc.stdout:
        m = re.search(r"(http://127\.0\.0\.1:\d+/)", line)
        if m:
            return proc, m.group(1)
        if time.monotonic() > deadline:
            break
    proc.kill()
    raise AssertionError(f"the studio did not start: {proc.stdout.read()}")


def stop_studio(proc) -> None:
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()


def api(base: str, path: str) -> dict:
    with urllib.request.urlopen(base + path.lstrip("/"), timeout=30) as r:
        return json.loads(r.read())


def launch(pw):
    return pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)


@pytest.fixture
def browser_studio(tmp_path):
    _need(CHROMIUM is not None and Path(CHROMIUM).exists(), "Chromium (apt: chromium)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        _need(False, "Playwright (pip: playwright)")
    _need(BUNDLE.is_file(), f"the three.js bundle ({BUNDLE.relative_to(ROOT)})")
    recipe = tmp_path / "browser.toml"
    recipe.write_text(RECIPE)
    proc, base = start_studio(recipe, "--no-cache")
    yield base, recipe
    stop_studio(proc)


def test_studio_in_chromium(browser_studio, tmp_path):
    from playwright.sync_api import sync_playwright

    from crowdgen.export import validate_glb
    from crowdgen.studio import edit

    base, recipe = browser_studio
    with sync_playwright() as pw:
        browser = launch(pw)
        page = browser.new_page(viewport={"width": 1400, "height": 860}, accept_downloads=True)
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(base)
        page.wait_for_function("window.studio && window.studio.ready", timeout=60_000)
        before = page.evaluate("studio.positionSum('skin')")
        assert before and page.evaluate("Object.keys(studio).length") > 0

        page.fill("#search", "nose base down")  # the search box opens the region
        slider = page.locator('input[data-attr="nose-base-down"]')
        slider.fill("0.7")
        page.wait_for_function(f"studio.positionSum('skin') !== {before}", timeout=10_000)
        assert page.evaluate("studio.loads") == 1  # the mesh changed in place, the .glb was not reloaded
        page.wait_for_function("studio.latencies.length > 0", timeout=10_000)

        page.locator('input[data-lock="nose-base-down"]').check()
        page.wait_for_function("document.querySelector('.attr.locked') !== null", timeout=10_000)
        assert api(base, "/api/characters/hero-0")["locked"] == {"nose-base-down": 0.7}

        # a mouse drag is drawn by the page itself (the head is linear in β); the release lands exactly
        # on the server's mesh
        page.fill("#search", "mouth-angles-up")
        box = page.locator('input[data-attr="mouth-angles-up"]').bounding_box()
        y = box["y"] + box["height"] / 2
        page.mouse.move(box["x"] + box["width"] / 2, y)
        page.wait_for_function("studio.previewReady('mouth-angles-up')", timeout=10_000)
        page.mouse.down()
        for k in range(1, 11):
            page.mouse.move(box["x"] + box["width"] / 2 + 0.04 * box["width"] * k, y)
            page.wait_for_timeout(30)
        page.wait_for_function("studio.parts.some(p => p.preview)", timeout=10_000)
        page.mouse.up()
        page.wait_for_function("!studio.dragging() && studio.previewReady('mouth-angles-up') === false",
                               timeout=10_000)  # the release sent, its exact rows applied
        value = float(page.locator('input[data-attr="mouth-angles-up"]').input_value())
        assert api(base, "/api/characters/hero-0")["values"]["mouth-angles-up"] == pytest.approx(value)
        with urllib.request.urlopen(base + "api/characters/hero-0/mesh?base=-1", timeout=30) as r:
            skin = edit.unpack_delta(r.read())["skin"][1][:, :3].astype(np.float64).ravel()
        server_sum = float((skin * (np.arange(len(skin)) % 7 + 1)).sum())
        assert page.evaluate("studio.positionSum('skin')") == pytest.approx(server_sum, rel=1e-9)

        page.click("#synthesize")
        page.wait_for_function("studio.events.some(e => e.type === 'progress')", timeout=60_000)
        assert page.locator("#stop").is_enabled()
        page.wait_for_function("studio.events.some(e => ['done', 'failed', 'stopped'].includes(e.type))",
                               timeout=90_000)
        kinds = page.evaluate("studio.events.map(e => e.type)")
        assert kinds[-1] == "done", page.evaluate("studio.events[studio.events.length - 1]")
        page.wait_for_function("studio.loads >= 2", timeout=20_000)  # the result's .glb
        state = api(base, "/api/characters/hero-0")
        assert state["synthesized"] and state["locked"] == {"nose-base-down": 0.7}
        assert state["result_betas"]["nose-base-down"] == 0.7  # the search kept the locked value
        assert slider.input_value() == "0.7" and state["iterations"] >= 3
        assert "synthesized" in page.locator("#status").inner_text()

        with page.expect_download(timeout=120_000) as download:
            page.click('[data-export="glb"]')
        glb = tmp_path / "hero_0.glb"
        download.value.save_as(glb)
        report = validate_glb(glb)
        assert report["numErrors"] == 0, report["messages"][:5]

        page.click("#save")  # into the recipe: its face file and lock list
        page.wait_for_function("document.querySelector('#message').textContent.startsWith('saved')", timeout=30_000)
        group = tomllib.loads(recipe.read_text())["group"][0]
        assert group["locked"] == {"nose-base-down": 0.7} and group["face"] == "faces/browser-hero-0.json"

        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "studio.png"))
        assert errors == []
        browser.close()
