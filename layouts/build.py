"""Write the Rerun layouts as ``.rbl`` files beside this script: ``python layouts/build.py [OUT_DIR]``.

The layouts are defined in :mod:`pixviz.rerun_log.blueprints` (so that ``pixviz record`` can embed them in a
recording); the ``.rbl`` files here are their saved form, for opening beside any pixviz recording::

    rerun RUN.rrd layouts/compare.rbl

- ``inspect``: one strategy, query by query (3D scene, image + keypoints, heatmap overlay, curves, details)
- ``compare``: two strategies side by side (both estimated cameras, two image panels, both error curves)
- ``training``: loss curves per term and stage, the probe image's heatmap and scene-coordinate error
- ``overview``: every query at once (GT and estimated centres, failures), error curves and the log
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pixviz.rerun_log.blueprints import write_layouts  # noqa: E402


def main(argv: list[str]) -> int:
    out = Path(argv[0]) if argv else Path(__file__).resolve().parent
    for path in write_layouts(out):
        print(f"{path} ({path.stat().st_size} bytes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
