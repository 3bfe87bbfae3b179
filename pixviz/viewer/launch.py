"""Open the viewer on a scene folder and a checkpoint, and serve it until Ctrl-C (``pixviz view``, the demo, the
examples)."""

from __future__ import annotations

import sys
from pathlib import Path

from pixviz.core.localizer import Localizer
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import open_localizer
from pixviz.util.errors import PixvizError
from pixviz.viewer.debugger import ViewerApp


def open_app(scene_dir: Path, ckpt: Path | None, *, host: str = "127.0.0.1", port: int = 8080, device: str = "auto",
             rerun: bool = False, settings=None, export_dir: Path | None = None,
             allowed_origins: tuple[str, ...] = ()):
    """Load the scene and checkpoint and start a :class:`~pixviz.viewer.debugger.ViewerApp` (not blocking)."""
    scene = load_scene(scene_dir)
    if ckpt is not None:
        if not Path(ckpt).is_file():
            raise PixvizError("checkpoint not found", path=ckpt)
        loc = open_localizer(scene, Path(ckpt), device=device)
    else:
        loc = Localizer(scene, model=None)
    try:
        return ViewerApp(scene, loc, host=host, port=port, settings=settings, export_dir=export_dir, rerun=rerun,
                         allowed_origins=allowed_origins)
    except OSError as e:
        raise PixvizError(f"cannot serve on {host}:{port} ({e})") from None


def serve(scene_dir: Path, ckpt: Path | None, *, host: str = "127.0.0.1", port: int = 8080, device: str = "auto",
          rerun: bool = False, settings=None, export_dir: Path | None = None, rrd: Path | None = None,
          allowed_origins: tuple[str, ...] = ()) -> int:
    """Start the viewer and block until Ctrl-C."""
    app = open_app(scene_dir, ckpt, host=host, port=port, device=device, rerun=rerun, settings=settings,
                   export_dir=export_dir, allowed_origins=allowed_origins)
    return serve_app(app, rrd=rrd)


def serve_app(app, *, rrd: Path | None = None) -> int:
    """Say where an opened viewer is and block until Ctrl-C."""
    print(f"pixviz view: open {app.url} (Ctrl-C to stop)", file=sys.stderr)
    if rrd is not None:
        print(f"pixviz view: the run's Rerun recording: rerun {rrd}", file=sys.stderr)
    app.serve_forever()
    return 0
