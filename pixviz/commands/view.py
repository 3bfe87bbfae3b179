"""``pixviz view [SCENE] [CKPT]``: the interactive debugger (Viser), optionally with a Rerun web viewer.

Serves on 127.0.0.1 (this machine only) unless ``--host`` says otherwise; ``--host 0.0.0.0`` exposes the viewer
to the network, deliberately, and says so. Without CKPT only the ``sift`` strategy is offered (it needs the
scene's mapping database from ``pixviz map``). Without SCENE, the embedded default scene and its checkpoint.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pixviz.util.errors import PixvizError

HELP = "the interactive debugger (Viser)"


def register(sub: argparse._SubParsersAction) -> None:
    from pixviz.commands.options import add_localization_args

    p = sub.add_parser("view", help=HELP, description=__doc__)
    p.add_argument("scene", type=Path, nargs="?", help="scene folder (default: the embedded synthetic scene)")
    p.add_argument("ckpt", type=Path, nargs="?", help="checkpoint (default: none, sift only; with no SCENE: the "
                                                      "default scene's)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default: 127.0.0.1; 0.0.0.0 exposes the viewer to the network)")
    p.add_argument("--port", type=int, default=8080, help="port (default: 8080; the next free one if taken)")
    p.add_argument("--rerun", action="store_true", help="also start a Rerun web viewer (on 127.0.0.1) that "
                                                        "'Send to Rerun' streams to")
    p.add_argument("--allow-origin", action="append", default=[], metavar="URL",
                   help="a web origin (http://host:port) whose pages may connect besides the viewer's own page "
                        "(repeatable; websockets from other sites are refused)")
    p.add_argument("--export-dir", type=Path, default=None,
                   help="root folder of the GUI's Export (default: ./pixviz-export)")
    add_localization_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pixviz.commands.options import localization_config
    from pixviz.viewer.compute import Settings

    conf = localization_config(args)
    scene, ckpt = args.scene, args.ckpt
    if scene is None:
        scene, ckpt = default_scene_and_checkpoint()
    from pixviz.viewer.launch import serve

    return serve(scene, ckpt, host=args.host, port=args.port, device=conf.device, rerun=args.rerun,
                 settings=Settings(conf.select, conf.pnp), export_dir=args.export_dir,
                 allowed_origins=tuple(args.allow_origin))


def default_scene_and_checkpoint() -> tuple[Path, Path]:
    """The embedded default scene and a checkpoint for it (made once; see :mod:`pixviz.runs.defaults`)."""
    try:
        from pixviz.runs import defaults
    except ImportError:
        raise PixvizError("give a SCENE (and a CKPT): the embedded default is not available in this build") from None
    scene = defaults.ensure_scene("default")
    return scene, defaults.ensure_checkpoint(scene, "default")
