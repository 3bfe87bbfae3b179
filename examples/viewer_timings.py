"""Drive the viewer from code and time it: the per-settings-change update of the selected query, and the
split-wide pass (CDF and test frustums) per strategy.

    .venv/bin/python examples/viewer_timings.py SCENE [CKPT] [--changes 30]
    .venv/bin/python examples/viewer_timings.py --oracle          # the wall scene with oracle outputs

Settings are changed through the GUI handles, exactly as a browser does (``handle.value = x`` runs the same
callbacks). No browser is needed; the server binds 127.0.0.1 on a free port and is stopped at the end.
"""

import argparse
import socket
import tempfile
import time

import numpy as np

from pixviz.viewer.debugger import ViewerApp


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def open_viewer(args, tmp):
    if args.oracle:
        from pixviz.viewer.oracle import OracleLocalizer, make_wall_scene

        scene = make_wall_scene(tmp)
        return ViewerApp(scene, OracleLocalizer(scene), port=free_port(), export_dir=f"{tmp}/export")
    from pixviz.viewer.launch import open_app

    return open_app(args.scene, args.ckpt, port=free_port(), export_dir=f"{tmp}/export", device=args.device)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene", nargs="?")
    ap.add_argument("ckpt", nargs="?")
    ap.add_argument("--oracle", action="store_true")
    ap.add_argument("--changes", type=int, default=30)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    if not args.oracle and not args.scene:
        ap.error("give SCENE [CKPT] or --oracle")
    with tempfile.TemporaryDirectory(prefix="pixviz-timings-") as tmp:
        t0 = time.perf_counter()
        app = open_viewer(args, tmp)
        try:
            app.wait_split(600)
            print(f"start + first split pass (network once per query): {time.perf_counter() - t0:.1f} s, "
                  f"{len(app.names)} queries, strategies {app.strategies}")
            main_strategy = "pixselect" if "pixselect" in app.strategies else app.strategies[0]
            app.set_settings(select=main_strategy)
            app.wait_split(600)
            rng = np.random.default_rng(0)
            ms = []
            for k in range(args.changes):
                change = [dict(threshold=float(rng.uniform(0.2, 0.8))), dict(nms=int(rng.integers(1, 4))),
                          dict(max_kps=int(rng.integers(10, 60)) * 10), dict(reproj_threshold=float(rng.integers(2, 16)) / 2),
                          dict(iterations=int(rng.integers(1, 20)) * 100)][k % 5]
                if main_strategy == "sift":
                    change = [dict(reproj_threshold=float(rng.integers(2, 16)) / 2),
                              dict(iterations=int(rng.integers(1, 20)) * 100)][k % 2]
                app.set_settings(**change)
                ms.append((app.last_update_ms, app.last_localize_ms))
            ms, loc = np.array(ms).T
            print(f"per-settings-change update of the selected query ({len(ms)} changes, no split pass racing): "
                  f"median {np.median(ms):.1f} ms, p90 {np.percentile(ms, 90):.1f} ms, max {ms.max():.1f} ms "
                  f"(of which selection + PnP: median {np.median(loc):.1f} ms)")
            ms = []
            for _ in range(min(len(app.names), 10)):
                app.step(+1)
                ms.append(app.last_update_ms)
            print(f"query change (new image, GT frustum texture): median {np.median(ms):.1f} ms")
            for strategy in app.strategies:
                app.set_settings(select=strategy)
                app.wait_split(600)
                app.set_settings(reproj_threshold=5.5)  # new PnP settings: nothing cached
                app.wait_split(600)
                s = app.split_summary.get("A", {})
                print(f"split pass {strategy:9s}: {app.runner.last_pass_ms:7.1f} ms for {len(app.names)} queries "
                      f"(median t err {s.get('median_t_err', float('nan')):.3g}, {s.get('n_failed', 0)} failed)")
                app.set_settings(reproj_threshold=4.0)
        finally:
            app.stop()


if __name__ == "__main__":
    main()
