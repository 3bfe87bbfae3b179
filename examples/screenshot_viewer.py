"""Screenshot of the viewer in headless Chromium (how docs/viewer.png is made).

    .venv/bin/python examples/screenshot_viewer.py SCENE CKPT OUT.png [--query NAME] [--compare-with dense]

Starts the viewer on 127.0.0.1 (a free port), opens it in Debian's chromium through Playwright (software WebGL, no
network beyond loopback), waits until the 3D view and the figures are drawn, and writes a 1100 px wide PNG.
"""

import argparse
import io
import tempfile
import time
from pathlib import Path

from pixviz.rerun_log.serve import free_port
from pixviz.util.browser import BROWSER_ARGS, CHROMIUM, screenshot


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", type=Path)
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--query", help="the query to show (default: the test query of median error)")
    ap.add_argument("--compare-with", help="turn compare mode on with this strategy as set B")
    ap.add_argument("--width", type=int, default=1100)
    args = ap.parse_args()

    from PIL import Image
    from playwright.sync_api import sync_playwright

    from pixviz.viewer.launch import open_app

    with tempfile.TemporaryDirectory() as tmp:
        app = open_app(args.scene, args.ckpt, port=free_port(), export_dir=Path(tmp))
        try:
            if not app.wait_split(600):
                raise SystemExit("the split pass did not finish")
            if args.compare_with:
                app.controls_b.strategy.value = args.compare_with
                app.compare.value = True
                app.wait_split(600)
            query = args.query or median_error_query(app)
            app.select(query)
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=BROWSER_ARGS)
                page = browser.new_page(viewport={"width": 1400, "height": 900})
                page.goto(app.url)
                page.wait_for_selector("canvas", timeout=120_000)
                page.wait_for_function("() => document.querySelectorAll('.js-plotly-plot').length >= 3",
                                       timeout=120_000)
                time.sleep(3.0)  # the software renderer draws the point cloud and frusta
                close = page.locator("button.mantine-Notification-closeButton")
                if close.count():
                    close.first.click()
                    time.sleep(0.3)
                shot = screenshot(page)
                browser.close()
        finally:
            app.stop()
    im = Image.open(io.BytesIO(shot)).convert("RGB")
    im = im.resize((args.width, round(im.height * args.width / im.width)), Image.LANCZOS)
    im.quantize(colors=128, method=Image.Quantize.MEDIANCUT).save(args.out, optimize=True)
    print(f"{args.out}: query {query}")


def median_error_query(app) -> str:
    """The test query whose translation error is the median of the split (set A)."""
    errs = sorted((r.t_err, name) for name, r in app.split_results["A"].items())
    return errs[len(errs) // 2][1]


if __name__ == "__main__":
    main()
