"""Issue 21's done-when on a copy of recipes/office.toml, in Chromium: open the studio, edit silly-man-0
(a slider, a lock, a stronger impression), re-synthesize at the recipe's budget, export its .glb and
record, save; then ``crowdgen build --no-cache`` and compare the files byte for byte. Takes the
screenshots of docs/studio.md on the way. Exits 1 when a file differs.

Usage: .venv/bin/python scripts/studio_office_check.py WORKDIR [--screenshots docs/img]
"""
import hashlib
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from playwright.sync_api import sync_playwright  # noqa: E402
from test_studio_browser import launch, start_studio, stop_studio  # noqa: E402

DONE = "studio.events.some(e => ['done', 'failed', 'stopped'].includes(e.type))"


def edit_in_studio(work: Path, shots: Path) -> None:
    proc, base = start_studio(work / "recipes" / "office.toml", "--cache", str(work / "cache"))
    try:
        with sync_playwright() as pw:
            browser = launch(pw)
            page = browser.new_page(viewport={"width": 1440, "height": 900}, accept_downloads=True)
            page.goto(base)
            page.wait_for_function("window.studio && window.studio.ready", timeout=60_000)
            page.wait_for_timeout(1500)
            page.screenshot(path=str(shots / "studio-open.png"))
            page.fill("#search", "mouth")
            page.locator('input[data-attr="mouth-angles-up"]').fill("0.45")  # a slider
            page.wait_for_timeout(500)
            page.locator('input[data-lock="mouth-angles-up"]').check()  # a lock
            page.wait_for_timeout(500)
            page.locator('input[data-impression="silly"]').fill("1.5")  # a stronger impression
            page.select_option("#strength", "strong")
            t = time.perf_counter()
            page.click("#synthesize")
            page.wait_for_function("studio.events.filter(e => e.type === 'progress').length > 15", timeout=120_000)
            page.screenshot(path=str(shots / "studio-synthesis.png"))
            page.wait_for_function(DONE, timeout=600_000)
            page.wait_for_function("studio.loads >= 2", timeout=30_000)
            page.wait_for_timeout(800)
            print(f"synthesis: {page.evaluate('studio.events[studio.events.length - 1].type')} "
                  f"in {time.perf_counter() - t:.1f} s")
            page.screenshot(path=str(shots / "studio-result.png"))
            for kind, name in (("glb", "studio_silly_man_0.glb"), ("json", "studio_silly_man_0.json")):
                with page.expect_download(timeout=180_000) as download:
                    page.click(f'[data-export="{kind}"]')
                download.value.save_as(str(work / name))
            page.click('[data-mode="character"][data-lod="0"]')
            page.wait_for_timeout(4000)
            page.screenshot(path=str(shots / "studio-character.png"))
            page.click('[data-mode="scene"]')
            page.wait_for_timeout(1500)
            page.screenshot(path=str(shots / "studio-scene.png"))
            page.click('[data-mode="head"]')
            page.wait_for_timeout(1500)
            page.click("#save")
            page.wait_for_timeout(2000)
            print(page.locator("#message").inner_text())
            browser.close()
    finally:
        stop_studio(proc)


def main(work: Path, shots: Path) -> int:
    (work / "recipes").mkdir(parents=True, exist_ok=True)
    shutil.copy(ROOT / "recipes" / "office.toml", work / "recipes" / "office.toml")
    shots.mkdir(parents=True, exist_ok=True)
    edit_in_studio(work, shots)
    print((work / "recipes" / "office.toml").read_text())
    t = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "crowdgen.cli.main", "build", str(work / "recipes" / "office.toml"),
                           "--out", str(work / "out"), "--no-cache", "--quiet"], capture_output=True, text=True)
    print(f"build: exit {done.returncode} in {time.perf_counter() - t:.1f} s: {done.stdout.strip()}")
    same = True
    for mine, built in (("studio_silly_man_0.glb", "out/glb/silly_man_0.glb"),
                        ("studio_silly_man_0.json", "out/characters/silly_man_0.json")):
        a, b = (work / mine).read_bytes(), (work / built).read_bytes()
        same &= a == b
        print(f"{built}: {'identical' if a == b else 'DIFFERENT'} ({len(b)} bytes, sha256 "
              f"{hashlib.sha256(b).hexdigest()[:16]})")
    return 0 if same else 1


if __name__ == "__main__":
    args = [a for a in sys.argv[1:]]
    shots = Path(args[args.index("--screenshots") + 1]) if "--screenshots" in args else None
    work = Path(args[0])
    sys.exit(main(work, shots or work))
