"""The README's screenshot of the viewer: `sattn demo` on a real scene, headless Chromium.

    python research/viewer/viewer_screenshot.py [--scene zara1] [--out docs/figures/viewer.png]

Needs Debian's chromium and playwright (both in what .ci/run installs).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

from playwright.sync_api import sync_playwright

ROOT = Path(__file__).resolve().parents[2]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default="zara1")
    p.add_argument("--wait", type=float, default=14.0, help="seconds of replay before the shot")
    p.add_argument("--out", default=str(ROOT / "docs" / "figures" / "viewer.png"))
    a = p.parse_args()
    demo = subprocess.Popen([sys.executable, "-m", "sattn.cli", "demo", "--scene", a.scene,
                             "--seconds", str(a.wait + 30)], stdout=subprocess.PIPE, text=True)
    try:
        assert demo.stdout is not None
        url = next(line.split(" ", 1)[1].strip() for line in demo.stdout
                   if line.startswith("viewer: "))
        time.sleep(a.wait)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=shutil.which("chromium"),
                                         args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1000, "height": 720})
            page.goto(url)
            page.wait_for_function("window.viewerState.paths > 0", timeout=20_000)
            page.click("#pause")
            screen = page.evaluate("window.viewerState.screen")
            box = page.locator("canvas").bounding_box()
            assert box is not None
            x, y = max(screen.values(), key=lambda p: -abs(p[0] - 500) - abs(p[1] - 350))
            page.mouse.move(box["x"] + x, box["y"] + y)
            page.wait_for_timeout(300)
            page.screenshot(path=a.out)
            browser.close()
        print(f"wrote {a.out}")
    finally:
        demo.terminate()
        demo.wait(10)


if __name__ == "__main__":
    main()
