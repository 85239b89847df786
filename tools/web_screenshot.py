"""A screenshot of a running cell's web page (``skillcell web``), in headless Chromium: optionally
after starting a validation problem's goal from the page and waiting for its ``--skills``-th skill,
saved as a PNG of at most ``--colors`` colours (small enough for the README).

    python tools/web_screenshot.py http://127.0.0.1:8080/ docs/skillcell-web.png \\
        --token "$SKILLCELL_WEB_TOKEN" --problem 0 --skills 2
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

from PIL import Image
from playwright.sync_api import sync_playwright

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("url")
    ap.add_argument("out", type=Path)
    ap.add_argument("--token", help="the cell's token, to start a goal")
    ap.add_argument("--problem", type=int, help="start validation problem K's goal first")
    ap.add_argument("--skills", type=int, default=1, help="wait for this many skills started")
    ap.add_argument("--colors", type=int, default=96, help="colours of the PNG (default 96)")
    args = ap.parse_args(argv)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(args.url)
        page.wait_for_function("() => window.skillcell && skillcell.lastState", timeout=30_000)
        if args.problem is not None:
            seen = page.evaluate("() => skillcell.highlights.length")
            page.fill("#token", args.token or "")
            page.fill("#problem", str(args.problem))
            page.click("#goal")
            page.wait_for_function(f"() => skillcell.highlights.length > {seen + args.skills}",
                                   timeout=300_000)
            page.wait_for_timeout(1500)
        shot = page.screenshot()
        browser.close()
    image = Image.open(io.BytesIO(shot)).convert("RGB").quantize(args.colors)
    image.save(args.out, optimize=True)
    print(f"{args.out}: {args.out.stat().st_size / 1e3:.0f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
