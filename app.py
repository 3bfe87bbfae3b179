#!/usr/bin/env python3
"""The viewer entry: ``python app.py [SCENE] [CKPT] [--host 127.0.0.1] [--port 8080] [--rerun]`` is ``pixviz view``.

With no arguments it opens the embedded default synthetic scene and its checkpoint.
"""

import sys

from pixviz.cli import main

if __name__ == "__main__":
    sys.exit(main(["view", *sys.argv[1:]]))
