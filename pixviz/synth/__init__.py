"""The embedded synthetic scene: a procedural outdoor landmark, rendered by ray casting, then mapped.

``pixviz.synth.generate.main(conf, out)`` is the entry point; :data:`PRESETS` names the configurations.
"""

from pixviz.synth.config import PRESETS, SynthConfig

__all__ = ["PRESETS", "SynthConfig"]
