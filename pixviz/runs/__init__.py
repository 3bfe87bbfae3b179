"""Runs over a split: localize it, evaluate and compare strategies, benchmark, summarize a scene, read and write
results folders, and the embedded default scene and checkpoint (which may train one). Imports the layers below:
:mod:`pixviz.util`, :mod:`pixviz.data`, :mod:`pixviz.synth`, :mod:`pixviz.core`, :mod:`pixviz.train`."""
