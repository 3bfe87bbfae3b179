"""How the tests and the docs' screenshots open pixviz's pages: Debian's headless Chromium, software WebGL, and no
network beyond loopback (every host name but 127.0.0.1 and localhost resolves to nothing)."""

from __future__ import annotations

import base64
from pathlib import Path

CHROMIUM = Path("/usr/bin/chromium")
BROWSER_ARGS = ["--no-sandbox", "--enable-unsafe-swiftshader", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run",
                "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1, EXCLUDE localhost"]


def screenshot(page, *, element=None) -> bytes:
    """A PNG of what ``page`` (a Playwright Chromium page) shows now, or of the box of ``element`` (a locator).

    Through the DevTools protocol rather than ``page.screenshot()``, which first waits for ``document.fonts.ready``:
    on a freshly installed, loaded machine that wait ran past its 30 s limit in CI while the canvas was long drawn.
    """
    params: dict = {"format": "png"}
    if element is not None:
        box = element.bounding_box()
        params["clip"] = {"x": box["x"], "y": box["y"], "width": box["width"], "height": box["height"], "scale": 1}
    cdp = page.context.new_cdp_session(page)
    try:
        return base64.b64decode(cdp.send("Page.captureScreenshot", params)["data"])
    finally:
        cdp.detach()
