"""Try the viewer without a trained network: a wavy wall scene with oracle network outputs.

    .venv/bin/python examples/view_oracle_wall.py [--port 8080]

Opens http://127.0.0.1:PORT (this machine only). The last test query is made hard on purpose: order the
queries by "worst error first" to find it, and look at its diagnosis.
"""

import argparse
import tempfile

from pixviz.viewer.debugger import ViewerApp
from pixviz.viewer.oracle import OracleLocalizer, make_wall_scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--port", type=int, default=8080)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="pixviz-wall-") as tmp:
        scene = make_wall_scene(tmp)
        app = ViewerApp(scene, OracleLocalizer(scene), host="127.0.0.1", port=args.port, export_dir=f"{tmp}/export")
        print(f"open {app.url} (Ctrl-C to stop)")
        app.serve_forever()


if __name__ == "__main__":
    main()
