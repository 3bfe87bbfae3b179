"""The mapping curve of a checkpoint: test coordinate error and median pose error against mapping minutes.

Reads the probes that ``pixviz train ... --head-eval-every N`` stores in the checkpoint's history (every N head
steps: the coordinate error at the SfM pixels of every 4th test image against GT depth, and the median translation
error of pixselect and dense there) and draws them with matplotlib (not a pixviz dependency:
``pip install matplotlib``)::

    .venv/bin/python examples/mapping_curve.py CKPT docs/mapping_curve.png

The minutes on the x axis are the buffer's plus the head fit's up to each probe (the probes' own time left out).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pixviz.core.checkpoint import read_checkpoint


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("out", type=Path, help="the picture to write (.png)")
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = read_checkpoint(args.ckpt)
    start = float(data["extra"]["mapping_minutes"].get("buffer", 0.0))
    probes = [h for h in data["history"] if h.get("stage") == "head" and "test_coord_err" in h]
    if not probes:
        raise SystemExit(f"{args.ckpt}: no probes in its history (train with --head-eval-every N)")
    minutes = [start + h["minutes"] for h in probes]
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    ax.plot(minutes, [h["test_coord_err"] for h in probes], "o-", label="scene coordinates at SfM pixels")
    ax.plot(minutes, [h["test_t_err_dense"] for h in probes], "s--", label="pose: dense (median t)")
    ax.set_xlabel("mapping minutes (buffer + coordinate head; 2 CPU cores)")
    ax.set_ylabel("test error (m)")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax.set_title(f"{args.ckpt.name}: {data['net_config'].get('backbone', 'own')} backbone")
    fig.tight_layout()
    fig.savefig(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
