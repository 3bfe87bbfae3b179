"""How the tests and the docs' screenshots open pixviz's pages: Debian's headless Chromium, software WebGL, and no
network beyond loopback (every host name but 127.0.0.1 and localhost resolves to nothing)."""

from __future__ import annotations

from pathlib import Path

CHROMIUM = Path("/usr/bin/chromium")
BROWSER_ARGS = ["--no-sandbox", "--enable-unsafe-swiftshader", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run",
                "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1, EXCLUDE localhost"]
